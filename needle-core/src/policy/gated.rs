//! An LQR that acts only near its goal: a smooth "catch", optionally latched.

use super::{DefaultPolicy, Lqr, PolicyCurvature};
use crate::error::Error;
use crate::system::Scalar;
use nalgebra::{SMatrix, SVector};

/// An [`Lqr`] behind a smooth gate on its own cost-to-go: with e = x ⊖ x_goal and
/// V(e) = ½eᵀPe,
///
/// μ(x) = u_goal − w(e)·K·e,  w(e) = exp(−(V(e)/V₀)²),
///
/// so that the LQR acts fully at the goal (w = 1), hands over to its feedforward u_goal
/// once V is well past the level V₀ (w = 1/e at V = V₀, 1.1e-7 at 4V₀), and in between
/// blends smoothly: Dₓμ and D²ₓμ exist everywhere (num-dual gives them, as the
/// mode insertion terms need). Far from the goal, where a linear law only fights a
/// swing-up, the needle actions work on the feedforward alone (for a goal at rest with
/// u_goal = 0: the open-loop default); near it the LQR catches and holds.
///
/// Built by [`Lqr::gated`]; [`with_catch`](GatedLqr::with_catch) adds a latch that
/// widens the gate once the catch is made ([`Catch`]), for a goal measured with noise.
///
/// # Example
/// ```
/// use needle_core::policy::{DefaultPolicy, Lqr};
/// # use needle_core::{ControlAffine, QuadraticCost, Scalar};
/// # use nalgebra::{SMatrix, SVector};
/// # #[derive(Clone)] struct DoubleIntegrator;
/// # impl ControlAffine<2, 1> for DoubleIntegrator {
/// #     const STATE_NAMES: [&'static str; 2] = ["q", "v"];
/// #     const INPUT_NAMES: [&'static str; 1] = ["a"];
/// #     fn drift<S: Scalar>(&self, x: &SVector<S, 2>) -> SVector<S, 2> { SVector::from([x[1], S::from(0.0)]) }
/// #     fn fields<S: Scalar>(&self, _x: &SVector<S, 2>) -> SMatrix<S, 2, 1> { SMatrix::from([[S::from(0.0), S::from(1.0)]]) }
/// # }
/// let cost = QuadraticCost::new(SMatrix::identity(), SMatrix::identity(), SMatrix::zeros(), SVector::zeros())?;
/// let lqr = Lqr::at_equilibrium(&DoubleIntegrator, &cost, SVector::zeros(), SVector::zeros())?;
/// let catch = lqr.clone().gated(1.0)?;
/// let near: SVector<f64, 2> = SVector::from([0.01, 0.0]);
/// let far: SVector<f64, 2> = SVector::from([10.0, 0.0]);
/// // Near the goal the gated law is the LQR's to four digits; far away it is off.
/// assert!((catch.control(0.0, &near)[0] - lqr.control(0.0, &near)[0]).abs() < 1e-4 * lqr.control(0.0, &near)[0].abs());
/// assert!(catch.control(0.0, &far)[0].abs() < 1e-12);
/// # Ok::<(), needle_core::Error>(())
/// ```
#[derive(Clone, Debug, PartialEq)]
pub struct GatedLqr<const NX: usize, const NU: usize> {
    lqr: Lqr<NX, NU>,
    /// The level the gate has now: `built_level`, or the catch's hold level while
    /// caught (kept rather than derived, since every evaluation of the law reads it).
    level: f64,
    /// The level the gate was built with.
    built_level: f64,
    /// The latch, if any.
    catch: Option<Catch>,
    /// Whether the latch holds now.
    caught: bool,
}

/// A latch on a [`GatedLqr`] (the literature's "catch" with hysteresis), built by
/// [`GatedLqr::with_catch`]: once a control step starts where the cost-to-go V is at
/// most [`engage_below`](Self::engage_below), the gate's level becomes
/// [`hold_level`](Self::hold_level), until a step starts where V is above
/// [`release_above`](Self::release_above); then the built level returns.
///
/// What it is for: a narrow gate lets needle place the swing-up's last actions where
/// the plan says (the LQR stays out of the way until the very end), but under
/// measurement noise a state near the goal is measured in and out of so narrow a gate
/// from sample to sample, and each plan predicts a law that lets go. The latch keeps
/// the catch once made: the hold level is wide enough that noise does not close the
/// gate. The mode changes only between steps (at
/// [`observe`](DefaultPolicy::observe)), so each horizon's prediction sees one smooth
/// law and the mode insertion terms stay exact.
///
/// # Example
/// ```
/// use needle_core::policy::{Catch, DefaultPolicy, Lqr};
/// # use needle_core::{ControlAffine, QuadraticCost, Scalar};
/// # use nalgebra::{SMatrix, SVector};
/// # #[derive(Clone)] struct DoubleIntegrator;
/// # impl ControlAffine<2, 1> for DoubleIntegrator {
/// #     const STATE_NAMES: [&'static str; 2] = ["q", "v"];
/// #     const INPUT_NAMES: [&'static str; 1] = ["a"];
/// #     fn drift<S: Scalar>(&self, x: &SVector<S, 2>) -> SVector<S, 2> { SVector::from([x[1], S::from(0.0)]) }
/// #     fn fields<S: Scalar>(&self, _x: &SVector<S, 2>) -> SMatrix<S, 2, 1> { SMatrix::from([[S::from(0.0), S::from(1.0)]]) }
/// # }
/// let cost = QuadraticCost::new(SMatrix::identity(), SMatrix::identity(), SMatrix::zeros(), SVector::zeros())?;
/// let lqr = Lqr::at_equilibrium(&DoubleIntegrator, &cost, SVector::zeros(), SVector::zeros())?;
/// let mut latched = lqr.gated(1.0)?.with_catch(Catch::new(2.0, 20.0, f64::INFINITY)?);
/// let near: SVector<f64, 2> = SVector::from([0.5, 0.0]);
/// assert!(latched.cost_to_go_at(&near) <= 2.0);
/// // A controller's step calls observe with its state: the latch engages.
/// assert!(latched.observe(0.0, &near) && latched.is_caught());
/// assert_eq!(latched.level(), 20.0);
/// latched.reset_mode();
/// assert_eq!(latched.level(), 1.0);
/// # Ok::<(), needle_core::Error>(())
/// ```
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Catch {
    /// V at or below which a step's start engages the latch.
    pub engage_below: f64,
    /// The gate's level V₀ while the latch holds.
    pub hold_level: f64,
    /// V above which a step's start releases it.
    pub release_above: f64,
}

impl Catch {
    /// A latch that engages at V ≤ `engage_below`, holds with the gate at `hold_level`,
    /// and releases at V > `release_above`.
    ///
    /// # Errors
    /// [`Error::InvalidArgument`] unless 0 < `engage_below` ≤ `release_above` and
    /// `hold_level` > 0, all finite (`release_above` may be +∞: never released).
    pub fn new(engage_below: f64, hold_level: f64, release_above: f64) -> Result<Self, Error> {
        let positive = |what: &'static str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(Error::InvalidArgument {
                    what,
                    reason: format!("{v} must be finite and > 0"),
                })
            }
        };
        positive("catch engage level", engage_below)?;
        positive("catch hold level", hold_level)?;
        if release_above.is_nan() || release_above < engage_below {
            return Err(Error::InvalidArgument {
                what: "catch release level",
                reason: format!("{release_above} must be at least the engage level {engage_below}"),
            });
        }
        Ok(Catch {
            engage_below,
            hold_level,
            release_above,
        })
    }
}

impl<const NX: usize, const NU: usize> Lqr<NX, NU> {
    /// This LQR behind the gate w = exp(−(V/`level`)²) on its cost-to-go V = ½eᵀPe
    /// ([`GatedLqr`]).
    ///
    /// # Errors
    /// [`Error::InvalidArgument`] for a level that is not finite and > 0.
    pub fn gated(self, level: f64) -> Result<GatedLqr<NX, NU>, Error> {
        if !level.is_finite() || level <= 0.0 {
            return Err(Error::InvalidArgument {
                what: "gate level",
                reason: format!("{level} must be finite and > 0"),
            });
        }
        Ok(GatedLqr {
            lqr: self,
            level,
            built_level: level,
            catch: None,
            caught: false,
        })
    }
}

impl<const NX: usize, const NU: usize> GatedLqr<NX, NU> {
    /// The LQR behind the gate.
    pub fn lqr(&self) -> &Lqr<NX, NU> {
        &self.lqr
    }
    /// V₀, the cost-to-go at which the gate is 1/e: the level it was built with, or
    /// the [catch](Self::with_catch)'s hold level while the latch holds.
    pub fn level(&self) -> f64 {
        self.level
    }
    /// This gate with a latch ([`Catch`]); the latch starts released.
    pub fn with_catch(self, catch: Catch) -> Self {
        GatedLqr {
            level: self.built_level,
            catch: Some(catch),
            caught: false,
            ..self
        }
    }
    /// The latch, if any.
    pub fn catch(&self) -> Option<&Catch> {
        self.catch.as_ref()
    }
    /// Whether the latch holds now (false without one).
    pub fn is_caught(&self) -> bool {
        self.caught
    }
    /// The LQR's cost-to-go V = ½eᵀPe at `x`, e = x ⊖ x_goal: what the gate and the
    /// latch look at.
    pub fn cost_to_go_at(&self, x: &SVector<f64, NX>) -> f64 {
        let e = self.lqr.error(x);
        0.5 * e.dot(&(self.lqr.cost_to_go() * e))
    }
    /// w(e) at `x`: 1 at the goal, towards 0 far from it.
    pub fn gate<S: Scalar>(&self, x: &SVector<S, NX>) -> S {
        self.gate_at_error(&self.lqr.error(x))
    }

    /// w for an error e = x ⊖ x_goal already computed.
    #[inline(always)]
    fn gate_at_error<S: Scalar>(&self, e: &SVector<S, NX>) -> S {
        let p = self.lqr.cost_to_go();
        let mut v = S::from(0.0);
        for r in 0..NX {
            for c in 0..NX {
                v += e[r] * e[c] * p[(r, c)];
            }
        }
        gate_of_ratio(v * (0.5 / self.level))
    }
}

/// Beyond this (V/V₀)² the gate exp(−(V/V₀)²) is exactly zero in `f64` (exp underflows
/// to 0 below −745.2): the law is its feedforward there, with zero derivatives, and
/// neither the exponential nor the gain's products are computed.
const CLOSED: f64 = 746.0;

/// The gate w = exp(−s²) at s = V/V₀: exactly 0, without the exponential, past
/// [`CLOSED`].
#[inline(always)]
fn gate_of_ratio<S: Scalar>(ratio: S) -> S {
    let squared = ratio * ratio;
    if squared.re() > CLOSED {
        return S::from(0.0);
    }
    (-squared).exp()
}

impl<const NX: usize, const NU: usize> GatedLqr<NX, NU> {
    /// At `x`, where the gate is open (w > 0): K·e, w, s = V/V₀ and ∇s = P·e/V₀ (for
    /// the closed forms); `None` where it is closed, the law's derivatives all zero.
    #[inline(always)]
    fn open_parts(
        &self,
        x: &SVector<f64, NX>,
    ) -> Option<(SVector<f64, NU>, f64, f64, SVector<f64, NX>)> {
        let e = self.lqr.error(x);
        let p = self.lqr.cost_to_go();
        let pe = p * e;
        let s = 0.5 * e.dot(&pe) / self.level;
        let w = gate_of_ratio(s);
        if w == 0.0 {
            return None;
        }
        Some((self.lqr.gain() * e, w, s, pe / self.level))
    }
}

impl<const NX: usize, const NU: usize> DefaultPolicy<NX, NU> for GatedLqr<NX, NU> {
    // Inlined into the step (compiled for its instruction set, the wrap's floor a
    // single instruction there), with the error computed once for the gate and the law.
    #[inline(always)]
    fn control<S: Scalar>(&self, _t: f64, x: &SVector<S, NX>) -> SVector<S, NU> {
        let e = self.lqr.error(x);
        let w = self.gate_at_error(&e);
        let u_goal = self.lqr.goal_control();
        if w.re() == 0.0 {
            // u_goal + (K·e − u_goal)·0, without the gain's product.
            return SVector::from_fn(|i, _| S::from(u_goal[i]));
        }
        let linear = self.lqr.control_at_error(&e);
        SVector::from_fn(|i, _| S::from(u_goal[i]) + (linear[i] - S::from(u_goal[i])) * w)
    }
    fn is_time_invariant(&self) -> bool {
        true
    }
    /// The latch ([`with_catch`](Self::with_catch)): engages or releases on V at `x`.
    fn observe(&mut self, _t: f64, x: &SVector<f64, NX>) -> bool {
        let Some(catch) = self.catch else {
            return false;
        };
        let v = self.cost_to_go_at(x);
        let caught = if self.caught {
            v <= catch.release_above
        } else {
            v <= catch.engage_below
        };
        if caught == self.caught {
            return false;
        }
        self.caught = caught;
        self.level = if caught {
            catch.hold_level
        } else {
            self.built_level
        };
        true
    }
    fn reset_mode(&mut self) {
        self.caught = false;
        self.level = self.built_level;
    }
    /// The closed form: Dₓμ = −w·K − (K·e)(∇w)ᵀ, ∇w = −2s·w·∇s (P symmetric; the
    /// angle wrap has derivative 1).
    #[inline(always)]
    fn control_and_jacobian(
        &self,
        t: f64,
        x: &SVector<f64, NX>,
    ) -> (SVector<f64, NU>, SMatrix<f64, NU, NX>) {
        let Some((ke, w, s, grad_s)) = self.open_parts(x) else {
            return (*self.lqr.goal_control(), SMatrix::zeros());
        };
        let grad_w = grad_s * (-2.0 * s * w);
        let jacobian = -(self.lqr.gain() * w) - ke * grad_w.transpose();
        (self.control(t, x), jacobian)
    }
    /// The closed form: Σⱼ σⱼD²μⱼ = −[(σᵀKe)·∇²w + (Kᵀσ)(∇w)ᵀ + ∇w(Kᵀσ)ᵀ] with
    /// ∇²w = w·[(4s² − 2)·∇s∇sᵀ − 2s·P/V₀].
    fn weighted_hessian(
        &self,
        t: f64,
        x: &SVector<f64, NX>,
        weights: &SVector<f64, NU>,
    ) -> SMatrix<f64, NX, NX> {
        self.curvature(t, x)
            .weighted(weights)
            .unwrap_or_else(SMatrix::zeros)
    }
    /// [`PolicyCurvature::GatedGain`] with A = ∇²w, b = K·e, C = K, d = ∇w where the
    /// gate is open, [`PolicyCurvature::Zero`] where it is closed.
    #[inline(always)]
    fn curvature(&self, _t: f64, x: &SVector<f64, NX>) -> PolicyCurvature<NX, NU> {
        let Some((ke, w, s, grad_s)) = self.open_parts(x) else {
            return PolicyCurvature::Zero;
        };
        PolicyCurvature::GatedGain {
            a: (grad_s * grad_s.transpose()) * (w * (4.0 * s * s - 2.0))
                - self.lqr.cost_to_go() * (2.0 * s * w / self.level),
            b: ke,
            c: *self.lqr.gain(),
            d: grad_s * (-2.0 * s * w),
        }
    }
}
