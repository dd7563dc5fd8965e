//! Algorithm 1 of the paper for both orders, in a fixed-horizon and a receding-horizon
//! mode, sharing one control step.
//!
//! One step: simulate x, ρ (and for second order Ω) under the default control; compute
//! the action at every grid time (first order: eq. 10 saturated; second order: the
//! quadratic model (7) minimized exactly over the input bounds); choose the
//! application time τ that minimizes the model; line-search the action's duration (or
//! magnitude) with an Armijo test on the simulated cost; store the action in the
//! window around τ, where it becomes part of the default control.

use crate::cost::{Cost, QuadraticCost, check_cost_for_model};
use crate::derivatives::{Derivatives, PointDerivatives};
use crate::error::Error;
use crate::horizon::Horizon;
use crate::integrate::{self, AdjointTrajectory, Record, Simulator};
use crate::mode_insertion::InsertionTerms;
use crate::system::ControlAffine;
use nalgebra::{SMatrix, SVector};
use std::io::Write;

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
    /// candidates are not simulated; the builder's default, with `trust` = 4.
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
    /// Over the magnitude u = v + γ(u* − v), γ = ½ʲ, for a window of duration λ₀ (the
    /// paper's near-equilibrium examples); same acceptance test with d = λ₀.
    Magnitude {
        /// How many times γ is halved at most.
        halvings: u32,
        /// The Armijo constant c.
        armijo: f64,
    },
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
    /// Eq. (10), saturated.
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
    /// MIH(u) at τ (0 for first order, which does not compute Ω).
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

/// The most sample times one run may have.
pub const MAX_SAMPLES: usize = 100_000_000;

/// Reports what a controller does; every method has a default that does nothing.
pub trait Observer<const NU: usize> {
    /// Called after every control step.
    fn on_step(&mut self, _report: &StepReport<NU>) {}
    /// Called after every iteration of the fixed-horizon mode.
    fn on_iteration(&mut self, _record: &IterationRecord<NU>) {}
    /// Called when a step failed on a non-finite value and the plant got the default
    /// control instead ([`FailurePolicy::KeepDefaultControl`]).
    fn on_fallback(&mut self, _time: f64, _error: &Error) {}
}

/// An observer that ignores everything.
impl<const NU: usize> Observer<NU> for () {}

/// Writes one CSV row per control step: time, τ, duration, MIG, MIH, ‖∇‖, costs,
/// accepted, kind, and the action's components.
#[derive(Debug)]
pub struct CsvObserver<W: Write> {
    writer: W,
    header_written: bool,
    error: Option<std::io::Error>,
}

impl<W: Write> CsvObserver<W> {
    /// An observer writing to `writer`.
    pub fn new(writer: W) -> Self {
        CsvObserver {
            writer,
            header_written: false,
            error: None,
        }
    }

    /// The writer back, or the first I/O error met while writing.
    pub fn finish(mut self) -> std::io::Result<W> {
        if let Some(e) = self.error.take() {
            return Err(e);
        }
        self.writer.flush()?;
        Ok(self.writer)
    }

    fn write_step<const NU: usize>(&mut self, r: &StepReport<NU>) -> std::io::Result<()> {
        if !self.header_written {
            write!(
                self.writer,
                "time,tau,duration,mig,mih,gradient_norm,cost_before,cost_after,accepted,kind"
            )?;
            for i in 0..NU {
                write!(self.writer, ",u{i}")?;
            }
            writeln!(self.writer)?;
            self.header_written = true;
        }
        write!(
            self.writer,
            "{},{},{},{},{},{},{},{},{},{:?}",
            r.time,
            r.tau,
            r.duration,
            r.mig,
            r.mih,
            r.gradient_norm,
            r.cost_before,
            r.cost_after,
            r.accepted,
            r.kind
        )?;
        for u in r.action.iter() {
            write!(self.writer, ",{u}")?;
        }
        writeln!(self.writer)
    }
}

impl<W: Write, const NU: usize> Observer<NU> for CsvObserver<W> {
    fn on_step(&mut self, report: &StepReport<NU>) {
        if self.error.is_none()
            && let Err(e) = self.write_step(report)
        {
            self.error = Some(e);
        }
    }
}

/// The settings a builder takes as given.
#[derive(Clone, Debug)]
struct Options<const NU: usize> {
    order: Order,
    lambda: f64,
    bounds: Option<(SVector<f64, NU>, SVector<f64, NU>)>,
    line_search: LineSearch,
    application_time: ApplicationTime,
    window: Window,
    clipped_newton: bool,
    non_convex: NonConvexPolicy,
    tolerance: f64,
    failure: FailurePolicy,
    reuse_rollout: bool,
}

/// The validated settings of a built controller: the builder's options plus the grid.
#[derive(Clone, Debug)]
struct Settings<const NU: usize> {
    options: Options<NU>,
    horizon: Horizon,
    sample_time: f64,
}

/// Builds a [`NeedleController`], validating every setting in [`build`](Self::build).
#[derive(Clone, Debug)]
pub struct NeedleControllerBuilder<S, const NX: usize, const NU: usize, C = QuadraticCost<NX, NU>> {
    model: S,
    cost: C,
    horizon: f64,
    dt: f64,
    sample_time: Option<f64>,
    options: Options<NU>,
}

impl<S, C, const NX: usize, const NU: usize> NeedleControllerBuilder<S, NX, NU, C>
where
    S: ControlAffine<NX, NU>,
    C: Cost<NX, NU>,
{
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
    /// The line search (default: over the duration from 0.1 s, 12 halvings, c = 1e-3).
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
    pub fn build(self) -> Result<NeedleController<S, NX, NU, C>, Error> {
        check_cost_for_model::<S, C, NX, NU>(&self.cost)?;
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
        if !self.options.lambda.is_finite() || self.options.lambda <= 0.0 {
            return Err(invalid(
                "lambda",
                format!("{} must be finite and > 0", self.options.lambda),
            ));
        }
        if let Some((lo, hi)) = &self.options.bounds {
            for i in 0..NU {
                if lo[i].is_nan() || hi[i].is_nan() || lo[i] > hi[i] {
                    return Err(Error::InvalidBounds {
                        index: i,
                        min: lo[i],
                        max: hi[i],
                    });
                }
            }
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
        let n = horizon.steps();
        let x0 = SVector::<f64, NX>::zeros();
        let pd = self.model.point_derivatives(&x0);
        let hessian_pairs = self
            .model
            .hessian_pairs(&crate::derivatives::probe_states());
        Ok(NeedleController {
            settings: Settings {
                options: self.options,
                horizon,
                sample_time: ts,
            },
            model: self.model,
            control_weight: self.cost.control_weight(),
            cost: self.cost,
            controls: vec![SVector::zeros(); n],
            candidate: vec![SVector::zeros(); n],
            best_candidate: vec![SVector::zeros(); n],
            states: vec![x0; n + 1],
            candidate_states: vec![x0; n + 1],
            rho: vec![SVector::zeros(); n + 1],
            omega: vec![SMatrix::zeros(); n + 1],
            node_derivatives: vec![pd; n + 1],
            node_gradients: vec![SVector::zeros(); n + 1],
            running_before: vec![0.0; n + 1],
            running_increments: vec![0.0; n],
            candidate_increments: vec![0.0; n],
            best_candidate_states: vec![x0; n + 1],
            best_candidate_increments: vec![0.0; n],
            prediction: None,
            adjoint_workspace: integrate::AdjointWorkspace::new(hessian_pairs.len(), NX, NU),
            hessian_pairs,
        })
    }
}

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
pub struct NeedleController<S, const NX: usize, const NU: usize, C = QuadraticCost<NX, NU>> {
    model: S,
    cost: C,
    /// R, read from the cost once.
    control_weight: SMatrix<f64, NU, NU>,
    settings: Settings<NU>,
    controls: Vec<SVector<f64, NU>>,
    candidate: Vec<SVector<f64, NU>>,
    best_candidate: Vec<SVector<f64, NU>>,
    states: Vec<SVector<f64, NX>>,
    candidate_states: Vec<SVector<f64, NX>>,
    rho: Vec<SVector<f64, NX>>,
    omega: Vec<SMatrix<f64, NX, NX>>,
    node_derivatives: Vec<PointDerivatives<NX, NU>>,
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
    /// The (i, j) whose second derivatives are not structurally zero.
    hessian_pairs: Vec<(usize, usize)>,
    adjoint_workspace: integrate::AdjointWorkspace,
}

/// The action the order's model gives at one node: u, its kind, the change in cost the
/// model predicts for it, and the model's gradient at the default control (whose norm
/// the step reports).
struct NodeAction<const NU: usize> {
    u: SVector<f64, NU>,
    kind: ActionKind,
    predicted: f64,
    gradient: SVector<f64, NU>,
}

/// Whether two states are the same floating-point numbers, bit for bit (so 0 and −0
/// differ): the condition for reusing a predicted trajectory exactly.
fn same_bits<const NX: usize>(a: &SVector<f64, NX>, b: &SVector<f64, NX>) -> bool {
    a.iter()
        .zip(b.iter())
        .all(|(p, q)| p.to_bits() == q.to_bits())
}

/// How many leading durations initial·½ʲ of a [`LineSearch::ModelGuidedDuration`] to
/// skip: those longer than `trust` times the longest duration whose second-order
/// prediction J₀ + d·MIG + ½d²·MIH passes the Armijo test, at most `halvings`.
fn first_plausible_halving(
    initial: f64,
    halvings: u32,
    armijo: f64,
    mig: f64,
    mih: f64,
    trust: f64,
) -> u32 {
    if !(mig < 0.0 && mih > 0.0) {
        return 0;
    }
    let longest = trust * 2.0 * (1.0 - armijo) * (-mig) / mih;
    let mut skipped = 0;
    let mut d = initial;
    while skipped < halvings && d > longest {
        d *= 0.5;
        skipped += 1;
    }
    skipped
}

fn check_finite<const N: usize>(what: &'static str, x: &SVector<f64, N>) -> Result<(), Error> {
    if x.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(Error::NonFinite { what })
    }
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
            horizon: 1.2,
            dt: 0.01,
            sample_time: None,
            options: Options {
                order: Order::Second,
                lambda: 1e-3,
                bounds: None,
                line_search: LineSearch::ModelGuidedDuration {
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
            },
        }
    }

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
    /// The stored default control, one sample per step of the horizon.
    pub fn controls(&self) -> &[SVector<f64, NU>] {
        &self.controls
    }
    /// Forgets every stored action (the default control becomes 0).
    pub fn reset(&mut self) {
        self.controls.fill(SVector::zeros());
        self.prediction = None;
    }

    fn saturate(&self, u: SVector<f64, NU>) -> SVector<f64, NU> {
        match &self.settings.options.bounds {
            Some((lo, hi)) => u.sup(lo).inf(hi),
            None => u,
        }
    }

    /// The action at one node (application time `tau`).
    #[inline(always)]
    fn action_at(
        &self,
        insertion: &InsertionTerms<'_, NX, NU>,
        tau: f64,
    ) -> Result<NodeAction<NU>, Error> {
        let lambda = self.settings.options.lambda;
        match self.settings.options.order {
            Order::First => {
                let u = self.saturate(insertion.first_order_action());
                Ok(NodeAction {
                    u,
                    kind: ActionKind::FirstOrder,
                    predicted: insertion.mig(&u),
                    gradient: insertion.mig_gradient_at_default() * lambda,
                })
            }
            Order::Second => {
                let model = insertion.quadratic_model(lambda);
                let boxed = match (
                    &self.settings.options.bounds,
                    self.settings.options.clipped_newton,
                ) {
                    (Some((lo, hi)), false) => Some(model.minimize_in_box(lo, hi)),
                    _ => None,
                };
                let (u, kind) = match boxed {
                    Some(u) => (u, ActionKind::SecondOrder),
                    None => match model.minimizer() {
                        Some(u) => (self.saturate(u), ActionKind::SecondOrder),
                        None => match self.settings.options.non_convex {
                            NonConvexPolicy::FirstOrderFallback => (
                                self.saturate(insertion.first_order_action()),
                                ActionKind::FirstOrderFallback,
                            ),
                            NonConvexPolicy::Error => {
                                return Err(Error::NotConvex {
                                    tau,
                                    lambda,
                                    min_eigenvalue: crate::mode_insertion::min_symmetric_eigenvalue(
                                        &model.hessian,
                                    ) / lambda,
                                });
                            }
                        },
                    },
                };
                Ok(NodeAction {
                    u,
                    kind,
                    predicted: model.value(&u),
                    gradient: model.gradient,
                })
            }
        }
    }

    /// Blends `u` into `controls` over [a, b] (relative times) into `out`, scaling the
    /// change by `gamma`: a cell covered by a fraction φ of its length gets
    /// v + φ·γ·(u − v).
    fn blend(
        dt: f64,
        controls: &[SVector<f64, NU>],
        out: &mut [SVector<f64, NU>],
        a: f64,
        b: f64,
        u: &SVector<f64, NU>,
        gamma: f64,
    ) {
        out.copy_from_slice(controls);
        let first = ((a / dt).floor().max(0.0)) as usize;
        let last = ((b / dt).ceil() as usize).min(controls.len());
        for k in first..last {
            let (c0, c1) = (k as f64 * dt, (k + 1) as f64 * dt);
            let overlap = (b.min(c1) - a.max(c0)).max(0.0) / dt;
            if overlap > 0.0 {
                out[k] = controls[k] + (u - controls[k]) * (overlap.min(1.0) * gamma);
            }
        }
    }

    /// One control step on the horizon that starts at absolute time `t0` in state
    /// `x0`: synthesizes one action and stores it in the default control. Allocates
    /// nothing.
    ///
    /// # Errors
    /// [`Error::NonFinite`] for a non-finite `x0` or `t0`; [`Error::Diverged`] if the
    /// default control's rollout diverges; [`Error::NotConvex`] under
    /// [`NonConvexPolicy::Error`].
    ///
    /// On an x86-64 processor with AVX2 the step runs as code compiled for it (chosen
    /// at run time); the numbers are the same bit for bit, only the time differs
    /// (`docs/performance.md`).
    pub fn step(&mut self, t0: f64, x0: &SVector<f64, NX>) -> Result<StepReport<NU>, Error> {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the processor supports AVX2, as just checked.
            return unsafe { self.step_with_avx2(t0, x0) };
        }
        self.step_portable(t0, x0)
    }

    /// [`step`](Self::step) compiled for AVX2: IEEE arithmetic is the same at every
    /// vector width and nothing is contracted into fused multiply-adds, so the results
    /// equal [`step_portable`](Self::step_portable)'s bit for bit.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn step_with_avx2(&mut self, t0: f64, x0: &SVector<f64, NX>) -> Result<StepReport<NU>, Error> {
        self.step_portable(t0, x0)
    }

    /// [`step`](Self::step) for the baseline instruction set of the target.
    #[inline(always)]
    fn step_portable(&mut self, t0: f64, x0: &SVector<f64, NX>) -> Result<StepReport<NU>, Error> {
        check_finite("state", x0)?;
        if !t0.is_finite() {
            return Err(Error::NonFinite { what: "time" });
        }
        let horizon = self.settings.horizon;
        let (dt, n) = (horizon.dt(), horizon.steps());
        // Whether this step keeps its trajectory for the next one to reuse.
        let predicting = self.settings.options.reuse_rollout && self.cost.is_time_invariant();
        let j0 = match self.prediction.take() {
            Some(shift) if predicting && shift <= n && same_bits(&self.states[shift], x0) => {
                self.rollout_from_prediction(t0, shift)?
            }
            _ => {
                self.states[0] = *x0;
                let record = Record {
                    running_start: 0.0,
                    cumulative: Some(&mut self.running_before),
                    increments: predicting.then_some(&mut self.running_increments[..]),
                };
                Simulator {
                    model: &self.model,
                    cost: &self.cost,
                    dt,
                }
                .simulate(t0, &self.controls, &mut self.states, record)?
            }
        };
        let with_omega = self.settings.options.order == Order::Second;
        let simulator = Simulator {
            model: &self.model,
            cost: &self.cost,
            dt,
        };
        simulator.adjoints(
            t0,
            &self.controls,
            &self.states,
            AdjointTrajectory {
                node_derivatives: &mut self.node_derivatives,
                node_gradients: &mut self.node_gradients,
                rho: &mut self.rho,
                omega: if with_omega {
                    Some(&mut self.omega)
                } else {
                    None
                },
            },
            &self.hessian_pairs,
            &mut self.adjoint_workspace,
        )?;

        let nodes = match self.settings.options.application_time {
            ApplicationTime::MinimizeModel => 0..n,
            ApplicationTime::Fixed(tau) => {
                let k = horizon.step_at(tau);
                k..k + 1
            }
        };
        let mut best: Option<(usize, NodeAction<NU>)> = None;
        for k in nodes {
            let insertion = self.insertion_at_node(t0, k);
            let action = self.action_at(&insertion, horizon.time(k))?;
            if !action.predicted.is_finite() || action.u.iter().any(|v| !v.is_finite()) {
                return Err(Error::Diverged {
                    what: "action",
                    time: t0 + horizon.time(k),
                });
            }
            if best
                .as_ref()
                .is_none_or(|(_, b)| action.predicted < b.predicted)
            {
                best = Some((k, action));
            }
        }
        let Some((
            k,
            NodeAction {
                u,
                kind,
                predicted,
                gradient,
            },
        )) = best
        else {
            return Err(Error::InvalidArgument {
                what: "horizon",
                reason: "has no grid node".into(),
            });
        };
        let insertion = self.insertion_at_node(t0, k);
        let mig = insertion.mig(&u);
        let mih = if with_omega { insertion.mih(&u) } else { 0.0 };
        let gradient_norm = gradient.norm();
        let tau = horizon.time(k);
        if !(mig.is_finite() && mih.is_finite() && gradient_norm.is_finite()) {
            return Err(Error::Diverged {
                what: "mode insertion gradient or Hessian",
                time: t0 + tau,
            });
        }
        let mut report = StepReport {
            time: t0,
            tau: t0 + tau,
            action: u,
            kind,
            duration: 0.0,
            mig,
            mih,
            gradient_norm,
            cost_before: j0,
            cost_after: j0,
            accepted: false,
            line_search_trials: 0,
        };
        if predicted >= 0.0 && mig >= 0.0 {
            self.prediction = predicting.then_some(0);
            return Ok(report);
        }

        let length = horizon.length();
        let window = |d: f64| match self.settings.options.window {
            Window::Centered => ((tau - d / 2.0).max(0.0), (tau + d / 2.0).min(length)),
            Window::Forward => (tau, (tau + d).min(length)),
        };
        let (durations, gammas, armijo, halvings) = match self.settings.options.line_search {
            LineSearch::Duration {
                initial,
                halvings,
                armijo,
            } => (initial, false, armijo, halvings),
            LineSearch::ModelGuidedDuration {
                initial,
                halvings,
                armijo,
                ..
            } => (initial, false, armijo, halvings),
            LineSearch::Magnitude { halvings, armijo } => {
                (self.settings.options.lambda, true, armijo, halvings)
            }
        };
        let mut best_j = j0;
        let mut best_duration = 0.0;
        let mut best_first = 0;
        let mut accepted = false;
        // Candidates the second-order model rules out by more than `trust` are skipped.
        let skipped = match self.settings.options.line_search {
            LineSearch::ModelGuidedDuration { trust, .. } => {
                first_plausible_halving(durations, halvings, armijo, mig, mih, trust)
            }
            _ => 0,
        };
        let mut scale = 0.5f64.powi(skipped as i32);
        for _ in skipped..=halvings {
            report.line_search_trials += 1;
            let (d, gamma) = if gammas {
                (durations, scale)
            } else {
                (durations * scale, 1.0)
            };
            let (a, b) = window(d);
            Self::blend(dt, &self.controls, &mut self.candidate, a, b, &u, gamma);
            // Cells before the window are the default control's: start from its state
            // and running cost there.
            let first = ((a / dt).floor().max(0.0) as usize).min(n - 1);
            self.candidate_states[first] = self.states[first];
            let sufficient_change = armijo * (b - a) * gamma * mig.min(0.0);
            // A candidate matters if it is the best so far or is accepted at once; both
            // tests fail for every larger J, so the simulation may stop early.
            let wanted = |j: f64| j < best_j || (j < j0 && j - j0 <= sufficient_change);
            let trial = Simulator {
                model: &self.model,
                cost: &self.cost,
                dt,
            }
            .simulate_candidate(
                t0 + first as f64 * dt,
                &self.candidate[first..],
                &mut self.candidate_states[first..],
                self.running_before[first],
                predicting.then_some(&mut self.candidate_increments[first..]),
                wanted,
            );
            if let Ok(Some(j)) = trial {
                if j < best_j {
                    best_j = j;
                    best_duration = b - a;
                    best_first = first;
                    std::mem::swap(&mut self.best_candidate, &mut self.candidate);
                    std::mem::swap(&mut self.best_candidate_states, &mut self.candidate_states);
                    std::mem::swap(
                        &mut self.best_candidate_increments,
                        &mut self.candidate_increments,
                    );
                }
                if j < j0 && j - j0 <= sufficient_change {
                    accepted = true;
                    break;
                }
            }
            scale *= 0.5;
        }
        if best_j < j0 {
            accepted = true;
            std::mem::swap(&mut self.controls, &mut self.best_candidate);
            if predicting {
                // The new default control's trajectory: the nominal one up to the
                // candidate's first cell, the candidate's from there.
                self.states[best_first..]
                    .copy_from_slice(&self.best_candidate_states[best_first..]);
                self.running_increments[best_first..]
                    .copy_from_slice(&self.best_candidate_increments[best_first..]);
            }
        }
        self.prediction = predicting.then_some(0);
        report.accepted = accepted;
        if accepted {
            report.cost_after = best_j;
            report.duration = best_duration;
        }
        Ok(report)
    }

    /// The nominal rollout from the prediction `shift` cells old: its states and
    /// per-step costs from node `shift` on, and a simulation of the last `shift` steps;
    /// the running costs are summed again in the same order, so J₀ and every partial
    /// sum are those of a full simulation.
    fn rollout_from_prediction(&mut self, t0: f64, shift: usize) -> Result<f64, Error> {
        let (dt, n) = (self.settings.horizon.dt(), self.settings.horizon.steps());
        let kept = n - shift;
        self.states.copy_within(shift..=n, 0);
        self.running_increments.copy_within(shift..n, 0);
        let mut running = 0.0;
        for k in 0..kept {
            self.running_before[k] = running;
            running += self.running_increments[k];
        }
        let record = Record {
            running_start: running,
            cumulative: Some(&mut self.running_before[kept..]),
            increments: Some(&mut self.running_increments[kept..]),
        };
        Simulator {
            model: &self.model,
            cost: &self.cost,
            dt,
        }
        .simulate(
            t0 + kept as f64 * dt,
            &self.controls[kept..],
            &mut self.states[kept..],
            record,
        )
    }

    /// The mode insertion at node `k` of the last rollout (of the horizon that starts
    /// at absolute time `t0`), borrowed from the buffers.
    fn insertion_at_node(&self, t0: f64, k: usize) -> InsertionTerms<'_, NX, NU> {
        let tau = t0 + self.settings.horizon.time(k);
        InsertionTerms {
            rho: &self.rho[k],
            omega: &self.omega[k],
            v: &self.controls[k],
            derivatives: &self.node_derivatives[k],
            running_gradient: &self.node_gradients[k],
            r: &self.control_weight,
            control_reference: self.cost.control_reference(tau),
            control_reference_rate: self.cost.control_reference_rate(tau),
        }
    }

    /// The fixed-horizon mode (section IV.A): iterates on one horizon from `x0`, each
    /// accepted action becoming part of the default control, for at most `iterations`
    /// iterations or until ‖∇ᵤJ̃‖ ≤ the tolerance.
    ///
    /// # Errors
    /// As [`step`](Self::step).
    pub fn optimize(
        &mut self,
        x0: &SVector<f64, NX>,
        iterations: usize,
    ) -> Result<FixedHorizonRun<NU>, Error> {
        self.optimize_observed(x0, iterations, &mut ())
    }

    /// [`optimize`](Self::optimize), reporting every iteration to `observer`.
    ///
    /// # Errors
    /// As [`step`](Self::step).
    pub fn optimize_observed(
        &mut self,
        x0: &SVector<f64, NX>,
        iterations: usize,
        observer: &mut impl Observer<NU>,
    ) -> Result<FixedHorizonRun<NU>, Error> {
        let mut records = Vec::with_capacity(iterations);
        for iteration in 0..iterations {
            let report = self.step(0.0, x0)?;
            observer.on_step(&report);
            let record = IterationRecord {
                iteration,
                cost: report.cost_before,
                gradient_norm: report.gradient_norm,
                tau: report.tau,
                action: report.action,
                cost_after: report.cost_after,
            };
            observer.on_iteration(&record);
            records.push(record);
            if report.gradient_norm <= self.settings.options.tolerance || !report.accepted {
                break;
            }
        }
        self.states[0] = *x0;
        let record = Record {
            increments: Some(&mut self.running_increments),
            ..Record::default()
        };
        let final_cost = Simulator {
            model: &self.model,
            cost: &self.cost,
            dt: self.settings.horizon.dt(),
        }
        .simulate(0.0, &self.controls, &mut self.states, record)?;
        self.prediction =
            (self.settings.options.reuse_rollout && self.cost.is_time_invariant()).then_some(0);
        Ok(FixedHorizonRun {
            iterations: records,
            controls: self.controls.clone(),
            final_cost,
        })
    }

    /// The receding-horizon mode (section IV.B) against the model itself.
    ///
    /// # Errors
    /// As [`run_with_plant`](Self::run_with_plant).
    pub fn run(&mut self, x0: SVector<f64, NX>, duration: f64) -> Result<ClosedLoop<NX, NU>, Error>
    where
        S: Clone,
    {
        let plant = self.model.clone();
        self.run_observed(&plant, x0, duration, &mut ())
    }

    /// The receding-horizon mode against a different plant (e.g. with mismatched
    /// parameters): each sample, one control step on the model from the plant's
    /// state, then the plant advances one sample time under the stored control.
    ///
    /// # Errors
    /// [`Error::InvalidArgument`] for a duration that is not a positive whole number
    /// of sample times; [`Error::NonFinite`] for a non-finite `x0`;
    /// [`Error::Diverged`] if the plant's state becomes non-finite (with the time);
    /// any error of [`step`](Self::step).
    pub fn run_with_plant<P>(
        &mut self,
        plant: &P,
        x0: SVector<f64, NX>,
        duration: f64,
    ) -> Result<ClosedLoop<NX, NU>, Error>
    where
        P: ControlAffine<NX, NU>,
    {
        self.run_observed(plant, x0, duration, &mut ())
    }

    /// [`run_with_plant`](Self::run_with_plant), reporting every step to `observer`.
    ///
    /// # Errors
    /// As [`run_with_plant`](Self::run_with_plant).
    pub fn run_observed<P>(
        &mut self,
        plant: &P,
        x0: SVector<f64, NX>,
        duration: f64,
        observer: &mut impl Observer<NU>,
    ) -> Result<ClosedLoop<NX, NU>, Error>
    where
        P: ControlAffine<NX, NU>,
    {
        self.run_measured(plant, x0, duration, |_, x| *x, 0, observer)
    }

    /// The receding-horizon loop against `plant` with what a real loop has: each step
    /// sees `measure(t, x)` instead of the plant's state x (noise, quantization,
    /// faults), and the plant receives the control `delay` samples late (the first
    /// `delay` samples get zero).
    ///
    /// With [`FailurePolicy::KeepDefaultControl`], a step that fails on a non-finite
    /// value (a NaN measurement, a diverging rollout) is reported to
    /// [`Observer::on_fallback`] and listed in [`ClosedLoop::fallbacks`], and the plant
    /// receives the stored default control instead; it is never sent a non-finite
    /// control.
    ///
    /// # Errors
    /// As [`run_with_plant`](Self::run_with_plant); with [`FailurePolicy::Error`], the
    /// first failed step's error.
    #[allow(clippy::too_many_arguments)]
    pub fn run_measured<P>(
        &mut self,
        plant: &P,
        x0: SVector<f64, NX>,
        duration: f64,
        mut measure: impl FnMut(f64, &SVector<f64, NX>) -> SVector<f64, NX>,
        delay: usize,
        observer: &mut impl Observer<NU>,
    ) -> Result<ClosedLoop<NX, NU>, Error>
    where
        P: ControlAffine<NX, NU>,
    {
        check_finite("initial state", &x0)?;
        let ts = self.settings.sample_time;
        let samples = duration / ts;
        if !duration.is_finite()
            || duration <= 0.0
            || (samples - samples.round()).abs() > 1e-9 * samples.max(1.0)
            || samples.round() > MAX_SAMPLES as f64
        {
            return Err(Error::InvalidArgument {
                what: "duration",
                reason: format!(
                    "{duration} must be a positive whole number of sample times {ts}, at most {MAX_SAMPLES} of them"
                ),
            });
        }
        let samples = samples.round() as usize;
        let dt = self.settings.horizon.dt();
        let cells = (ts / dt).round() as usize;
        let capacity = samples.min(1 << 16);
        let mut run = ClosedLoop {
            times: Vec::with_capacity(capacity + 1),
            states: Vec::with_capacity(capacity + 1),
            controls: Vec::with_capacity(capacity),
            horizon_costs: Vec::with_capacity(capacity),
            total_cost: 0.0,
            reports: Vec::with_capacity(capacity),
            fallbacks: Vec::new(),
        };
        let mut plant_states = vec![x0; cells + 1];
        // Controls on their way to the plant: `delay` samples of `cells` cells.
        let mut pipeline = vec![SVector::<f64, NU>::zeros(); (delay + 1) * cells];
        let mut x = x0;
        let mut running = 0.0;
        run.times.push(0.0);
        run.states.push(x);
        for i in 0..samples {
            let t = i as f64 * ts;
            let measured = measure(t, &x);
            match self.step(t, &measured) {
                Ok(report) => {
                    observer.on_step(&report);
                    run.horizon_costs.push(report.cost_before);
                    run.reports.push(report);
                }
                Err(error @ (Error::Diverged { .. } | Error::NonFinite { .. }))
                    if self.settings.options.failure == FailurePolicy::KeepDefaultControl =>
                {
                    observer.on_fallback(t, &error);
                    run.fallbacks.push((t, error));
                }
                Err(error) => return Err(error),
            }
            if self.controls[..cells]
                .iter()
                .any(|u| u.iter().any(|v| !v.is_finite()))
            {
                return Err(Error::Diverged {
                    what: "control",
                    time: t,
                });
            }
            pipeline.rotate_left(cells);
            let end = pipeline.len();
            pipeline[end - cells..].copy_from_slice(&self.controls[..cells]);
            let applied = &pipeline[..cells];
            run.controls.push(applied[0]);
            plant_states[0] = x;
            running +=
                integrate::advance_plant(plant, &self.cost, t, dt, applied, &mut plant_states)?;
            x = plant_states[cells];
            self.advance();
            run.times.push((i + 1) as f64 * ts);
            run.states.push(x);
        }
        run.total_cost = Simulator {
            model: plant,
            cost: &self.cost,
            dt,
        }
        .plus_terminal(samples as f64 * ts, running, &x, "closed-loop cost")?;
        Ok(run)
    }

    /// Moves the stored default control on by one sample time (the receding of the
    /// horizon), filling the end with zero. [`run`](Self::run) does this after every
    /// step; a hand-written loop calls it after applying `controls()[..cells]`.
    pub fn advance(&mut self) {
        let cells = self.sample_cells();
        self.controls.rotate_left(cells);
        let n = self.controls.len();
        self.controls[n - cells..].fill(SVector::zeros());
        self.prediction = self
            .prediction
            .map(|shift| shift + cells)
            .filter(|&shift| shift <= n);
    }

    /// How many control cells (steps of dt) one sample time spans.
    pub fn sample_cells(&self) -> usize {
        ((self.settings.sample_time / self.settings.horizon.dt()).round() as usize).max(1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_models::{Pendulum, pendulum_swing_up_cost};
    use nalgebra::Vector2;

    /// The AVX2 build of a step must compute what the portable one computes, bit for
    /// bit: 300 receding-horizon steps of a pendulum swing-up through each, compared by
    /// their reports and stored controls printed exactly.
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn the_avx2_step_and_the_portable_step_agree_bit_for_bit() {
        if !std::arch::is_x86_feature_detected!("avx2") {
            eprintln!("no AVX2 on this processor: only the portable step exists here");
            return;
        }
        let controller = NeedleController::builder(Pendulum, pendulum_swing_up_cost())
            .horizon(1.0)
            .bounds(SVector::from([-2.0]), SVector::from([2.0]))
            .build()
            .unwrap();
        let mut traces = [String::new(), String::new()];
        for (avx2, trace) in [false, true].into_iter().zip(&mut traces) {
            let mut c = controller.clone();
            let mut x = Vector2::new(0.0, 0.0);
            for i in 0..300 {
                let t = i as f64 * 0.01;
                let report = if avx2 {
                    // SAFETY: AVX2 was detected above.
                    unsafe { c.step_with_avx2(t, &x) }
                } else {
                    c.step_portable(t, &x)
                };
                *trace += &format!("{:?}\n", report.unwrap());
                x = crate::derivatives::rk4_step(&Pendulum, &x, &c.controls()[0], 0.01);
                c.advance();
            }
            *trace += &format!("{:?}", c.controls());
        }
        assert!(traces[0].contains("accepted: true"), "the steps did work");
        assert_eq!(traces[0], traces[1]);
    }

    #[test]
    fn the_guided_line_search_skips_the_durations_the_model_rules_out() {
        // J₀ + d·MIG + ½d²·MIH with MIG = −1, MIH = 100, c = 0 passes for d ≤ 0.02:
        // of 0.1, 0.05, 0.025, 0.0125 the first three are longer.
        assert_eq!(first_plausible_halving(0.1, 12, 0.0, -1.0, 100.0, 1.0), 3);
        // trust 4: d ≤ 0.08, so only 0.1 is skipped; trust ∞ skips nothing.
        assert_eq!(first_plausible_halving(0.1, 12, 0.0, -1.0, 100.0, 4.0), 1);
        assert_eq!(
            first_plausible_halving(0.1, 12, 0.0, -1.0, 100.0, f64::INFINITY),
            0
        );
        // c = 0.5 halves the admissible duration: d ≤ 0.01 → 0.00625 (4 skipped).
        assert_eq!(first_plausible_halving(0.1, 12, 0.5, -1.0, 100.0, 1.0), 4);
        // Never more than the halvings; nothing without MIG < 0 < MIH.
        assert_eq!(first_plausible_halving(0.1, 2, 0.0, -1.0, 1e9, 1.0), 2);
        assert_eq!(first_plausible_halving(0.1, 12, 0.0, -1.0, 0.0, 1.0), 0);
        assert_eq!(first_plausible_halving(0.1, 12, 0.0, -1.0, -5.0, 1.0), 0);
        assert_eq!(first_plausible_halving(0.1, 12, 0.0, 0.0, 100.0, 1.0), 0);
    }
}
