//! Quadratic cost l(x, u) = ½‖x − x_d(t)‖²_Q + ½‖u − u_ref‖²_R,
//! m(x) = ½‖x − x_d(t_f)‖²_P₁, with closed-form derivatives.

use super::{Cost, validate_weight, wrap, wrap_angle};
use crate::error::Error;
use crate::system::Scalar;
use nalgebra::{SMatrix, SVector};
use std::f64::consts::PI;
use std::fmt;
use std::sync::Arc;

type ReferenceFn<const NX: usize> = Arc<dyn Fn(f64) -> SVector<f64, NX> + Send + Sync>;

/// A quadratic tracking cost with symmetric positive-semidefinite weights.
///
/// State components can be marked as angles: their error is wrapped to (−π, π], so a
/// pendulum at θ = 2π is upright and a robot's heading does not wind up.
///
/// # Example
/// ```
/// use needle_core::QuadraticCost;
/// use nalgebra::{SMatrix, Vector2};
/// let cost = QuadraticCost::new(
///     SMatrix::<f64, 2, 2>::identity(),
///     SMatrix::<f64, 1, 1>::new(0.1),
///     SMatrix::<f64, 2, 2>::zeros(),
///     Vector2::zeros(),
/// )?
/// .with_angles(&[0])?;
/// // The error of θ = 2π − 0.1 is −0.1, not 2π − 0.1.
/// let e = cost.state_error(0.0, &Vector2::new(2.0 * std::f64::consts::PI - 0.1, 0.0));
/// assert!((e[0] + 0.1).abs() < 1e-12);
/// # Ok::<(), needle_core::Error>(())
/// ```
#[derive(Clone)]
pub struct QuadraticCost<const NX: usize, const NU: usize> {
    q: SMatrix<f64, NX, NX>,
    r: SMatrix<f64, NU, NU>,
    p1: SMatrix<f64, NX, NX>,
    x_desired: SVector<f64, NX>,
    reference: Option<ReferenceFn<NX>>,
    /// u_ref, the control the effort is measured from (zero unless set).
    control_reference: SVector<f64, NU>,
    angles: [bool; NX],
    /// Q's diagonal when Q is diagonal: Q·e is then an elementwise product (the same
    /// values, a quarter of the work for four states).
    q_diagonal: Option<SVector<f64, NX>>,
    nonnegative_terms: bool,
    symmetric_state_weights: bool,
}

impl<const NX: usize, const NU: usize> fmt::Debug for QuadraticCost<NX, NU> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("QuadraticCost")
            .field("q", &self.q)
            .field("r", &self.r)
            .field("p1", &self.p1)
            .field("x_desired", &self.x_desired)
            .field("time_varying_reference", &self.reference.is_some())
            .field("control_reference", &self.control_reference)
            .field("angles", &self.angles)
            .finish_non_exhaustive()
    }
}

impl<const NX: usize, const NU: usize> QuadraticCost<NX, NU> {
    /// A cost with constant reference `x_desired`.
    ///
    /// # Errors
    /// [`Error::InvalidWeight`] if Q, R or P₁ is non-finite, not symmetric (to 1e-12
    /// relative) or not positive semidefinite; [`Error::NonFinite`] for a non-finite
    /// `x_desired`. R may be singular; where that makes the second-order model
    /// non-convex, [`ModeInsertion::second_order_action`](crate::ModeInsertion::second_order_action)
    /// says so.
    pub fn new(
        q: SMatrix<f64, NX, NX>,
        r: SMatrix<f64, NU, NU>,
        p1: SMatrix<f64, NX, NX>,
        x_desired: SVector<f64, NX>,
    ) -> Result<Self, Error> {
        validate_weight("Q", &q)?;
        validate_weight("R", &r)?;
        validate_weight("P1", &p1)?;
        if x_desired.iter().any(|v| !v.is_finite()) {
            return Err(Error::NonFinite { what: "x_desired" });
        }
        let off_diagonal_zero = (0..NX).all(|i| (0..NX).all(|j| i == j || q[(i, j)] == 0.0));
        let nonnegative_diagonal = |w: &[f64], n: usize| {
            (0..n).all(|i| {
                (0..n).all(|j| {
                    if i == j {
                        w[i * n + j] >= 0.0
                    } else {
                        w[i * n + j] == 0.0
                    }
                })
            })
        };
        let nonnegative_terms =
            nonnegative_diagonal(q.as_slice(), NX) && nonnegative_diagonal(r.as_slice(), NU);
        Ok(QuadraticCost {
            q,
            r,
            p1,
            x_desired,
            reference: None,
            control_reference: SVector::zeros(),
            angles: [false; NX],
            q_diagonal: off_diagonal_zero.then(|| q.diagonal()),
            nonnegative_terms,
            symmetric_state_weights: q == q.transpose() && p1 == p1.transpose(),
        })
    }

    /// Marks state components as angles, whose error is wrapped to (−π, π].
    ///
    /// # Errors
    /// [`Error::InvalidArgument`] for an index ≥ NX.
    pub fn with_angles(mut self, indices: &[usize]) -> Result<Self, Error> {
        for &i in indices {
            if i >= NX {
                return Err(Error::InvalidArgument {
                    what: "angle index",
                    reason: format!("{i} is not a state index (the model has {NX} states)"),
                });
            }
            self.angles[i] = true;
        }
        Ok(self)
    }

    /// Replaces the constant reference by a time-varying one, x_d(t) (t in seconds from
    /// the start of the run). The MIG and MIH stay exact for it.
    pub fn with_reference(
        mut self,
        reference: impl Fn(f64) -> SVector<f64, NX> + Send + Sync + 'static,
    ) -> Self {
        self.reference = Some(Arc::new(reference));
        self
    }

    /// Measures the control effort from a constant u_ref instead of zero:
    /// ½‖u − u_ref‖²_R (a hover thrust, a trim). Q, P₁ and the state reference are
    /// unchanged.
    ///
    /// # Errors
    /// [`Error::NonFinite`] for a non-finite `u_ref`.
    pub fn with_control_reference(mut self, u_ref: SVector<f64, NU>) -> Result<Self, Error> {
        if u_ref.iter().any(|v| !v.is_finite()) {
            return Err(Error::NonFinite {
                what: "control reference",
            });
        }
        self.control_reference = u_ref;
        Ok(self)
    }

    /// The same cost with terminal weight `p1` in place of P₁ (say, an LQR's cost-to-go
    /// [`Lqr::cost_to_go`](crate::policy::Lqr::cost_to_go), so that the horizon sees the
    /// infinite-horizon cost past its end); everything else kept.
    ///
    /// # Errors
    /// [`Error::InvalidWeight`] if `p1` is non-finite, not symmetric (to 1e-12
    /// relative) or not positive semidefinite.
    pub fn with_terminal_weight(mut self, p1: SMatrix<f64, NX, NX>) -> Result<Self, Error> {
        validate_weight("P1", &p1)?;
        self.symmetric_state_weights = self.q == self.q.transpose() && p1 == p1.transpose();
        self.p1 = p1;
        Ok(self)
    }

    /// Q.
    pub fn q(&self) -> &SMatrix<f64, NX, NX> {
        &self.q
    }
    /// R.
    pub fn r(&self) -> &SMatrix<f64, NU, NU> {
        &self.r
    }
    /// P₁.
    pub fn p1(&self) -> &SMatrix<f64, NX, NX> {
        &self.p1
    }
    /// Which states are angles.
    pub fn angles(&self) -> &[bool; NX] {
        &self.angles
    }

    /// Whether the cost is the same at every time: no time-varying reference was set
    /// ([`with_reference`](Self::with_reference)), so l and m depend on x and u only.
    pub fn is_time_invariant(&self) -> bool {
        self.reference.is_none()
    }

    /// The reference x_d(t).
    pub fn reference(&self, t: f64) -> SVector<f64, NX> {
        match &self.reference {
            Some(f) => f(t),
            None => self.x_desired,
        }
    }

    /// x − x_d(t), with angle components wrapped to (−π, π].
    #[inline(always)]
    pub fn state_error(&self, t: f64, x: &SVector<f64, NX>) -> SVector<f64, NX> {
        let mut e = x - self.reference(t);
        // For a larger state, one branch-free pass finds whether any angle error lies
        // outside (−π, π], where `wrap_angle` would change it, and only then are they
        // wrapped one by one (for a small one the direct loop costs less).
        let outside = NX <= crate::layout::SMALL_MODEL_STATES
            || e.as_slice()
                .iter()
                .zip(&self.angles)
                .fold(false, |outside, (ek, &is_angle)| {
                    outside | (is_angle & !((*ek > -PI) & (*ek <= PI)))
                });
        if outside {
            for (ek, is_angle) in e.as_mut_slice().iter_mut().zip(&self.angles) {
                if *is_angle {
                    *ek = wrap_angle(*ek);
                }
            }
        }
        e
    }

    /// l(x, u) at time t.
    #[inline(always)]
    pub fn running(&self, t: f64, x: &SVector<f64, NX>, u: &SVector<f64, NU>) -> f64 {
        let e = self.state_error(t, x);
        let d = u - self.control_reference;
        0.5 * (e.dot(&self.q_times(&e)) + d.dot(&(self.r * d)))
    }

    /// The state part of the running cost, ½‖x − x_d‖²_Q.
    #[inline(always)]
    pub fn running_state(&self, t: f64, x: &SVector<f64, NX>) -> f64 {
        let e = self.state_error(t, x);
        0.5 * e.dot(&self.q_times(&e))
    }

    /// Q·e, elementwise where Q is diagonal.
    #[inline]
    fn q_times(&self, e: &SVector<f64, NX>) -> SVector<f64, NX> {
        match &self.q_diagonal {
            Some(d) => d.component_mul(e),
            None => self.q * e,
        }
    }

    /// Whether Q and R are diagonal with nonnegative entries, so that every running
    /// cost term ½‖x − x_d‖²_Q and ½‖u‖²_R is nonnegative also in floating point
    /// (a sum of products dᵢ·eᵢ², each ≥ 0), not only in exact arithmetic. The line
    /// search then stops simulating a candidate as soon as its running cost so far
    /// rules it out, with the same outcome as simulating it to the end.
    pub fn has_nonnegative_terms(&self) -> bool {
        self.nonnegative_terms
    }

    /// Whether Q and P₁ equal their transposes exactly, not only to the 10⁻¹² that
    /// [`new`](Self::new) accepts: then the Ω equation keeps Ω exactly symmetric and
    /// the adjoint pass needs no symmetrization.
    fn has_exactly_symmetric_state_weights(&self) -> bool {
        self.symmetric_state_weights
    }

    /// ½‖u − u_ref‖²_R (u_ref is zero unless
    /// [`with_control_reference`](Self::with_control_reference) set it).
    pub fn control_energy(&self, u: &SVector<f64, NU>) -> f64 {
        let d = u - self.control_reference;
        0.5 * d.dot(&(self.r * d))
    }

    /// (Dₓl)ᵀ = Q·(x − x_d(t)).
    pub fn running_gradient(&self, t: f64, x: &SVector<f64, NX>) -> SVector<f64, NX> {
        self.q_times(&self.state_error(t, x))
    }

    /// m(x) at the final time t_f.
    pub fn terminal(&self, t_final: f64, x: &SVector<f64, NX>) -> f64 {
        let e = self.state_error(t_final, x);
        0.5 * e.dot(&(self.p1 * e))
    }

    /// (Dₓm)ᵀ = P₁·(x − x_d(t_f)).
    pub fn terminal_gradient(&self, t_final: f64, x: &SVector<f64, NX>) -> SVector<f64, NX> {
        self.p1 * self.state_error(t_final, x)
    }
}

impl<const NX: usize, const NU: usize> QuadraticCost<NX, NU> {
    /// x − x_d(t) over any scalar, angle components wrapped.
    fn state_error_of<S: Scalar>(&self, t: f64, x: &SVector<S, NX>) -> SVector<S, NX> {
        let reference = self.reference(t);
        SVector::from_fn(|k, _| {
            let e = x[k] - reference[k];
            if self.angles[k] { wrap(e) } else { e }
        })
    }
}

/// ½ eᵀWe over any scalar, skipping the zero entries of W.
fn half_quadratic_form<S: Scalar, const N: usize>(w: &SMatrix<f64, N, N>, e: &SVector<S, N>) -> S {
    let mut s = S::from(0.0);
    for i in 0..N {
        for j in 0..N {
            if w[(i, j)] != 0.0 {
                s += e[i] * e[j] * w[(i, j)];
            }
        }
    }
    s * 0.5
}

/// The quadratic cost through the generic interface: ℓ and m written over any scalar
/// (as a user's cost would be), every quantity the solvers use in closed form, the
/// same numbers as the inherent methods.
impl<const NX: usize, const NU: usize> Cost<NX, NU> for QuadraticCost<NX, NU> {
    fn state_cost<S: Scalar>(&self, t: f64, x: &SVector<S, NX>) -> S {
        half_quadratic_form(&self.q, &self.state_error_of(t, x))
    }
    fn terminal_cost<S: Scalar>(&self, t_final: f64, x: &SVector<S, NX>) -> S {
        half_quadratic_form(&self.p1, &self.state_error_of(t_final, x))
    }
    fn control_weight(&self) -> SMatrix<f64, NU, NU> {
        self.r
    }
    fn control_reference(&self, _t: f64) -> SVector<f64, NU> {
        self.control_reference
    }
    fn angle_states(&self) -> [bool; NX] {
        self.angles
    }
    fn is_time_invariant(&self) -> bool {
        QuadraticCost::is_time_invariant(self)
    }
    #[inline(always)]
    fn state_cost_at(&self, t: f64, x: &SVector<f64, NX>) -> f64 {
        self.running_state(t, x)
    }
    fn terminal_cost_at(&self, t_final: f64, x: &SVector<f64, NX>) -> f64 {
        self.terminal(t_final, x)
    }
    #[inline(always)]
    fn control_cost_at(&self, _t: f64, u: &SVector<f64, NU>) -> f64 {
        self.control_energy(u)
    }
    #[inline(always)]
    fn running_cost_at(&self, t: f64, x: &SVector<f64, NX>, u: &SVector<f64, NU>) -> f64 {
        self.running(t, x, u)
    }
    fn state_cost_gradient(&self, t: f64, x: &SVector<f64, NX>) -> SVector<f64, NX> {
        self.running_gradient(t, x)
    }
    fn state_cost_gradient_hessian(
        &self,
        t: f64,
        x: &SVector<f64, NX>,
    ) -> (SVector<f64, NX>, SMatrix<f64, NX, NX>) {
        (self.running_gradient(t, x), self.q)
    }
    fn constant_state_cost_hessian(&self) -> Option<&SMatrix<f64, NX, NX>> {
        Some(&self.q)
    }
    fn terminal_cost_gradient(&self, t_final: f64, x: &SVector<f64, NX>) -> SVector<f64, NX> {
        QuadraticCost::terminal_gradient(self, t_final, x)
    }
    fn terminal_cost_gradient_hessian(
        &self,
        t_final: f64,
        x: &SVector<f64, NX>,
    ) -> (SVector<f64, NX>, SMatrix<f64, NX, NX>) {
        (QuadraticCost::terminal_gradient(self, t_final, x), self.p1)
    }
    fn control_reference_rate(&self, _t: f64) -> SVector<f64, NU> {
        SVector::zeros()
    }
    fn has_nonnegative_terms(&self) -> bool {
        QuadraticCost::has_nonnegative_terms(self)
    }
    fn has_symmetric_hessians(&self) -> bool {
        self.has_exactly_symmetric_state_weights()
    }
}
