//! The quadrotor's scenarios (not in the paper): its input bounds, its tracking cost,
//! the tuned controller of the `quadrotor` example and the circle it tracks.

use crate::core::policy::Lqr;
use crate::core::{
    ApplicationTime, ControlAffine, Error, NeedleController, NeedleControllerBuilder, Order,
    QuadraticCost,
};
use crate::models::Quadrotor;
use crate::nalgebra::{SMatrix, SVector};
use crate::paper::DT;
use rand::{RngExt, SeedableRng};

/// The quadrotor's input bounds: thrust in [0, 2·m·g], each torque within ±0.1 N·m.
pub fn quadrotor_bounds(model: &Quadrotor) -> (SVector<f64, 4>, SVector<f64, 4>) {
    let t = 0.1;
    (
        SVector::from([0.0, -t, -t, -t]),
        SVector::from([2.0 * model.hover_thrust(), t, t, t]),
    )
}

/// The quadrotor's tracking cost (not in the paper): Q = P₁ = diag(10·I₃ position,
/// 1, 1, 2 roll-pitch-yaw (wrapped), 1·I₃ velocity, 0.1·I₃ body rates), R = diag(0.5,
/// 1, 1, 1), the effort measured from hover thrust (the cost's control
/// reference), the state reference `reference` (constant or time-varying).
pub fn quadrotor_cost(
    model: &Quadrotor,
    reference: Option<fn(f64) -> SVector<f64, 12>>,
) -> QuadraticCost<12, 4> {
    let q = SMatrix::<f64, 12, 12>::from_diagonal(&SVector::from([
        10.0, 10.0, 10.0, 1.0, 1.0, 2.0, 1.0, 1.0, 1.0, 0.1, 0.1, 0.1,
    ]));
    let r = SMatrix::<f64, 4, 4>::from_diagonal(&SVector::from([0.5, 1.0, 1.0, 1.0]));
    let cost = QuadraticCost::new(q, r, q, SVector::zeros())
        .and_then(|c| c.with_angles(&[3, 4, 5]))
        .and_then(|c| {
            c.with_control_reference(SVector::from([model.hover_thrust(), 0.0, 0.0, 0.0]))
        })
        .expect("valid weights");
    match reference {
        Some(f) => cost.with_reference(f),
        None => cost,
    }
}

/// The quadrotor controller of the `quadrotor` example: T = 1 s, dt = tₛ = 0.01 s,
/// λ₀ = 1e-3, [`quadrotor_bounds`], every other setting the builder's default.
pub fn quadrotor_controller(
    order: Order,
    cost: QuadraticCost<12, 4>,
) -> Result<NeedleController<Quadrotor, 12, 4>, Error> {
    let model = Quadrotor::default();
    let (lo, hi) = quadrotor_bounds(&model);
    quadrotor_builder(model, (lo, hi), order, cost).build()
}

/// The settings of [`quadrotor_controller`] for any 12-state, 4-input `model` (a
/// quadrotor read from text at run time, say) with its input `bounds`.
pub fn quadrotor_builder<M: ControlAffine<12, 4>>(
    model: M,
    bounds: (SVector<f64, 4>, SVector<f64, 4>),
    order: Order,
    cost: QuadraticCost<12, 4>,
) -> NeedleControllerBuilder<M, 12, 4> {
    NeedleController::builder(model, cost)
        .order(order)
        .horizon(1.0)
        .dt(DT)
        .sample_time(DT)
        .lambda(1e-3)
        .bounds(bounds.0, bounds.1)
}

/// The horizontal circle of the `quadrotor -- track` scenario: radius 1 m at height 0,
/// 1 rad/s, with its velocity, level and yaw 0.
pub fn quadrotor_circle(t: f64) -> SVector<f64, 12> {
    let mut x = SVector::<f64, 12>::zeros();
    x[0] = t.cos();
    x[1] = t.sin();
    x[6] = -t.sin();
    x[7] = t.cos();
    x
}

/// The LQR at hover (the origin, level, thrust m·g) for [`quadrotor_cost`]'s Q and R.
///
/// # Errors
/// As [`Lqr::at_equilibrium`].
pub fn hover_lqr(model: &Quadrotor) -> Result<Lqr<12, 4>, Error> {
    let cost = quadrotor_cost(model, None);
    Lqr::at_equilibrium(model, &cost, SVector::zeros(), hover_control(model))
}

/// The hover control: thrust m·g, no torque.
pub fn hover_control(model: &Quadrotor) -> SVector<f64, 4> {
    SVector::from([model.hover_thrust(), 0.0, 0.0, 0.0])
}

/// Where the hover's actions are applied: at the start of the horizon. Over the LQR the
/// hover loses nothing by it and each step saves the mode insertion models of every
/// other node (and some candidates): measured in `quadrotor -- hover`, three runs each,
/// against [`ApplicationTime::MinimizeModel`] (the builder's default), second / first
/// order within 5 cm from 1.35 / 1.37 s (1.32 / 1.33 s), the 48 random starts all
/// within 5 cm by 4 s with no flip either way, the median step 15.6–16.0 / 7.24–7.29
/// times the unit (18.7–24.2 / 7.7–10.0); callgrind at the benchmarked state
/// 3.15·10⁶ / 1.82·10⁶ instructions a step (3.95·10⁶ / 2.27·10⁶).
pub const HOVER_APPLICATION_TIME: ApplicationTime = ApplicationTime::Fixed(0.0);

/// The controller of the `quadrotor -- hover` scenario: [`quadrotor_controller`]'s
/// settings over the LQR at hover ([`hover_lqr`]) as the default policy, with the
/// LQR's cost-to-go P as the terminal weight P₁ (the infinite-horizon cost beyond the
/// horizon, so the actions do not undo what the LQR holds), its actions applied at the
/// start of the horizon ([`HOVER_APPLICATION_TIME`]).
///
/// # Errors
/// As [`hover_lqr`] and [`NeedleControllerBuilder::build`].
pub fn hovering_controller(
    order: Order,
) -> Result<NeedleController<Quadrotor, 12, 4, QuadraticCost<12, 4>, Lqr<12, 4>>, Error> {
    hovering_builder(order)?.build()
}

/// The builder of [`hovering_controller`], for changing a setting before it is built.
///
/// # Errors
/// As [`hover_lqr`] and [`QuadraticCost::new`].
pub fn hovering_builder(
    order: Order,
) -> Result<NeedleControllerBuilder<Quadrotor, 12, 4, QuadraticCost<12, 4>, Lqr<12, 4>>, Error> {
    let model = Quadrotor::default();
    let lqr = hover_lqr(&model)?;
    let cost = quadrotor_cost(&model, None);
    let cost = QuadraticCost::new(*cost.q(), *cost.r(), *lqr.cost_to_go(), SVector::zeros())?
        .with_angles(&[3, 4, 5])?
        .with_control_reference(hover_control(&model))?;
    let bounds = quadrotor_bounds(&model);
    Ok(quadrotor_builder(model, bounds, order, cost)
        .application_time(HOVER_APPLICATION_TIME)
        .default_policy(lqr))
}

/// How many random starts the hover scenario flies from.
pub const RANDOM_HOVER_STARTS: usize = 48;

/// `count` seeded random hover starts: the position uniform in the ball of radius
/// 1.2 m around the goal, yaw uniform in ±1 rad, a tilt of up to 0.2 rad (its size
/// uniform, its direction uniform in roll and pitch), at rest.
pub fn random_hover_starts(seed: u64, count: usize) -> Vec<SVector<f64, 12>> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    (0..count)
        .map(|_| {
            let mut x = SVector::<f64, 12>::zeros();
            loop {
                let p = SVector::<f64, 3>::from_fn(|_, _| rng.random_range(-1.2..1.2));
                if p.norm() <= 1.2 {
                    x.fixed_rows_mut::<3>(0).copy_from(&p);
                    break;
                }
            }
            let (tilt, direction) = (
                rng.random_range(0.0..0.2),
                rng.random_range(0.0..std::f64::consts::TAU),
            );
            x[3] = tilt * direction.cos();
            x[4] = tilt * direction.sin();
            x[5] = rng.random_range(-1.0..1.0);
            x
        })
        .collect()
}

/// The tilt of the body from level, acos(cos φ·cos θ) (rad).
pub fn tilt(x: &SVector<f64, 12>) -> f64 {
    (x[3].cos() * x[4].cos()).clamp(-1.0, 1.0).acos()
}
