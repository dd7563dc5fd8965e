//! Costs J = ∫ [ℓ(t, x) + ½ (u − u_ref(t))ᵀ R (u − u_ref(t))] dt + m(x(t_f)): the
//! [`Cost`] trait, written once over any scalar, and its closed-form special case
//! [`QuadraticCost`].
//!
//! Prop. 2 of the paper holds for any smooth ℓ and m: the adjoints need only ∇ℓ, ∇²ℓ,
//! ∇m and ∇²m, which num-dual supplies from the one generic definition of ℓ and m
//! (see `METHOD.md`, "General costs").

mod quadratic;

pub use quadratic::QuadraticCost;

use crate::derivatives;
use crate::error::Error;
use crate::system::Scalar;
use nalgebra::{SMatrix, SVector};
use std::f64::consts::PI;

/// A cost J = ∫ [ℓ(t, x) + ½ (u − u_ref(t))ᵀ R (u − u_ref(t))] dt + m(x(t_f)) with a
/// smooth state cost ℓ, a smooth terminal cost m, a constant control weight R and a
/// control reference u_ref.
///
/// ℓ and m are written once, generically over [`Scalar`], so that their gradients and
/// Hessians come exactly from num-dual. The provided methods below the required ones
/// are what the solvers call: each has a num-dual default, and a cost that knows a
/// closed form may override it with the *same* quantity ([`QuadraticCost`] does).
/// `#[derive(Cost)]` writes the required ones from a few attributes.
///
/// # Example
/// ```
/// use needle_core::{Cost, Scalar};
/// use nalgebra::{SMatrix, SVector};
///
/// /// ℓ = w·(1 − cos θ) + ½v², m = 0, R = 0.1: an energy-like swing-up cost.
/// struct Energy { w: f64 }
///
/// impl Cost<2, 1> for Energy {
///     fn state_cost<S: Scalar>(&self, _t: f64, x: &SVector<S, 2>) -> S {
///         (S::from(1.0) - x[0].cos()) * self.w + x[1] * x[1] * 0.5
///     }
///     fn terminal_cost<S: Scalar>(&self, _t: f64, _x: &SVector<S, 2>) -> S {
///         S::from(0.0)
///     }
///     fn control_weight(&self) -> SMatrix<f64, 1, 1> {
///         SMatrix::from_element(0.1)
///     }
/// }
///
/// let cost = Energy { w: 3.0 };
/// let x = SVector::from([0.5, 2.0]);
/// // ∇ℓ = (w sin θ, v), ∇²ℓ = diag(w cos θ, 1), by num-dual:
/// let (gradient, hessian) = cost.state_cost_gradient_hessian(0.0, &x);
/// assert!((gradient[0] - 3.0 * 0.5f64.sin()).abs() < 1e-15);
/// assert_eq!(gradient[1], 2.0);
/// assert!((hessian[(0, 0)] - 3.0 * 0.5f64.cos()).abs() < 1e-15);
/// assert_eq!((hessian[(0, 1)], hessian[(1, 1)]), (0.0, 1.0));
/// ```
pub trait Cost<const NX: usize, const NU: usize> {
    /// The state names the cost's expressions bind, in order, if it names them (a
    /// derived cost does): the solvers then refuse a model whose
    /// [`STATE_NAMES`](crate::ControlAffine::STATE_NAMES) differ.
    const STATE_NAMES: Option<[&'static str; NX]> = None;
    /// The input names of the cost, if it names them (a derived cost does), checked
    /// against the model's as [`STATE_NAMES`](Self::STATE_NAMES).
    const INPUT_NAMES: Option<[&'static str; NU]> = None;

    /// The state names this cost binds, if it names them:
    /// [`STATE_NAMES`](Self::STATE_NAMES) unless the cost names them per instance (a
    /// cost read from text at run time). The solvers check these against the model's
    /// [`state_names`](crate::ControlAffine::state_names).
    fn state_names(&self) -> Option<[&str; NX]> {
        Self::STATE_NAMES
    }

    /// The input names of the cost, if it names them, as
    /// [`state_names`](Self::state_names).
    fn input_names(&self) -> Option<[&str; NU]> {
        Self::INPUT_NAMES
    }

    /// ℓ(t, x), the state part of the running cost.
    fn state_cost<S: Scalar>(&self, t: f64, x: &SVector<S, NX>) -> S;

    /// m(x) at the end t_final of the horizon.
    fn terminal_cost<S: Scalar>(&self, t_final: f64, x: &SVector<S, NX>) -> S;

    /// R, symmetric positive definite (the solvers check it is finite, symmetric and
    /// positive semidefinite, as [`QuadraticCost::new`] does).
    fn control_weight(&self) -> SMatrix<f64, NU, NU>;

    /// u_ref(t), the control the effort is measured from (default zero): hover thrust,
    /// a feed-forward, a trim.
    fn control_reference(&self, _t: f64) -> SVector<f64, NU> {
        SVector::zeros()
    }

    /// Which state components the cost treats as angles, whose error it wraps to
    /// (−π, π] (default none; a [`QuadraticCost`]'s
    /// [`with_angles`](QuadraticCost::with_angles)). An [`Lqr`](crate::policy::Lqr)
    /// built from the cost wraps the same components.
    fn angle_states(&self) -> [bool; NX] {
        [false; NX]
    }

    /// Whether ℓ and u_ref do not depend on t (default false).
    fn is_time_invariant(&self) -> bool {
        false
    }

    /// ℓ(t, x) in `f64`: the default evaluates [`state_cost`](Self::state_cost).
    fn state_cost_at(&self, t: f64, x: &SVector<f64, NX>) -> f64 {
        self.state_cost(t, x)
    }

    /// m(x) in `f64` at t_final: the default evaluates
    /// [`terminal_cost`](Self::terminal_cost).
    fn terminal_cost_at(&self, t_final: f64, x: &SVector<f64, NX>) -> f64 {
        self.terminal_cost(t_final, x)
    }

    /// ½ (u − u_ref(t))ᵀ R (u − u_ref(t)).
    fn control_cost_at(&self, t: f64, u: &SVector<f64, NU>) -> f64 {
        let d = u - self.control_reference(t);
        0.5 * d.dot(&(self.control_weight() * d))
    }

    /// The whole running cost l(t, x, u) = ℓ(t, x) + ½‖u − u_ref(t)‖²_R.
    fn running_cost_at(&self, t: f64, x: &SVector<f64, NX>, u: &SVector<f64, NU>) -> f64 {
        self.state_cost_at(t, x) + self.control_cost_at(t, u)
    }

    /// ∇ℓ(t, x), by one forward-mode num-dual pass.
    fn state_cost_gradient(&self, t: f64, x: &SVector<f64, NX>) -> SVector<f64, NX> {
        derivatives::gradient_by_ad(|y| self.state_cost(t, y), x)
    }

    /// ∇ℓ(t, x) and ∇²ℓ(t, x), by one second-order num-dual pass (the Hessian made
    /// exactly symmetric).
    fn state_cost_gradient_hessian(
        &self,
        t: f64,
        x: &SVector<f64, NX>,
    ) -> (SVector<f64, NX>, SMatrix<f64, NX, NX>) {
        derivatives::gradient_hessian_by_ad(|y| self.state_cost(t, y), x)
    }

    /// ∇²ℓ if it is the same matrix at every (t, x), as for a quadratic ℓ: the adjoint
    /// pass then reads it in place and asks only for [`state_cost_gradient`] at each
    /// point, instead of copying a Hessian out of
    /// [`state_cost_gradient_hessian`](Self::state_cost_gradient_hessian) at every node
    /// and midpoint. It must equal the Hessian that method returns, bit for bit, and
    /// that method's gradient must equal [`state_cost_gradient`]'s. The default is
    /// `None` (the Hessian is asked for at every point).
    ///
    /// [`state_cost_gradient`]: Self::state_cost_gradient
    fn constant_state_cost_hessian(&self) -> Option<&SMatrix<f64, NX, NX>> {
        None
    }

    /// ∇m(x) at t_final, by one forward-mode num-dual pass.
    fn terminal_cost_gradient(&self, t_final: f64, x: &SVector<f64, NX>) -> SVector<f64, NX> {
        derivatives::gradient_by_ad(|y| self.terminal_cost(t_final, y), x)
    }

    /// ∇m(x) and ∇²m(x) at t_final, by one second-order num-dual pass (the Hessian
    /// made exactly symmetric).
    fn terminal_cost_gradient_hessian(
        &self,
        t_final: f64,
        x: &SVector<f64, NX>,
    ) -> (SVector<f64, NX>, SMatrix<f64, NX, NX>) {
        derivatives::gradient_hessian_by_ad(|y| self.terminal_cost(t_final, y), x)
    }

    /// du_ref/dt at t, which the mode insertion Hessian needs where u_ref varies
    /// (MIH gains −u̇_refᵀR(u − v)). The default is zero for a time-invariant cost and
    /// a central difference of [`control_reference`](Self::control_reference) (step
    /// 10⁻⁶·max(1, |t|)) otherwise; a cost whose reference has a known derivative
    /// should return it.
    fn control_reference_rate(&self, t: f64) -> SVector<f64, NU> {
        if self.is_time_invariant() {
            return SVector::zeros();
        }
        let h = 1e-6 * t.abs().max(1.0);
        (self.control_reference(t + h) - self.control_reference(t - h)) / (2.0 * h)
    }

    /// Whether every running-cost term is nonnegative in floating point (default
    /// false): then a line-search candidate whose running cost so far rules it out is
    /// abandoned early, with the same outcome as simulating it to the end.
    fn has_nonnegative_terms(&self) -> bool {
        false
    }

    /// Whether the Hessians returned above are exactly symmetric, bit for bit (true for
    /// the num-dual defaults): the Ω equation then keeps Ω exactly symmetric without
    /// symmetrizing it at every step.
    fn has_symmetric_hessians(&self) -> bool {
        true
    }
}

/// Wraps an angle to (−π, π].
#[inline]
pub fn wrap_angle(a: f64) -> f64 {
    if a > -PI && a <= PI {
        return a;
    }
    let w = a - 2.0 * PI * ((a + PI) / (2.0 * PI)).floor();
    // `w` is in [−π, π); move −π to π.
    if w <= -PI { w + 2.0 * PI } else { w }
}

/// [`wrap_angle`] over any scalar, for angle errors inside a [`Cost`]: the value is
/// wrapped to (−π, π] (for `f64` bit for bit as `wrap_angle`), every derivative is
/// that of the angle itself (the wrap subtracts a constant multiple of 2π).
///
/// # Example
/// ```
/// use needle_core::cost::{wrap, wrap_angle};
/// use num_dual::{Dual64, DualNum};
/// let a = 7.0;
/// assert_eq!(wrap(a), wrap_angle(a));
/// let d = wrap(Dual64::new(7.0, 1.0));
/// assert_eq!((d.re, d.eps), (wrap_angle(7.0), 1.0));
/// ```
#[inline]
pub fn wrap<S: Scalar>(a: S) -> S {
    let re = a.re();
    if re > -PI && re <= PI {
        return a;
    }
    let w = a - 2.0 * PI * ((re + PI) / (2.0 * PI)).floor();
    if w.re() <= -PI { w + 2.0 * PI } else { w }
}

/// Checks that a weight is finite, symmetric (to 10⁻¹² relative) and positive
/// semidefinite, as [`QuadraticCost::new`] and the solvers require of Q, R and P₁.
pub(crate) fn validate_weight<const N: usize>(
    which: &'static str,
    w: &SMatrix<f64, N, N>,
) -> Result<(), Error> {
    if w.iter().any(|v| !v.is_finite()) {
        return Err(Error::InvalidWeight {
            which,
            reason: "has a non-finite entry".into(),
        });
    }
    let scale = w.abs().max();
    if scale == 0.0 {
        return Ok(());
    }
    // Checked on W / max|Wᵢⱼ| so that no entry can overflow in the decomposition.
    let w = w / scale;
    let asym = (w - w.transpose()).abs().max();
    if asym > 1e-12 {
        return Err(Error::InvalidWeight {
            which,
            reason: format!("is not symmetric (largest |W − Wᵀ| entry {asym:e})"),
        });
    }
    let min_eig = crate::mode_insertion::min_symmetric_eigenvalue(&((w + w.transpose()) * 0.5));
    if min_eig.is_nan() || min_eig < -1e-12 {
        return Err(Error::InvalidWeight {
            which,
            reason: format!(
                "is not positive semidefinite (eigenvalue {:e})",
                min_eig * scale
            ),
        });
    }
    Ok(())
}

/// What a solver checks of a cost before it uses it with a model: R valid
/// ([`validate_weight`]) and, where the cost names its states and inputs, the same
/// names as the model's.
pub(crate) fn check_cost_for_model<M, C, const NX: usize, const NU: usize>(
    model: &M,
    cost: &C,
) -> Result<(), Error>
where
    M: crate::system::ControlAffine<NX, NU> + ?Sized,
    C: Cost<NX, NU> + ?Sized,
{
    validate_weight("R", &cost.control_weight())?;
    let mismatch = |what: &'static str, model: &[&str], cost: &[&str]| Error::NamesMismatch {
        what,
        model: model.join(", "),
        cost: cost.join(", "),
    };
    if let Some(names) = cost.state_names()
        && names != model.state_names()
    {
        return Err(mismatch("state", &model.state_names(), &names));
    }
    if let Some(names) = cost.input_names()
        && names != model.input_names()
    {
        return Err(mismatch("input", &model.input_names(), &names));
    }
    Ok(())
}
