//! A model at one point as the mode insertion formulas use it: g, h and the products
//! ρᵀDₓF, so that a point storing only the structurally nonzero Jacobian entries
//! ([`layout`](crate::layout)) and a dense one ([`PointDerivatives`]) give the same
//! numbers to the insertion terms ([`mode_insertion`](crate::mode_insertion)).

use nalgebra::{SMatrix, SVector};

/// Everything the adjoint and action computations need of a model at one state x:
/// g, h, Dₓg and every Dₓhᵢ, obtained in a single forward-mode pass.
///
/// Quantities that depend on the default control v (f₁ = g + h·v, its Jacobian, the
/// bracket [f₁, hⱼ]) are assembled from these by the methods below without
/// re-evaluating the model.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PointDerivatives<const NX: usize, const NU: usize> {
    /// The drift g(x).
    pub drift: SVector<f64, NX>,
    /// The input fields h(x), one column per input.
    pub fields: SMatrix<f64, NX, NU>,
    /// Dₓg(x).
    pub drift_jacobian: SMatrix<f64, NX, NX>,
    /// Dₓhᵢ(x) for every input i.
    pub field_jacobians: [SMatrix<f64, NX, NX>; NU],
}

impl<const NX: usize, const NU: usize> PointDerivatives<NX, NU> {
    /// f(x, v) = g + h·v.
    pub fn dynamics(&self, v: &SVector<f64, NU>) -> SVector<f64, NX> {
        self.drift + self.fields * v
    }

    /// Dₓf(x, v) = Dₓg + Σᵢ vᵢ·Dₓhᵢ.
    pub fn dynamics_jacobian(&self, v: &SVector<f64, NU>) -> SMatrix<f64, NX, NX> {
        let mut a = self.drift_jacobian;
        // In place, entry by entry: the same a + (Dₓhᵢ)·vᵢ as the matrix expression,
        // without its temporary matrix and copies.
        for (vi, dhi) in v.iter().zip(&self.field_jacobians) {
            for (entry, d) in a.as_mut_slice().iter_mut().zip(dhi.as_slice()) {
                *entry += d * vi;
            }
        }
        a
    }

    /// hᵢ, the field of input `i`.
    pub fn field(&self, i: usize) -> SVector<f64, NX> {
        self.fields.column(i).into_owned()
    }

    /// [g, hᵢ] = (Dₓhᵢ)·g − (Dₓg)·hᵢ.
    pub fn lie_bracket_drift(&self, i: usize) -> SVector<f64, NX> {
        let hi = self.field(i);
        self.field_jacobians[i] * self.drift - self.drift_jacobian * hi
    }

    /// [hᵢ, hⱼ] = (Dₓhⱼ)·hᵢ − (Dₓhᵢ)·hⱼ.
    pub fn lie_bracket_fields(&self, i: usize, j: usize) -> SVector<f64, NX> {
        self.field_jacobians[j] * self.field(i) - self.field_jacobians[i] * self.field(j)
    }

    /// [f₁, hⱼ] = [g, hⱼ] + Σᵢ vᵢ·[hᵢ, hⱼ] for f₁ = g + h·v.
    pub fn lie_bracket_dynamics(&self, v: &SVector<f64, NU>, j: usize) -> SVector<f64, NX> {
        let mut b = self.lie_bracket_drift(j);
        // [hⱼ, hⱼ] = 0: only the other fields contribute.
        for (i, vi) in v.iter().enumerate() {
            if *vi != 0.0 && i != j {
                b += self.lie_bracket_fields(i, j) * *vi;
            }
        }
        b
    }
}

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
