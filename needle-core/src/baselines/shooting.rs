//! Single shooting: the discretized objective of the iLQR baseline as a function of
//! the horizon's controls alone, with its exact gradient by the discrete adjoint.
//! What a general NMPC solver (PANOC, L-BFGS-B, SQP) needs to control a needle model:
//! the decision variables are the controls u₀ … u_{N−1} (flat, cell-major, NU per
//! cell), the state is eliminated by the RK4 map x_{k+1} = F(x_k, u_k), and
//!
//! J(u) = Σₖ dt·l(t_k, x_k, u_k) + m(x_N),
//!
//! ∂J/∂u_k = dt·R(u_k − u_ref(t_k)) + (∂F/∂u)ᵀ λ_{k+1},  λ_N = ∇m(x_N),
//! λ_k = dt·∇ℓ(t_k, x_k) + (∂F/∂x)ᵀ λ_{k+1},
//!
//! with (∂F/∂x)ᵀλ and (∂F/∂u)ᵀλ exact: reverse mode through the four RK4 stages, each
//! stage's Dₓg, Dₓhᵢ from the model's straight-line derivatives (what the derive emits,
//! only the entries its structure can have), never a matrix product. A gradient at
//! the controls, start and time of the last objective reuses that rollout. Buffers are
//! allocated once; an evaluation does not allocate.

use crate::cost::{Cost, QuadraticCost, check_cost_for_model};
use crate::derivatives::rk4_step;
use crate::error::Error;
use crate::horizon::Horizon;
use crate::layout::{DerivativeLayout, StructuredPoint};
use crate::point::PointJacobians;
use crate::system::ControlAffine;
use nalgebra::{SMatrix, SVector};

/// Σₖ dt·l(t_k, x_k, u_k) + m(x_N) along the RK4 map from `states[0]` under the
/// controls `control(k)`, k = 0 … n − 1, writing x₁ … x_N into `states`: the
/// discretized objective that iLQR, single shooting and MPPI share.
///
/// # Errors
/// [`Error::Diverged`] (`what`, at the time of the state) once a state is not finite.
#[allow(clippy::too_many_arguments)]
pub(crate) fn rectangle_rule_objective<S, C, const NX: usize, const NU: usize>(
    model: &S,
    cost: &C,
    dt: f64,
    t0: f64,
    n: usize,
    control: impl Fn(usize) -> SVector<f64, NU>,
    states: &mut [SVector<f64, NX>],
    what: &'static str,
) -> Result<f64, Error>
where
    S: ControlAffine<NX, NU>,
    C: Cost<NX, NU>,
{
    let mut j = 0.0;
    for k in 0..n {
        let t = t0 + k as f64 * dt;
        let u = control(k);
        j += dt * cost.running_cost_at(t, &states[k], &u);
        let next = rk4_step(model, &states[k], &u, dt);
        if next.iter().any(|v| !v.is_finite()) {
            return Err(Error::Diverged { what, time: t + dt });
        }
        states[k + 1] = next;
    }
    Ok(j + cost.terminal_cost_at(t0 + n as f64 * dt, &states[n]))
}

/// The single-shooting objective J(u) of a model, cost and horizon, and its gradient.
///
/// # Example
/// ```
/// use needle_core::baselines::SingleShooting;
/// use needle_core::{ControlAffine, Horizon, QuadraticCost, Scalar};
/// use nalgebra::{SMatrix, SVector};
///
/// /// ẋ = u.
/// #[derive(Clone)]
/// struct Integrator;
/// impl ControlAffine<1, 1> for Integrator {
///     const STATE_NAMES: [&'static str; 1] = ["x"];
///     const INPUT_NAMES: [&'static str; 1] = ["u"];
///     fn drift<S: Scalar>(&self, _x: &SVector<S, 1>) -> SVector<S, 1> {
///         SVector::from([S::from(0.0)])
///     }
///     fn fields<S: Scalar>(&self, _x: &SVector<S, 1>) -> SMatrix<S, 1, 1> {
///         SMatrix::from_element(S::from(1.0))
///     }
/// }
/// let cost = QuadraticCost::new(
///     SMatrix::<f64, 1, 1>::new(1.0),
///     SMatrix::<f64, 1, 1>::new(0.1),
///     SMatrix::<f64, 1, 1>::new(1.0),
///     SVector::zeros(),
/// )?;
/// let mut shooting = SingleShooting::new(Integrator, cost, Horizon::new(1.0, 0.1)?)?;
/// let x0 = SVector::from([1.0]);
/// let u = vec![-0.5; shooting.variables()];
/// let mut gradient = vec![0.0; shooting.variables()];
/// let j = shooting.objective_and_gradient(0.0, &x0, &u, &mut gradient)?;
/// // The first control's partial derivative, by a central difference.
/// let mut plus = u.clone();
/// plus[0] += 1e-6;
/// let mut minus = u.clone();
/// minus[0] -= 1e-6;
/// let fd = (shooting.objective(0.0, &x0, &plus)? - shooting.objective(0.0, &x0, &minus)?) / 2e-6;
/// assert!((gradient[0] - fd).abs() < 1e-7);
/// assert_eq!(j, shooting.objective(0.0, &x0, &u)?);
/// # Ok::<(), needle_core::Error>(())
/// ```
#[derive(Clone, Debug)]
pub struct SingleShooting<S, const NX: usize, const NU: usize, C = QuadraticCost<NX, NU>> {
    model: S,
    cost: C,
    control_weight: SMatrix<f64, NU, NU>,
    horizon: Horizon,
    states: Vec<SVector<f64, NX>>,
    /// The model's derivative layout and one stage's Jacobian entries per RK4 stage.
    layout: DerivativeLayout,
    stage_jacobians: [Vec<f64>; 4],
    /// The start time, state and controls of the rollout in `states`, and its J.
    rollout_of: Option<(u64, SVector<f64, NX>, f64)>,
    rollout_controls: Vec<f64>,
    rollouts: u64,
}

impl<S, C, const NX: usize, const NU: usize> SingleShooting<S, NX, NU, C>
where
    S: ControlAffine<NX, NU>,
    C: Cost<NX, NU>,
{
    /// The objective of `model` and `cost` over `horizon`.
    ///
    /// # Errors
    /// The cost's errors as [`Ilqr::new`](super::Ilqr::new).
    pub fn new(model: S, cost: C, horizon: Horizon) -> Result<Self, Error> {
        check_cost_for_model::<S, C, NX, NU>(&model, &cost)?;
        let layout = DerivativeLayout::new(&model);
        let entries = layout.jacobian_len();
        Ok(SingleShooting {
            model,
            control_weight: cost.control_weight(),
            cost,
            states: vec![SVector::zeros(); horizon.steps() + 1],
            stage_jacobians: std::array::from_fn(|_| vec![0.0; entries]),
            layout,
            rollout_of: None,
            rollout_controls: vec![0.0; horizon.steps() * NU],
            rollouts: 0,
            horizon,
        })
    }

    /// The number of decision variables, N·NU.
    pub fn variables(&self) -> usize {
        self.horizon.steps() * NU
    }

    /// The horizon.
    pub fn horizon(&self) -> &Horizon {
        &self.horizon
    }

    /// The cost.
    pub fn cost(&self) -> &C {
        &self.cost
    }

    /// How many rollouts (simulations of the horizon) the evaluations so far ran: one
    /// per [`objective`](Self::objective), and one per
    /// [`objective_and_gradient`](Self::objective_and_gradient) that could not reuse
    /// the last objective's.
    pub fn rollouts(&self) -> u64 {
        self.rollouts
    }

    /// The states of the last evaluation, x₀ … x_N.
    pub fn states(&self) -> &[SVector<f64, NX>] {
        &self.states
    }

    fn check(&self, x0: &SVector<f64, NX>, controls: &[f64]) -> Result<(), Error> {
        if controls.len() != self.variables() {
            return Err(Error::InvalidArgument {
                what: "single-shooting controls",
                reason: format!(
                    "{} values for {} variables",
                    controls.len(),
                    self.variables()
                ),
            });
        }
        if x0.iter().chain(controls).any(|v| !v.is_finite()) {
            return Err(Error::NonFinite {
                what: "single-shooting state or controls",
            });
        }
        Ok(())
    }

    fn control(controls: &[f64], k: usize) -> SVector<f64, NU> {
        SVector::from_column_slice(&controls[k * NU..(k + 1) * NU])
    }

    /// J(u) from `x0` on the horizon starting at absolute time `t0`.
    ///
    /// # Errors
    /// [`Error::InvalidArgument`] for a wrong number of controls; [`Error::NonFinite`]
    /// for a non-finite `x0` or control; [`Error::Diverged`] if the rollout does.
    pub fn objective(
        &mut self,
        t0: f64,
        x0: &SVector<f64, NX>,
        controls: &[f64],
    ) -> Result<f64, Error> {
        self.check(x0, controls)?;
        self.rollout_of = None;
        self.rollouts += 1;
        self.states[0] = *x0;
        let j = rectangle_rule_objective(
            &self.model,
            &self.cost,
            self.horizon.dt(),
            t0,
            self.horizon.steps(),
            |k| Self::control(controls, k),
            &mut self.states,
            "single-shooting state",
        )?;
        if !j.is_finite() {
            return Err(Error::Diverged {
                what: "single-shooting rollout",
                time: t0,
            });
        }
        self.rollout_of = Some((t0.to_bits(), *x0, j));
        self.rollout_controls.copy_from_slice(controls);
        Ok(j)
    }

    /// J of the rollout in `states` if it is the one of (t0, x0, controls), bit for bit.
    fn reusable_rollout(&self, t0: f64, x0: &SVector<f64, NX>, controls: &[f64]) -> Option<f64> {
        let same = |a: &[f64], b: &[f64]| {
            a.len() == b.len() && a.iter().zip(b).all(|(p, q)| p.to_bits() == q.to_bits())
        };
        let (time, start, j) = self.rollout_of.as_ref()?;
        (*time == t0.to_bits()
            && same(start.as_slice(), x0.as_slice())
            && same(&self.rollout_controls, controls))
        .then_some(*j)
    }

    /// (∂F/∂x)ᵀλ and (∂F/∂u)ᵀλ of the RK4 step F(x, u) of duration `dt`, by reverse mode
    /// through its stages.
    fn rk4_step_transposed_jacobians(
        &mut self,
        x: &SVector<f64, NX>,
        u: &SVector<f64, NU>,
        dt: f64,
        lambda: &SVector<f64, NX>,
    ) -> (SVector<f64, NX>, SVector<f64, NU>) {
        let [j1, j2, j3, j4] = &mut self.stage_jacobians;
        let (layout, model) = (&self.layout, &self.model);
        // The stages as rk4_step takes them: s₁ = x, s₂ = x + dt/2·k₁, s₃ = x + dt/2·k₂,
        // s₄ = x + dt·k₃, kᵢ = f(sᵢ, u).
        let p1 = layout.evaluate(model, x, j1);
        let s2 = x + p1.dynamics(u) * (dt / 2.0);
        let p2 = layout.evaluate(model, &s2, j2);
        let s3 = x + p2.dynamics(u) * (dt / 2.0);
        let p3 = layout.evaluate(model, &s3, j3);
        let s4 = x + p3.dynamics(u) * dt;
        let p4 = layout.evaluate(model, &s4, j4);
        // F = x + dt/6·(k₁ + 2k₂ + 2k₃ + k₄); back through k₄, k₃, k₂, k₁.
        let mut x_bar = *lambda;
        let mut u_bar = SVector::<f64, NU>::zeros();
        let mut k_bar = lambda * (dt / 6.0);
        let stages = [
            (&p4, &*j4, dt),
            (&p3, &*j3, dt / 2.0),
            (&p2, &*j2, dt / 2.0),
        ];
        for (k, (values, jacobian, step)) in stages.into_iter().enumerate() {
            let point = StructuredPoint {
                model,
                values,
                jacobian,
                layout,
            };
            let s_bar = transposed_dynamics_jacobian(&point, u, &k_bar);
            u_bar += values.fields.tr_mul(&k_bar);
            x_bar += s_bar;
            // kᵢ₋₁'s own weight (dt/3 for k₃ and k₂, dt/6 for k₁) and its share through sᵢ.
            let weight = if k < 2 { dt / 3.0 } else { dt / 6.0 };
            k_bar = lambda * weight + s_bar * step;
        }
        let point = StructuredPoint {
            model,
            values: &p1,
            jacobian: j1,
            layout,
        };
        x_bar += transposed_dynamics_jacobian(&point, u, &k_bar);
        u_bar += p1.fields.tr_mul(&k_bar);
        (x_bar, u_bar)
    }

    /// J(u) and ∂J/∂u into `gradient` (same layout as `controls`).
    ///
    /// # Errors
    /// As [`objective`](Self::objective); [`Error::InvalidArgument`] for a gradient of
    /// the wrong length.
    pub fn objective_and_gradient(
        &mut self,
        t0: f64,
        x0: &SVector<f64, NX>,
        controls: &[f64],
        gradient: &mut [f64],
    ) -> Result<f64, Error> {
        if gradient.len() != self.variables() {
            return Err(Error::InvalidArgument {
                what: "single-shooting gradient",
                reason: format!(
                    "{} values for {} variables",
                    gradient.len(),
                    self.variables()
                ),
            });
        }
        let j = match self.reusable_rollout(t0, x0, controls) {
            Some(j) => j,
            None => self.objective(t0, x0, controls)?,
        };
        let dt = self.horizon.dt();
        let n = self.horizon.steps();
        let mut lambda = self
            .cost
            .terminal_cost_gradient(t0 + n as f64 * dt, &self.states[n]);
        for k in (0..n).rev() {
            let t = t0 + k as f64 * dt;
            let u = Self::control(controls, k);
            let x = self.states[k];
            let (a_lambda, b_lambda) = self.rk4_step_transposed_jacobians(&x, &u, dt, &lambda);
            let g = self.control_weight * (u - self.cost.control_reference(t)) * dt + b_lambda;
            gradient[k * NU..(k + 1) * NU].copy_from_slice(g.as_slice());
            lambda = self.cost.state_cost_gradient(t, &x) * dt + a_lambda;
        }
        Ok(j)
    }
}

/// (Dₓf)ᵀv for f = g + h·u at a point: (Dₓg)ᵀv + Σᵢ uᵢ·(Dₓhᵢ)ᵀv.
#[inline(always)]
fn transposed_dynamics_jacobian<P: PointJacobians<NX, NU>, const NX: usize, const NU: usize>(
    point: &P,
    u: &SVector<f64, NU>,
    v: &SVector<f64, NX>,
) -> SVector<f64, NX> {
    let mut out = point.rho_times(0, v);
    for i in 0..NU {
        if u[i] != 0.0 {
            out += point.rho_times(1 + i, v) * u[i];
        }
    }
    out
}
