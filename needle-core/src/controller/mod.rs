//! Algorithm 1 of the paper for both orders, in a fixed-horizon and a receding-horizon
//! mode, sharing one control step.
//!
//! One step: simulate x, ρ (and for second order Ω) under the default control; compute
//! the action at every grid time (first order: eq. 10 saturated; second order: the
//! quadratic model (7) minimized exactly over the input bounds); choose the
//! application time τ that minimizes the model; line-search the action's duration (or
//! magnitude) with an Armijo test on the simulated cost; store the action in the
//! window around τ, where it becomes part of the default control.

mod drivers;
mod observer;
mod receding;
mod settings;
mod step;

pub use observer::{CsvObserver, Observer};
pub use receding::{RecedingHorizon, run_receding_horizon, run_receding_horizon_until};
pub use settings::NeedleControllerBuilder;

use crate::control_law::LawPoint;
use crate::cost::{Cost, QuadraticCost};
use crate::error::Error;
use crate::horizon::Horizon;
use crate::integrate;
use crate::layout::DriftAndFields;
use crate::policy::{DefaultPolicy, OpenLoop};
use crate::system::ControlAffine;
use nalgebra::{SMatrix, SVector};
use settings::{Options, Settings};

/// Which model of the cost the actions minimize.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Order {
    /// First-order needle variations: u = −R⁻¹hᵀρ (eq. 10), τ minimizing (6).
    First,
    /// Second-order needle variations: the quadratic model (7) with the MIH, τ
    /// minimizing it.
    Second,
}

/// How the application time τ is chosen.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ApplicationTime {
    /// The grid node over the whole horizon where the order's model predicts the
    /// largest decrease.
    MinimizeModel,
    /// A fixed τ, relative to the start of the horizon (the paper's Figs. 4–6 use 0).
    Fixed(f64),
}

/// Where an action of duration d chosen at τ is stored.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Window {
    /// [τ − d/2, τ + d/2], clipped to the horizon (Algorithm 1, step 6).
    Centered,
    /// [τ, τ + d], the one-sided insertion of eq. (2) that the MIG and MIH describe.
    Forward,
}

/// The line search of step 5.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum LineSearch {
    /// Over the duration d = initial·½ʲ, j = 0..=halvings; accept the first candidate
    /// with J < J₀ and J − J₀ ≤ armijo·d·min(MIG, 0), else the best candidate that lowers J.
    Duration {
        /// The first duration tried (s).
        initial: f64,
        /// How many times the duration is halved at most.
        halvings: u32,
        /// The Armijo constant c.
        armijo: f64,
    },
    /// As [`Duration`](Self::Duration), but the halvings start at the first duration
    /// that the second-order model of the chosen action does not rule out: d = initial·½ʲ
    /// is skipped while d > trust·d̂, where d̂ = 2(1 − armijo)·|MIG|/MIH is the longest
    /// duration for which J₀ + d·MIG + ½d²·MIH passes the acceptance test. Needs
    /// MIG < 0 < MIH (a second-order step); otherwise it is `Duration`. Skipped
    /// candidates are not simulated.
    ModelGuidedDuration {
        /// The longest duration considered (s).
        initial: f64,
        /// How many times the duration is halved at most (skipped halvings count).
        halvings: u32,
        /// The Armijo constant c.
        armijo: f64,
        /// How far (a factor ≥ 1) beyond the model's d̂ a duration is still tried.
        trust: f64,
    },
    /// As [`ModelGuidedDuration`](Self::ModelGuidedDuration), and for first order too:
    /// where the step computes no Ω, the MIH of the chosen action is estimated by one
    /// forward sensitivity instead — δẋ = Dₓf₁·δx from δx(τ) = f₂ − f₁ along the nominal
    /// trajectory (Heun's method on the grid, Dₓf₁ at the nodes), so that
    /// (f₂ − f₁)ᵀΩ(τ)(f₂ − f₁) ≈ δx(t_f)ᵀ∇²m·δx(t_f) + ∫ δxᵀ∇²ℓ·δx dt (the trapezoid
    /// rule): Ω without its Σᵢ ρᵢ·D²ₓf₁ⁱ term, a Gauss–Newton curvature, at the cost of
    /// a fraction of one simulation. Over a feedback default policy μ the sensitivity
    /// follows its closed loop (Dₓf₁ = Dₓf + h·Dₓμ, ∇²ℓ₁ = ∇²ℓ + DₓμᵀRDₓμ). The other
    /// terms of eq. (5) are exact. Second order uses its MIH, as `ModelGuidedDuration`
    /// does.
    SensitivityGuidedDuration {
        /// The longest duration considered (s).
        initial: f64,
        /// How many times the duration is halved at most (skipped halvings count).
        halvings: u32,
        /// The Armijo constant c.
        armijo: f64,
        /// How far (a factor ≥ 1) beyond the model's d̂ a duration is still tried.
        trust: f64,
    },
    /// Over the magnitude u = v + γ(u* − v), γ = ½ʲ, for a window of duration λ₀ (the
    /// paper's near-equilibrium examples); same acceptance test with d = λ₀.
    Magnitude {
        /// How many times γ is halved at most.
        halvings: u32,
        /// The Armijo constant c.
        armijo: f64,
    },
}

/// Which candidates of the line search a step may store.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Acceptance {
    /// An action is stored if it lowers J below J₀, the cost of the default control
    /// over this horizon (Algorithm 1).
    #[default]
    Decrease,
    /// iSAC's contractive test (Tzorakoleftherakis and Murphey, "Iterative Sequential
    /// Action Control for Stable, Model-Based Control of Nonlinear Systems",
    /// arXiv:1706.08932): as [`Decrease`](Self::Decrease), and the action's J must
    /// also be no higher than the J the previous step predicted (its
    /// [`cost_after`](StepReport::cost_after)), so that the predicted costs of a
    /// receding-horizon loop never rise through an action. "Previous" is a step at the
    /// same time (another action of the sample) or one sample time earlier; after
    /// [`reset`](NeedleController::reset), a gap or a step back in time, the next step
    /// is tested as under `Decrease`. Where the default control's own J₀ already lies
    /// above the bound (a disturbance, a model error), no action passes and the default
    /// control stands for that sample.
    Contractive,
}

/// What a second-order controller does when the quadratic model has no minimizer.
///
/// With input bounds the model is minimized exactly over the bounds box, convex or not,
/// so this only applies without bounds or with [`NeedleControllerBuilder::clipped_newton`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NonConvexPolicy {
    /// Use the (saturated) first-order action at that τ; the step reports
    /// [`ActionKind::FirstOrderFallback`].
    FirstOrderFallback,
    /// Return [`Error::NotConvex`] from the step.
    Error,
}

/// What a receding-horizon run does when a step fails on a non-finite value.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FailurePolicy {
    /// The run returns the step's error.
    Error,
    /// The plant receives the stored default control for that sample; the failure is
    /// reported to the observer and listed in [`ClosedLoop::fallbacks`].
    KeepDefaultControl,
}

/// Which formula produced an action.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ActionKind {
    /// Eq. (10), saturated. A second-order controller reports it for a step that
    /// [skipped Ω](NeedleControllerBuilder::skip_omega_when_negligible) (nothing stored).
    FirstOrder,
    /// The minimizer of the quadratic model (7) (eq. 9), over the bounds box if any.
    SecondOrder,
    /// A second-order controller fell back to eq. (10) where (7) was not convex.
    FirstOrderFallback,
}

/// What one control step did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepReport<const NU: usize> {
    /// Absolute time of the start of the horizon (s).
    pub time: f64,
    /// Absolute application time τ (s).
    pub tau: f64,
    /// The action u.
    pub action: SVector<f64, NU>,
    /// Which formula produced it.
    pub kind: ActionKind,
    /// The duration of the stored window (s); 0 if nothing was stored.
    pub duration: f64,
    /// MIG(u) at τ.
    pub mig: f64,
    /// MIH(u) at τ (0 for first order, which does not compute Ω, and for a step that
    /// [skipped Ω](NeedleControllerBuilder::skip_omega_when_negligible)).
    pub mih: f64,
    /// ‖∇ᵤJ̃‖ at u = v(τ) for the order's model, with λ = λ₀.
    pub gradient_norm: f64,
    /// J over the horizon under the default control.
    pub cost_before: f64,
    /// J over the horizon after the step (= `cost_before` if nothing was accepted).
    pub cost_after: f64,
    /// Whether an action was stored.
    pub accepted: bool,
    /// How many candidates the line search simulated (in full or until their running
    /// cost ruled them out); durations a [`LineSearch::ModelGuidedDuration`] skipped are
    /// not counted.
    pub line_search_trials: u32,
    /// Whether the line search stopped early because the step used up its
    /// [`step_budget`](NeedleControllerBuilder::step_budget).
    pub budget_exhausted: bool,
}

/// One iteration of the fixed-horizon mode.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct IterationRecord<const NU: usize> {
    /// The iteration, from 0.
    pub iteration: usize,
    /// J at the start of the iteration.
    pub cost: f64,
    /// ‖∇ᵤJ̃‖ at the chosen τ.
    pub gradient_norm: f64,
    /// τ.
    pub tau: f64,
    /// The action.
    pub action: SVector<f64, NU>,
    /// J after the iteration.
    pub cost_after: f64,
}

/// The result of the fixed-horizon mode.
#[derive(Clone, Debug, PartialEq)]
pub struct FixedHorizonRun<const NU: usize> {
    /// One record per iteration.
    pub iterations: Vec<IterationRecord<NU>>,
    /// The final control, one sample per step of the horizon.
    pub controls: Vec<SVector<f64, NU>>,
    /// J under the final control.
    pub final_cost: f64,
}

/// A closed-loop receding-horizon run.
#[derive(Clone, Debug, PartialEq)]
pub struct ClosedLoop<const NX: usize, const NU: usize> {
    /// Sample times, from 0 to the duration.
    pub times: Vec<f64>,
    /// The plant's state at each sample time.
    pub states: Vec<SVector<f64, NX>>,
    /// The control applied from each sample time (the first control cell of the sample).
    pub controls: Vec<SVector<f64, NU>>,
    /// J over the horizon at each step, under the default control (the cost history).
    pub horizon_costs: Vec<f64>,
    /// ∫₀ᵈ l dt + m(x(d)) along the closed loop, d the duration.
    pub total_cost: f64,
    /// What each step did (one per sample, except the fallbacks).
    pub reports: Vec<StepReport<NU>>,
    /// Steps that failed on a non-finite value and fell back to the default control
    /// (time, error), under [`FailurePolicy::KeepDefaultControl`].
    pub fallbacks: Vec<(f64, Error)>,
}

/// The default [`negligible_decrease`](NeedleControllerBuilder::negligible_decrease)
/// under a feedback default policy: a step skips its line search when its action
/// promises less than this fraction of J₀.
pub const NEGLIGIBLE_DECREASE_WITH_FEEDBACK: f64 = 1e-6;

/// The most sample times one run may have.
pub const MAX_SAMPLES: usize = 100_000_000;

/// The needle-variation controller (Algorithm 1), first or second order.
///
/// # Example
/// ```
/// use needle_core::{ControlAffine, NeedleController, Order, QuadraticCost, Scalar};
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
///     SMatrix::<f64, 1, 1>::new(0.0),
///     SVector::zeros(),
/// )?;
/// let mut controller = NeedleController::builder(Integrator, cost)
///     .order(Order::Second)
///     .horizon(1.0)
///     .bounds(SVector::from([-2.0]), SVector::from([2.0]))
///     .build()?;
/// let run = controller.run(SVector::from([1.0]), 3.0)?;
/// assert!(run.states.last().unwrap()[0].abs() < 0.05);
/// # Ok::<(), needle_core::Error>(())
/// ```
#[derive(Clone, Debug)]
pub struct NeedleController<
    S,
    const NX: usize,
    const NU: usize,
    C = QuadraticCost<NX, NU>,
    P = OpenLoop,
> {
    model: S,
    cost: C,
    /// The default policy that actions are inserted into ([`OpenLoop`]: the paper's).
    policy: P,
    /// The policy's share of each cell's control (1 where no action is stored, 0 where
    /// one covers the cell); all 0 and unused for an open-loop default.
    shares: Vec<f64>,
    candidate_shares: Vec<f64>,
    best_candidate_shares: Vec<f64>,
    /// What the plant receives under a feedback default: each cell's control along the
    /// predicted closed loop (the stored `controls` hold only the actions' share).
    applied: Vec<SVector<f64, NU>>,
    /// A feedback default's control and derivatives at every node of the last rollout.
    node_laws: Vec<LawPoint<NX, NU>>,
    /// R, read from the cost once.
    control_weight: SMatrix<f64, NU, NU>,
    /// R's Cholesky factor, computed once for the first-order action at every node
    /// (`None` where R is not positive definite).
    control_weight_factor: Option<nalgebra::Cholesky<f64, nalgebra::Const<NU>>>,
    settings: Settings<NU>,
    controls: Vec<SVector<f64, NU>>,
    candidate: Vec<SVector<f64, NU>>,
    best_candidate: Vec<SVector<f64, NU>>,
    states: Vec<SVector<f64, NX>>,
    candidate_states: Vec<SVector<f64, NX>>,
    rho: Vec<SVector<f64, NX>>,
    omega: Vec<SMatrix<f64, NX, NX>>,
    /// g and h at every node of the last rollout, from the backward pass.
    node_points: Vec<DriftAndFields<NX, NU>>,
    /// The Jacobian entries of the workspace's layout at every node, node after node.
    node_jacobians: Vec<f64>,
    /// Dₓl(t_k, x_k)ᵀ at every node of the last rollout, from the backward pass.
    node_gradients: Vec<SVector<f64, NX>>,
    /// The running cost of the default control accumulated before each node.
    running_before: Vec<f64>,
    /// The running cost of each step of the default control's rollout, as added.
    running_increments: Vec<f64>,
    /// The running cost of each step of the line-search candidate being simulated.
    candidate_increments: Vec<f64>,
    /// The states of the best line-search candidate so far (from its first cell on).
    best_candidate_states: Vec<SVector<f64, NX>>,
    /// The per-step running costs of the best candidate so far.
    best_candidate_increments: Vec<f64>,
    /// `Some(shift)` when `states` and `running_increments` hold the trajectory under
    /// the default control as it was `shift` cells of [`advance`](Self::advance) ago:
    /// node `shift` of it is node 0 of the current horizon.
    prediction: Option<usize>,
    /// Under [`Acceptance::Contractive`]: the time and predicted J (`cost_after`) of the
    /// last step.
    last_prediction: Option<(f64, f64)>,
    /// Whether the last step's action promised a negligible decrease (so that this
    /// step may try ρ alone first: [`NeedleControllerBuilder::skip_omega_when_negligible`]).
    last_step_negligible: bool,
    /// Whether the last step tried ρ alone and its first-order bound did not show the
    /// decrease negligible (the next step does not try).
    last_bound_failed: bool,
    /// The bound this step's candidates must not exceed besides J₀ (+∞ under
    /// [`Acceptance::Decrease`] or without a previous step to compare with).
    contractive_bound: f64,
    /// The backward pass's view of the model's structure, and its buffers.
    adjoint_workspace: integrate::AdjointWorkspace<NX>,
}

impl<S, C, const NX: usize, const NU: usize> NeedleController<S, NX, NU, C>
where
    S: ControlAffine<NX, NU>,
    C: Cost<NX, NU>,
{
    /// A builder with the defaults of each setting; see its methods. `cost` is any
    /// [`Cost`]: a [`QuadraticCost`], a derived one, or one written by hand.
    pub fn builder(model: S, cost: C) -> NeedleControllerBuilder<S, NX, NU, C> {
        NeedleControllerBuilder {
            model,
            cost,
            policy: OpenLoop,
            horizon: 1.2,
            dt: 0.01,
            sample_time: None,
            options: Options {
                order: Order::Second,
                lambda: 1e-3,
                bounds: None,
                line_search: LineSearch::SensitivityGuidedDuration {
                    initial: 0.1,
                    halvings: 12,
                    armijo: 1e-3,
                    trust: 4.0,
                },
                application_time: ApplicationTime::MinimizeModel,
                window: Window::Centered,
                clipped_newton: false,
                non_convex: NonConvexPolicy::FirstOrderFallback,
                tolerance: 0.0,
                failure: FailurePolicy::Error,
                reuse_rollout: true,
                step_budget: None,
                actions_per_sample: 1,
                negligible_decrease: None,
                acceptance: Acceptance::Decrease,
                skip_omega_when_negligible: true,
            },
        }
    }
}

impl<S, C, P, const NX: usize, const NU: usize> NeedleController<S, NX, NU, C, P>
where
    S: ControlAffine<NX, NU>,
    C: Cost<NX, NU>,
    P: DefaultPolicy<NX, NU>,
{
    /// The model.
    pub fn model(&self) -> &S {
        &self.model
    }
    /// The cost.
    pub fn cost(&self) -> &C {
        &self.cost
    }
    /// The horizon grid.
    pub fn horizon(&self) -> &Horizon {
        &self.settings.horizon
    }
    /// The default policy.
    pub fn policy(&self) -> &P {
        &self.policy
    }
    /// The default control, one sample per step of the horizon, the first sample's
    /// cells first: what the plant receives. Under a feedback
    /// [`default_policy`](NeedleControllerBuilder::default_policy) each cell's control
    /// along the predicted closed loop (the stored actions, and the policy where none
    /// covers the cell), from the last step's state; cell 0 is μ at that state.
    pub fn controls(&self) -> &[SVector<f64, NU>] {
        if self.policy.is_feedback() {
            &self.applied
        } else {
            &self.controls
        }
    }
    /// Forgets every stored action (the default control becomes the policy's, 0 for
    /// the open-loop default) and returns the policy to the mode it was built in
    /// ([`DefaultPolicy::reset_mode`]: a [latched catch](crate::policy::GatedLqr::with_catch)
    /// lets go).
    pub fn reset(&mut self) {
        self.controls.fill(SVector::zeros());
        if self.policy.is_feedback() {
            self.shares.fill(1.0);
            self.applied.fill(SVector::zeros());
        }
        self.policy.reset_mode();
        self.prediction = None;
        self.last_prediction = None;
        self.last_step_negligible = false;
        self.last_bound_failed = false;
    }
}
