//! Models read at run time against an independent evaluation, on random text: random
//! expressions of the grammar (numbers, a parameter, states, unary minus, + − × /, sin,
//! cos, tanh, exp, abs, powi, atan2) written as a model's text, read by
//! `needle::runtime`, and compared with the expression tree evaluated directly — f(x, u)
//! and Dₓf (num-dual on the tree). And random edits of valid texts (characters deleted,
//! inserted, swapped): reading them never panics, and a model that reads evaluates.
//!
//! CI runs the default number of cases (256 per property, or `PROPTEST_CASES`); the full
//! fuzz is `PROPTEST_CASES=10000 cargo test --release --test needle runtime_fuzz`.

use needle::core::Derivatives;
use needle::nalgebra::{SMatrix, SVector};
use needle::prelude::*;
use needle::runtime::RuntimeModel;
use num_dual::{DualSVec64, jacobian};
use proptest::prelude::*;

const STATES: [&str; 2] = ["p", "q"];
const PARAMETER: (&str, f64) = ("a", 1.3);

/// An expression of the grammar.
#[derive(Clone, Debug)]
enum Expr {
    Number(f64),
    State(usize),
    Parameter,
    Neg(Box<Expr>),
    Add(Box<Expr>, Box<Expr>),
    Sub(Box<Expr>, Box<Expr>),
    Mul(Box<Expr>, Box<Expr>),
    Div(Box<Expr>, Box<Expr>),
    Call(&'static str, Box<Expr>),
    Powi(Box<Expr>, i32),
    Atan2(Box<Expr>, Box<Expr>),
}

impl Expr {
    /// The text, fully parenthesized.
    fn text(&self) -> String {
        match self {
            Expr::Number(v) => format!("{v:?}"),
            Expr::State(i) => STATES[*i].to_owned(),
            Expr::Parameter => PARAMETER.0.to_owned(),
            Expr::Neg(e) => format!("-({})", e.text()),
            Expr::Add(a, b) => format!("({} + {})", a.text(), b.text()),
            Expr::Sub(a, b) => format!("({} - {})", a.text(), b.text()),
            Expr::Mul(a, b) => format!("({} * {})", a.text(), b.text()),
            Expr::Div(a, b) => format!("({} / {})", a.text(), b.text()),
            Expr::Call(f, e) => format!("{f}({})", e.text()),
            Expr::Powi(e, n) => format!("powi({}, {n})", e.text()),
            Expr::Atan2(a, b) => format!("atan2({}, {})", a.text(), b.text()),
        }
    }

    /// The value at x, over any scalar (num-dual for the derivatives).
    fn eval<S: Scalar>(&self, x: &[S; 2]) -> S {
        match self {
            Expr::Number(v) => S::from(*v),
            Expr::State(i) => x[*i],
            Expr::Parameter => S::from(PARAMETER.1),
            Expr::Neg(e) => -e.eval(x),
            Expr::Add(a, b) => a.eval(x) + b.eval(x),
            Expr::Sub(a, b) => a.eval(x) - b.eval(x),
            Expr::Mul(a, b) => a.eval(x) * b.eval(x),
            Expr::Div(a, b) => a.eval(x) / b.eval(x),
            Expr::Call(f, e) => {
                let v = e.eval(x);
                match *f {
                    "sin" => v.sin(),
                    "cos" => v.cos(),
                    "tanh" => v.tanh(),
                    "exp" => v.exp(),
                    "abs" => v.abs(),
                    other => unreachable!("{other}"),
                }
            }
            Expr::Powi(e, n) => e.eval(x).powi(*n),
            Expr::Atan2(a, b) => a.eval(x).atan2(b.eval(x)),
        }
    }
}

fn expression() -> impl Strategy<Value = Expr> {
    let leaf = prop_oneof![
        prop::sample::select(vec![0.5, 1.0, 2.0, 3.25, 0.1]).prop_map(Expr::Number),
        (0usize..2).prop_map(Expr::State),
        Just(Expr::Parameter),
    ];
    leaf.prop_recursive(5, 40, 2, |inner| {
        let boxed = inner.clone().prop_map(Box::new);
        prop_oneof![
            boxed.clone().prop_map(Expr::Neg),
            (boxed.clone(), boxed.clone()).prop_map(|(a, b)| Expr::Add(a, b)),
            (boxed.clone(), boxed.clone()).prop_map(|(a, b)| Expr::Sub(a, b)),
            (boxed.clone(), boxed.clone()).prop_map(|(a, b)| Expr::Mul(a, b)),
            (boxed.clone(), boxed.clone()).prop_map(|(a, b)| Expr::Div(a, b)),
            (
                prop::sample::select(vec!["sin", "cos", "tanh", "exp", "abs"]),
                boxed.clone()
            )
                .prop_map(|(f, e)| Expr::Call(f, e)),
            (boxed.clone(), 0i32..4).prop_map(|(e, n)| Expr::Powi(e, n)),
            (boxed.clone(), boxed).prop_map(|(a, b)| Expr::Atan2(a, b)),
        ]
    })
}

fn model_text(drift_p: &Expr, drift_q: &Expr, field_q: &Expr) -> String {
    format!(
        "#[state(p, q)]\n#[input(u)]\n#[drift(p = {}, q = {})]\n#[field(u: q = {})]\n",
        drift_p.text(),
        drift_q.text(),
        field_q.text()
    )
}

/// Equal to 1e-12 relative, or both non-finite in the same way.
fn agree(a: f64, b: f64, tolerance: f64) -> bool {
    if a.is_nan() || b.is_nan() {
        return a.is_nan() && b.is_nan();
    }
    if a.is_infinite() || b.is_infinite() {
        return a == b;
    }
    (a - b).abs() <= tolerance * (1.0 + a.abs().max(b.abs()))
}

proptest! {
    #[test]
    fn a_random_model_read_at_run_time_is_its_expressions(
        drift_p in expression(), drift_q in expression(), field_q in expression(),
        p in -2.0f64..2.0, q in -2.0f64..2.0, u in -3.0f64..3.0,
    ) {
        let text = model_text(&drift_p, &drift_q, &field_q);
        let model: RuntimeModel<2, 1> = RuntimeModel::parse(&text, &[PARAMETER])
            .map_err(|e| TestCaseError::fail(format!("{text}\n{e}")))?;
        let x = [p, q];
        let f = model.dynamics(&SVector::from(x), &SVector::from([u]));
        let expected = [drift_p.eval(&x), drift_q.eval(&x) + field_q.eval(&x) * u];
        for k in 0..2 {
            prop_assert!(agree(f[k], expected[k], 1e-12), "{text}\nf[{k}] = {} against {}", f[k], expected[k]);
        }
        // Dₓg and Dₓh by the runtime's derivative passes against num-dual on the tree.
        let d = model.point_derivatives(&SVector::from(x));
        let by_tree = |e: &Expr| -> SMatrix<f64, 1, 2> {
            let (_, j) = jacobian(
                |y: SVector<DualSVec64<2>, 2>| SVector::from([e.eval(&[y[0], y[1]])]),
                &SVector::from(x),
            );
            j
        };
        // Where the tree's derivative is not finite (an overflow times a structural
        // zero is NaN in a dense pass), the runtime's structural zero is not compared.
        let (gp, gq, hq) = (by_tree(&drift_p), by_tree(&drift_q), by_tree(&field_q));
        for c in 0..2 {
            for (name, ours, tree) in [
                ("∂g_p", d.drift_jacobian[(0, c)], gp[(0, c)]),
                ("∂g_q", d.drift_jacobian[(1, c)], gq[(0, c)]),
                ("∂h_q", d.field_jacobians[0][(1, c)], hq[(0, c)]),
            ] {
                if tree.is_finite() {
                    prop_assert!(agree(ours, tree, 1e-10), "{text}\n{name}/∂x{c}: {ours} vs {tree}");
                }
            }
        }
    }

    #[test]
    fn an_edited_model_text_reads_or_is_a_typed_error(
        edits in prop::collection::vec((0usize..400, 0u8..3, prop::sample::select(
            vec!['(', ')', ',', '=', ':', '#', '[', ']', '+', '*', '-', '/', ' ', 'p', 'x', '1', '.', 'e', '!', '"']
        )), 1..6),
        drift in expression(),
    ) {
        let mut text: Vec<char> = model_text(&drift, &Expr::State(0), &Expr::Number(1.0)).chars().collect();
        for (at, kind, c) in edits {
            let at = at % (text.len() + 1);
            match kind {
                0 if at < text.len() => { text.remove(at); }
                1 => text.insert(at, c),
                _ if at + 1 < text.len() => text.swap(at, at + 1),
                _ => {}
            }
        }
        let text: String = text.into_iter().collect();
        if let Ok(model) = RuntimeModel::<2, 1>::parse(&text, &[PARAMETER]) {
            let x = SVector::from([0.3, -0.7]);
            let _ = model.dynamics(&x, &SVector::from([0.5]));
            let _ = model.point_derivatives(&x);
        }
    }
}
