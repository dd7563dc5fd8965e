//! Models and costs read from text at run time against the same models derived at
//! compile time: the same structure, the same values and derivatives, the same closed
//! loop; and every mistake a typed error with its place.

use needle::core::derivatives::point_derivatives_by_ad;
use needle::models::{Acrobot, CartPendulum, DiffDrive, KinematicCar, Pendubot, Quadrotor};
use needle::nalgebra::{SMatrix, SVector};
use needle::paper::cart_pendulum_swing_up_cost;
use needle::prelude::*;
use needle::quadrotor::{
    quadrotor_bounds, quadrotor_builder, quadrotor_controller, quadrotor_cost,
};
use needle::runtime::{
    CostDefinition, CostParts, Error as TextError, ModelDefinition, ModelParts, RuntimeCost,
    RuntimeModel,
};

/// A bundled model's derive input, as a user would copy it.
fn derive_text(name: &str) -> &'static str {
    needle::models::derive_text(name).expect("a bundled model")
}

fn states<const NX: usize>() -> Vec<SVector<f64, NX>> {
    (0..12)
        .map(|k| {
            SVector::from_fn(|i, _| ((k * 7 + i * 3) as f64 * 0.37).sin() * 2.0 + 0.1 * k as f64)
        })
        .collect()
}

/// The run-time model of a bundled model's text equals the derived one: the structure
/// entry for entry, g and h bit for bit, every derivative the solvers use.
fn same_model<M, const NX: usize, const NU: usize>(
    derived: &M,
    name: &str,
    parameters: &[(&str, f64)],
) where
    M: ControlAffine<NX, NU>,
{
    let text = derive_text(name);
    let runtime: RuntimeModel<NX, NU> = RuntimeModel::parse(text, parameters).unwrap();
    assert_eq!(runtime.state_names(), M::STATE_NAMES, "{name}");
    assert_eq!(runtime.input_names(), M::INPUT_NAMES, "{name}");
    let (d, r) = (
        M::DERIVATIVE_STRUCTURE.unwrap(),
        runtime.derivative_structure().unwrap(),
    );
    assert_eq!(
        d.jacobian_entries, r.jacobian_entries,
        "{name}: Jacobian entries"
    );
    assert_eq!(
        d.second_derivative_entries, r.second_derivative_entries,
        "{name}: second derivatives"
    );
    let len = d.jacobian_entries.len();
    let pairs: Vec<(usize, usize)> = (0..NX).flat_map(|i| (i..NX).map(move |j| (i, j))).collect();
    for x in states::<NX>() {
        assert_eq!(derived.drift(&x), runtime.drift(&x), "{name}: g at {x:?}");
        assert_eq!(derived.fields(&x), runtime.fields(&x), "{name}: h at {x:?}");
        let (a, b) = (
            point_derivatives_by_ad(derived, &x),
            point_derivatives_by_ad(&runtime, &x),
        );
        assert!(
            (a.drift_jacobian - b.drift_jacobian).amax() <= 1e-12,
            "{name}: Dg at {x:?}"
        );
        for i in 0..NU {
            assert!(
                (a.field_jacobians[i] - b.field_jacobians[i]).amax() <= 1e-12,
                "{name}: Dh{i}"
            );
        }
        let (mut ja, mut jb) = (vec![0.0; len], vec![0.0; len]);
        let (ga, ha) = derived.structured_derivatives_at(&x, &mut ja);
        let (gb, hb) = runtime.structured_derivatives_at(&x, &mut jb);
        assert_eq!((ga, ha), (gb, hb), "{name}");
        for (e, (a, b)) in ja.iter().zip(&jb).enumerate() {
            assert!(
                (a - b).abs() <= 1e-12 * (1.0 + a.abs()),
                "{name}: Jacobian entry {e}: {a} vs {b}"
            );
        }
        let second = d.second_derivative_entries.len();
        let (mut sa, mut sb) = (vec![0.0; second], vec![0.0; second]);
        derived.structured_second_derivatives_at(&x, &mut sa);
        runtime.structured_second_derivatives_at(&x, &mut sb);
        for (e, (a, b)) in sa.iter().zip(&sb).enumerate() {
            assert!(
                (a - b).abs() <= 1e-12 * (1.0 + a.abs()),
                "{name}: second derivative {e}"
            );
        }
        let block = pairs.len() * (1 + NU) * NX;
        let (mut pa, mut pb) = (vec![0.0; block], vec![0.0; block]);
        derived.pair_second_derivatives_at(&x, &pairs, &mut pa);
        runtime.pair_second_derivatives_at(&x, &pairs, &mut pb);
        for (a, b) in pa.iter().zip(&pb) {
            assert!(
                (a - b).abs() <= 1e-12 * (1.0 + a.abs()),
                "{name}: pair second derivatives"
            );
        }
    }
}

#[test]
fn every_bundled_model_read_at_run_time_is_the_derived_model() {
    // Each with the parameters its `text_parameters` gives, at values that differ from
    // one another (the defaults share some: ix = iy, the acrobot's uniform rods), so that
    // a wrong name or value there makes the run-time model differ from the derived one.
    let c = CartPendulum {
        m: 0.23,
        l: 1.1,
        b: 0.013,
        g: 9.79,
    };
    same_model(&c, "CartPendulum", &c.text_parameters());
    let rods = (1.1, 0.9, 1.05, 0.48, 0.53, 0.085, 0.093, 9.8);
    let (m1, m2, l1, lc1, lc2, i1, i2, g) = rods;
    let a = Acrobot {
        m1,
        m2,
        l1,
        lc1,
        lc2,
        i1,
        i2,
        g,
    };
    same_model(&a, "Acrobot", &a.text_parameters());
    let p = Pendubot {
        m1,
        m2,
        l1,
        lc1,
        lc2,
        i1,
        i2,
        g,
    };
    same_model(&p, "Pendubot", &p.text_parameters());
    let d = DiffDrive { r: 0.034, w: 0.261 };
    same_model(&d, "DiffDrive", &d.text_parameters());
    same_model(
        &KinematicCar,
        "KinematicCar",
        &KinematicCar.text_parameters(),
    );
    let q = Quadrotor {
        m: 0.52,
        g: 9.8,
        ix: 2.1e-3,
        iy: 2.5e-3,
        iz: 4.2e-3,
    };
    same_model(&q, "Quadrotor", &q.text_parameters());
}

fn cart_text() -> &'static str {
    derive_text("CartPendulum")
}

fn cart_parameters() -> [(&'static str, f64); 4] {
    CartPendulum::default().text_parameters()
}

/// The paper's cart-pendulum swing-up (T = 1.2 s, R = 0.3, |a| ≤ 20) for 4 s.
fn cart_run<M: ControlAffine<4, 1> + Clone>(
    model: M,
    order: Order,
    x0: SVector<f64, 4>,
) -> ClosedLoop<4, 1> {
    NeedleController::builder(model, cart_pendulum_swing_up_cost(0.3))
        .order(order)
        .horizon(1.2)
        .dt(0.01)
        .sample_time(0.01)
        .lambda(1e-3)
        .bounds(SVector::from([-20.0]), SVector::from([20.0]))
        .build()
        .unwrap()
        .run(x0, 4.0)
        .unwrap()
}

#[test]
fn the_closed_loops_of_the_run_time_and_the_derived_cart_pendulum_agree() {
    for order in [Order::First, Order::Second] {
        let runtime: RuntimeModel<4, 1> =
            RuntimeModel::parse(cart_text(), &cart_parameters()).unwrap();
        let x0 = SVector::from([std::f64::consts::PI, 0.0, 0.0, 0.0]);
        let a = cart_run(CartPendulum::default(), order, x0);
        let b = cart_run(runtime, order, x0);
        let worst = a
            .states
            .iter()
            .zip(&b.states)
            .map(|(x, y)| (x - y).amax())
            .fold(0.0, f64::max);
        assert!(worst <= 1e-9, "{order:?}: states differ by {worst}");
        // The run swings up: the comparison is of a loop that does something.
        assert!(
            a.states.last().unwrap()[0].abs() < 0.3,
            "{order:?}: {:?}",
            a.states.last()
        );
    }
}

#[test]
fn the_closed_loops_of_the_run_time_and_the_derived_quadrotor_agree() {
    let q = Quadrotor::default();
    let text = derive_text("Quadrotor");
    let runtime: RuntimeModel<12, 4> = RuntimeModel::parse(text, &q.text_parameters()).unwrap();
    let mut x0 = SVector::<f64, 12>::zeros();
    x0[0] = 0.5;
    x0[3] = 0.3;
    let a = quadrotor_controller(Order::Second, quadrotor_cost(&q, None))
        .unwrap()
        .run(x0, 1.0)
        .unwrap();
    let b = quadrotor_builder(
        runtime,
        quadrotor_bounds(&q),
        Order::Second,
        quadrotor_cost(&q, None),
    )
    .build()
    .unwrap()
    .run(x0, 1.0)
    .unwrap();
    let worst = a
        .states
        .iter()
        .zip(&b.states)
        .map(|(x, y)| (x - y).amax())
        .fold(0.0, f64::max);
    assert!(worst <= 1e-9, "states differ by {worst}");
}

/// A cost written once with `#[derive(Cost)]` and once as text.
#[derive(needle::Cost)]
#[state(theta, omega, x, v)]
#[input(a)]
#[define(c = cos(theta))]
#[running(w * (1.0 - c) + 0.5 * omega * omega + powi(x, 2) + 0.1 * sqrt(1.0 + v * v))]
#[terminal(10.0 * (1.0 - c) + x * x)]
#[control_weight(a = 0.3)]
struct SwingUp {
    w: f64,
}

const SWING_UP: &str = "#[state(theta, omega, x, v)]
#[input(a)]
#[define(c = cos(theta))]
#[running(w * (1.0 - c) + 0.5 * omega * omega + powi(x, 2) + 0.1 * sqrt(1.0 + v * v))]
#[terminal(10.0 * (1.0 - c) + x * x)]
#[control_weight(a = 0.3)]";

/// A gradient and Hessian equal to another's to 1e-13 relative, entry by entry.
fn assert_close<const NX: usize>(
    (g, h): (SVector<f64, NX>, SMatrix<f64, NX, NX>),
    (g_expected, h_expected): (SVector<f64, NX>, SMatrix<f64, NX, NX>),
) {
    let close = |a: f64, b: f64| (a - b).abs() <= 1e-13 * (1.0 + b.abs());
    assert!(
        g.iter().zip(g_expected.iter()).all(|(a, b)| close(*a, *b)),
        "∇ {g} vs {g_expected}"
    );
    assert!(
        h.iter().zip(h_expected.iter()).all(|(a, b)| close(*a, *b)),
        "∇² {h} vs {h_expected}"
    );
}

#[test]
fn a_cost_read_at_run_time_is_the_derived_cost() {
    let derived = SwingUp { w: 20.0 };
    let runtime: RuntimeCost<4, 1> = RuntimeCost::parse(SWING_UP, &[("w", 20.0)]).unwrap();
    assert_eq!(runtime.control_weight(), derived.control_weight());
    assert_eq!(runtime.state_names(), Some(["theta", "omega", "x", "v"]));
    for x in states::<4>() {
        assert_eq!(
            runtime.state_cost_at(0.0, &x),
            derived.state_cost_at(0.0, &x)
        );
        assert_eq!(
            runtime.terminal_cost_at(1.0, &x),
            derived.terminal_cost_at(1.0, &x)
        );
        // The run-time cost's forward sweeps sum the chain rule in another order than
        // the derive's dual numbers: the same to rounding.
        assert_close(
            runtime.state_cost_gradient_hessian(0.0, &x),
            derived.state_cost_gradient_hessian(0.0, &x),
        );
        assert_close(
            runtime.terminal_cost_gradient_hessian(1.0, &x),
            derived.terminal_cost_gradient_hessian(1.0, &x),
        );
        assert_eq!(
            runtime.state_cost_gradient(0.0, &x),
            runtime.state_cost_gradient_hessian(0.0, &x).0
        );
    }
    // Against a hand-derived gradient: ∂ℓ/∂θ = w sin θ, ∂ℓ/∂v = 0.1 v / √(1 + v²).
    let x = SVector::from([0.7, 0.2, -0.4, 1.5]);
    let (g, h) = runtime.state_cost_gradient_hessian(0.0, &x);
    assert!((g[0] - 20.0 * 0.7f64.sin()).abs() < 1e-13);
    assert!((g[3] - 0.1 * 1.5 / (1.0f64 + 2.25).sqrt()).abs() < 1e-15);
    assert!((h[(2, 2)] - 2.0).abs() < 1e-15 && h[(0, 1)] == 0.0);
}

/// dm_control's cartpole reward as a cost: 1 − upright·centered·slow couples x, θ and ω
/// in every pair (6 of the 10 a 4-state Hessian has), so the derive takes one
/// second-order pass for ∇ℓ and ∇²ℓ (the run-time cost its forward sweeps).
#[derive(needle::Cost)]
#[state(x, theta, v, omega)]
#[input(a)]
#[define(upright = (1.0 + cos(theta)) / 2.0)]
#[define(centered = (1.0 + exp(-(k * x * x / 4.0))) / 2.0)]
#[define(slow = (1.0 + exp(-(k * omega * omega / 25.0))) / 2.0)]
#[running(1.0 - upright * centered * slow)]
#[control_weight(a = 0.4)]
struct CartpoleReward {
    k: f64,
}

const CARTPOLE_REWARD: &str = "#[state(x, theta, v, omega)]
#[input(a)]
#[define(upright = (1.0 + cos(theta)) / 2.0)]
#[define(centered = (1.0 + exp(-(k * x * x / 4.0))) / 2.0)]
#[define(slow = (1.0 + exp(-(k * omega * omega / 25.0))) / 2.0)]
#[running(1.0 - upright * centered * slow)]
#[control_weight(a = 0.4)]";

/// The reward's ℓ written out in f64, for finite differences.
fn cartpole_reward(k: f64, y: &SVector<f64, 4>) -> f64 {
    let upright = (1.0 + y[1].cos()) / 2.0;
    let centered = (1.0 + (-(k * y[0] * y[0] / 4.0)).exp()) / 2.0;
    let slow = (1.0 + (-(k * y[3] * y[3] / 25.0)).exp()) / 2.0;
    1.0 - upright * centered * slow
}

#[test]
fn a_densely_coupled_cost_has_the_derivatives_of_finite_differences_at_run_time_and_derived() {
    let k = 10f64.ln();
    let derived = CartpoleReward { k };
    let runtime: RuntimeCost<4, 1> = RuntimeCost::parse(CARTPOLE_REWARD, &[("k", k)]).unwrap();
    for x in states::<4>() {
        let (g, h) = runtime.state_cost_gradient_hessian(0.0, &x);
        assert_close((g, h), derived.state_cost_gradient_hessian(0.0, &x));
        assert_eq!(h, h.transpose(), "symmetric bit for bit");
        // Central differences of ℓ (step 1e-4): the gradient to 1e-8, the Hessian to 1e-6.
        let step = 1e-4;
        let e = |i: usize| SVector::<f64, 4>::from_fn(|r, _| if r == i { step } else { 0.0 });
        let l = |y: SVector<f64, 4>| cartpole_reward(k, &y);
        for i in 0..4 {
            let fd = (l(x + e(i)) - l(x - e(i))) / (2.0 * step);
            assert!(
                (g[i] - fd).abs() < 1e-8,
                "∂ℓ/∂x{i} at {x:?}: {} vs {fd}",
                g[i]
            );
            for j in 0..4 {
                let fd = (l(x + e(i) + e(j)) - l(x + e(i) - e(j)) - l(x - e(i) + e(j))
                    + l(x - e(i) - e(j)))
                    / (4.0 * step * step);
                assert!(
                    (h[(i, j)] - fd).abs() < 1e-6,
                    "∂²ℓ/∂x{i}∂x{j} at {x:?}: {} vs {fd}",
                    h[(i, j)]
                );
            }
        }
    }
}

#[test]
fn a_controller_on_a_text_model_and_text_cost_swings_the_cart_pendulum_up() {
    let model: RuntimeModel<4, 1> = RuntimeModel::parse(cart_text(), &cart_parameters()).unwrap();
    let cost: RuntimeCost<4, 1> = RuntimeCost::parse(
        "#[state(theta, omega, x, v)] #[input(a)]
         #[running(10.0 * powi(wrap(theta), 2) + 2.5 * x * x)] #[control_weight(a = 0.3)]",
        &[],
    )
    .unwrap();
    let run = NeedleController::builder(model, cost)
        .horizon(1.2)
        .dt(0.01)
        .sample_time(0.01)
        .bounds(SVector::from([-20.0]), SVector::from([20.0]))
        .build()
        .unwrap()
        .run(SVector::from([std::f64::consts::PI, 0.0, 0.0, 0.0]), 8.0)
        .unwrap();
    let end = run.states.last().unwrap();
    assert!(
        needle::core::cost::wrap_angle(end[0]).abs() < 0.1,
        "ends at {end:?}"
    );
}

#[test]
fn a_mistake_in_the_text_is_a_typed_error_at_its_line_and_column() {
    let text = "#[state(theta, omega)]\n#[input(u)]\n#[drift(theta = omega, omega = -g * sine(theta))]\n#[field(u: omega = 1.0)]";
    let err = ModelDefinition::parse(text, &[("g", 9.81)]).unwrap_err();
    let d = err.first_diagnostic().expect("a syntax error");
    assert_eq!(
        (d.line, d.column, d.text.as_str()),
        (3, 37, "sine"),
        "{err}"
    );
    assert!(
        d.message.starts_with("unknown function `sine`"),
        "{}",
        d.message
    );
    // Every mistake, not the first only.
    let text = "#[state(x)] #[input(u)] #[drift(x = y + z)] #[field(u: x = 1.0)]";
    match ModelDefinition::parse(text, &[]).unwrap_err() {
        TextError::Syntax(all) => {
            let texts: Vec<&str> = all.iter().map(|d| d.text.as_str()).collect();
            assert_eq!(texts, ["y", "z"]);
        }
        other => panic!("{other}"),
    }
    // Not control-affine.
    let err = ModelDefinition::parse(
        "#[state(x)] #[input(u)] #[drift(x = u * x)] #[field(u: x = 1.0)]",
        &[],
    )
    .unwrap_err();
    assert!(err.to_string().contains("control-affine"), "{err}");
    // A text that is not Rust at all.
    let err = ModelDefinition::parse("#[state(x)] #[input(u)] #[drift(x = 1 +)]", &[]).unwrap_err();
    assert!(matches!(err, TextError::Syntax(_)), "{err}");
}

#[test]
fn parameters_and_dimensions_are_checked() {
    let text = "#[state(x)] #[input(u)] #[drift(x = -a * x)] #[field(u: x = 1.0)]";
    // Attributes alone: the parameters are the names given, so `a` is unknown.
    let err = ModelDefinition::parse(text, &[]).unwrap_err();
    assert!(
        err.to_string().starts_with("1:38: unknown symbol `a`"),
        "{err}"
    );
    // On a struct: `a` is a parameter, without a value.
    let with_struct = format!("{text} struct Decay {{ a: f64 }}");
    assert_eq!(
        ModelDefinition::parse(&with_struct, &[]).unwrap_err(),
        TextError::MissingParameter { name: "a".into() }
    );
    assert!(matches!(
        ModelDefinition::parse(&with_struct, &[("a", 1.0), ("k", 2.0)]).unwrap_err(),
        TextError::UnknownParameter { name, .. } if name == "k"
    ));
    assert!(matches!(
        ModelDefinition::parse(text, &[("a", f64::NAN)]).unwrap_err(),
        TextError::NonFiniteParameter { .. }
    ));
    let err = RuntimeModel::<2, 1>::parse(text, &[("a", 1.0)]).unwrap_err();
    assert_eq!(
        err,
        TextError::Dimension {
            what: "state",
            expected: 2,
            found: 1,
            names: "x".into()
        }
    );
    assert!(
        err.to_string().contains("1 states (x), but the type has 2"),
        "{err}"
    );
}

#[test]
fn a_model_from_parts_reports_a_mistake_in_the_part_it_is_in() {
    let parts = ModelParts {
        states: &["theta", "omega"],
        inputs: &["u"],
        parameters: &[("g", 9.81)],
        defines: &[("s", "sin(theta)")],
        drift: &[("theta", "omega"), ("omega", "g * s - b * omega")],
        fields: &[("u", &[("omega", "1.0")])],
    };
    let err = ModelDefinition::from_parts(&parts).unwrap_err();
    let d = err.first_diagnostic().unwrap();
    assert_eq!(
        (d.location.as_str(), d.line, d.column, d.text.as_str()),
        ("drift of omega", 1, 9, "b")
    );
    let good = ModelParts {
        drift: &[("theta", "omega"), ("omega", "g * s")],
        ..parts
    };
    let model: RuntimeModel<2, 1> = ModelDefinition::from_parts(&good)
        .unwrap()
        .into_model()
        .unwrap();
    let f = model.dynamics(&SVector::from([0.5, 2.0]), &SVector::from([3.0]));
    assert_eq!(f, SVector::from([2.0, 9.81 * 0.5f64.sin() + 3.0]));
    let cost = CostDefinition::from_parts(&CostParts {
        states: &["theta", "omega"],
        inputs: &["u"],
        running: "theta * theta + omega",
        control_weight: &[("u", 0.5)],
        ..CostParts::default()
    })
    .unwrap();
    let cost: RuntimeCost<2, 1> = cost.into_cost().unwrap();
    assert_eq!(cost.control_weight(), SMatrix::<f64, 1, 1>::new(0.5));
    assert_eq!(cost.state_cost_at(0.0, &SVector::from([3.0, 1.0])), 10.0);
    let bad = CostDefinition::from_parts(&CostParts {
        states: &["theta", "omega"],
        inputs: &["u"],
        running: "theta * u",
        control_weight: &[("u", 0.5)],
        ..CostParts::default()
    })
    .unwrap_err();
    let d = bad.first_diagnostic().unwrap();
    assert_eq!(
        (d.location.as_str(), d.column, d.text.as_str()),
        ("running cost", 9, "u"),
        "{bad}"
    );
}

#[test]
fn a_cost_naming_other_states_than_the_model_is_refused() {
    let model: RuntimeModel<4, 1> = RuntimeModel::parse(cart_text(), &cart_parameters()).unwrap();
    let cost: RuntimeCost<4, 1> = RuntimeCost::parse(
        "#[state(a, b, c, d)] #[input(a_in)] #[running(a * a)] #[control_weight(a_in = 1.0)]",
        &[],
    )
    .unwrap();
    let err = NeedleController::builder(model, cost).build().unwrap_err();
    assert!(matches!(err, needle::Error::NamesMismatch { .. }), "{err}");
}
