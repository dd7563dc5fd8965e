//! Small hand-written models for the unit tests of this crate.

use crate::system::{ControlAffine, Scalar};
use nalgebra::{SMatrix, SVector};

/// A damped pendulum θ̈ = −sin θ − 0.1 θ̇ + u, written by hand.
#[derive(Clone, Debug)]
pub(crate) struct Pendulum;

impl ControlAffine<2, 1> for Pendulum {
    const STATE_NAMES: [&'static str; 2] = ["theta", "omega"];
    const INPUT_NAMES: [&'static str; 1] = ["u"];
    fn drift<S: Scalar>(&self, x: &SVector<S, 2>) -> SVector<S, 2> {
        SVector::from([x[1], -x[0].sin() - x[1] * 0.1])
    }
    fn fields<S: Scalar>(&self, _x: &SVector<S, 2>) -> SMatrix<S, 2, 1> {
        SMatrix::from_column_slice(&[S::from(0.0), S::from(1.0)])
    }
}

/// The swing-up of [`Pendulum`] to θ = π: Q = diag(10, 1), R = 0.1, P₁ = I.
pub(crate) fn pendulum_swing_up_cost() -> crate::cost::QuadraticCost<2, 1> {
    crate::cost::QuadraticCost::new(
        nalgebra::Matrix2::new(10.0, 0.0, 0.0, 1.0),
        SMatrix::from_element(0.1),
        nalgebra::Matrix2::identity(),
        SVector::from([std::f64::consts::PI, 0.0]),
    )
    .expect("valid weights")
}
