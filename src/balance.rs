//! Swing up *and hold*: the double pendulums (acrobot, pendubot) at their upright
//! equilibrium, with needle actions inserted into an LQR default policy, and the
//! one-iteration iLQR-MPC they are measured against. Not in the paper.
//!
//! [`double_pendulum_swing_up`] is the task with needle's default (zero) policy, which
//! swings up but does not hold. The balancing cost is its swing-up cost (Q = diag(20,
//! 10, 1, 1) on (θ₁ − π, θ₂, ω₁, ω₂), angles wrapped, R = 0.1, |τ| ≤ 15) with
//! the terminal weight P₁ = P, the LQR's cost-to-go at upright, so that the horizon
//! sees past its end; the default policy is that LQR behind a gate on its cost-to-go
//! ([`LQR_GATE`], [`Lqr::gated`]; clamped to the box): off far from upright, where a
//! linear law fights the swing-up, on near it. Near upright no action beats the policy
//! (MIG = ½‖u − μ‖²_R ≥ 0 on the linearization), so the LQR catches and holds what the
//! actions swung up.

use crate::core::baselines::Ilqr;
use crate::core::cost::wrap_angle;
use crate::core::policy::{GatedLqr, Lqr};
use crate::core::{
    ClosedLoop, ControlAffine, Error, Horizon, LineSearch, NeedleController,
    NeedleControllerBuilder, Order, QuadraticCost,
};
use crate::nalgebra::{SMatrix, SVector, Vector4};
use std::f64::consts::PI;

/// The control step and sample time (s).
pub const DT: f64 = 0.01;
/// needle's prediction horizon (s). With the LQR's cost-to-go as the terminal weight a
/// short horizon sees far enough: measured from hanging and 25 random starts (both
/// orders balance 25/25 at 1.2 s and at 2 s), 1.2 s gave the lower closed-loop cost
/// (acrobot second order 311 against 633, pendubot first order 116 against 347) at
/// 60 % of the nodes.
pub const HORIZON: f64 = 1.2;
/// The iLQR-MPC peer's horizon (s), the task's.
pub const ILQR_HORIZON: f64 = 2.0;
/// needle's λ₀ in the balancing controller. Measured on the swing-ups (median cost over
/// the 25 random starts, second order): the acrobot 325.31 at 0.01 against 326.77 at
/// 1e-3, the pendubot 103.66 against 114.10.
pub const LAMBDA: f64 = 0.01;
/// The torque bound |τ| ≤ 15.
pub const TORQUE_LIMIT: f64 = 15.0;
/// The level V₀ of the gate the balancing LQR acts behind: w = exp(−(V/V₀)²) on its
/// cost-to-go V = ½eᵀPe (V is about 4·10⁴ for the acrobot hanging, 1.4·10³ for the
/// pendubot). Measured from hanging and from the 25 random starts (`acrobot`,
/// `pendubot -- swing-up`; median closed-loop cost over the starts, first / second
/// order): the LQR everywhere 796 / 601 (acrobot) and 190 / 166 (pendubot); V₀ = 1:
/// 449 / 325 and 120 / 104; V₀ = 10: 360 / 473 and 116 / 104; V₀ = 100: 340 / 472 and
/// 111 / 101; every start balanced with each. 1 has the lowest second-order costs.
pub const LQR_GATE: f64 = 1.0;
/// How close to upright counts as balanced: max(|θ₁ − π|, |θ₂|) within this (rad).
pub const BALANCED_WITHIN: f64 = 0.05;

/// Upright: θ₁ = π, θ₂ = 0, at rest.
pub fn upright() -> Vector4<f64> {
    Vector4::new(PI, 0.0, 0.0, 0.0)
}

/// The swing-up cost with terminal weight `terminal`: Q = diag(20, 10, 1, 1), R = 0.1,
/// the target upright, both angles wrapped.
pub fn cost(terminal: SMatrix<f64, 4, 4>) -> QuadraticCost<4, 1> {
    let q = SMatrix::<f64, 4, 4>::from_diagonal(&Vector4::new(20.0, 10.0, 1.0, 1.0));
    QuadraticCost::new(q, SMatrix::<f64, 1, 1>::new(0.1), terminal, upright())
        .and_then(|c| c.with_angles(&[0, 1]))
        .expect("valid weights")
}

/// The LQR at upright under the swing-up cost's Q and R.
///
/// # Errors
/// As [`Lqr::at_equilibrium`] (a model whose upright is not an equilibrium or not
/// stabilizable).
pub fn lqr<M: ControlAffine<4, 1>>(model: &M) -> Result<Lqr<4, 1>, Error> {
    let running = cost(SMatrix::zeros());
    Lqr::at_equilibrium(model, &running, upright(), SVector::zeros())
}

/// The cost whose terminal weight is the LQR's cost-to-go.
pub fn cost_with_lqr_terminal(lqr: &Lqr<4, 1>) -> QuadraticCost<4, 1> {
    cost(*lqr.cost_to_go())
}

/// The builder of the balancing controller: `order`, T = [`HORIZON`], dt = tₛ = 0.01 s,
/// λ₀ = 0.01, |τ| ≤ 15, durations from 0.3 s halved up to 12 times, the LQR at upright
/// behind the gate [`LQR_GATE`] as the default policy and its cost-to-go as the
/// terminal weight.
///
/// # Errors
/// As [`lqr`].
pub fn balancing_builder<M: ControlAffine<4, 1>>(
    model: M,
    order: Order,
) -> Result<NeedleControllerBuilder<M, 4, 1, QuadraticCost<4, 1>, GatedLqr<4, 1>>, Error> {
    balancing_builder_with_gate(model, order, LQR_GATE)
}

/// [`balancing_builder`] with the LQR behind a gate of level `gate` (a level far above
/// the costs-to-go of the task, 1e12 say, makes it act everywhere).
///
/// # Errors
/// As [`lqr`]; [`Error::InvalidArgument`] for a gate level that is not finite and > 0.
pub fn balancing_builder_with_gate<M: ControlAffine<4, 1>>(
    model: M,
    order: Order,
    gate: f64,
) -> Result<NeedleControllerBuilder<M, 4, 1, QuadraticCost<4, 1>, GatedLqr<4, 1>>, Error> {
    let lqr = lqr(&model)?;
    let cost = cost_with_lqr_terminal(&lqr);
    Ok(NeedleController::builder(model, cost)
        .order(order)
        .horizon(HORIZON)
        .dt(DT)
        .sample_time(DT)
        .lambda(LAMBDA)
        .bounds(
            SVector::from([-TORQUE_LIMIT]),
            SVector::from([TORQUE_LIMIT]),
        )
        .line_search(LineSearch::Duration {
            initial: 0.3,
            halvings: 12,
            armijo: 1e-3,
        })
        .default_policy(lqr.gated(gate)?))
}

/// The iLQR-MPC peer on the same task: the same cost (with `terminal` as P₁), step and
/// box, T = [`ILQR_HORIZON`].
///
/// # Errors
/// [`Error::InvalidArgument`] for a bad horizon (never with these constants).
pub fn ilqr_mpc<M: ControlAffine<4, 1>>(
    model: M,
    terminal: SMatrix<f64, 4, 4>,
) -> Result<Ilqr<M, 4, 1>, Error> {
    Ilqr::new(
        model,
        cost(terminal),
        Horizon::new(ILQR_HORIZON, DT)?,
        Some((
            SVector::from([-TORQUE_LIMIT]),
            SVector::from([TORQUE_LIMIT]),
        )),
    )
}

/// A swing-up task for the double pendulums (not in the paper): from θ = (0.1, 0)
/// (hanging) to upright θ = (π, 0), Q = P₁ = diag(20, 10, 1, 1) on wrapped angles,
/// R = 0.1, |τ| ≤ 15 N·m, T = 2 s, λ₀ = 0.01 s, line search from 0.3 s.
pub fn double_pendulum_swing_up<M>(
    model: M,
    order: Order,
    duration: f64,
) -> Result<ClosedLoop<4, 1>, Error>
where
    M: ControlAffine<4, 1> + Clone,
{
    let weights = SMatrix::<f64, 4, 4>::from_diagonal(&Vector4::new(20.0, 10.0, 1.0, 1.0));
    let cost = QuadraticCost::new(
        weights,
        SMatrix::<f64, 1, 1>::new(0.1),
        weights,
        Vector4::new(PI, 0.0, 0.0, 0.0),
    )?
    .with_angles(&[0, 1])?;
    NeedleController::builder(model, cost)
        .order(order)
        .horizon(2.0)
        .dt(DT)
        .sample_time(DT)
        .lambda(0.01)
        .bounds(SVector::from([-15.0]), SVector::from([15.0]))
        .line_search(LineSearch::Duration {
            initial: 0.3,
            halvings: 12,
            armijo: 1e-3,
        })
        .build()?
        .run(Vector4::new(0.1, 0.0, 0.0, 0.0), duration)
}

/// max(|θ₁ − π|, |θ₂|), angles wrapped.
pub fn distance_from_upright(x: &Vector4<f64>) -> f64 {
    wrap_angle(x[0] - PI).abs().max(wrap_angle(x[1]).abs())
}

/// The first sample time from which every later state stays within
/// [`BALANCED_WITHIN`] of upright, or `None` if the last one is not.
pub fn balanced_from(times: &[f64], states: &[Vector4<f64>]) -> Option<f64> {
    let mut from = None;
    for (t, x) in times.iter().zip(states).rev() {
        if distance_from_upright(x) <= BALANCED_WITHIN {
            from = Some(*t);
        } else {
            break;
        }
    }
    from
}
