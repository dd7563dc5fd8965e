//! The weight-free part of a policy's curvature Σⱼ wⱼ·D²ₓμⱼ at one point.

use nalgebra::{SMatrix, SVector};

/// What Σⱼ wⱼ·D²ₓμⱼ(t, x) of a [`DefaultPolicy`](super::DefaultPolicy) is made of at one
/// point (t, x), apart from the weights w ([`DefaultPolicy::curvature`](super::DefaultPolicy::curvature)).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum PolicyCurvature<const NX: usize, const NU: usize> {
    /// D²ₓμ = 0 at the point: nothing to weigh.
    Zero,
    /// No form: each weighing calls
    /// [`DefaultPolicy::weighted_hessian`](super::DefaultPolicy::weighted_hessian).
    Evaluate,
    /// Σⱼ wⱼ·D²ₓμⱼ = −[(wᵀb)·A + (Cᵀw)dᵀ + d(Cᵀw)ᵀ]: the form of a gain behind a
    /// smooth gate, μ = u₀ − γ(x)·C·e(x) with e affine in x (A = ∇²γ, b = C·e,
    /// d = ∇γ), as [`GatedLqr`](super::GatedLqr) has.
    GatedGain {
        /// ∇²γ.
        a: SMatrix<f64, NX, NX>,
        /// C·e.
        b: SVector<f64, NU>,
        /// The gain C.
        c: SMatrix<f64, NU, NX>,
        /// ∇γ.
        d: SVector<f64, NX>,
    },
}

impl<const NX: usize, const NU: usize> PolicyCurvature<NX, NU> {
    /// Σⱼ wⱼ·D²ₓμⱼ from the form with the weights w; `None` for
    /// [`Evaluate`](Self::Evaluate) (the policy must be asked).
    ///
    /// # Example
    /// ```
    /// use needle_core::policy::PolicyCurvature;
    /// use nalgebra::{SMatrix, SVector};
    ///
    /// let zero = PolicyCurvature::<2, 1>::Zero;
    /// assert_eq!(zero.weighted(&SVector::from([3.0])), Some(SMatrix::zeros()));
    /// let form = PolicyCurvature::<2, 1>::GatedGain {
    ///     a: SMatrix::identity(),
    ///     b: SVector::from([2.0]),
    ///     c: SMatrix::from_row_slice(&[1.0, 0.0]),
    ///     d: SVector::from([0.0, 1.0]),
    /// };
    /// // −[(3·2)·I + (3, 0)ᵀ(0, 1) + (0, 1)ᵀ(3, 0)]
    /// let h = form.weighted(&SVector::from([3.0])).unwrap();
    /// assert_eq!(h, SMatrix::<f64, 2, 2>::from_row_slice(&[-6.0, -3.0, -3.0, -6.0]));
    /// assert_eq!(PolicyCurvature::<2, 1>::Evaluate.weighted(&SVector::from([1.0])), None);
    /// ```
    #[inline(always)]
    pub fn weighted(&self, weights: &SVector<f64, NU>) -> Option<SMatrix<f64, NX, NX>> {
        match self {
            PolicyCurvature::Zero => Some(SMatrix::zeros()),
            PolicyCurvature::Evaluate => None,
            PolicyCurvature::GatedGain { a, b, c, d } => {
                let c_t_w = c.tr_mul(weights);
                Some(-(a * weights.dot(b) + c_t_w * d.transpose() + d * c_t_w.transpose()))
            }
        }
    }
}
