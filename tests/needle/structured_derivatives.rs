//! The derivatives `#[derive(ControlAffine)]` emits from the structure of its
//! expressions (a Jacobian pass compressed by a column colouring, second derivatives
//! per pair from only the entries that can have them) are the dense num-dual ones, bit
//! for bit, for every bundled model and for a model that uses every DSL construct —
//! at generic states, on every pair (i ≤ j), including the pairs the structure rules out;
//! and the structure they emit lists every derivative the dense passes find nonzero.

use needle::core::derivatives::{pair_second_derivatives_by_ad, point_derivatives_by_ad};
use needle::models::{Acrobot, CartPendulum, DiffDrive, KinematicCar, Pendubot, Quadrotor};
use needle::nalgebra::SVector;
use needle::prelude::*;

/// Every construct of the DSL: defines (one using another), parameters, trigonometric,
/// exponential and power functions, atan2, abs, wrap, π, division by a state.
#[derive(ControlAffine, Clone, Debug)]
#[state(p, q, r, s)]
#[input(u1, u2)]
#[define(k = a * 2.0, bump = exp(-powi(r, 2)))]
#[define(phase = atan2(q, p) + PI / 4.0, both = k * phase * s)]
#[drift(p = -(a * p) + sin(q) * cos(r), q = powf(abs(p) + 1.0, b) + both, r = -bump, s = wrap(q) / (2.0 + p * p))]
#[field(u1: p = 1.0, q = k, s = tanh(r) * q)]
#[field(u2: r = sqrt(1.0 + q * q) / (2.0 + tanh(p)), s = ln(3.0 + cosh(s)) + asin(0.5 * sin(s)) + atan(q) + tan(0.3 * r))]
struct Everything {
    a: f64,
    b: f64,
}

fn generic_states<const NX: usize>() -> Vec<SVector<f64, NX>> {
    (0..12)
        .map(|t| SVector::from_fn(|k, _| 1.3 * ((k as f64 + 1.0) * 0.731 + t as f64 * 1.913).sin()))
        .collect()
}

/// f = g + h·u summed as `ControlAffine::dynamics`'s default does (input by input, every
/// entry of h), from the model's own `drift` and `fields`.
fn default_dynamics<M: ControlAffine<NX, NU>, S: Scalar, const NX: usize, const NU: usize>(
    model: &M,
    x: &SVector<S, NX>,
    u: &SVector<S, NU>,
) -> SVector<S, NX> {
    let mut f = model.drift(x);
    let h = model.fields(x);
    for i in 0..NU {
        for k in 0..NX {
            f[k] += h[(k, i)] * u[i];
        }
    }
    f
}

/// The emitted straight-line `dynamics` (drift and fields sharing their bindings, only
/// the fields' existing entries added) is the default sum, in f64 and in dual numbers
/// (value and derivative along a direction), at generic states and inputs.
fn emitted_dynamics_is_the_default_sum<
    M: ControlAffine<NX, NU>,
    const NX: usize,
    const NU: usize,
>(
    model: &M,
    name: &str,
    x: &SVector<f64, NX>,
) {
    use needle::num_dual::Dual64;
    let u = SVector::<f64, NU>::from_fn(|i, _| 0.9 * (i as f64 * 1.7 + x[0]).cos() - 0.2);
    assert_eq!(
        model.dynamics(x, &u),
        default_dynamics(model, x, &u),
        "{name} at {x:?}"
    );
    let xd =
        SVector::<Dual64, NX>::from_fn(|k, _| Dual64::new(x[k], 0.3 + (k as f64 * 0.61).sin()));
    let ud = SVector::<Dual64, NU>::from_fn(|i, _| Dual64::new(u[i], 1.0 - 0.4 * i as f64));
    let (emitted, summed) = (model.dynamics(&xd, &ud), default_dynamics(model, &xd, &ud));
    for k in 0..NX {
        assert_eq!(emitted[k].re, summed[k].re, "{name}: f[{k}] at {x:?}");
        assert_eq!(emitted[k].eps, summed[k].eps, "{name}: df[{k}] at {x:?}");
    }
}

fn check<M: ControlAffine<NX, NU>, const NX: usize, const NU: usize>(model: &M, name: &str) {
    let all_pairs: Vec<(usize, usize)> =
        (0..NX).flat_map(|i| (i..NX).map(move |j| (i, j))).collect();
    for x in generic_states::<NX>() {
        emitted_dynamics_is_the_default_sum(model, name, &x);
        assert_eq!(
            model.derivatives_at(&x),
            point_derivatives_by_ad(model, &x),
            "{name}: Jacobians at {x:?}"
        );
        let len = all_pairs.len() * (1 + NU) * NX;
        let (mut emitted, mut dense) = (vec![f64::NAN; len], vec![f64::NAN; len]);
        model.pair_second_derivatives_at(&x, &all_pairs, &mut emitted);
        pair_second_derivatives_by_ad(model, &x, &all_pairs, &mut dense);
        for (k, (e, d)) in emitted.iter().zip(&dense).enumerate() {
            let pair = all_pairs[k / ((1 + NU) * NX)];
            assert!(
                e == d,
                "{name}: second derivative {k} (pair {pair:?}) at {x:?}: emitted {e}, dense {d}"
            );
        }
        covers_every_nonzero(model, name, &x, &all_pairs, &dense);
        compact_equals_dense(model, name, &x, &all_pairs, &dense);
    }
}

/// The compact evaluations the solvers use (`structured_derivatives_at`,
/// `structured_second_derivatives_at`, in the order of the structure's entries) are the
/// dense passes' values at those entries, bit for bit.
fn compact_equals_dense<M: ControlAffine<NX, NU>, const NX: usize, const NU: usize>(
    model: &M,
    name: &str,
    x: &SVector<f64, NX>,
    all_pairs: &[(usize, usize)],
    dense_second: &[f64],
) {
    let structure = M::DERIVATIVE_STRUCTURE.unwrap();
    let d = point_derivatives_by_ad(model, x);
    let mut jacobian = vec![f64::NAN; structure.jacobian_entries.len()];
    let (drift, fields) = model.structured_derivatives_at(x, &mut jacobian);
    assert_eq!(
        (drift, fields),
        (d.drift, d.fields),
        "{name}: g and h at {x:?}"
    );
    for (value, &(f, r, c)) in jacobian.iter().zip(structure.jacobian_entries) {
        let dense = if f == 0 {
            d.drift_jacobian[(r, c)]
        } else {
            d.field_jacobians[f - 1][(r, c)]
        };
        assert_eq!(
            value.to_bits(),
            dense.to_bits(),
            "{name}: ∂F{f}[{r}]/∂x{c} at {x:?}"
        );
    }
    // Dₓf = Dₓg + Σᵢ vᵢ·Dₓhᵢ from the compact entries, emitted for up to 6 states: the
    // dense passes' sum, bit for bit where nonzero (a zero's sign is not kept).
    for t in 0..3 {
        let v = SVector::<f64, NU>::from_fn(|i, _| 1.7 * ((i + 2 * t) as f64 * 0.913).cos());
        match model.structured_dynamics_jacobian(&jacobian, &v) {
            Some(emitted) => {
                let dense = d.dynamics_jacobian(&v);
                for (e, d) in emitted.iter().zip(dense.iter()) {
                    assert!(
                        e == d && (*e == 0.0 || e.to_bits() == d.to_bits()),
                        "{name}: Dₓf at {x:?}, {v:?}: emitted {emitted}, dense {dense}"
                    );
                }
            }
            None => assert!(NX > 6, "{name}: no dense Dₓf emitted"),
        }
        // And on the entries that can be nonzero, column by column (every derived model).
        let mut positions: Vec<(usize, usize)> = structure
            .jacobian_entries
            .iter()
            .map(|&(_, r, c)| (c, r))
            .collect();
        positions.sort();
        positions.dedup();
        let mut values = vec![f64::NAN; positions.len()];
        assert!(
            model.structured_dynamics_entries(&jacobian, &v, &mut values),
            "{name}: no listed Dₓf emitted"
        );
        let dense = d.dynamics_jacobian(&v);
        for (e, &(c, r)) in values.iter().zip(&positions) {
            let d = dense[(r, c)];
            assert!(
                *e == d && (d == 0.0 || e.to_bits() == d.to_bits()),
                "{name}: Dₓf[{r}, {c}] at {x:?}, {v:?}: emitted {e}, dense {d}"
            );
        }
    }
    // ρᵀDₓF from the compact entries, emitted for every derived model: the dense passes'
    // column sums in row order, bit for bit where nonzero.
    let rho = SVector::<f64, NX>::from_fn(|r, _| 0.8 - 0.37 * r as f64);
    for f in 0..=NU {
        let dense_f = if f == 0 {
            d.drift_jacobian
        } else {
            d.field_jacobians[f - 1]
        };
        match model.structured_rho_jacobian(&jacobian, f, &rho) {
            Some(emitted) => {
                for c in 0..NX {
                    let mut sum = 0.0;
                    for r in 0..NX {
                        sum += dense_f[(r, c)] * rho[r];
                    }
                    assert!(
                        emitted[c] == sum && (sum == 0.0 || emitted[c].to_bits() == sum.to_bits()),
                        "{name}: ρᵀDₓF{f} at {x:?}: emitted {}, dense {sum}",
                        emitted[c]
                    );
                }
            }
            None => panic!("{name}: no ρᵀDₓF emitted"),
        }
    }
    let mut second = vec![f64::NAN; structure.second_derivative_entries.len()];
    model.structured_second_derivatives_at(x, &mut second);
    // The pairs' rows with a control and their contraction with ρ, emitted for every
    // derived model: the dense passes' sums (g's second derivative, then + vₖ·hₖ's), bit for
    // bit where nonzero.
    let mut rows_of_pairs = std::collections::BTreeMap::<(usize, usize), Vec<usize>>::new();
    for &(i, j, _, c) in structure.second_derivative_entries {
        let rows = rows_of_pairs.entry((i, j)).or_default();
        if !rows.contains(&c) {
            rows.push(c);
        }
    }
    let row_count: usize = rows_of_pairs.values().map(|r| r.len()).sum();
    let v = SVector::<f64, NU>::from_fn(|i, _| 0.9 - 0.61 * i as f64);
    let mut rows = vec![f64::NAN; row_count];
    if model.structured_second_rows(&second, &v, &mut rows) {
        let mut expected_rows = Vec::new();
        let mut expected_pairs = Vec::new();
        for (&(i, j), cs) in &rows_of_pairs {
            let mut cs = cs.clone();
            cs.sort();
            let p = all_pairs.iter().position(|&q| q == (i, j)).unwrap();
            let mut contraction = 0.0;
            for c in cs {
                let mut value = dense_second[p * (1 + NU) * NX + c];
                for k in 0..NU {
                    value += dense_second[(p * (1 + NU) + 1 + k) * NX + c] * v[k];
                }
                contraction += rho[c] * value;
                expected_rows.push(value);
            }
            expected_pairs.push((i, j, contraction));
        }
        for (e, d) in rows.iter().zip(&expected_rows) {
            assert!(
                e == d && (*d == 0.0 || e.to_bits() == d.to_bits()),
                "{name}: pair rows at {x:?}: emitted {rows:?}, dense {expected_rows:?}"
            );
        }
        let mut visited = Vec::new();
        assert!(model.structured_weighted_pairs(&rows, &rho, |i, j, s| visited.push((i, j, s))));
        assert_eq!(visited.len(), expected_pairs.len(), "{name}: pairs visited");
        for (&(i, j, s), &(ei, ej, es)) in visited.iter().zip(&expected_pairs) {
            assert!(
                (i, j) == (ei, ej) && s == es && (es == 0.0 || s.to_bits() == es.to_bits()),
                "{name}: pair ({i}, {j}) contracted {s}, dense ({ei}, {ej}) {es}"
            );
        }
    } else {
        panic!("{name}: no pair rows emitted");
    }
    let mut by_default = vec![f64::NAN; second.len()];
    needle::core::derivatives::structured_second_derivatives_by_ad(model, x, &mut by_default);
    for (e, &(i, j, f, c)) in structure.second_derivative_entries.iter().enumerate() {
        let p = all_pairs.iter().position(|&q| q == (i, j)).unwrap();
        let dense = dense_second[(p * (1 + NU) + f) * NX + c];
        assert_eq!(
            second[e].to_bits(),
            dense.to_bits(),
            "{name}: ∂²F{f}[{c}]/∂x{i}∂x{j} at {x:?}"
        );
        assert_eq!(
            by_default[e].to_bits(),
            dense.to_bits(),
            "{name}: default ∂²F{f}[{c}]/∂x{i}∂x{j}"
        );
    }
}

/// The emitted `DERIVATIVE_STRUCTURE` lists every derivative the dense num-dual passes
/// find nonzero at `x` (the solvers never read an entry it leaves out).
fn covers_every_nonzero<M: ControlAffine<NX, NU>, const NX: usize, const NU: usize>(
    model: &M,
    name: &str,
    x: &SVector<f64, NX>,
    all_pairs: &[(usize, usize)],
    dense_second: &[f64],
) {
    let structure = M::DERIVATIVE_STRUCTURE.expect("the derive emits the structure");
    let d = point_derivatives_by_ad(model, x);
    let jacobians = std::iter::once(&d.drift_jacobian).chain(&d.field_jacobians);
    for (f, jacobian) in jacobians.enumerate() {
        for row in 0..NX {
            for column in 0..NX {
                if jacobian[(row, column)] != 0.0 {
                    assert!(
                        structure.jacobian_entries.contains(&(f, row, column)),
                        "{name}: ∂F{f}[{row}]/∂x{column} = {} at {x:?} is not in the structure",
                        jacobian[(row, column)]
                    );
                }
            }
        }
    }
    for (k, value) in dense_second.iter().enumerate() {
        if *value != 0.0 {
            let (i, j) = all_pairs[k / ((1 + NU) * NX)];
            let (f, c) = (k / NX % (1 + NU), k % NX);
            assert!(
                structure.second_derivative_entries.contains(&(i, j, f, c)),
                "{name}: ∂²F{f}[{c}]/∂x{i}∂x{j} = {value} at {x:?} is not in the structure"
            );
        }
    }
}

/// The quadrotor's Jacobian structure, counted by hand from its equations: the drift
/// has 21 entries (ṗ = v: 3; φ̇: p, q, r, φ, θ; θ̇: q, r, φ; ψ̇: q, r, φ, θ; the three
/// gyroscopic rates: 2 each), the thrust field 8 (v̇_x, v̇_y: φ, θ, ψ; v̇_z: φ, θ), the
/// torque fields none. ṙ's two are structural only (I_x = I_y makes them vanish).
#[test]
fn the_quadrotor_structure_has_the_entries_its_equations_have() {
    let structure = Quadrotor::DERIVATIVE_STRUCTURE.unwrap();
    let of = |f: usize| {
        structure
            .jacobian_entries
            .iter()
            .filter(|e| e.0 == f)
            .count()
    };
    assert_eq!((of(0), of(1), of(2), of(3), of(4)), (21, 8, 0, 0, 0));
    assert!(structure.jacobian_entries.contains(&(0, 11, 9)));
    assert!(structure.jacobian_entries.contains(&(0, 11, 10)));
}

#[test]
fn the_structured_derivatives_are_the_dense_ones_bit_for_bit() {
    check(&CartPendulum::default(), "CartPendulum");
    check(&DiffDrive::default(), "DiffDrive");
    check(&KinematicCar, "KinematicCar");
    check(&Acrobot::default(), "Acrobot");
    check(&Pendubot::default(), "Pendubot");
    check(&Quadrotor::default(), "Quadrotor");
    check(&Everything { a: 0.7, b: 1.3 }, "Everything");
}

/// `$twin`: `$model` written by hand (its g and h delegated, no structure): the solvers
/// then take every Jacobian entry as possibly nonzero and probe the Hessian pairs.
macro_rules! without_structure {
    ($twin:ident, $model:ty, $nx:literal, $nu:literal) => {
        #[derive(Clone)]
        struct $twin($model);

        impl ControlAffine<$nx, $nu> for $twin {
            const STATE_NAMES: [&'static str; $nx] = <$model>::STATE_NAMES;
            const INPUT_NAMES: [&'static str; $nu] = <$model>::INPUT_NAMES;
            fn drift<S: Scalar>(&self, x: &SVector<S, $nx>) -> SVector<S, $nx> {
                self.0.drift(x)
            }
            fn fields<S: Scalar>(
                &self,
                x: &SVector<S, $nx>,
            ) -> needle::nalgebra::SMatrix<S, $nx, $nu> {
                self.0.fields(x)
            }
        }
    };
}

without_structure!(QuadrotorWithoutStructure, Quadrotor, 12, 4);
without_structure!(DiffDriveWithoutStructure, DiffDrive, 3, 2);
without_structure!(CartPendulumWithoutStructure, CartPendulum, 4, 1);

/// A closed loop that follows the emitted structure (sparse Jacobian products, only
/// the structural pairs and rows of the second derivatives) computes what the dense
/// one computes, bit for bit: 60 second-order steps of the quadrotor's hover.
#[test]
fn the_structured_backward_pass_equals_the_dense_one_bit_for_bit() {
    let model = Quadrotor::default();
    let (lo, hi) = needle::quadrotor::quadrotor_bounds(&model);
    let cost = needle::quadrotor::quadrotor_cost(&model, None);
    let mut start = SVector::<f64, 12>::zeros();
    start[0] = 1.0;
    start[1] = -0.5;
    start[5] = 0.5;
    let structured = NeedleController::builder(model.clone(), cost.clone())
        .horizon(1.0)
        .bounds(lo, hi)
        .build()
        .unwrap();
    let dense = NeedleController::builder(QuadrotorWithoutStructure(model), cost)
        .horizon(1.0)
        .bounds(lo, hi)
        .build()
        .unwrap();
    let (a, b) = (trace(structured, start, 0.6), trace(dense, start, 0.6));
    assert!(a.contains("accepted: true"));
    assert_eq!(a, b);
}

/// Below a few states the backward pass keeps Dₓf₁ dense and visits it with loops of
/// known length, unless the structure leaves less than one entry per column: the
/// derived drive's Dₓf₁ can have 2 nonzero entries for 3 states (a list is visited),
/// its hand-written twin has no structure (every entry, densely). Both visits compute
/// the same numbers: 1 s of the drive to its target, second order.
#[test]
fn the_dense_and_the_listed_visits_of_the_jacobian_agree_bit_for_bit() {
    assert_eq!(
        DiffDrive::DERIVATIVE_STRUCTURE
            .unwrap()
            .jacobian_entries
            .iter()
            .map(|&(_, r, c)| (r, c))
            .collect::<std::collections::BTreeSet<_>>()
            .len(),
        2
    );
    let cost = needle::paper::diff_drive_to_target_cost();
    let structured = NeedleController::builder(DiffDrive::paper_millimetres(), cost.clone())
        .horizon(0.5)
        .lambda(0.1)
        .build()
        .unwrap();
    let dense = NeedleController::builder(
        DiffDriveWithoutStructure(DiffDrive::paper_millimetres()),
        cost,
    )
    .horizon(0.5)
    .lambda(0.1)
    .build()
    .unwrap();
    let start = SVector::<f64, 3>::zeros();
    let (a, b) = (trace(structured, start, 1.0), trace(dense, start, 1.0));
    assert!(a.contains("accepted: true"));
    assert_eq!(a, b);
}

/// The derived cart pendulum's backward pass forms Dₓf₁ with the straight-line code the
/// derive emits (`structured_dynamics_jacobian`); its hand-written twin sums every
/// entry from the term lists. The same numbers: 1 s of the swing-up, second order.
#[test]
fn the_emitted_dense_jacobian_gives_the_closed_loop_of_the_term_lists() {
    let cost = needle::paper::cart_pendulum_swing_up_cost(0.3);
    let (lo, hi) = (SVector::from([-20.0]), SVector::from([20.0]));
    let derived = NeedleController::builder(CartPendulum::default(), cost.clone())
        .horizon(1.2)
        .lambda(1e-3)
        .bounds(lo, hi)
        .build()
        .unwrap();
    let twin =
        NeedleController::builder(CartPendulumWithoutStructure(CartPendulum::default()), cost)
            .horizon(1.2)
            .lambda(1e-3)
            .bounds(lo, hi)
            .build()
            .unwrap();
    let start = needle::nalgebra::Vector4::new(std::f64::consts::PI, 0.0, 0.0, 0.0);
    let (a, b) = (trace(derived, start, 1.0), trace(twin, start, 1.0));
    assert!(a.contains("accepted: true"));
    assert_eq!(a, b);
}

/// Every number of a closed loop of `seconds` from `start`, as text that round-trips
/// f64.
fn trace<M: ControlAffine<NX, NU> + Clone, const NX: usize, const NU: usize>(
    mut controller: NeedleController<M, NX, NU, QuadraticCost<NX, NU>>,
    start: SVector<f64, NX>,
    seconds: f64,
) -> String {
    let run = controller.run(start, seconds).unwrap();
    format!(
        "{:?} {:?} {:?}",
        run.states,
        run.reports,
        controller.controls()
    )
}
