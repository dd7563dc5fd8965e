//! A model at one point as the mode insertion formulas use it: g, h and the products
//! ρᵀDₓF, so that a point storing only the structurally nonzero Jacobian entries
//! ([`layout`](crate::layout)) and a dense one ([`PointDerivatives`]) give the same
//! numbers to the insertion terms ([`mode_insertion`](crate::mode_insertion)).

use crate::derivatives::PointDerivatives;
use nalgebra::{SMatrix, SVector};

/// A model's g, h and first derivatives at one point, as the mode insertion formulas
/// use them: through the products ρᵀDₓF only, so that a point that stores just the
/// structurally nonzero Jacobian entries computes the same numbers as a dense one.
pub(crate) trait PointJacobians<const NX: usize, const NU: usize> {
    /// g(x).
    fn drift(&self) -> &SVector<f64, NX>;
    /// h(x).
    fn fields(&self) -> &SMatrix<f64, NX, NU>;
    /// ρᵀDₓF for F₀ = g, F₁₊ᵢ = hᵢ: for every column c, Σ_r ρ_r·∂F^r/∂x_c over the
    /// nonzero entries, in row order.
    fn rho_times(&self, f: usize, rho: &SVector<f64, NX>) -> SVector<f64, NX>;

    /// f(x, v) = g + h·v.
    fn dynamics(&self, v: &SVector<f64, NU>) -> SVector<f64, NX> {
        self.drift() + self.fields() * v
    }
}

impl<T: PointJacobians<NX, NU>, const NX: usize, const NU: usize> PointJacobians<NX, NU> for &T {
    fn drift(&self) -> &SVector<f64, NX> {
        (**self).drift()
    }
    fn fields(&self) -> &SMatrix<f64, NX, NU> {
        (**self).fields()
    }
    fn rho_times(&self, f: usize, rho: &SVector<f64, NX>) -> SVector<f64, NX> {
        (**self).rho_times(f, rho)
    }
    fn dynamics(&self, v: &SVector<f64, NU>) -> SVector<f64, NX> {
        (**self).dynamics(v)
    }
}

impl<const NX: usize, const NU: usize> PointJacobians<NX, NU> for PointDerivatives<NX, NU> {
    fn drift(&self) -> &SVector<f64, NX> {
        &self.drift
    }
    fn fields(&self) -> &SMatrix<f64, NX, NU> {
        &self.fields
    }
    fn rho_times(&self, f: usize, rho: &SVector<f64, NX>) -> SVector<f64, NX> {
        let jacobian = if f == 0 {
            &self.drift_jacobian
        } else {
            &self.field_jacobians[f - 1]
        };
        SVector::from_fn(|c, _| {
            let mut sum = 0.0;
            for r in 0..NX {
                let entry = jacobian[(r, c)];
                if entry != 0.0 {
                    sum += entry * rho[r];
                }
            }
            sum
        })
    }
}
