//! `reuse_rollout`: a step that starts where the previous one predicted reuses that
//! trajectory instead of simulating the default control again. It must change no
//! number (checked bit for bit against runs with the reuse turned off), must actually
//! save the simulation (checked by counting the model's evaluations), and must not
//! apply where the prediction does not hold (a measured state that differs, a
//! time-varying cost).

use needle::models::{CartPendulum, DiffDrive};
use needle::nalgebra::{SMatrix, SVector, Vector3, Vector4};
use needle::paper;
use needle::prelude::*;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};

/// The cart pendulum, counting every evaluation of its drift (over any scalar).
#[derive(Clone, Debug)]
struct CountingCart {
    inner: CartPendulum,
    drift_evaluations: Arc<AtomicUsize>,
}

impl CountingCart {
    fn new() -> Self {
        CountingCart {
            inner: CartPendulum::default(),
            drift_evaluations: Arc::new(AtomicUsize::new(0)),
        }
    }
    fn evaluations(&self) -> usize {
        self.drift_evaluations.load(Ordering::Relaxed)
    }
}

impl ControlAffine<4, 1> for CountingCart {
    const STATE_NAMES: [&'static str; 4] = CartPendulum::STATE_NAMES;
    const INPUT_NAMES: [&'static str; 1] = CartPendulum::INPUT_NAMES;
    fn drift<S: Scalar>(&self, x: &SVector<S, 4>) -> SVector<S, 4> {
        self.drift_evaluations.fetch_add(1, Ordering::Relaxed);
        self.inner.drift(x)
    }
    fn fields<S: Scalar>(&self, x: &SVector<S, 4>) -> SMatrix<S, 4, 1> {
        self.inner.fields(x)
    }
}

fn cart_controller(
    model: CountingCart,
    cost: QuadraticCost<4, 1>,
    order: Order,
    sample_time: f64,
    reuse: bool,
) -> NeedleController<CountingCart, 4, 1> {
    NeedleController::builder(model, cost)
        .order(order)
        .horizon(1.2)
        .dt(0.01)
        .sample_time(sample_time)
        .bounds(SVector::from([-20.0]), SVector::from([20.0]))
        .reuse_rollout(reuse)
        .build()
        .unwrap()
}

/// A counting cart pendulum and its swing-up controller (tₛ = dt).
fn swing_up_controller(reuse: bool) -> (CountingCart, NeedleController<CountingCart, 4, 1>) {
    let model = CountingCart::new();
    let cost = paper::cart_pendulum_swing_up_cost(0.3);
    (
        model.clone(),
        cart_controller(model, cost, Order::Second, 0.01, reuse),
    )
}

const DOWN: Vector4<f64> = Vector4::new(std::f64::consts::PI, 0.0, 0.0, 0.0);

/// Every number of a run, as text that round-trips f64 exactly (so equal text means
/// equal bits, −0 and 0 told apart).
fn fingerprint<T: std::fmt::Debug>(value: &T) -> String {
    format!("{value:?}")
}

/// A closed-loop swing-up with and without the reuse: (fingerprint, drift
/// evaluations) of each.
fn swing_up_both_ways(
    order: Order,
    sample_time: f64,
    cost: QuadraticCost<4, 1>,
    duration: f64,
) -> [(String, usize); 2] {
    [true, false].map(|reuse| {
        let model = CountingCart::new();
        let mut controller =
            cart_controller(model.clone(), cost.clone(), order, sample_time, reuse);
        let run = controller.run(DOWN, duration).unwrap();
        (fingerprint(&run), model.evaluations())
    })
}

#[test]
fn reusing_the_predicted_rollout_changes_no_number_and_saves_its_simulation() {
    let cost = paper::cart_pendulum_swing_up_cost(0.3);
    // 2 s of swing-up, 200 steps: every step after the first starts exactly where the
    // previous one predicted and keeps n − cells of its n = 120 RK4 steps (4 drift
    // evaluations each).
    let cases = [
        (Order::Second, 0.01, 1, 200),
        (Order::Second, 0.03, 3, 67),
        (Order::First, 0.01, 1, 200),
    ];
    for (order, sample_time, cells, steps) in cases {
        let [(with_reuse, fewer), (without, all)] =
            swing_up_both_ways(order, sample_time, cost.clone(), steps as f64 * sample_time);
        assert_eq!(with_reuse, without, "{order:?}, ts = {sample_time}");
        assert_eq!(
            all - fewer,
            (steps - 1) * (120 - cells) * 4,
            "{order:?}, ts = {sample_time}: evaluations saved"
        );
    }
}

#[test]
fn the_rollout_is_simulated_again_when_the_state_or_the_cost_is_not_the_predicted_one() {
    // A time-varying reference: the prediction is not kept.
    let varying = paper::cart_pendulum_swing_up_cost(0.3)
        .with_reference(|t| Vector4::new(0.0, 0.0, 0.1 * t, 0.0));
    let [(with_reuse, a), (without, b)] = swing_up_both_ways(Order::Second, 0.01, varying, 1.0);
    assert_eq!(with_reuse, without);
    assert_eq!(a, b, "a time-varying cost never reuses");

    // A measured state off by one part in 10¹²: never the predicted one.
    let measured = [true, false].map(|reuse| {
        let (model, mut controller) = swing_up_controller(reuse);
        let run = controller
            .run_measured(
                &model.clone(),
                DOWN,
                1.0,
                |_, x| x * (1.0 + 1e-12),
                0,
                &mut (),
            )
            .unwrap();
        (fingerprint(&run), model.evaluations())
    });
    assert_eq!(measured[0].0, measured[1].0);
    assert_eq!(
        measured[0].1, measured[1].1,
        "a noisy measurement never reuses"
    );

    // `reset` forgets the default control, and with it the prediction.
    let (model, mut controller) = swing_up_controller(true);
    controller.step(0.0, &DOWN).unwrap();
    controller.reset();
    let before = model.evaluations();
    let after_reset = controller.step(0.0, &DOWN).unwrap();
    let (_, mut fresh) = swing_up_controller(false);
    assert_eq!(
        fingerprint(&after_reset),
        fingerprint(&fresh.step(0.0, &DOWN).unwrap())
    );
    assert!(
        model.evaluations() - before >= 120 * 4,
        "the rollout after reset is simulated in full"
    );
}

#[test]
fn the_fixed_horizon_mode_and_a_two_input_model_are_unchanged_by_the_reuse() {
    // Fixed horizon: every iteration starts at the same x₀ under the control the last
    // one stored, so the whole rollout is reused.
    let runs = [true, false].map(|reuse| {
        let (model, mut controller) = swing_up_controller(reuse);
        let run = controller.optimize(&DOWN, 30).unwrap();
        (fingerprint(&run), model.evaluations(), run.iterations.len())
    });
    assert_eq!(runs[0].0, runs[1].0);
    let iterations = runs[0].2;
    assert!(iterations > 1);
    assert_eq!(runs[1].1 - runs[0].1, (iterations - 1) * 120 * 4);

    // The differential drive (NU = 2) toward its target, 1 s.
    let [with_reuse, without] = [true, false].map(|reuse| {
        let mut controller = NeedleController::builder(
            DiffDrive::paper_millimetres(),
            paper::diff_drive_to_target_cost(),
        )
        .horizon(0.5)
        .dt(0.01)
        .lambda(0.1)
        .reuse_rollout(reuse)
        .build()
        .unwrap();
        fingerprint(&controller.run(Vector3::zeros(), 1.0).unwrap())
    });
    assert_eq!(with_reuse, without);
}
