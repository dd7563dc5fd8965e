//! The infinite-horizon LQR at an equilibrium, as a default policy.

use super::DefaultPolicy;
use super::riccati::solve_continuous_riccati;
use super::sampled::{discrete_gain, solve_discrete_riccati, zero_order_hold};
use crate::cost::{Cost, wrap};
use crate::derivatives::Derivatives;
use crate::error::Error;
use crate::system::{ControlAffine, Scalar};
use nalgebra::{SMatrix, SVector};

/// How far from zero ‖f(x_goal, u_goal)‖∞ may be for the goal to count as an
/// equilibrium.
pub const EQUILIBRIUM_TOLERANCE: f64 = 1e-6;

/// The continuous-time LQR at an equilibrium (x_goal, u_goal) of a model under a cost:
/// μ(x) = u_goal − K·(x ⊖ x_goal), K = R⁻¹BᵀP, with P the stabilizing solution of the
/// Riccati equation AᵀP + PA − PBR⁻¹BᵀP + Q = 0 for A = Dₓf, B = h at the goal,
/// Q = ∇²ℓ(x_goal) and R the cost's control weight. x ⊖ x_goal wraps the components
/// the cost treats as angles ([`Cost::angle_states`]).
///
/// As a [`DefaultPolicy`] it acts everywhere (clamped to the controller's input box);
/// ½(x ⊖ x_goal)ᵀP(x ⊖ x_goal) is the infinite-horizon cost-to-go of the linearization,
/// the terminal weight that makes a short horizon see past its end.
#[derive(Clone, Debug, PartialEq)]
pub struct Lqr<const NX: usize, const NU: usize> {
    gain: SMatrix<f64, NU, NX>,
    cost_to_go: SMatrix<f64, NX, NX>,
    x_goal: SVector<f64, NX>,
    u_goal: SVector<f64, NU>,
    angles: [bool; NX],
}

impl<const NX: usize, const NU: usize> Lqr<NX, NU> {
    /// The LQR of `model` under `cost` at the equilibrium (x_goal, u_goal), the
    /// Jacobians by num-dual and Q = ∇²ℓ(0, x_goal).
    ///
    /// # Errors
    /// [`Error::NonFinite`] for a non-finite goal; [`Error::NotEquilibrium`] when
    /// ‖f(x_goal, u_goal)‖∞ > [`EQUILIBRIUM_TOLERANCE`]; [`Error::InvalidWeight`] for an
    /// R that is not positive definite; [`Error::NotStabilizable`] when no stabilizing
    /// solution exists (see [`solve_continuous_riccati`]).
    pub fn at_equilibrium<M, C>(
        model: &M,
        cost: &C,
        x_goal: SVector<f64, NX>,
        u_goal: SVector<f64, NU>,
    ) -> Result<Self, Error>
    where
        M: ControlAffine<NX, NU>,
        C: Cost<NX, NU>,
    {
        let (a, b, q, r) = linearization(model, cost, &x_goal, &u_goal)?;
        Self::from_linearization(&a, &b, &q, &r, x_goal, u_goal, cost.angle_states())
    }

    /// The discrete-time LQR of `model` under `cost` at the equilibrium (x_goal,
    /// u_goal) for a plant that holds each control for `sample_time` seconds: the
    /// linearization of [`at_equilibrium`](Self::at_equilibrium) sampled with a
    /// zero-order hold ([`zero_order_hold`](super::zero_order_hold)), the weights Q·h
    /// and R·h per sample, and the gain of
    /// [`solve_discrete_riccati`](super::solve_discrete_riccati). What to use when the
    /// plant's control period is not short against the closed loop's time constants
    /// (a continuous gain held for the period can destabilize it).
    ///
    /// # Errors
    /// As [`at_equilibrium`](Self::at_equilibrium);
    /// [`Error::InvalidArgument`] for a sample time that is not positive and finite.
    pub fn at_equilibrium_sampled<M, C>(
        model: &M,
        cost: &C,
        x_goal: SVector<f64, NX>,
        u_goal: SVector<f64, NU>,
        sample_time: f64,
    ) -> Result<Self, Error>
    where
        M: ControlAffine<NX, NU>,
        C: Cost<NX, NU>,
    {
        let (a, b, q, r) = linearization(model, cost, &x_goal, &u_goal)?;
        Self::from_sampled_linearization(
            &a,
            &b,
            &q,
            &r,
            x_goal,
            u_goal,
            cost.angle_states(),
            sample_time,
        )
    }

    /// The discrete-time LQR of the linearization ẋ ≈ A(x ⊖ x_goal) + B(u − u_goal)
    /// held for `sample_time` seconds, with weights Q·h, R·h per sample (see
    /// [`at_equilibrium_sampled`](Self::at_equilibrium_sampled)). Its
    /// [`cost_to_go`](Self::cost_to_go) is in the continuous cost's units: ½xᵀPx
    /// approximates ∫ ½xᵀQx + ½uᵀRu dt along the sampled closed loop.
    ///
    /// # Errors
    /// As [`solve_discrete_riccati`](super::solve_discrete_riccati);
    /// [`Error::InvalidArgument`] for a sample time that is not positive and finite.
    #[allow(clippy::too_many_arguments)]
    pub fn from_sampled_linearization(
        a: &SMatrix<f64, NX, NX>,
        b: &SMatrix<f64, NX, NU>,
        q: &SMatrix<f64, NX, NX>,
        r: &SMatrix<f64, NU, NU>,
        x_goal: SVector<f64, NX>,
        u_goal: SVector<f64, NU>,
        angles: [bool; NX],
        sample_time: f64,
    ) -> Result<Self, Error> {
        if !(sample_time.is_finite() && sample_time > 0.0) {
            return Err(Error::InvalidArgument {
                what: "LQR sample time",
                reason: format!("{sample_time} must be a positive number of seconds"),
            });
        }
        check_goal(&x_goal, &u_goal)?;
        let (ad, bd) = zero_order_hold(a, b, sample_time);
        let (qd, rd) = (q * sample_time, r * sample_time);
        let cost_to_go = solve_discrete_riccati(&ad, &bd, &qd, &rd)?;
        let gain =
            discrete_gain(&ad, &bd, &rd, &cost_to_go).ok_or_else(|| Error::NotStabilizable {
                reason: "R + BᵀPB is singular".into(),
            })?;
        Ok(Lqr {
            gain,
            cost_to_go,
            x_goal,
            u_goal,
            angles,
        })
    }

    /// The LQR of the linearization ẋ ≈ A(x ⊖ x_goal) + B(u − u_goal) with weights Q, R;
    /// `angles` marks the components whose error is wrapped.
    ///
    /// # Errors
    /// As [`solve_continuous_riccati`]; [`Error::NonFinite`] for a non-finite goal.
    pub fn from_linearization(
        a: &SMatrix<f64, NX, NX>,
        b: &SMatrix<f64, NX, NU>,
        q: &SMatrix<f64, NX, NX>,
        r: &SMatrix<f64, NU, NU>,
        x_goal: SVector<f64, NX>,
        u_goal: SVector<f64, NU>,
        angles: [bool; NX],
    ) -> Result<Self, Error> {
        check_goal(&x_goal, &u_goal)?;
        let cost_to_go = solve_continuous_riccati(a, b, q, r)?;
        let gain = r
            .cholesky()
            .expect("the Riccati solver checked that R is positive definite")
            .solve(&(b.transpose() * cost_to_go));
        Ok(Lqr {
            gain,
            cost_to_go,
            x_goal,
            u_goal,
            angles,
        })
    }

    /// The law μ = u_goal − K·(x ⊖ x_goal) with a gain K designed elsewhere (a
    /// discrete-time LQR for a sampled plant, a pole placement, a gain read from a file);
    /// `cost_to_go` is what [`cost_to_go`](Self::cost_to_go) returns (zero if unknown).
    ///
    /// # Errors
    /// [`Error::NonFinite`] for a non-finite gain, cost-to-go or goal.
    pub fn from_gain(
        gain: SMatrix<f64, NU, NX>,
        cost_to_go: SMatrix<f64, NX, NX>,
        x_goal: SVector<f64, NX>,
        u_goal: SVector<f64, NU>,
        angles: [bool; NX],
    ) -> Result<Self, Error> {
        check_goal(&x_goal, &u_goal)?;
        if !gain.iter().all(|v| v.is_finite()) {
            return Err(Error::NonFinite { what: "LQR gain" });
        }
        if !cost_to_go.iter().all(|v| v.is_finite()) {
            return Err(Error::NonFinite {
                what: "LQR cost-to-go",
            });
        }
        Ok(Lqr {
            gain,
            cost_to_go,
            x_goal,
            u_goal,
            angles,
        })
    }

    /// K, so that μ = u_goal − K·(x ⊖ x_goal).
    pub fn gain(&self) -> &SMatrix<f64, NU, NX> {
        &self.gain
    }
    /// P, the Riccati solution: ½(x ⊖ x_goal)ᵀP(x ⊖ x_goal) is the cost-to-go.
    pub fn cost_to_go(&self) -> &SMatrix<f64, NX, NX> {
        &self.cost_to_go
    }
    /// x_goal.
    pub fn goal_state(&self) -> &SVector<f64, NX> {
        &self.x_goal
    }
    /// u_goal.
    pub fn goal_control(&self) -> &SVector<f64, NU> {
        &self.u_goal
    }
    /// Which components of x ⊖ x_goal are wrapped as angles.
    pub fn angles(&self) -> &[bool; NX] {
        &self.angles
    }
    /// x ⊖ x_goal: the error, angle components wrapped to (−π, π].
    #[inline(always)]
    pub fn error<S: Scalar>(&self, x: &SVector<S, NX>) -> SVector<S, NX> {
        // Plain loops rather than `from_fn`, whose closure the compiler did not inline
        // into the rollout's stages (≈ 100 instructions a call on 12 states).
        let mut e = *x;
        for k in 0..NX {
            e[k] -= self.x_goal[k];
            if self.angles[k] {
                e[k] = wrap(e[k]);
            }
        }
        e
    }
}

impl<const NX: usize, const NU: usize> Lqr<NX, NU> {
    /// u_goal − K·e for an error e = x ⊖ x_goal already computed.
    #[inline(always)]
    pub(super) fn control_at_error<S: Scalar>(&self, e: &SVector<S, NX>) -> SVector<S, NU> {
        let mut u = SVector::<S, NU>::from_element(S::from(0.0));
        for i in 0..NU {
            u[i] = S::from(self.u_goal[i]);
            for k in 0..NX {
                u[i] -= e[k] * self.gain[(i, k)];
            }
        }
        u
    }
}

impl<const NX: usize, const NU: usize> DefaultPolicy<NX, NU> for Lqr<NX, NU> {
    #[inline(always)]
    fn control<S: Scalar>(&self, _t: f64, x: &SVector<S, NX>) -> SVector<S, NU> {
        self.control_at_error(&self.error(x))
    }
    fn is_time_invariant(&self) -> bool {
        true
    }
    fn is_affine(&self) -> bool {
        true
    }
    #[inline(always)]
    fn control_and_jacobian(
        &self,
        t: f64,
        x: &SVector<f64, NX>,
    ) -> (SVector<f64, NU>, SMatrix<f64, NU, NX>) {
        // Negated over the slice: nalgebra's `Neg` walks its element iterator, which
        // was not inlined into the step.
        let mut jacobian = self.gain;
        for entry in jacobian.as_mut_slice() {
            *entry = -*entry;
        }
        (self.control(t, x), jacobian)
    }
}

/// A = Dₓf and B = h at the goal (num-dual), Q = ∇²ℓ(0, x_goal) and R, after checking
/// that the goal is a finite equilibrium.
#[allow(clippy::type_complexity)]
fn linearization<M, C, const NX: usize, const NU: usize>(
    model: &M,
    cost: &C,
    x_goal: &SVector<f64, NX>,
    u_goal: &SVector<f64, NU>,
) -> Result<
    (
        SMatrix<f64, NX, NX>,
        SMatrix<f64, NX, NU>,
        SMatrix<f64, NX, NX>,
        SMatrix<f64, NU, NU>,
    ),
    Error,
>
where
    M: ControlAffine<NX, NU>,
    C: Cost<NX, NU>,
{
    check_goal(x_goal, u_goal)?;
    let derivatives = model.point_derivatives(x_goal);
    let f = derivatives.dynamics(u_goal);
    let residual = f.amax();
    if residual.is_nan() || residual > EQUILIBRIUM_TOLERANCE {
        return Err(Error::NotEquilibrium {
            residual,
            tolerance: EQUILIBRIUM_TOLERANCE,
        });
    }
    let a = derivatives.dynamics_jacobian(u_goal);
    let (_, q) = cost.state_cost_gradient_hessian(0.0, x_goal);
    Ok((a, derivatives.fields, q, cost.control_weight()))
}

/// [`Error::NonFinite`] unless every entry of the goal state and control is finite.
fn check_goal<const NX: usize, const NU: usize>(
    x_goal: &SVector<f64, NX>,
    u_goal: &SVector<f64, NU>,
) -> Result<(), Error> {
    if x_goal.iter().chain(u_goal.iter()).all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(Error::NonFinite { what: "LQR goal" })
    }
}
