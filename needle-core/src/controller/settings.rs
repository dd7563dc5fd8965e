//! The settings of a controller and the builder that validates them.

use super::{
    Acceptance, ApplicationTime, FailurePolicy, LineSearch, NeedleController, NonConvexPolicy,
    Order, Window,
};
use crate::control_law::LawPoint;
use crate::cost::{Cost, QuadraticCost, check_cost_for_model};
use crate::error::Error;
use crate::horizon::Horizon;
use crate::integrate;
use crate::layout::DriftAndFields;
use crate::policy::{DefaultPolicy, OpenLoop};
use crate::system::ControlAffine;
use nalgebra::{SMatrix, SVector};

/// The settings a builder takes as given.
#[derive(Clone, Debug)]
pub(super) struct Options<const NU: usize> {
    pub(super) order: Order,
    pub(super) lambda: f64,
    pub(super) bounds: Option<(SVector<f64, NU>, SVector<f64, NU>)>,
    pub(super) line_search: LineSearch,
    pub(super) application_time: ApplicationTime,
    pub(super) window: Window,
    pub(super) clipped_newton: bool,
    pub(super) non_convex: NonConvexPolicy,
    pub(super) tolerance: f64,
    pub(super) failure: FailurePolicy,
    pub(super) reuse_rollout: bool,
    pub(super) step_budget: Option<std::time::Duration>,
    pub(super) actions_per_sample: usize,
    /// `None`: the default for the policy, resolved in `build`.
    pub(super) negligible_decrease: Option<f64>,
    pub(super) acceptance: Acceptance,
    pub(super) skip_omega_when_negligible: bool,
}

/// The validated settings of a built controller: the builder's options plus the grid.
#[derive(Clone, Debug)]
pub(super) struct Settings<const NU: usize> {
    pub(super) options: Options<NU>,
    pub(super) horizon: Horizon,
    pub(super) sample_time: f64,
    /// The resolved [`NeedleControllerBuilder::negligible_decrease`].
    pub(super) negligible_decrease: f64,
}

/// Builds a [`NeedleController`], validating every setting in [`build`](Self::build).
#[derive(Clone, Debug)]
pub struct NeedleControllerBuilder<
    S,
    const NX: usize,
    const NU: usize,
    C = QuadraticCost<NX, NU>,
    P = OpenLoop,
> {
    pub(super) model: S,
    pub(super) cost: C,
    pub(super) policy: P,
    pub(super) horizon: f64,
    pub(super) dt: f64,
    pub(super) sample_time: Option<f64>,
    pub(super) options: Options<NU>,
}

impl<S, C, P, const NX: usize, const NU: usize> NeedleControllerBuilder<S, NX, NU, C, P>
where
    S: ControlAffine<NX, NU>,
    C: Cost<NX, NU>,
    P: DefaultPolicy<NX, NU>,
{
    /// The default control u₁ = μ(t, x) that actions are inserted into (default
    /// [`OpenLoop`], the paper's: the stored actions, zero elsewhere). With a feedback
    /// policy (an [`Lqr`](crate::policy::Lqr) at the goal, a PD law, your own) the
    /// nominal rollout simulates the closed loop — in each cell the stored action where
    /// one covers it, else μ(t, x) clamped to the box — the adjoints integrate along it
    /// with the policy's terms, and the plant receives the policy's control where no
    /// action is stored ([`controls`](NeedleController::controls)).
    ///
    /// Under a feedback policy, first order's
    /// [`SensitivityGuidedDuration`](super::LineSearch::SensitivityGuidedDuration)
    /// searches as [`Duration`](super::LineSearch::Duration) does (its forward
    /// sensitivity is the open loop's).
    pub fn default_policy<Q: DefaultPolicy<NX, NU>>(
        self,
        policy: Q,
    ) -> NeedleControllerBuilder<S, NX, NU, C, Q> {
        NeedleControllerBuilder {
            model: self.model,
            cost: self.cost,
            policy,
            horizon: self.horizon,
            dt: self.dt,
            sample_time: self.sample_time,
            options: self.options,
        }
    }

    /// First or second order (default second).
    pub fn order(mut self, order: Order) -> Self {
        self.options.order = order;
        self
    }
    /// The horizon length T in seconds (default 1.2).
    pub fn horizon(mut self, length: f64) -> Self {
        self.horizon = length;
        self
    }
    /// The integration step dt (default 0.01 s).
    pub fn dt(mut self, dt: f64) -> Self {
        self.dt = dt;
        self
    }
    /// The sample time tₛ of the receding-horizon loop, a multiple of dt (default dt).
    pub fn sample_time(mut self, ts: f64) -> Self {
        self.sample_time = Some(ts);
        self
    }
    /// λ₀, the duration the second-order model is built for (default 1e-3 s).
    pub fn lambda(mut self, lambda: f64) -> Self {
        self.options.lambda = lambda;
        self
    }
    /// Input bounds u_min ≤ u ≤ u_max (default none).
    pub fn bounds(mut self, u_min: SVector<f64, NU>, u_max: SVector<f64, NU>) -> Self {
        self.options.bounds = Some((u_min, u_max));
        self
    }
    /// The line search (default [`LineSearch::SensitivityGuidedDuration`]: durations
    /// 0.1·½ʲ s, j ≤ 12, c = 1e-3, starting at the first within 4× of what the
    /// second-order model of the action accepts — its MIH for second order, a
    /// forward-sensitivity estimate of it for first order).
    pub fn line_search(mut self, line_search: LineSearch) -> Self {
        self.options.line_search = line_search;
        self
    }
    /// How τ is chosen (default: minimize the model over the horizon).
    pub fn application_time(mut self, application_time: ApplicationTime) -> Self {
        self.options.application_time = application_time;
        self
    }
    /// Where actions are stored (default [`Window::Centered`]).
    pub fn window(mut self, window: Window) -> Self {
        self.options.window = window;
        self
    }
    /// The paper's literal Algorithm 1 for second order: take the unconstrained
    /// minimizer (9) and clip it to the bounds, instead of minimizing the model over
    /// the bounds box (default false).
    pub fn clipped_newton(mut self, clipped: bool) -> Self {
        self.options.clipped_newton = clipped;
        self
    }
    /// What to do where the second-order model has no minimizer (default
    /// [`NonConvexPolicy::FirstOrderFallback`]).
    pub fn non_convex(mut self, policy: NonConvexPolicy) -> Self {
        self.options.non_convex = policy;
        self
    }
    /// What a run does when a step fails on a non-finite value (default
    /// [`FailurePolicy::Error`]).
    pub fn on_failure(mut self, policy: FailurePolicy) -> Self {
        self.options.failure = policy;
        self
    }
    /// The fixed-horizon mode stops once ‖∇ᵤJ̃‖ ≤ tolerance (default 0: never early).
    pub fn tolerance(mut self, tolerance: f64) -> Self {
        self.options.tolerance = tolerance;
        self
    }
    /// A compute budget per step (default none): once a step has run this long, its
    /// line search simulates no further candidate and keeps the best one so far (at
    /// least one candidate is always simulated, so a step still acts). A robot's loop
    /// sets it below its sample time; the step reports when it was hit
    /// ([`StepReport::budget_exhausted`](crate::controller::StepReport::budget_exhausted)). Timing changes the result: with a budget,
    /// runs are no longer reproducible bit for bit.
    pub fn step_budget(mut self, budget: std::time::Duration) -> Self {
        self.options.step_budget = Some(budget);
        self
    }
    /// How many actions a receding-horizon loop ([`run`](NeedleController::run) and
    /// the other drivers, [`RecedingHorizon::plan`](crate::RecedingHorizon::plan))
    /// computes and stores per sample (default 1: Algorithm 1). Each further action is
    /// one more [`step`](NeedleController::step) from the same measured state,
    /// improving on the control the previous one stored; they stop early once a step
    /// is not accepted. The compute per sample grows about linearly with it.
    pub fn actions_per_sample(mut self, actions: usize) -> Self {
        self.options.actions_per_sample = actions;
        self
    }
    /// The decrease too small to search for, as a fraction of J₀ (default
    /// [`NEGLIGIBLE_DECREASE_WITH_FEEDBACK`](super::NEGLIGIBLE_DECREASE_WITH_FEEDBACK)
    /// under a feedback [`default_policy`](Self::default_policy), 0 under the open-loop
    /// default): a step whose chosen action promises, to first order over the line
    /// search's longest duration d₀, a decrease −MIG·d₀ below `ratio`·J₀ runs no line
    /// search and stores nothing, so the default control stands.
    ///
    /// Near a goal that a feedback policy holds, what is left to gain is J's
    /// nonlinearity, orders of magnitude below J₀, and below what a simulation can
    /// resolve once J₀ itself is small: every candidate of the line search would be
    /// simulated only to be rejected. With 0, every step whose action promises any
    /// decrease searches (the paper's Algorithm 1).
    pub fn negligible_decrease(mut self, ratio: f64) -> Self {
        self.options.negligible_decrease = Some(ratio);
        self
    }
    /// Whether a second-order step may first integrate ρ alone and stop there when even
    /// the first-order bound shows its decrease [negligible](Self::negligible_decrease)
    /// (default true; it acts only where the negligible decrease is above 0, after a
    /// step that was negligible, with R positive definite, and where the second-order
    /// action cannot fail on a non-convex model).
    ///
    /// For any u, MIG(u) = σᵀ(u − v) + ½(u − v)ᵀR(u − v) with σ = hᵀρ + R(v − u_ref), so
    /// no action in the box, the second-order one included, has a MIG below this convex
    /// quadratic's minimum over the box (−½σᵀR⁻¹σ without one). When that minimum's
    /// decrease over d₀ is below `negligible_decrease`·J₀ (less 0.1 % for rounding) at
    /// every candidate node, the step would store nothing whatever Ω is; Ω, the second
    /// derivatives of the model and the quadratic models are then not computed. The closed loop is the same as
    /// without the skip; only the step's report differs: it carries the first-order
    /// action at τ ([`ActionKind::FirstOrder`](super::ActionKind::FirstOrder), MIH 0).
    /// A step after a non-negligible one integrates ρ and Ω together, as without the
    /// skip, so that a step that does search pays for ρ once.
    pub fn skip_omega_when_negligible(mut self, skip: bool) -> Self {
        self.options.skip_omega_when_negligible = skip;
        self
    }
    /// Which candidates a step may store (default [`Acceptance::Decrease`]: any that
    /// lowers J; [`Acceptance::Contractive`] adds iSAC's test against the previous
    /// step's prediction).
    pub fn acceptance(mut self, acceptance: Acceptance) -> Self {
        self.options.acceptance = acceptance;
        self
    }
    /// Whether a step may reuse the trajectory the previous step predicted instead of
    /// simulating the default control again (default true).
    ///
    /// After each step the controller keeps the states and per-step running costs of
    /// the trajectory under its new default control. If the next step starts at the
    /// state that trajectory predicts for its time, bit for bit, with the default
    /// control only moved on by [`advance`](NeedleController::advance) (or not at
    /// all, as in [`optimize`](NeedleController::optimize)), and the cost is
    /// [time-invariant](Cost::is_time_invariant), the nominal rollout is those
    /// states and costs plus a simulation of the new end of the horizon: exactly the
    /// numbers a full simulation would give, so turning this off changes no result,
    /// only the time. It applies when the plant is the model itself, as in
    /// [`run`](NeedleController::run) and every simulation study; a measured state
    /// from a real plant (or noise, a delay, another plant) never matches, and the
    /// step simulates in full.
    pub fn reuse_rollout(mut self, reuse: bool) -> Self {
        self.options.reuse_rollout = reuse;
        self
    }

    /// Validates the settings and allocates every buffer of the controller.
    ///
    /// # Errors
    /// [`Error::InvalidArgument`] for an invalid horizon, a sample time that is not a
    /// positive multiple of dt no longer than the horizon, λ₀ not finite and > 0, a bad
    /// line search or a fixed τ outside [0, T); [`Error::InvalidBounds`] for min > max
    /// or NaN bounds; [`Error::InvalidWeight`] for a cost whose R is not finite,
    /// symmetric and positive semidefinite; [`Error::NamesMismatch`] for a cost that
    /// names states or inputs other than the model's.
    pub fn build(self) -> Result<NeedleController<S, NX, NU, C, P>, Error> {
        check_cost_for_model::<S, C, NX, NU>(&self.model, &self.cost)?;
        let invalid = |what: &'static str, reason: String| Error::InvalidArgument { what, reason };
        let horizon = Horizon::new(self.horizon, self.dt)?;
        let ts = self.sample_time.unwrap_or(self.dt);
        if !ts.is_finite() || ts <= 0.0 || ts > horizon.length() * (1.0 + 1e-12) {
            return Err(invalid(
                "sample time",
                format!(
                    "{ts} must be > 0 and no longer than the horizon {}",
                    horizon.length()
                ),
            ));
        }
        let ratio = ts / self.dt;
        if (ratio - ratio.round()).abs() > 1e-9 * ratio.max(1.0) || ratio.round() < 1.0 {
            return Err(invalid(
                "sample time",
                format!("{ts} is not a whole multiple of dt = {}", self.dt),
            ));
        }
        if self.options.actions_per_sample == 0 {
            return Err(invalid(
                "actions per sample",
                "at least one action per sample".to_owned(),
            ));
        }
        if !self.options.lambda.is_finite() || self.options.lambda <= 0.0 {
            return Err(invalid(
                "lambda",
                format!("{} must be finite and > 0", self.options.lambda),
            ));
        }
        crate::system::validate_input_bounds(self.options.bounds.as_ref())?;
        if self.options.order == Order::First && self.cost.control_weight().cholesky().is_none() {
            return Err(Error::InvalidWeight {
                which: "R",
                reason: "is not positive definite: the first-order action u = u_ref − R⁻¹hᵀρ \
                         needs it (a singular R is meaningful only for second order in a box)"
                    .into(),
            });
        }
        let (initial, trust, halvings, armijo) = match self.options.line_search {
            LineSearch::Duration {
                initial,
                halvings,
                armijo,
            } => (initial, 1.0, halvings, armijo),
            LineSearch::ModelGuidedDuration {
                initial,
                halvings,
                armijo,
                trust,
            }
            | LineSearch::SensitivityGuidedDuration {
                initial,
                halvings,
                armijo,
                trust,
            } => (initial, trust, halvings, armijo),
            LineSearch::Magnitude { halvings, armijo } => (1.0, 1.0, halvings, armijo),
        };
        if !initial.is_finite() || initial <= 0.0 {
            return Err(invalid(
                "line search",
                format!("initial duration {initial} must be > 0"),
            ));
        }
        if trust.is_nan() || trust < 1.0 {
            return Err(invalid(
                "line search",
                format!("trust factor {trust} must be ≥ 1"),
            ));
        }
        if halvings > 60 || !(0.0..1.0).contains(&armijo) {
            return Err(invalid(
                "line search",
                format!("halvings {halvings} must be ≤ 60 and armijo {armijo} in [0, 1)"),
            ));
        }
        if let ApplicationTime::Fixed(tau) = self.options.application_time
            && (!tau.is_finite() || tau < 0.0 || tau >= horizon.length())
        {
            return Err(Error::OutsideHorizon {
                tau,
                length: horizon.length(),
            });
        }
        if self.options.tolerance.is_nan() || self.options.tolerance < 0.0 {
            return Err(invalid(
                "tolerance",
                format!("{} must be ≥ 0", self.options.tolerance),
            ));
        }
        let negligible_decrease = match self.options.negligible_decrease {
            Some(ratio) if !ratio.is_finite() || ratio < 0.0 => {
                return Err(invalid(
                    "negligible decrease",
                    format!("{ratio} must be finite and ≥ 0"),
                ));
            }
            Some(ratio) => ratio,
            None if self.policy.is_feedback() => super::NEGLIGIBLE_DECREASE_WITH_FEEDBACK,
            None => 0.0,
        };
        let n = horizon.steps();
        let x0 = SVector::<f64, NX>::zeros();
        let adjoint_workspace = integrate::AdjointWorkspace::new(&self.model);
        let policy_share = if self.policy.is_feedback() { 1.0 } else { 0.0 };
        Ok(NeedleController {
            settings: Settings {
                options: self.options,
                horizon,
                sample_time: ts,
                negligible_decrease,
            },
            model: self.model,
            policy: self.policy,
            shares: vec![policy_share; n],
            candidate_shares: vec![0.0; n],
            best_candidate_shares: vec![0.0; n],
            applied: vec![SVector::zeros(); n],
            node_laws: vec![LawPoint::constant(SVector::zeros()); n + 1],
            control_weight: self.cost.control_weight(),
            control_weight_factor: self.cost.control_weight().cholesky(),
            cost: self.cost,
            controls: vec![SVector::zeros(); n],
            candidate: vec![SVector::zeros(); n],
            best_candidate: vec![SVector::zeros(); n],
            states: vec![x0; n + 1],
            candidate_states: vec![x0; n + 1],
            rho: vec![SVector::zeros(); n + 1],
            omega: vec![SMatrix::zeros(); n + 1],
            node_points: vec![DriftAndFields::zeros(); n + 1],
            node_jacobians: vec![0.0; (n + 1) * adjoint_workspace.layout.jacobian_len()],
            node_gradients: vec![SVector::zeros(); n + 1],
            running_before: vec![0.0; n + 1],
            running_increments: vec![0.0; n],
            candidate_increments: vec![0.0; n],
            best_candidate_states: vec![x0; n + 1],
            best_candidate_increments: vec![0.0; n],
            prediction: None,
            last_prediction: None,
            last_step_negligible: false,
            last_bound_failed: false,
            contractive_bound: f64::INFINITY,
            adjoint_workspace,
        })
    }
}
