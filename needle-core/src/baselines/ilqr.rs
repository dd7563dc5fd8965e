//! Control-limited iLQR (Tassa, Mansard & Todorov, *Control-limited differential
//! dynamic programming*, ICRA 2014) on the same model, cost and RK4 step.
//!
//! Discretization: x_{k+1} = F(x_k, u_k), one RK4 step of dt with u_k held (exact
//! Jacobians from num-dual); stage cost ℓ_k = dt·l(t_k, x_k, u_k) (rectangle rule) plus
//! m(x_N). Reported `total_cost`s are the RK4-quadrature functional ∫ l dt + m that the
//! needle controllers report, so the methods are compared on one functional.
//!
//! Backward pass: Gauss–Newton (no second derivatives of F), Levenberg–Marquardt
//! regularization μ on V_xx (Tassa et al.'s "improved" variant), and the box constraint
//! handled by minimizing the control QP exactly over the box
//! ([`QuadraticModel::minimize_in_box`]: for the small input dimensions of these
//! models the face enumeration gives the same solution as Tassa's projected Newton,
//! with no iteration); feedback gains are zero on clamped inputs. Forward pass:
//! backtracking line search on the feed-forward step.

use crate::cost::{Cost, QuadraticCost, check_cost_for_model};
use crate::derivatives::Derivatives;
use crate::error::Error;
use crate::horizon::Horizon;
use crate::integrate::{Record, Simulator};
use crate::mode_insertion::QuadraticModel;
use crate::system::ControlAffine;
use nalgebra::{SMatrix, SVector};

/// Settings of the iLQR solver.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct IlqrSettings {
    /// Maximum number of iterations.
    pub max_iterations: usize,
    /// Stop when the projected gradient norm ‖∇ᵤJ‖ falls to this.
    pub gradient_tolerance: f64,
    /// Stop when the relative cost decrease of an iteration falls below this.
    pub relative_tolerance: f64,
    /// Initial Levenberg–Marquardt regularization μ.
    pub mu_initial: f64,
    /// Largest μ before the solver gives up on an iteration.
    pub mu_max: f64,
    /// Line-search step sizes tried: 1, ½, ¼, … this many times.
    pub line_search_steps: u32,
    /// Iterations per sample time when the solver runs as MPC through
    /// [`Ilqr::receding`] (the cost of one sample grows linearly with it).
    pub mpc_iterations: usize,
}

impl Default for IlqrSettings {
    fn default() -> Self {
        IlqrSettings {
            max_iterations: 100,
            gradient_tolerance: 1e-8,
            relative_tolerance: 1e-10,
            mu_initial: 1e-6,
            mu_max: 1e10,
            line_search_steps: 12,
            mpc_iterations: 2,
        }
    }
}

/// One iLQR iteration.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct IlqrIteration {
    /// The discretized objective at the start of the iteration.
    pub cost: f64,
    /// ‖∇ᵤJ‖ of the discretized objective (by the adjoint), projected on the bounds.
    pub gradient_norm: f64,
    /// The regularization used.
    pub mu: f64,
    /// The accepted line-search step (0 if none).
    pub alpha: f64,
}

/// The result of an iLQR solve.
#[derive(Clone, Debug, PartialEq)]
pub struct IlqrSolution<const NX: usize, const NU: usize> {
    /// The controls, one per step.
    pub controls: Vec<SVector<f64, NU>>,
    /// The states, one per node.
    pub states: Vec<SVector<f64, NX>>,
    /// The discretized objective Σ ℓ_k + m(x_N).
    pub cost: f64,
    /// ∫ l dt + m(x(T)) by RK4 quadrature, as the needle controllers report it.
    pub total_cost: f64,
    /// One record per iteration.
    pub iterations: Vec<IlqrIteration>,
}

/// Control-limited iLQR on a [`ControlAffine`] model with any [`Cost`] (a
/// [`QuadraticCost`] unless named otherwise): the stage cost's gradient and Hessian
/// in x are the cost's ∇ℓ and ∇²ℓ, those in u are R's.
///
/// # Example
/// ```
/// use needle_core::baselines::Ilqr;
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
/// let mut ilqr = Ilqr::new(Integrator, cost, Horizon::new(2.0, 0.01)?, None)?;
/// let solution = ilqr.solve(&SVector::from([1.0]), None)?;
/// assert!(solution.iterations.last().unwrap().gradient_norm < 1e-6);
/// # Ok::<(), needle_core::Error>(())
/// ```
#[derive(Clone, Debug)]
pub struct Ilqr<S, const NX: usize, const NU: usize, C = QuadraticCost<NX, NU>> {
    model: S,
    cost: C,
    /// R, read from the cost once.
    control_weight: SMatrix<f64, NU, NU>,
    horizon: Horizon,
    bounds: Option<(SVector<f64, NU>, SVector<f64, NU>)>,
    settings: IlqrSettings,
    controls: Vec<SVector<f64, NU>>,
    states: Vec<SVector<f64, NX>>,
    trial_controls: Vec<SVector<f64, NU>>,
    trial_states: Vec<SVector<f64, NX>>,
    a: Vec<SMatrix<f64, NX, NX>>,
    b: Vec<SMatrix<f64, NX, NU>>,
    feedforward: Vec<SVector<f64, NU>>,
    gains: Vec<SMatrix<f64, NU, NX>>,
}

impl<S, C, const NX: usize, const NU: usize> Ilqr<S, NX, NU, C>
where
    S: ControlAffine<NX, NU>,
    C: Cost<NX, NU>,
{
    /// A solver on `horizon`, with optional input bounds.
    ///
    /// # Errors
    /// [`Error::InvalidBounds`] for min > max or NaN bounds; [`Error::InvalidWeight`]
    /// for a cost whose R is not finite, symmetric and positive semidefinite;
    /// [`Error::NamesMismatch`] for a cost that names states or inputs other than the
    /// model's.
    pub fn new(
        model: S,
        cost: C,
        horizon: Horizon,
        bounds: Option<(SVector<f64, NU>, SVector<f64, NU>)>,
    ) -> Result<Self, Error> {
        crate::system::validate_input_bounds(bounds.as_ref())?;
        check_cost_for_model::<S, C, NX, NU>(&model, &cost)?;
        let n = horizon.steps();
        Ok(Ilqr {
            model,
            control_weight: cost.control_weight(),
            cost,
            horizon,
            bounds,
            settings: IlqrSettings::default(),
            controls: vec![SVector::zeros(); n],
            states: vec![SVector::zeros(); n + 1],
            trial_controls: vec![SVector::zeros(); n],
            trial_states: vec![SVector::zeros(); n + 1],
            a: vec![SMatrix::zeros(); n],
            b: vec![SMatrix::zeros(); n],
            feedforward: vec![SVector::zeros(); n],
            gains: vec![SMatrix::zeros(); n],
        })
    }

    /// Replaces the settings.
    ///
    /// # Errors
    /// [`Error::InvalidArgument`] for non-finite or negative tolerances or μ.
    pub fn with_settings(mut self, settings: IlqrSettings) -> Result<Self, Error> {
        let ok = |v: f64| v.is_finite() && v >= 0.0;
        if !(ok(settings.gradient_tolerance)
            && ok(settings.relative_tolerance)
            && ok(settings.mu_initial)
            && ok(settings.mu_max))
            || settings.line_search_steps > 60
        {
            return Err(Error::InvalidArgument {
                what: "iLQR settings",
                reason: format!("{settings:?}"),
            });
        }
        self.settings = settings;
        Ok(self)
    }

    /// The horizon.
    pub fn horizon(&self) -> &Horizon {
        &self.horizon
    }

    /// The model.
    pub fn model(&self) -> &S {
        &self.model
    }

    /// The cost.
    pub fn cost(&self) -> &C {
        &self.cost
    }

    /// The current control sequence (the warm start of the next solve).
    pub fn controls(&self) -> &[SVector<f64, NU>] {
        &self.controls
    }

    fn clamp(&self, u: SVector<f64, NU>) -> SVector<f64, NU> {
        match &self.bounds {
            Some((lo, hi)) => u.sup(lo).inf(hi),
            None => u,
        }
    }

    /// Simulates `controls` from `states[0]` with the RK4 map, returning Σ ℓ_k + m.
    fn rollout(
        &self,
        t0: f64,
        controls: &[SVector<f64, NU>],
        states: &mut [SVector<f64, NX>],
    ) -> Result<f64, Error> {
        super::shooting::rectangle_rule_objective(
            &self.model,
            &self.cost,
            self.horizon.dt(),
            t0,
            controls.len(),
            |k| controls[k],
            states,
            "iLQR state",
        )
    }

    /// Solves from `x0` on the horizon starting at absolute time 0, warm-started from
    /// `initial` (or the previous solution, or zero).
    ///
    /// # Errors
    /// [`Error::NonFinite`] for a non-finite `x0` or initial control;
    /// [`Error::InvalidArgument`] for a warm start of the wrong length;
    /// [`Error::Diverged`] if the initial rollout diverges.
    pub fn solve(
        &mut self,
        x0: &SVector<f64, NX>,
        initial: Option<&[SVector<f64, NU>]>,
    ) -> Result<IlqrSolution<NX, NU>, Error> {
        let mut iterations = Vec::with_capacity(self.settings.max_iterations);
        self.solve_at(
            0.0,
            x0,
            initial,
            self.settings.max_iterations,
            &mut iterations,
        )?;
        let n = self.horizon.steps();
        let mut states = self.states.clone();
        let total_cost =
            self.simulator()
                .simulate(0.0, &self.controls[..], &mut states, Record::default())?;
        Ok(IlqrSolution {
            controls: self.controls.clone(),
            states: self.states[..=n].to_vec(),
            cost: iterations.last().map_or(f64::NAN, |_| self.objective()),
            total_cost,
            iterations,
        })
    }

    /// The model, the cost and dt, for the RK4-quadrature functional.
    fn simulator(&self) -> Simulator<'_, S, C> {
        Simulator {
            model: &self.model,
            cost: &self.cost,
            dt: self.horizon.dt(),
        }
    }

    fn objective(&self) -> f64 {
        let mut states = self.states.clone();
        self.rollout(0.0, &self.controls, &mut states)
            .unwrap_or(f64::NAN)
    }

    /// The iterations themselves, on the horizon starting at absolute time `t0`. As
    /// the needle controller's step, on an x86-64 processor with AVX2 they run as code
    /// compiled for it, with the same results bit for bit: the baseline and needle are
    /// always compared on the same instruction set.
    fn solve_at(
        &mut self,
        t0: f64,
        x0: &SVector<f64, NX>,
        initial: Option<&[SVector<f64, NU>]>,
        max_iterations: usize,
        iterations: &mut Vec<IlqrIteration>,
    ) -> Result<(), Error> {
        #[cfg(all(target_arch = "x86_64", feature = "avx2"))]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the processor supports AVX2, as just checked.
            return unsafe { self.solve_at_with_avx2(t0, x0, initial, max_iterations, iterations) };
        }
        self.solve_at_portable(t0, x0, initial, max_iterations, iterations)
    }

    /// [`solve_at`](Self::solve_at) compiled for AVX2.
    #[cfg(all(target_arch = "x86_64", feature = "avx2"))]
    #[target_feature(enable = "avx2")]
    fn solve_at_with_avx2(
        &mut self,
        t0: f64,
        x0: &SVector<f64, NX>,
        initial: Option<&[SVector<f64, NU>]>,
        max_iterations: usize,
        iterations: &mut Vec<IlqrIteration>,
    ) -> Result<(), Error> {
        self.solve_at_portable(t0, x0, initial, max_iterations, iterations)
    }

    /// [`solve_at`](Self::solve_at) for the baseline instruction set of the target.
    #[inline(always)]
    fn solve_at_portable(
        &mut self,
        t0: f64,
        x0: &SVector<f64, NX>,
        initial: Option<&[SVector<f64, NU>]>,
        max_iterations: usize,
        iterations: &mut Vec<IlqrIteration>,
    ) -> Result<(), Error> {
        if x0.iter().any(|v| !v.is_finite()) {
            return Err(Error::NonFinite {
                what: "initial state",
            });
        }
        let n = self.horizon.steps();
        if let Some(initial) = initial {
            if initial.len() != n {
                return Err(Error::InvalidArgument {
                    what: "iLQR warm start",
                    reason: format!("{} controls for {n} steps", initial.len()),
                });
            }
            if initial.iter().any(|u| u.iter().any(|v| !v.is_finite())) {
                return Err(Error::NonFinite {
                    what: "iLQR warm start",
                });
            }
            self.controls.copy_from_slice(initial);
        }
        for k in 0..n {
            self.controls[k] = self.clamp(self.controls[k]);
        }
        let dt = self.horizon.dt();
        self.states[0] = *x0;
        let mut states = std::mem::take(&mut self.states);
        let mut j = self.rollout(t0, &self.controls, &mut states)?;
        self.states = states;
        let mut mu = self.settings.mu_initial;
        for _ in 0..max_iterations {
            // Linearize along the current trajectory.
            for k in 0..n {
                let (_, a, b) =
                    self.model
                        .rk4_step_jacobians(&self.states[k], &self.controls[k], dt);
                self.a[k] = a;
                self.b[k] = b;
            }
            let gradient_norm = self.projected_gradient_norm(t0);
            if !gradient_norm.is_finite() {
                return Err(Error::Diverged {
                    what: "iLQR gradient",
                    time: t0,
                });
            }
            // Backward pass, raising μ until every control QP is convex.
            let expected = loop {
                match self.backward(t0, mu) {
                    Some(expected) => break Some(expected),
                    None if mu * 10.0 <= self.settings.mu_max => mu = (mu * 10.0).max(1e-6),
                    None => break None,
                }
            };
            let Some((d1, d2)) = expected else {
                iterations.push(IlqrIteration {
                    cost: j,
                    gradient_norm,
                    mu,
                    alpha: 0.0,
                });
                break;
            };
            // Forward pass with backtracking on the feed-forward term.
            let mut alpha = 1.0;
            let mut accepted = None;
            for _ in 0..=self.settings.line_search_steps {
                self.trial_states[0] = *x0;
                for k in 0..n {
                    let dx = self.trial_states[k] - self.states[k];
                    let u = self.controls[k] + self.feedforward[k] * alpha + self.gains[k] * dx;
                    self.trial_controls[k] = self.clamp(u);
                    self.trial_states[k + 1] = crate::derivatives::rk4_step(
                        &self.model,
                        &self.trial_states[k],
                        &self.trial_controls[k],
                        dt,
                    );
                }
                let mut trial_states = std::mem::take(&mut self.trial_states);
                let trial = self.rollout(t0, &self.trial_controls, &mut trial_states);
                self.trial_states = trial_states;
                if let Ok(jt) = trial {
                    let predicted = -(alpha * d1 + alpha * alpha * d2);
                    if jt < j && (predicted <= 0.0 || (j - jt) >= 1e-4 * predicted) {
                        accepted = Some(jt);
                        break;
                    }
                }
                alpha *= 0.5;
            }
            iterations.push(IlqrIteration {
                cost: j,
                gradient_norm,
                mu,
                alpha: if accepted.is_some() { alpha } else { 0.0 },
            });
            match accepted {
                Some(jt) => {
                    std::mem::swap(&mut self.controls, &mut self.trial_controls);
                    std::mem::swap(&mut self.states, &mut self.trial_states);
                    let relative = (j - jt) / j.abs().max(f64::MIN_POSITIVE);
                    j = jt;
                    mu = (mu / 10.0).max(1e-12);
                    if relative < self.settings.relative_tolerance
                        || gradient_norm <= self.settings.gradient_tolerance
                    {
                        break;
                    }
                }
                None => {
                    if gradient_norm <= self.settings.gradient_tolerance
                        || mu * 10.0 > self.settings.mu_max
                    {
                        break;
                    }
                    mu = (mu * 10.0).max(1e-6);
                }
            }
        }
        Ok(())
    }

    /// The backward pass with regularization μ; fills the feed-forward terms and gains
    /// and returns the expected-reduction coefficients (Σ kᵀQ_u, Σ ½kᵀQ_uu k), or
    /// `None` if a control QP is not convex.
    fn backward(&mut self, t0: f64, mu: f64) -> Option<(f64, f64)> {
        let n = self.horizon.steps();
        let dt = self.horizon.dt();
        let t_final = t0 + n as f64 * dt;
        let (mut vx, mut vxx) = self
            .cost
            .terminal_cost_gradient_hessian(t_final, &self.states[n]);
        let (mut d1, mut d2) = (0.0, 0.0);
        let r = self.control_weight;
        for k in (0..n).rev() {
            let t = t0 + k as f64 * dt;
            let (a, b) = (&self.a[k], &self.b[k]);
            let u = self.controls[k];
            let (gradient, hessian) = self.cost.state_cost_gradient_hessian(t, &self.states[k]);
            let lx = gradient * dt;
            let lu = r * (u - self.cost.control_reference(t)) * dt;
            let qx = lx + a.tr_mul(&vx);
            let qu = lu + b.tr_mul(&vx);
            let qxx = hessian * dt + a.tr_mul(&(vxx * a));
            let vxx_reg = vxx + SMatrix::<f64, NX, NX>::identity() * mu;
            let quu = r * dt + b.tr_mul(&(vxx_reg * b));
            let qux = b.tr_mul(&(vxx_reg * a));
            quu.cholesky()?;
            let model = QuadraticModel {
                v: SVector::zeros(),
                gradient: qu,
                hessian: quu,
            };
            let (kff, free) = match &self.bounds {
                Some((lo, hi)) => {
                    let kff = model.minimize_in_box(&(lo - u), &(hi - u));
                    let mut free = [true; NU];
                    for i in 0..NU {
                        let slack = 1e-10 * (1.0 + lo[i].abs().max(hi[i].abs()));
                        free[i] = kff[i] > lo[i] - u[i] + slack && kff[i] < hi[i] - u[i] - slack;
                    }
                    (kff, free)
                }
                None => (model.minimizer()?, [true; NU]),
            };
            // Feedback on the free inputs only: K_f = −Q_uu,ff⁻¹ Q_ux,f.
            let mut masked = SMatrix::<f64, NU, NU>::identity();
            let mut rhs = SMatrix::<f64, NU, NX>::zeros();
            for i in 0..NU {
                if !free[i] {
                    continue;
                }
                for j in 0..NU {
                    masked[(i, j)] = if free[j] { quu[(i, j)] } else { 0.0 };
                }
                rhs.set_row(i, &(-qux.row(i)));
            }
            let gain = masked.cholesky()?.solve(&rhs);
            if kff.iter().chain(gain.iter()).any(|v| !v.is_finite()) {
                return None;
            }
            self.feedforward[k] = kff;
            self.gains[k] = gain;
            d1 += kff.dot(&qu);
            d2 += 0.5 * kff.dot(&(quu * kff));
            vx = qx + gain.tr_mul(&(quu * kff)) + gain.tr_mul(&qu) + qux.tr_mul(&kff);
            vxx = qxx + gain.tr_mul(&(quu * gain)) + gain.tr_mul(&qux) + qux.tr_mul(&gain);
            vxx = (vxx + vxx.transpose()) * 0.5;
        }
        (d1.is_finite() && d2.is_finite()).then_some((d1, d2))
    }

    /// ‖∇ᵤJ‖ of the discretized objective by the discrete adjoint
    /// λ_N = ∇m, λ_k = ∇ₓℓ_k + A_kᵀλ_{k+1}, ∇_{u_k}J = ∇ᵤℓ_k + B_kᵀλ_{k+1}, with the
    /// components that push against an active bound set to zero.
    fn projected_gradient_norm(&self, t0: f64) -> f64 {
        let n = self.horizon.steps();
        let dt = self.horizon.dt();
        let mut lambda = self
            .cost
            .terminal_cost_gradient(t0 + n as f64 * dt, &self.states[n]);
        let mut sum = 0.0;
        for k in (0..n).rev() {
            let t = t0 + k as f64 * dt;
            let mut g =
                self.control_weight * (self.controls[k] - self.cost.control_reference(t)) * dt
                    + self.b[k].tr_mul(&lambda);
            if let Some((lo, hi)) = &self.bounds {
                for i in 0..NU {
                    let u = self.controls[k][i];
                    if (u <= lo[i] && g[i] > 0.0) || (u >= hi[i] && g[i] < 0.0) {
                        g[i] = 0.0;
                    }
                }
            }
            sum += g.norm_squared();
            lambda =
                self.cost.state_cost_gradient(t, &self.states[k]) * dt + self.a[k].tr_mul(&lambda);
        }
        sum.sqrt()
    }

    /// The discretized objective's gradient with respect to every control, by the
    /// discrete adjoint (unprojected): for optimality checks.
    pub fn control_gradient(&self) -> Vec<SVector<f64, NU>> {
        let n = self.horizon.steps();
        let dt = self.horizon.dt();
        let mut lambda = self
            .cost
            .terminal_cost_gradient(n as f64 * dt, &self.states[n]);
        let mut out = vec![SVector::zeros(); n];
        for k in (0..n).rev() {
            let t = k as f64 * dt;
            let (_, a, b) = self
                .model
                .rk4_step_jacobians(&self.states[k], &self.controls[k], dt);
            out[k] = self.control_weight * (self.controls[k] - self.cost.control_reference(t)) * dt
                + b.tr_mul(&lambda);
            lambda = self.cost.state_cost_gradient(t, &self.states[k]) * dt + a.tr_mul(&lambda);
        }
        out
    }

    /// One MPC step: `iterations` iterations on the horizon that starts at absolute
    /// time `t0` in state `x`, warm-started from the current controls; returns the
    /// horizon cost before the iterations. The caller applies `controls()[..]` and
    /// shifts with [`shift`](Self::shift).
    ///
    /// # Errors
    /// As [`solve`](Self::solve).
    pub fn mpc_step(
        &mut self,
        t0: f64,
        x: &SVector<f64, NX>,
        iterations: usize,
        log: &mut Vec<IlqrIteration>,
    ) -> Result<f64, Error> {
        log.clear();
        self.solve_at(t0, x, None, iterations, log)?;
        Ok(log.first().map_or(f64::NAN, |r| r.cost))
    }

    /// Drops the first `cells` controls of the warm start and repeats the last one.
    pub fn shift(&mut self, cells: usize) {
        let n = self.controls.len();
        let cells = cells.min(n);
        if cells == 0 {
            return;
        }
        let last = self.controls[n - 1];
        self.controls.rotate_left(cells);
        self.controls[n - cells..].fill(last);
    }

    /// Receding-horizon iLQR (MPC): every sample time, `iterations` iterations
    /// warm-started from the previous solution shifted by one sample, then the plant
    /// advances one sample under the first controls.
    ///
    /// # Errors
    /// [`Error::InvalidArgument`] for a sample time that is not a positive multiple of
    /// dt or a duration that is not a whole number of samples; errors of the solve;
    /// [`Error::Diverged`] if the plant diverges.
    pub fn run_mpc<P>(
        &mut self,
        plant: &P,
        x0: SVector<f64, NX>,
        duration: f64,
        sample_time: f64,
        iterations: usize,
    ) -> Result<crate::controller::ClosedLoop<NX, NU>, Error>
    where
        P: ControlAffine<NX, NU>,
    {
        self.run_mpc_measured(plant, x0, duration, sample_time, iterations, |_, x| *x, 0)
    }

    /// [`run_mpc`](Self::run_mpc) where each step sees `measure(t, x)` instead of the
    /// plant's state and the plant receives the control `delay` samples late (as
    /// [`NeedleController::run_measured`](crate::NeedleController::run_measured)).
    ///
    /// # Errors
    /// As [`run_mpc`](Self::run_mpc); [`Error::NonFinite`] for a non-finite measurement.
    #[allow(clippy::too_many_arguments)]
    pub fn run_mpc_measured<P>(
        &mut self,
        plant: &P,
        x0: SVector<f64, NX>,
        duration: f64,
        sample_time: f64,
        iterations: usize,
        measure: impl FnMut(f64, &SVector<f64, NX>) -> SVector<f64, NX>,
        delay: usize,
    ) -> Result<crate::controller::ClosedLoop<NX, NU>, Error>
    where
        P: ControlAffine<NX, NU>,
    {
        let dt = self.horizon.dt();
        let cells = sample_time / dt;
        let samples = duration / sample_time;
        let whole = |v: f64| v.is_finite() && v >= 1.0 - 1e-9 && (v - v.round()).abs() <= 1e-9 * v;
        if !whole(cells)
            || !whole(samples)
            || cells.round() as usize > self.horizon.steps()
            || samples.round() > crate::controller::MAX_SAMPLES as f64
        {
            return Err(Error::InvalidArgument {
                what: "MPC timing",
                reason: format!(
                    "sample time {sample_time} must be a whole multiple of dt {dt} within the horizon, \
                     and duration {duration} a whole number of samples"
                ),
            });
        }
        let mut mpc = self.receding(sample_time)?.with_iterations(iterations);
        crate::controller::run_receding_horizon(
            &mut mpc,
            plant,
            x0,
            duration,
            measure,
            delay,
            |_, _| {},
        )
    }

    /// The solver as a receding-horizon controller (iLQR-MPC) with one sample every
    /// `sample_time` and [`IlqrSettings::mpc_iterations`] iterations per sample, for
    /// [`run_receding_horizon`](crate::controller::run_receding_horizon) or a loop of
    /// one's own.
    ///
    /// # Errors
    /// [`Error::InvalidArgument`] for a sample time that is not a positive whole
    /// multiple of dt within the horizon.
    pub fn receding(&mut self, sample_time: f64) -> Result<IlqrMpc<'_, S, NX, NU, C>, Error> {
        let dt = self.horizon.dt();
        let cells = sample_time / dt;
        if !(cells.is_finite()
            && cells >= 1.0 - 1e-9
            && (cells - cells.round()).abs() <= 1e-9 * cells)
            || cells.round() as usize > self.horizon.steps()
        {
            return Err(Error::InvalidArgument {
                what: "MPC sample time",
                reason: format!(
                    "{sample_time} must be a whole multiple of dt {dt} within the horizon"
                ),
            });
        }
        let iterations = self.settings.mpc_iterations;
        Ok(IlqrMpc {
            cells: cells.round() as usize,
            sample_time,
            iterations,
            log: Vec::with_capacity(iterations),
            solver: self,
        })
    }
}

/// iLQR as MPC: each sample, a fixed number of iterations warm-started from the
/// previous plan shifted by one sample ([`Ilqr::receding`]).
#[derive(Debug)]
pub struct IlqrMpc<'a, S, const NX: usize, const NU: usize, C = QuadraticCost<NX, NU>> {
    solver: &'a mut Ilqr<S, NX, NU, C>,
    cells: usize,
    sample_time: f64,
    iterations: usize,
    log: Vec<IlqrIteration>,
}

impl<S, C, const NX: usize, const NU: usize> IlqrMpc<'_, S, NX, NU, C> {
    /// Runs `iterations` iterations per sample instead of the settings' count.
    pub fn with_iterations(mut self, iterations: usize) -> Self {
        self.iterations = iterations;
        self.log.reserve(iterations);
        self
    }

    /// The iterations of the last sample.
    pub fn last_iterations(&self) -> &[IlqrIteration] {
        &self.log
    }
}

impl<S, C, const NX: usize, const NU: usize> crate::controller::RecedingHorizon<NX, NU>
    for IlqrMpc<'_, S, NX, NU, C>
where
    S: ControlAffine<NX, NU>,
    C: Cost<NX, NU>,
{
    /// The horizon cost before the sample's iterations.
    type Report = f64;
    type Cost = C;

    fn cost(&self) -> &C {
        &self.solver.cost
    }

    fn dt(&self) -> f64 {
        self.solver.horizon.dt()
    }

    fn sample_cells(&self) -> usize {
        self.cells
    }

    fn sample_time(&self) -> f64 {
        self.sample_time
    }

    fn plan(&mut self, t: f64, x: &SVector<f64, NX>) -> Result<f64, Error> {
        self.solver.mpc_step(t, x, self.iterations, &mut self.log)
    }

    fn horizon_cost(report: &f64) -> f64 {
        *report
    }

    fn planned_controls(&self) -> &[SVector<f64, NU>] {
        &self.solver.controls
    }

    fn recede(&mut self) {
        self.solver.shift(self.cells);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_models::{Pendulum, pendulum_swing_up_cost};

    /// The AVX2 build of the iterations must compute what the portable one computes,
    /// bit for bit (30 iterations of the pendulum swing-up, compared printed exactly).
    #[cfg(all(target_arch = "x86_64", feature = "avx2"))]
    #[test]
    fn the_avx2_iterations_and_the_portable_ones_agree_bit_for_bit() {
        if !std::arch::is_x86_feature_detected!("avx2") {
            eprintln!("no AVX2 on this processor: only the portable iterations exist here");
            return;
        }
        let horizon = Horizon::new(2.0, 0.01).unwrap();
        let bounds = Some((SVector::from([-2.0]), SVector::from([2.0])));
        let solver = Ilqr::new(Pendulum, pendulum_swing_up_cost(), horizon, bounds).unwrap();
        let x0 = SVector::from([0.0, 0.0]);
        let traces = [false, true].map(|avx2| {
            let mut s = solver.clone();
            let mut log = Vec::new();
            if avx2 {
                // SAFETY: AVX2 was detected above.
                unsafe { s.solve_at_with_avx2(0.0, &x0, None, 30, &mut log) }.unwrap();
            } else {
                s.solve_at_portable(0.0, &x0, None, 30, &mut log).unwrap();
            }
            format!("{log:?}\n{:?}", s.controls)
        });
        assert!(
            traces[0].matches("IlqrIteration").count() >= 3,
            "{}",
            traces[0]
        );
        assert_eq!(traces[0], traces[1]);
    }
}
