//! Default policies: the feedback law u₁ = μ(t, x) that needle actions are inserted
//! into.
//!
//! The paper's default control is open loop: the stored actions, zero elsewhere
//! ([`OpenLoop`], what a controller uses unless told otherwise). Nothing in the
//! derivation of the mode insertion gradient and Hessian needs that: f₁ may be the
//! closed loop g + h·μ(t, x) of any feedback law, with stored actions overriding it
//! inside their windows. Near an unstable equilibrium that is what holds the goal: with
//! an [`Lqr`] at the goal and its Riccati solution as the terminal weight, no action
//! beats the policy near the goal (MIG = ½‖u − μ‖²_R ≥ 0 on the linearization), while
//! far from it actions swing the system up.
//!
//! The nominal rollout then simulates the closed loop — in each cell the stored share
//! of an action plus the rest of μ(t, x) clamped to the input box — and the adjoints
//! integrate along it with the policy's terms: h·Dₓμ in Dₓf₁, the policy's own control
//! cost ½‖μ − u_ref‖²_R in the running cost, and the cross terms of Dₓh and Dₓμ in
//! Σᵢ ρᵢ·D²ₓf₁ⁱ. The MIH gains σᵀ(Dₓμ·(f₁ − 2f₂) − ∂ₜμ) with σ = hᵀρ + R(μ − u_ref).
//!
//! # Example
//! ```
//! use needle_core::policy::{DefaultPolicy, Lqr};
//! use needle_core::{ControlAffine, QuadraticCost, Scalar};
//! use nalgebra::{Matrix2, SMatrix, SVector, Vector2};
//!
//! /// The double integrator ẍ = u.
//! struct DoubleIntegrator;
//! impl ControlAffine<2, 1> for DoubleIntegrator {
//!     const STATE_NAMES: [&'static str; 2] = ["x", "v"];
//!     const INPUT_NAMES: [&'static str; 1] = ["u"];
//!     fn drift<S: Scalar>(&self, x: &SVector<S, 2>) -> SVector<S, 2> {
//!         SVector::from([x[1], S::from(0.0)])
//!     }
//!     fn fields<S: Scalar>(&self, _x: &SVector<S, 2>) -> SMatrix<S, 2, 1> {
//!         SMatrix::from_column_slice(&[S::from(0.0), S::from(1.0)])
//!     }
//! }
//! let cost = QuadraticCost::new(
//!     Matrix2::identity(),
//!     SMatrix::<f64, 1, 1>::new(1.0),
//!     Matrix2::zeros(),
//!     Vector2::zeros(),
//! )?;
//! let lqr = Lqr::at_equilibrium(&DoubleIntegrator, &cost, Vector2::zeros(), SVector::zeros())?;
//! // The hand-solved Riccati solution: P = [[√3, 1], [1, √3]], K = [1, √3].
//! assert!((lqr.cost_to_go()[(0, 0)] - 3f64.sqrt()).abs() < 1e-9);
//! assert!((lqr.gain()[(0, 1)] - 3f64.sqrt()).abs() < 1e-9);
//! let u = lqr.control(0.0, &Vector2::new(1.0f64, 0.0));
//! assert!((u[0] + 1.0).abs() < 1e-9); // μ = −K x
//! # Ok::<(), needle_core::Error>(())
//! ```

mod curvature;
mod gated;
mod lqr;
mod riccati;
mod sampled;

pub use curvature::PolicyCurvature;
pub use gated::{Catch, GatedLqr};
pub use lqr::{EQUILIBRIUM_TOLERANCE, Lqr};
pub use riccati::solve_continuous_riccati;
pub use sampled::{solve_discrete_riccati, zero_order_hold};

use crate::system::Scalar;
use nalgebra::{SMatrix, SVector};

/// The default control u₁ = μ(t, x) that needle actions are inserted into; stored
/// actions override it inside their windows. Written once over the scalar, so that
/// num-dual gives Dₓμ and D²ₓμ exactly.
///
/// The controller clamps μ to its input box; on a clamped component Dₓμ is taken as
/// zero (exact almost everywhere).
///
/// # Example
/// A PD law on a pendulum's angle:
/// ```
/// use needle_core::policy::DefaultPolicy;
/// use needle_core::Scalar;
/// use nalgebra::SVector;
///
/// struct Pd { kp: f64, kd: f64 }
/// impl DefaultPolicy<2, 1> for Pd {
///     fn control<S: Scalar>(&self, _t: f64, x: &SVector<S, 2>) -> SVector<S, 1> {
///         SVector::from([x[0] * (-self.kp) - x[1] * self.kd])
///     }
///     fn is_time_invariant(&self) -> bool { true }
/// }
/// let u = Pd { kp: 2.0, kd: 0.5 }.control(0.0, &SVector::from([1.0, 2.0]));
/// assert_eq!(u[0], -3.0); // −2·1 − 0.5·2
/// ```
pub trait DefaultPolicy<const NX: usize, const NU: usize> {
    /// μ(t, x).
    fn control<S: Scalar>(&self, t: f64, x: &SVector<S, NX>) -> SVector<S, NU>;

    /// Whether μ does not depend on t (default false). A time-invariant policy has
    /// ∂ₜμ = 0, and a controller with one reuses its predicted trajectory from one step
    /// to the next.
    fn is_time_invariant(&self) -> bool {
        false
    }

    /// Whether μ is affine in x, so that D²ₓμ = 0 and the adjoint pass asks for no
    /// Hessian of it (default false). Piecewise affine laws (an angle wrapped) count:
    /// their Hessian is zero almost everywhere.
    fn is_affine(&self) -> bool {
        false
    }

    /// ∂μ/∂t at (t, x), which the mode insertion Hessian needs for a time-varying
    /// policy: zero for a time-invariant one, else a central difference of
    /// [`control`](Self::control) with step 10⁻⁶·max(1, |t|). A policy with a known
    /// derivative should return it.
    fn control_rate(&self, t: f64, x: &SVector<f64, NX>) -> SVector<f64, NU> {
        if self.is_time_invariant() {
            return SVector::zeros();
        }
        let h = 1e-6 * t.abs().max(1.0);
        (self.control(t + h, x) - self.control(t - h, x)) / (2.0 * h)
    }

    /// μ(t, x) and Dₓμ(t, x), by one forward-mode num-dual pass. Override it only with
    /// a closed form of the same numbers ([`Lqr`] does).
    fn control_and_jacobian(
        &self,
        t: f64,
        x: &SVector<f64, NX>,
    ) -> (SVector<f64, NU>, SMatrix<f64, NU, NX>) {
        crate::derivatives::policy_jacobian_by_ad(|y| self.control(t, y), x)
    }

    /// Σⱼ wⱼ·D²ₓμⱼ(t, x), by one second-order num-dual pass (zero for an
    /// [affine](Self::is_affine) policy).
    fn weighted_hessian(
        &self,
        t: f64,
        x: &SVector<f64, NX>,
        weights: &SVector<f64, NU>,
    ) -> SMatrix<f64, NX, NX> {
        if self.is_affine() {
            return SMatrix::zeros();
        }
        crate::derivatives::policy_weighted_hessian_by_ad(|y| self.control(t, y), x, weights)
    }

    /// What [`weighted_hessian`](Self::weighted_hessian) at (t, x) is made of apart from
    /// the weights: the adjoint pass weighs each point of its grid at two RK4 stages
    /// and keeps this in between. The default: [`PolicyCurvature::Zero`] for an
    /// [affine](Self::is_affine) policy, else [`PolicyCurvature::Evaluate`] (each
    /// weighing calls `weighted_hessian`). A policy that returns a form must give
    /// through it the numbers `weighted_hessian` gives.
    fn curvature(&self, _t: f64, _x: &SVector<f64, NX>) -> PolicyCurvature<NX, NU> {
        if self.is_affine() {
            PolicyCurvature::Zero
        } else {
            PolicyCurvature::Evaluate
        }
    }

    /// Called by the controller at the start of every control step with the step's
    /// time and state, before anything of the horizon is simulated: a policy with a
    /// discrete mode (a [latched catch](GatedLqr::with_catch)) switches it here, so
    /// that every prediction of the step sees one smooth law. Returns whether the law
    /// changed; the controller then simulates the horizon afresh instead of reusing its
    /// previous prediction, and under [`Acceptance::Contractive`](crate::Acceptance)
    /// tests the step as under `Decrease` (the previous prediction was of another
    /// law). The default: a law without modes, which never changes.
    fn observe(&mut self, _t: f64, _x: &SVector<f64, NX>) -> bool {
        false
    }

    /// Returns the policy to the mode it was built in (the controller's
    /// [`reset`](crate::NeedleController::reset) calls it). The default: nothing.
    fn reset_mode(&mut self) {}

    /// Whether this is a feedback law the rollout must simulate (every policy but
    /// [`OpenLoop`]). A controller without one runs the paper's open-loop default.
    #[doc(hidden)]
    const IS_FEEDBACK: bool = true;

    /// Whether this value is a feedback law: [`IS_FEEDBACK`](Self::IS_FEEDBACK) unless a
    /// policy chosen at run time (one type for "none" and "some law") says per value.
    /// The controller branches on it; for [`OpenLoop`] it is the constant `false`, so
    /// the open-loop code is what runs.
    #[doc(hidden)]
    fn is_feedback(&self) -> bool {
        Self::IS_FEEDBACK
    }
}

/// The paper's open-loop default: the stored actions, zero where none is stored. What
/// a controller uses without [`default_policy`](crate::NeedleControllerBuilder::default_policy).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct OpenLoop;

impl<const NX: usize, const NU: usize> DefaultPolicy<NX, NU> for OpenLoop {
    fn control<S: Scalar>(&self, _t: f64, _x: &SVector<S, NX>) -> SVector<S, NU> {
        SVector::from_element(S::from(0.0))
    }
    fn is_time_invariant(&self) -> bool {
        true
    }
    fn is_affine(&self) -> bool {
        true
    }
    const IS_FEEDBACK: bool = false;
}
