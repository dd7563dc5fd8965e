//! The cart pendulum's swing-up under an energy-shaped cost (not in the paper): a cost
//! written with the `Cost` derive, 1 − cos θ in place of the wrapped quadratic error.

use crate::core::{ClosedLoop, Error, NeedleController, Order};
use crate::models::CartPendulum;
use crate::nalgebra::{SVector, Vector4};
use crate::paper::{DT, INVERSION_DURATION};
use std::f64::consts::PI;

/// The energy-shaped swing-up cost (not in the paper): ℓ = w(1 − cos θ) + ½·c·x²
/// instead of the wrapped quadratic ½·20·θ² + ½·5·x² (with w = 20 the two agree to
/// second order at upright), m = 0.1(1 − cos θ) + ½·5·x², R = 0.3. No angle wrapping
/// is needed: 1 − cos θ is smooth and 2π-periodic.
#[derive(crate::Cost, Clone, Debug, PartialEq)]
#[state(theta, omega, x, v)]
#[input(a)]
#[running(w * (1.0 - cos(theta)) + 0.5 * c * x * x)]
#[terminal(0.1 * (1.0 - cos(theta)) + 2.5 * x * x)]
#[control_weight(a = 0.3)]
pub struct CartPendulumEnergy {
    /// Weight of 1 − cos θ.
    pub w: f64,
    /// Weight of the cart position.
    pub c: f64,
}

impl Default for CartPendulumEnergy {
    fn default() -> Self {
        CartPendulumEnergy { w: 20.0, c: 5.0 }
    }
}

/// The swing-up of Figs. 8 and 10 under [`CartPendulumEnergy`]: the same model,
/// horizon (1.2 s), λ₀, bounds and 10 s from θ = π. At rest at exactly θ = π the
/// pendulum sits on a critical point of 1 − cos θ (∇ℓ = 0, so ρ = 0 and both actions
/// vanish): see [`ENERGY_THETA0`] for the start the example uses.
pub fn cart_pendulum_energy_swing_up(order: Order, lambda: f64) -> Result<ClosedLoop<4, 1>, Error> {
    cart_pendulum_energy_swing_up_from(order, lambda, PI)
}

/// The initial angle of the energy swing-up example (rad): 0.05 rad from hanging, since
/// exactly at θ = π the energy cost gives no direction to move in.
pub const ENERGY_THETA0: f64 = PI - 0.05;

/// [`cart_pendulum_energy_swing_up`] from θ₀.
pub fn cart_pendulum_energy_swing_up_from(
    order: Order,
    lambda: f64,
    theta0: f64,
) -> Result<ClosedLoop<4, 1>, Error> {
    NeedleController::builder(CartPendulum::default(), CartPendulumEnergy::default())
        .order(order)
        .horizon(1.2)
        .dt(DT)
        .sample_time(DT)
        .lambda(lambda)
        .bounds(SVector::from([-20.0]), SVector::from([20.0]))
        .build()?
        .run(Vector4::new(theta0, 0.0, 0.0, 0.0), INVERSION_DURATION)
}
