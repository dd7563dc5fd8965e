//! No panic from the public API: every entry point fed arbitrary f64s (NaN, ±∞, ±0,
//! subnormal, huge, and ordinary values) returns `Ok` with finite results or a typed
//! `Err`.
//!
//! CI runs the default number of cases (256 per entry point, or `PROPTEST_CASES`); the
//! full fuzz is `PROPTEST_CASES=10000 cargo test --release --test fuzz`.
//!
//! The formula methods `ModeInsertion::mig`/`mih` return plain `f64` and are fed finite
//! controls only; long but valid runs (durations of thousands of seconds) are left out
//! because they are slow, not wrong.

use needle::core::baselines::{Ilqr, IlqrSettings};
use needle::models::{CartPendulum, DiffDrive};
use needle::nalgebra::{SMatrix, SVector, Vector3, Vector4};
use needle::prelude::*;
use proptest::prelude::*;

/// Q = P₁ = I, R = 0.3, x_d = 0: a plain cost for the cart pendulum.
fn unit_cart_cost() -> QuadraticCost<4, 1> {
    QuadraticCost::new(
        SMatrix::<f64, 4, 4>::identity(),
        SMatrix::<f64, 1, 1>::new(0.3),
        SMatrix::<f64, 4, 4>::identity(),
        Vector4::zeros(),
    )
    .unwrap()
}

/// A general cost with wild parameters: a bump of height `w` and width `s` on the cart
/// position, ln(1 + k·ω²) on the rate, 1 − cos θ, R = r (any sign, any value).
#[derive(Clone, Debug)]
struct WildCost {
    w: f64,
    s: f64,
    k: f64,
    r: f64,
    u_ref: f64,
}

impl Cost<4, 1> for WildCost {
    fn state_cost<S: Scalar>(&self, _t: f64, x: &SVector<S, 4>) -> S {
        (S::from(1.0) - x[0].cos()) * 2.0
            + (-(x[2] * x[2]) / (2.0 * self.s * self.s)).exp() * self.w
            + (x[1] * x[1] * self.k + 1.0).ln()
    }
    fn terminal_cost<S: Scalar>(&self, _t: f64, x: &SVector<S, 4>) -> S {
        x[2] * x[2] * self.k
    }
    fn control_weight(&self) -> SMatrix<f64, 1, 1> {
        SMatrix::from_element(self.r)
    }
    fn control_reference(&self, _t: f64) -> SVector<f64, 1> {
        SVector::from([self.u_ref])
    }
    fn is_time_invariant(&self) -> bool {
        true
    }
}

/// Arbitrary f64s with the awkward ones over-represented.
fn wild() -> impl Strategy<Value = f64> {
    prop_oneof![
        3 => -10.0..10.0f64,
        1 => proptest::num::f64::ANY,
        1 => prop_oneof![
            Just(f64::NAN),
            Just(f64::INFINITY),
            Just(f64::NEG_INFINITY),
            Just(0.0),
            Just(-0.0),
            Just(f64::MIN_POSITIVE / 4.0),
            Just(1e308),
            Just(-1e308),
            Just(1e-300),
        ],
    ]
}

fn wild_vec<const N: usize>() -> impl Strategy<Value = SVector<f64, N>> {
    prop::collection::vec(wild(), N).prop_map(|v| SVector::from_column_slice(&v))
}

fn wild_matrix<const N: usize>() -> impl Strategy<Value = SMatrix<f64, N, N>> {
    prop::collection::vec(wild(), N * N).prop_map(|v| SMatrix::from_column_slice(&v))
}

/// Symmetric PSD-ish weights built from wild diagonals (so many are valid).
fn diagonal<const N: usize>() -> impl Strategy<Value = SMatrix<f64, N, N>> {
    wild_vec::<N>().prop_map(|d| SMatrix::from_diagonal(&d))
}

fn finite<const R: usize, const C: usize>(m: &SMatrix<f64, R, C>) -> bool {
    m.iter().all(|v| v.is_finite())
}

fn check_run<const NX: usize, const NU: usize>(
    run: &ClosedLoop<NX, NU>,
) -> Result<(), TestCaseError> {
    prop_assert!(run.total_cost.is_finite());
    prop_assert!(run.states.iter().all(finite));
    prop_assert!(run.controls.iter().all(finite));
    prop_assert!(run.horizon_costs.iter().all(|c| c.is_finite()));
    for r in &run.reports {
        prop_assert!(finite(&r.action) && r.mig.is_finite() && r.mih.is_finite());
        prop_assert!(
            r.cost_before.is_finite() && r.cost_after.is_finite() && r.gradient_norm.is_finite()
        );
    }
    Ok(())
}

proptest! {
    #[test]
    fn horizon(length in wild(), dt in wild()) {
        if let Ok(h) = Horizon::new(length, dt) {
            prop_assert!(h.steps() >= 1 && h.length().is_finite() && h.dt() > 0.0);
        }
    }

    #[test]
    fn quadratic_cost(q in wild_matrix::<4>(), r in wild_matrix::<1>(), p1 in diagonal::<4>(),
                      xd in wild_vec::<4>(), angle in 0usize..6) {
        if let Ok(cost) = QuadraticCost::new(q, r, p1, xd) {
            let _ = cost.with_angles(&[angle]);
        }
    }

    #[test]
    fn nominal(count in 0usize..40, value in wild()) {
        let h = Horizon::new(0.2, 0.01).unwrap();
        let _ = Nominal::from_samples(&h, vec![SVector::<f64, 1>::from([value]); count]);
    }

    #[test]
    fn rollout_insertion_and_actions(q in diagonal::<4>(), r in diagonal::<1>(), p1 in diagonal::<4>(),
                                     x0 in wild_vec::<4>(), v in wild(), tau in wild(), lambda in wild(),
                                     u in -50.0..50.0f64) {
        let Ok(cost) = QuadraticCost::new(q, r, p1, SVector::zeros()) else { return Ok(()); };
        let h = Horizon::new(0.3, 0.01).unwrap();
        let Ok(nominal) = Nominal::from_samples(&h, vec![SVector::from([v]); 30]) else { return Ok(()); };
        let model = CartPendulum::default();
        let Ok(rollout) = Rollout::new(&model, &cost, &h, x0, &nominal) else { return Ok(()); };
        prop_assert!(rollout.cost().is_finite());
        prop_assert!(rollout.states().iter().all(finite) && rollout.rho().iter().all(finite));
        if let Ok(s) = rollout.insertion_at(tau) {
            let u = SVector::from([u]);
            let _ = (s.mig(&u), s.mih(&u));
            if let Ok(a) = s.second_order_action(lambda) {
                prop_assert!(finite(&a));
            }
        }
    }

    #[test]
    fn controller_builder_and_run(horizon in wild(), dt in prop_oneof![Just(0.01), wild()], ts in prop_oneof![Just(0.01), wild()],
                                  lambda in wild(), lo in wild(), hi in wild(), initial in wild(), armijo in wild(),
                                  halvings in 0u32..80, tau in prop_oneof![Just(None), wild().prop_map(Some)],
                                  second in any::<bool>(), x0 in wild_vec::<4>(),
                                  duration in prop_oneof![0.0..0.3f64, wild(), Just(1e9), Just(1e300)],
                                  fallback in any::<bool>(), trust in prop_oneof![Just(None), wild().prop_map(Some)]) {
        let cost = QuadraticCost::new(
            SMatrix::<f64, 4, 4>::from_diagonal(&Vector4::new(20.0, 0.0, 5.0, 0.0)),
            SMatrix::<f64, 1, 1>::new(0.3),
            SMatrix::<f64, 4, 4>::from_diagonal(&Vector4::new(0.1, 0.0, 5.0, 0.0)),
            Vector4::zeros(),
        ).unwrap();
        let mut builder = NeedleController::builder(CartPendulum::default(), cost)
            .order(if second { Order::Second } else { Order::First })
            .horizon(horizon)
            .dt(dt)
            .sample_time(ts)
            .lambda(lambda)
            .bounds(SVector::from([lo]), SVector::from([hi]))
            .line_search(match trust {
                None => LineSearch::Duration { initial, halvings, armijo },
                Some(trust) if halvings % 2 == 0 => LineSearch::ModelGuidedDuration { initial, halvings, armijo, trust },
                Some(trust) => LineSearch::SensitivityGuidedDuration { initial, halvings, armijo, trust },
            })
            .on_failure(if fallback { FailurePolicy::KeepDefaultControl } else { FailurePolicy::Error });
        if let Some(tau) = tau {
            builder = builder.application_time(ApplicationTime::Fixed(tau));
        }
        let Ok(mut controller) = builder.build() else { return Ok(()); };
        if controller.horizon().steps() > 300 {
            return Ok(()); // valid, only slow
        }
        if let Ok(run) = controller.run(x0, duration) {
            check_run(&run)?;
        }
    }

    #[test]
    fn run_with_a_wild_plant(m in wild(), l in wild(), b in wild(), g in wild(), x0 in wild_vec::<4>(),
                             fallback in any::<bool>()) {
        let cost = unit_cart_cost();
        let mut controller = NeedleController::builder(CartPendulum::default(), cost)
            .horizon(0.3)
            .bounds(SVector::from([-20.0]), SVector::from([20.0]))
            .on_failure(if fallback { FailurePolicy::KeepDefaultControl } else { FailurePolicy::Error })
            .build()
            .unwrap();
        let plant = CartPendulum { m, l, b, g };
        if let Ok(run) = controller.run_with_plant(&plant, x0, 0.2) {
            check_run(&run)?;
        }
    }

    #[test]
    fn measurement_faults_never_reach_the_plant(glitch in wild(), at in 0usize..20) {
        let cost = QuadraticCost::new(
            SMatrix::<f64, 3, 3>::identity(),
            SMatrix::<f64, 2, 2>::identity() * 0.1,
            SMatrix::<f64, 3, 3>::identity(),
            Vector3::new(1.0, 0.5, 0.0),
        ).unwrap();
        let mut controller = NeedleController::builder(DiffDrive::default(), cost)
            .horizon(0.3)
            .on_failure(FailurePolicy::KeepDefaultControl)
            .build()
            .unwrap();
        let mut k = 0;
        let run = controller.run_measured(&DiffDrive::default(), Vector3::zeros(), 0.2, |_, x| {
            k += 1;
            if k == at { x.map(|v| v + glitch) } else { *x }
        }, 1, &mut ());
        match run {
            Ok(run) => check_run(&run)?,
            Err(e) => prop_assert!(!matches!(e, Error::NonFinite { .. }), "fallback should absorb {e}"),
        }
    }

    #[test]
    fn ilqr(x0 in wild_vec::<4>(), lo in wild(), hi in wild(), warm in wild(), iterations in 0usize..6,
            mu in wild(), tolerance in wild()) {
        let cost = unit_cart_cost();
        let h = Horizon::new(0.3, 0.01).unwrap();
        let Ok(solver) = Ilqr::new(CartPendulum::default(), cost, h, Some((SVector::from([lo]), SVector::from([hi])))) else {
            return Ok(());
        };
        let settings = IlqrSettings { max_iterations: iterations, mu_initial: mu, gradient_tolerance: tolerance, ..IlqrSettings::default() };
        let Ok(mut solver) = solver.with_settings(settings) else { return Ok(()); };
        let initial = vec![SVector::from([warm]); 30];
        if let Ok(sol) = solver.solve(&x0, Some(&initial)) {
            prop_assert!(sol.total_cost.is_finite() && sol.states.iter().all(finite) && sol.controls.iter().all(finite));
            prop_assert!(sol.iterations.iter().all(|i| i.cost.is_finite() && i.gradient_norm.is_finite()));
        }
    }

    #[test]
    fn general_cost_through_rollout_controller_and_ilqr(w in wild(), sigma in wild(), k in wild(), r in wild(),
                                                        u_ref in wild(), x0 in wild_vec::<4>(), tau in wild(),
                                                        order in prop_oneof![Just(Order::First), Just(Order::Second)]) {
        let cost = WildCost { w, s: sigma, k, r, u_ref };
        let model = CartPendulum::default();
        let h = Horizon::new(0.3, 0.01).unwrap();
        if let Ok(rollout) = Rollout::new(&model, &cost, &h, x0, &Nominal::zero(&h)) {
            prop_assert!(rollout.cost().is_finite());
            prop_assert!(rollout.rho().iter().all(finite) && rollout.omega().iter().all(finite));
            if let Ok(s) = rollout.insertion_at(tau) {
                let a = s.first_order_action();
                let _ = (s.mig(&a), s.mih(&a));
                if let Ok(a) = s.second_order_action(1e-3) {
                    prop_assert!(finite(&a));
                }
            }
        }
        let built = NeedleController::builder(model.clone(), cost.clone())
            .order(order)
            .horizon(0.3)
            .bounds(SVector::from([-20.0]), SVector::from([20.0]))
            .on_failure(FailurePolicy::KeepDefaultControl)
            .build();
        match built {
            Ok(mut controller) => match controller.run(x0, 0.1) {
                Ok(run) => check_run(&run)?,
                Err(e) => prop_assert!(matches!(e, Error::NonFinite { .. } | Error::Diverged { .. }), "{e}"),
            },
            Err(e) => prop_assert!(matches!(e, Error::InvalidWeight { which: "R", .. }), "{e}"),
        }
        if let Ok(solver) = Ilqr::new(model, cost, h, Some((SVector::from([-20.0]), SVector::from([20.0])))) {
            let settings = IlqrSettings { max_iterations: 3, ..IlqrSettings::default() };
            let mut solver = solver.clone().with_settings(settings).unwrap_or(solver);
            if let Ok(sol) = solver.solve(&x0, None) {
                prop_assert!(sol.total_cost.is_finite() && sol.states.iter().all(finite) && sol.controls.iter().all(finite));
            }
        }
    }
}
