//! Parallel parking with the kinematic car (not in the paper): the nonholonomic model
//! under a receding-horizon needle controller.

use crate::core::{ClosedLoop, Error, NeedleController, Order, QuadraticCost};
use crate::models::KinematicCar;
use crate::nalgebra::{SMatrix, SVector, Vector3};
use crate::paper::DT;

/// Parallel parking with the kinematic car: from (0, 0.5 m, 0) to the origin, a pure
/// sideways offset, Q = P₁ = diag(1, 10, 0.1), R = 0.1·I, T = 1 s, λ₀ = 0.1 s,
/// |v| ≤ 1 m/s, |ω| ≤ 2 rad/s.
///
/// At rest hᵀρ = 0, so the first-order action is zero and the first-order controller
/// never moves. The second-order model couples the inputs through S_vω = ρᵀ(D h_v)h_ω
/// = ρ_y (the Lie bracket [h_v, h_ω] points sideways); with the y error weighted more
/// than x and θ that coupling makes the model indefinite, and its minimum over the
/// bounds box is a turning drive that moves the car sideways.
pub fn kinematic_car_parking(order: Order, duration: f64) -> Result<ClosedLoop<3, 2>, Error> {
    let cost = QuadraticCost::new(
        SMatrix::<f64, 3, 3>::from_diagonal(&Vector3::new(1.0, 10.0, 0.1)),
        SMatrix::<f64, 2, 2>::identity() * 0.1,
        SMatrix::<f64, 3, 3>::from_diagonal(&Vector3::new(1.0, 10.0, 0.1)),
        Vector3::zeros(),
    )?
    .with_angles(&[2])?;
    NeedleController::builder(KinematicCar, cost)
        .order(order)
        .horizon(1.0)
        .dt(DT)
        .sample_time(DT)
        .lambda(0.1)
        .bounds(SVector::from([-1.0, -2.0]), SVector::from([1.0, 2.0]))
        .build()?
        .run(Vector3::new(0.0, 0.5, 0.0), duration)
}
