//! The cost-per-compute front (`cart_pendulum -- front`, `diff_drive -- front`): every
//! receding-horizon controller a user would pick, on one model, cost, plant and sample
//! time, each at several compute budgets: needle first and second order (λ₀), iLQR-MPC
//! (iterations per sample), MPPI (samples), PANOC (iterations per sample). Per point:
//! the median and worst compute per sample, measured in this process on one thread
//! (the `plan` of the controller, nothing else), also as a multiple of one
//! hand-written forward RK4 simulation of the horizon; the closed-loop cost and its
//! ratio to the task's offline optimum; the time to reach the goal; and the success
//! rate under measurement noise on the σ = 0.05 rad cells of the quick robustness grid
//! (plant scales 0.7, 1, 1.3 squared, actuator delay 0 and 1 sample: 18 trials).
//! Where the task has an LQR at its goal, needle runs a second time over it as the
//! default policy (its cost-to-go the terminal weight), both orders.

use super::panoc::PanocMpc;
use super::{Output, colour, median, plot_error};
use nalgebra::SVector;
use needle::core::baselines::{Ilqr, IlqrSettings, Mppi, MppiSettings};
use needle::core::policy::Catch;
use needle::core::{ClosedLoop, FailurePolicy, RecedingHorizon, run_receding_horizon};
use needle::prelude::*;
use plotters::prelude::*;
use serde_json::json;
use std::time::Instant;

/// One controller at one compute budget.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum FrontMethod {
    /// needle at λ₀, `actions` per sample.
    Needle {
        /// First or second order.
        order: Order,
        /// λ₀ (s).
        lambda: f64,
        /// Actions per sample.
        actions: usize,
        /// Over the task's LQR as the default policy, with its cost-to-go as P₁ (else
        /// over the open-loop default).
        over_lqr: bool,
    },
    /// iLQR-MPC, this many iterations per sample.
    IlqrMpc {
        /// Iterations per sample.
        iterations: usize,
    },
    /// MPPI with this many samples per planning step.
    Mppi {
        /// K.
        samples: usize,
    },
    /// PANOC, this many iterations per sample.
    Panoc {
        /// Iterations per sample.
        iterations: usize,
    },
}

impl FrontMethod {
    /// The method field of the JSON point.
    pub fn method(&self) -> &'static str {
        match self {
            FrontMethod::Needle {
                order: Order::First,
                over_lqr: false,
                ..
            } => "needle_first",
            FrontMethod::Needle {
                order: Order::First,
                over_lqr: true,
                ..
            } => "needle_first_over_lqr",
            FrontMethod::Needle {
                over_lqr: false, ..
            } => "needle_second",
            FrontMethod::Needle { over_lqr: true, .. } => "needle_second_over_lqr",
            FrontMethod::IlqrMpc { .. } => "ilqr_mpc",
            FrontMethod::Mppi { .. } => "mppi",
            FrontMethod::Panoc { .. } => "panoc",
        }
    }

    /// The point's label.
    pub fn label(&self) -> String {
        let base = self.open_loop_label();
        match self {
            FrontMethod::Needle { over_lqr: true, .. } => format!("{base} over LQR"),
            _ => base,
        }
    }

    /// The label without the default policy.
    fn open_loop_label(&self) -> String {
        match self {
            FrontMethod::Needle {
                order: Order::First,
                actions: 1,
                ..
            } => "needle 1st".to_owned(),
            FrontMethod::Needle {
                order: Order::First,
                actions,
                ..
            } => format!("needle 1st ×{actions}"),
            FrontMethod::Needle {
                lambda, actions: 1, ..
            } => format!("needle 2nd λ₀={lambda:e}"),
            FrontMethod::Needle {
                lambda, actions, ..
            } => format!("needle 2nd λ₀={lambda:e} ×{actions}"),
            FrontMethod::IlqrMpc { iterations } => format!("iLQR-MPC {iterations} it"),
            FrontMethod::Mppi { samples } => format!("MPPI K={samples}"),
            FrontMethod::Panoc { iterations } => format!("PANOC {iterations} it"),
        }
    }
}

/// The methods and budgets of the front: for each count of `actions` per sample,
/// needle first order (once: eq. 10 has no λ₀, so every λ₀ gives the same closed
/// loop) and second order at each λ₀ of `lambdas` — over the open-loop default, and
/// with `over_lqr` over the LQR too; iLQR-MPC 1, 2, 4; MPPI at each K of
/// `mppi_samples`; PANOC 5, 10, 20, 50.
pub fn front_methods(
    lambdas: &[f64],
    actions: &[usize],
    mppi_samples: &[usize],
    over_lqr: bool,
) -> Vec<FrontMethod> {
    let mut methods = Vec::new();
    for over_lqr in [false, true].into_iter().take(1 + usize::from(over_lqr)) {
        for &actions in actions {
            methods.push(FrontMethod::Needle {
                order: Order::First,
                lambda: lambdas[0],
                actions,
                over_lqr,
            });
            for &lambda in lambdas {
                methods.push(FrontMethod::Needle {
                    order: Order::Second,
                    lambda,
                    actions,
                    over_lqr,
                });
            }
        }
    }
    methods.extend([1, 2, 4].map(|iterations| FrontMethod::IlqrMpc { iterations }));
    methods.extend(
        mppi_samples
            .iter()
            .map(|&samples| FrontMethod::Mppi { samples }),
    );
    methods.extend([5, 10, 20, 50].map(|iterations| FrontMethod::Panoc { iterations }));
    methods
}

/// A task of the front: the model, cost, bounds and timing every controller shares.
pub struct FrontTask<M, const NX: usize, const NU: usize> {
    /// The model the controllers plan with (and the nominal plant).
    pub model: M,
    /// The cost.
    pub cost: QuadraticCost<NX, NU>,
    /// The input box.
    pub bounds: (SVector<f64, NU>, SVector<f64, NU>),
    /// The horizon (s).
    pub horizon: f64,
    /// The step of the control grid and the sample time (s).
    pub dt: f64,
    /// The closed loop's duration (s).
    pub duration: f64,
    /// The initial state.
    pub x0: SVector<f64, NX>,
    /// MPPI's exploration σ per input.
    pub mppi_exploration: SVector<f64, NU>,
    /// MPPI's temperature.
    pub mppi_temperature: f64,
    /// The state that the measurement noise is added to.
    pub noisy_state: usize,
    /// The σ of that noise in the noisy trials.
    pub noise: f64,
    /// The plant with the two parameter scales of a robustness cell.
    pub mismatched: fn(&M, f64, f64) -> M,
    /// When the goal is reached (from then on to the end), for `time_to_invert_s`.
    pub reached_from: fn(&ClosedLoop<NX, NU>) -> Option<f64>,
    /// Whether a noisy trial succeeded.
    pub succeeded: fn(&ClosedLoop<NX, NU>) -> bool,
    /// The LQR at the goal, for the needle points over it (`None`: no such points).
    pub lqr: Option<Lqr<NX, NU>>,
    /// The level V₀ of the gate the LQR acts behind ([`Lqr::gated`]; `None`: everywhere).
    pub lqr_gate: Option<f64>,
    /// The gate's latch ([`GatedLqr::with_catch`]; `None`: none, or no gate).
    pub lqr_catch: Option<Catch>,
    /// The share β of the LQR's cost-to-go P in the terminal weight the needle points over
    /// the LQR plan with: P₁ = β·P + (1 − β)·(the task's P₁), β in [0, 1] (1: P; 0: the
    /// task's P₁).
    pub lqr_terminal_share: f64,
    /// The needle points' line search (`None`: the builder's default).
    pub needle_line_search: Option<LineSearch>,
    /// The needle points' horizon (s; `None`: [`horizon`](Self::horizon), as the peers).
    pub needle_horizon: Option<f64>,
}

/// The σ of the measurement noise of the cart's and the drive's noisy trials (rad).
pub const FRONT_NOISE: f64 = 0.05;
/// The plant scales of the quick robustness grid.
pub const QUICK_SCALES: [f64; 3] = [0.7, 1.0, 1.3];

/// The seed of robustness cell (mass index, length index, noise index, delay index),
/// as `cart_pendulum -- robustness` numbers them, so the front's noisy trials see the
/// noise streams of the σ = 0.05 cells of that grid.
pub fn robustness_seed(mi: usize, li: usize, ni: usize, di: usize) -> u64 {
    (((mi * 16 + li) * 4 + ni) * 2 + di) as u64
}

/// A controller wrapped so that every `plan` is timed (µs), if `step_us` is given.
struct Timed<'a, R> {
    inner: &'a mut R,
    step_us: Option<&'a mut Vec<f64>>,
}

impl<R, const NX: usize, const NU: usize> RecedingHorizon<NX, NU> for Timed<'_, R>
where
    R: RecedingHorizon<NX, NU>,
{
    type Report = R::Report;
    type Cost = R::Cost;
    fn cost(&self) -> &R::Cost {
        self.inner.cost()
    }
    fn dt(&self) -> f64 {
        self.inner.dt()
    }
    fn sample_cells(&self) -> usize {
        self.inner.sample_cells()
    }
    fn sample_time(&self) -> f64 {
        self.inner.sample_time()
    }
    fn plan(&mut self, t: f64, x: &SVector<f64, NX>) -> Result<R::Report, Error> {
        let Some(step_us) = self.step_us.as_mut() else {
            return self.inner.plan(t, x);
        };
        let start = Instant::now();
        let report = self.inner.plan(t, x);
        step_us.push(start.elapsed().as_secs_f64() * 1e6);
        report
    }
    fn horizon_cost(report: &R::Report) -> f64 {
        R::horizon_cost(report)
    }
    fn falls_back_on(&self, error: &Error) -> bool {
        self.inner.falls_back_on(error)
    }
    fn planned_controls(&self) -> &[SVector<f64, NU>] {
        self.inner.planned_controls()
    }
    fn recede(&mut self) {
        self.inner.recede()
    }
}

/// One closed loop of `controller` (timed if `step_us` is given).
fn drive<R, M, const NX: usize, const NU: usize>(
    controller: &mut R,
    plant: &M,
    task: &FrontTask<M, NX, NU>,
    measure: &mut dyn FnMut(f64, &SVector<f64, NX>) -> SVector<f64, NX>,
    delay: usize,
    mut step_us: Option<&mut Vec<f64>>,
) -> Result<ClosedLoop<NX, NU>, Error>
where
    R: RecedingHorizon<NX, NU>,
    M: ControlAffine<NX, NU>,
{
    if let Some(step_us) = step_us.as_deref_mut() {
        step_us.clear();
        step_us.reserve((task.duration / task.dt).round() as usize);
    }
    run_receding_horizon(
        &mut Timed {
            inner: controller,
            step_us,
        },
        plant,
        task.x0,
        task.duration,
        measure,
        delay,
        |_, _| {},
    )
}

/// One closed loop of `method` on `task` against `plant`.
fn closed_loop<M, const NX: usize, const NU: usize>(
    task: &FrontTask<M, NX, NU>,
    method: FrontMethod,
    plant: &M,
    measure: &mut dyn FnMut(f64, &SVector<f64, NX>) -> SVector<f64, NX>,
    delay: usize,
    step_us: Option<&mut Vec<f64>>,
) -> Result<ClosedLoop<NX, NU>, Error>
where
    M: ControlAffine<NX, NU> + Clone,
{
    let horizon = Horizon::new(task.horizon, task.dt)?;
    let bounds = task.bounds;
    match method {
        FrontMethod::Needle {
            order,
            lambda,
            actions,
            over_lqr,
        } => {
            let lqr = if over_lqr {
                Some(task.lqr.clone().ok_or_else(|| Error::InvalidArgument {
                    what: "front point",
                    reason: "a needle point over the LQR on a task without one".into(),
                })?)
            } else {
                None
            };
            let cost = match &lqr {
                Some(lqr) => {
                    let share = task.lqr_terminal_share;
                    if !(0.0..=1.0).contains(&share) {
                        return Err(Error::InvalidArgument {
                            what: "LQR terminal share",
                            reason: format!("{share} must lie in [0, 1]"),
                        });
                    }
                    if share == 0.0 {
                        task.cost.clone()
                    } else if share == 1.0 {
                        task.cost.clone().with_terminal_weight(*lqr.cost_to_go())?
                    } else {
                        let p1 = lqr.cost_to_go() * share + task.cost.p1() * (1.0 - share);
                        task.cost.clone().with_terminal_weight(p1)?
                    }
                }
                None => task.cost.clone(),
            };
            let mut builder = NeedleController::builder(task.model.clone(), cost.clone())
                .order(order)
                .horizon(task.needle_horizon.unwrap_or(task.horizon))
                .dt(task.dt)
                .sample_time(task.dt)
                .lambda(lambda)
                .bounds(bounds.0, bounds.1)
                .on_failure(FailurePolicy::KeepDefaultControl)
                .actions_per_sample(actions);
            if let Some(line_search) = task.needle_line_search {
                builder = builder.line_search(line_search);
            }
            let run = match (lqr, task.lqr_gate) {
                (Some(lqr), Some(level)) => {
                    let mut gated = lqr.gated(level)?;
                    if let Some(catch) = task.lqr_catch {
                        gated = gated.with_catch(catch);
                    }
                    let mut controller = builder.default_policy(gated).build()?;
                    drive(&mut controller, plant, task, measure, delay, step_us)?
                }
                (Some(lqr), None) => {
                    let mut controller = builder.default_policy(lqr).build()?;
                    drive(&mut controller, plant, task, measure, delay, step_us)?
                }
                (None, _) => drive(&mut builder.build()?, plant, task, measure, delay, step_us)?,
            };
            Ok(judged_by_task(&task.cost, &cost, run))
        }
        FrontMethod::IlqrMpc { iterations } => {
            let mut solver =
                Ilqr::new(task.model.clone(), task.cost.clone(), horizon, Some(bounds))?
                    .with_settings(IlqrSettings {
                        mpc_iterations: iterations,
                        ..IlqrSettings::default()
                    })?;
            let mut mpc = solver.receding(task.dt)?;
            drive(&mut mpc, plant, task, measure, delay, step_us)
        }
        FrontMethod::Mppi { samples } => {
            let settings = MppiSettings {
                samples,
                exploration: task.mppi_exploration,
                temperature: task.mppi_temperature,
                seed: 0,
                sample_time: task.dt,
            };
            let mut mppi = Mppi::new(
                task.model.clone(),
                task.cost.clone(),
                horizon,
                Some(bounds),
                settings,
            )?;
            drive(&mut mppi, plant, task, measure, delay, step_us)
        }
        FrontMethod::Panoc { iterations } => {
            let mut panoc = PanocMpc::new(
                task.model.clone(),
                task.cost.clone(),
                horizon,
                bounds,
                1,
                iterations,
            )?;
            drive(&mut panoc, plant, task, measure, delay, step_us)
        }
    }
}

/// `run`, planned with `planned` (the task's cost but for its terminal weight), with
/// its total cost's terminal term the task's own: every point is judged by one cost.
fn judged_by_task<const NX: usize, const NU: usize>(
    task_cost: &QuadraticCost<NX, NU>,
    planned: &QuadraticCost<NX, NU>,
    mut run: ClosedLoop<NX, NU>,
) -> ClosedLoop<NX, NU> {
    if let (Some(&t_end), Some(x_end)) = (run.times.last(), run.states.last()) {
        run.total_cost += task_cost.terminal(t_end, x_end) - planned.terminal(t_end, x_end);
    }
    run
}

/// The closed loop of `method` on `task` against `plant`, measured through `measure`,
/// the plant's input `delay` samples late.
pub fn closed_loop_measured<M, const NX: usize, const NU: usize>(
    task: &FrontTask<M, NX, NU>,
    method: FrontMethod,
    plant: &M,
    measure: &mut dyn FnMut(f64, &SVector<f64, NX>) -> SVector<f64, NX>,
    delay: usize,
) -> Result<ClosedLoop<NX, NU>, Error>
where
    M: ControlAffine<NX, NU> + Clone,
{
    closed_loop(task, method, plant, measure, delay, None)
}

/// The closed loop of `method` on `task` against the model itself (no noise, no delay).
pub fn closed_loop_of<M, const NX: usize, const NU: usize>(
    task: &FrontTask<M, NX, NU>,
    method: FrontMethod,
) -> Result<ClosedLoop<NX, NU>, Error>
where
    M: ControlAffine<NX, NU> + Clone,
{
    closed_loop(task, method, &task.model, &mut |_, x| *x, 0, None)
}

/// The offline optimum a front is measured against.
pub struct FrontOptimum {
    /// Its closed-form-free value: ∫ l dt + m by RK4 quadrature.
    pub total_cost: f64,
    /// How it was found.
    pub method: String,
    /// Iterations of the solver.
    pub iterations: usize,
    /// Wall-clock time of the solve (s).
    pub seconds: f64,
    /// An independent check of it (another solver or start): (method, total cost).
    pub checks: Vec<(String, f64)>,
}

/// One point of the front.
#[derive(Clone, Debug)]
pub struct FrontPoint {
    /// The controller and budget.
    pub method: FrontMethod,
    /// One hand-written forward RK4 simulation of the horizon, timed just before
    /// this point's closed loop (µs).
    pub forward_us: f64,
    /// Median compute per sample (µs).
    pub step_us_median: f64,
    /// Worst compute per sample (µs).
    pub step_us_max: f64,
    /// Mean compute per sample (µs).
    pub step_us_mean: f64,
    /// The 90th percentile of the compute per sample (µs).
    pub step_us_p90: f64,
    /// The closed loop's cost (RK4 quadrature, on the nominal plant), `None` if it
    /// diverged.
    pub total_cost: Option<f64>,
    /// When the goal was reached, to the end.
    pub time_to_invert_s: Option<f64>,
    /// Successes among the noisy trials.
    pub noise_successes: usize,
    /// The noisy trials.
    pub noise_trials: usize,
    /// The noisy trials that failed, as (mass scale, length scale, delay in samples).
    pub noise_failures: Vec<(f64, f64, usize)>,
}

/// The flags every front takes beside its task's own (λ₀ values and MPPI's tuning,
/// whose defaults differ by task): `#[command(flatten)]`.
#[derive(clap::Args, Clone, Debug)]
pub struct FrontArgs {
    /// Actions per sample of the needle points (1: Algorithm 1)
    #[arg(long, value_delimiter = ',', default_value = "1,2")]
    pub actions: Vec<usize>,
    /// Only these methods (needle_first, needle_second, needle_first_over_lqr,
    /// needle_second_over_lqr, ilqr_mpc, mppi, panoc)
    #[arg(long, value_delimiter = ',')]
    pub methods: Option<Vec<String>>,
    /// MPPI's samples K per planning step, one point each [default: the task's]
    #[arg(long, value_delimiter = ',')]
    pub mppi_samples: Option<Vec<usize>>,
    /// The needle points over the LQR plan with the task's terminal weight P₁, not
    /// the LQR's cost-to-go
    #[arg(long)]
    pub task_terminal: bool,
    /// The level V₀ of the gate the LQR acts behind [default: the task's]
    #[arg(long)]
    pub lqr_gate: Option<f64>,
    /// The gate's latch as ENGAGE,HOLD[,RELEASE]: from a step that starts at V ≤ ENGAGE
    /// the gate's level is HOLD, until one starts at V > RELEASE (default never)
    /// [default: the task's]
    #[arg(
        long,
        value_delimiter = ',',
        value_name = "ENGAGE,HOLD[,RELEASE]",
        conflicts_with = "no_lqr_catch"
    )]
    pub lqr_catch: Option<Vec<f64>>,
    /// The gate without a latch, whatever the task's default
    #[arg(long)]
    pub no_lqr_catch: bool,
    /// The share β of the LQR's cost-to-go P in the terminal weight of the needle points
    /// over the LQR: P₁ = β·P + (1 − β)·(the task's P₁), β in [0, 1]
    #[arg(long, default_value_t = 1.0)]
    pub lqr_terminal_share: f64,
    #[command(flatten)]
    pub shard: super::shard::ShardArgs,
}

impl FrontArgs {
    /// The configuration with the task's λ₀ values and MPPI tuning (and MPPI's
    /// samples [`MPPI_SAMPLES`] unless given).
    pub fn config(
        self,
        lambdas: Vec<f64>,
        mppi_exploration: Vec<f64>,
        mppi_temperature: f64,
    ) -> FrontConfig {
        FrontConfig {
            lambdas,
            actions: self.actions,
            mppi_exploration,
            mppi_temperature,
            mppi_samples: self.mppi_samples.unwrap_or_else(|| MPPI_SAMPLES.to_vec()),
            methods: self.methods,
            task_terminal: self.task_terminal,
            lqr_gate: self.lqr_gate,
            lqr_catch: self.lqr_catch,
            no_lqr_catch: self.no_lqr_catch,
            lqr_terminal_share: self.lqr_terminal_share,
        }
    }
}

/// The flags that fix the trials of a front.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FrontConfig {
    /// λ₀ of the needle points.
    pub lambdas: Vec<f64>,
    /// Actions per sample of the needle points.
    pub actions: Vec<usize>,
    /// MPPI's exploration σ, per input.
    pub mppi_exploration: Vec<f64>,
    /// MPPI's temperature.
    pub mppi_temperature: f64,
    /// MPPI's samples per planning step, one point each.
    #[serde(default = "default_mppi_samples")]
    pub mppi_samples: Vec<usize>,
    /// Only the points of these methods (`needle_first`, `needle_second`,
    /// `needle_first_over_lqr`, `needle_second_over_lqr`, `ilqr_mpc`, `mppi`, `panoc`),
    /// if given.
    pub methods: Option<Vec<String>>,
    /// Whether the needle points over the LQR plan with the task's terminal weight
    /// instead of the LQR's cost-to-go.
    #[serde(default)]
    pub task_terminal: bool,
    /// The gate level of the LQR (`None`: the task's).
    #[serde(default)]
    pub lqr_gate: Option<f64>,
    /// The gate's latch as engage, hold[, release] levels (`None`: the task's).
    #[serde(default)]
    pub lqr_catch: Option<Vec<f64>>,
    /// Whether the gate has no latch, whatever the task's default.
    #[serde(default)]
    pub no_lqr_catch: bool,
    /// The share of the LQR's cost-to-go in the terminal weight of the needle points
    /// over the LQR (1: the cost-to-go itself).
    #[serde(default = "full_share")]
    pub lqr_terminal_share: f64,
}

impl FrontConfig {
    /// The gate's latch: `lqr_catch` if given, none under `no_lqr_catch`, else the
    /// task's `default`.
    ///
    /// # Errors
    /// As [`Catch::new`], for levels given that are not a valid latch.
    pub fn lqr_catch_or(&self, default: Option<Catch>) -> Result<Option<Catch>, Error> {
        if self.no_lqr_catch {
            return Ok(None);
        }
        match self.lqr_catch.as_deref() {
            None => Ok(default),
            Some(&[engage, hold]) => Catch::new(engage, hold, f64::INFINITY).map(Some),
            Some(&[engage, hold, release]) => Catch::new(engage, hold, release).map(Some),
            Some(levels) => Err(Error::InvalidArgument {
                what: "--lqr-catch",
                reason: format!("{levels:?}: give ENGAGE,HOLD or ENGAGE,HOLD,RELEASE"),
            }),
        }
    }
}

/// The LQR's cost-to-go as the whole terminal weight: the share a front takes unless
/// told.
fn full_share() -> f64 {
    1.0
}

/// MPPI's samples per planning step on a front unless given: K = 64, 256, 1024.
pub const MPPI_SAMPLES: [usize; 3] = [64, 256, 1024];

fn default_mppi_samples() -> Vec<usize> {
    MPPI_SAMPLES.to_vec()
}

/// The noisy cells of one method: (mass or first scale, length or second scale,
/// delay, seed).
fn noisy_cells() -> Vec<(f64, f64, usize, u64)> {
    let mut cells = Vec::new();
    for (mi, &a) in QUICK_SCALES.iter().enumerate() {
        for (li, &b) in QUICK_SCALES.iter().enumerate() {
            for delay in [0usize, 1] {
                cells.push((a, b, delay, robustness_seed(mi, li, 2, delay)));
            }
        }
    }
    cells
}

/// A front as a sweep: first one timed nominal closed loop per point (run alone, in
/// order, each with the forward unit measured just before it), then the noisy trials.
pub struct FrontSweep<M, const NX: usize, const NU: usize> {
    /// The flags.
    pub config: FrontConfig,
    /// The task.
    pub task: FrontTask<M, NX, NU>,
    /// The points, in order.
    pub methods: Vec<FrontMethod>,
    /// One hand-written forward RK4 simulation of the horizon, timed (µs).
    pub forward_us: fn() -> f64,
    /// The task's offline optimum.
    pub optimum: fn() -> Result<FrontOptimum, Error>,
    /// The title of the table and plot.
    pub title: String,
    /// Fields added to the JSON object.
    pub extra: serde_json::Value,
}

impl<M, const NX: usize, const NU: usize> FrontSweep<M, NX, NU> {
    /// The points of `config`, with the needle points over the LQR if `over_lqr`.
    pub fn methods_of(config: &FrontConfig, over_lqr: bool) -> Vec<FrontMethod> {
        front_methods(
            &config.lambdas,
            &config.actions,
            &config.mppi_samples,
            over_lqr,
        )
        .into_iter()
        .filter(|m| {
            config
                .methods
                .as_ref()
                .is_none_or(|only| only.iter().any(|o| o == m.method()))
        })
        .collect()
    }
}

impl<M, const NX: usize, const NU: usize> super::shard::Sweep for FrontSweep<M, NX, NU>
where
    M: ControlAffine<NX, NU> + Clone + Send + Sync,
{
    type Config = FrontConfig;
    const NAME: &'static str = "front";

    fn config(&self) -> &FrontConfig {
        &self.config
    }

    fn trials(&self) -> usize {
        self.methods.len() * (1 + noisy_cells().len())
    }

    fn sequential_trials(&self) -> usize {
        self.methods.len()
    }

    fn run_trial(&self, i: usize) -> Result<serde_json::Value, super::shard::TrialError> {
        let task = &self.task;
        let points = self.methods.len();
        if i < points {
            let forward_us = (self.forward_us)();
            let mut step_us = Vec::new();
            let run = closed_loop(
                task,
                self.methods[i],
                &task.model,
                &mut |_, x| *x,
                0,
                Some(&mut step_us),
            );
            let (total_cost, time_to_invert_s) = match &run {
                Ok(run) => (Some(run.total_cost), (task.reached_from)(run)),
                Err(Error::Diverged { .. }) => (None, None),
                Err(e) => return Err(e.clone().into()),
            };
            let step_us_max = step_us.iter().copied().fold(f64::NAN, f64::max);
            let step_us_mean = step_us.iter().sum::<f64>() / step_us.len().max(1) as f64;
            let step_us_median = median(&mut step_us);
            let step_us_p90 = step_us
                .get((step_us.len() * 9 / 10).min(step_us.len().saturating_sub(1)))
                .copied();
            return Ok(json!({
                "forward_us": forward_us,
                "step_us_median": step_us_median,
                "step_us_mean": step_us_mean,
                "step_us_p90": step_us_p90,
                "step_us_max": step_us_max,
                "total_cost": total_cost,
                "time_to_invert_s": time_to_invert_s,
            }));
        }
        let cells = noisy_cells();
        let (m, (a, b, delay, seed)) = (
            (i - points) / cells.len(),
            cells[(i - points) % cells.len()],
        );
        let plant = (task.mismatched)(&task.model, a, b);
        let mut measure =
            needle::robustness::noisy_measurement(task.noise, task.noisy_state, seed)?;
        let success = match closed_loop(task, self.methods[m], &plant, &mut measure, delay, None) {
            Ok(run) => (task.succeeded)(&run),
            Err(Error::Diverged { .. }) => false,
            Err(e) => return Err(e.into()),
        };
        Ok(json!({"method": m, "success": success}))
    }

    fn assemble(
        &self,
        out: &Output,
        results: &[serde_json::Value],
    ) -> Result<(), Box<dyn std::error::Error>> {
        let n = self.methods.len();
        let mut units: Vec<f64> = results[..n]
            .iter()
            .filter_map(|r| r["forward_us"].as_f64())
            .collect();
        let mut points: Vec<FrontPoint> = self
            .methods
            .iter()
            .zip(&results[..n])
            .map(|(&method, r)| FrontPoint {
                method,
                forward_us: r["forward_us"].as_f64().unwrap_or(f64::NAN),
                step_us_median: r["step_us_median"].as_f64().unwrap_or(f64::NAN),
                step_us_max: r["step_us_max"].as_f64().unwrap_or(f64::NAN),
                step_us_mean: r["step_us_mean"].as_f64().unwrap_or(f64::NAN),
                step_us_p90: r["step_us_p90"].as_f64().unwrap_or(f64::NAN),
                total_cost: r["total_cost"].as_f64(),
                time_to_invert_s: r["time_to_invert_s"].as_f64(),
                noise_successes: 0,
                noise_trials: 0,
                noise_failures: Vec::new(),
            })
            .collect();
        let cells = noisy_cells();
        let per_method = cells.len();
        for (j, r) in results[n..].iter().enumerate() {
            let p = &mut points[j / per_method];
            p.noise_trials += 1;
            if r["success"].as_bool() == Some(true) {
                p.noise_successes += 1;
            } else {
                let (mass, length, delay, _) = cells[j % per_method];
                p.noise_failures.push((mass, length, delay));
            }
        }
        let optimum = (self.optimum)()?;
        let mut extra = self.extra.clone();
        let mut title = self.title.clone();
        if self.task.lqr.is_some() {
            let share = self.task.lqr_terminal_share;
            let terminal = if share == 0.0 {
                title.push_str("; over the LQR with the task's P₁");
                "task"
            } else {
                if share != 1.0 {
                    title.push_str(&format!(
                        "; over the LQR with P₁ = {share}·P + {}·the task's P₁",
                        1.0 - share
                    ));
                }
                "lqr_cost_to_go"
            };
            if let serde_json::Value::Object(map) = &mut extra {
                map.insert("over_lqr_terminal".into(), json!(terminal));
                map.insert("over_lqr_gate".into(), json!(self.task.lqr_gate));
                map.insert(
                    "over_lqr_catch".into(),
                    json!(self.task.lqr_catch.map(|c| json!({
                        "engage_below": c.engage_below,
                        "hold_level": c.hold_level,
                        "release_above": if c.release_above.is_finite() {
                            json!(c.release_above)
                        } else {
                            json!("never")
                        },
                    }))),
                );
                map.insert(
                    "over_lqr_terminal_share".into(),
                    json!(self.task.lqr_terminal_share),
                );
            }
        }
        report_front(
            out,
            &title,
            &optimum,
            median(&mut units),
            &points,
            self.task.noise,
            extra,
        )?;
        Ok(())
    }
}

/// The points no other point beats in both compute per sample (median) and
/// closed-loop cost (diverged points are never on it), cheapest first.
pub fn pareto(points: &[FrontPoint]) -> Vec<usize> {
    pareto_by(points, |p| p.step_us_median)
}

/// [`pareto`] with the compute per sample measured by `compute`.
pub fn pareto_by(points: &[FrontPoint], compute: impl Fn(&FrontPoint) -> f64) -> Vec<usize> {
    let cost = |p: &FrontPoint| p.total_cost.unwrap_or(f64::INFINITY);
    let mut front: Vec<usize> = (0..points.len())
        .filter(|&i| {
            let p = &points[i];
            p.total_cost.is_some()
                && !points.iter().any(|q| {
                    compute(q) <= compute(p)
                        && cost(q) <= cost(p)
                        && (compute(q) < compute(p) || cost(q) < cost(p))
                })
        })
        .collect();
    front.sort_by(|&a, &b| compute(&points[a]).total_cmp(&compute(&points[b])));
    front
}

/// The table, JSON, CSV and SVG scatter of a measured front.
pub fn report_front(
    out: &Output,
    title: &str,
    optimum: &FrontOptimum,
    forward_us: f64,
    points: &[FrontPoint],
    noise: f64,
    extra: serde_json::Value,
) -> std::io::Result<()> {
    let front = pareto(points);
    let by_mean = pareto_by(points, |p| p.step_us_mean);
    let ratio = |p: &FrontPoint| p.total_cost.map(|c| c / optimum.total_cost);
    out.say(format!(
        "{title}\noptimum J = {:.3} ({}; {} iterations, {:.2} s); one hand-written forward RK4 simulation of the horizon = {forward_us:.2} µs (median of the points' units; each point's × fwd is to its own)",
        optimum.total_cost, optimum.method, optimum.iterations, optimum.seconds
    ));
    for (method, value) in &optimum.checks {
        out.say(format!("  check: {method}: J = {value:.3}"));
    }
    out.say(format!(
        "{:<22} {:>10} {:>9} {:>9} {:>10} {:>8} {:>12} {:>7} {:>10} {:>6} {:>6}",
        "point",
        "median µs",
        "mean µs",
        "p90 µs",
        "max µs",
        "× fwd",
        "cost",
        "× opt",
        "reach (s)",
        "noise",
        "front"
    ));
    let mut json_points = Vec::new();
    let mut rows = Vec::new();
    for (i, p) in points.iter().enumerate() {
        let rate = p.noise_successes as f64 / p.noise_trials.max(1) as f64;
        let on_front = front.contains(&i);
        out.say(format!(
            "{:<22} {:>10.1} {:>9.1} {:>9.1} {:>10.1} {:>8.1} {:>12} {:>7} {:>10} {:>5.0}% {:>6}",
            p.method.label(),
            p.step_us_median,
            p.step_us_mean,
            p.step_us_p90,
            p.step_us_max,
            p.step_us_median / p.forward_us,
            p.total_cost
                .map_or("diverged".into(), |c| format!("{c:.3}")),
            ratio(p).map_or("-".into(), |r| format!("{r:.3}")),
            p.time_to_invert_s
                .map_or("never".into(), |t| format!("{t:.2}")),
            100.0 * rate,
            if on_front { "*" } else { "" }
        ));
        json_points.push(json!({
            "method": p.method.method(),
            "label": p.method.label(),
            "step_us_median": p.step_us_median,
            "step_us_max": p.step_us_max,
            "step_us_mean": p.step_us_mean,
            "step_us_p90": p.step_us_p90,
            "step_over_forward": p.step_us_median / p.forward_us,
            "forward_simulation_us": p.forward_us,
            "total_cost": p.total_cost,
            "cost_ratio_to_optimum": ratio(p),
            "time_to_invert_s": p.time_to_invert_s,
            "noise_success_rate": rate,
            "noise_trials": p.noise_trials,
            "noise_failures": p
                .noise_failures
                .iter()
                .map(|&(mass, length, delay)| json!({"mass_scale": mass, "length_scale": length, "delay_samples": delay}))
                .collect::<Vec<_>>(),
            "on_pareto_front": on_front,
        }));
        rows.push(vec![
            p.method.method().to_owned(),
            p.method.label(),
            p.step_us_median.to_string(),
            p.step_us_mean.to_string(),
            p.step_us_p90.to_string(),
            p.step_us_max.to_string(),
            (p.step_us_median / p.forward_us).to_string(),
            p.total_cost.map_or("NaN".into(), |c| c.to_string()),
            ratio(p).map_or("NaN".into(), |r| r.to_string()),
            p.time_to_invert_s.map_or("NaN".into(), |t| t.to_string()),
            rate.to_string(),
            on_front.to_string(),
        ]);
    }
    out.csv_text(
        "front",
        &[
            "method",
            "label",
            "step_us_median",
            "step_us_mean",
            "step_us_p90",
            "step_us_max",
            "step_over_forward",
            "total_cost",
            "cost_ratio_to_optimum",
            "time_to_invert_s",
            "noise_success_rate",
            "on_pareto_front",
        ],
        rows,
    )?;
    scatter(&out.svg("front"), title, optimum.total_cost, points, &front)?;
    let mut value = json!({
        "optimum": {
            "total_cost": optimum.total_cost,
            "method": optimum.method,
            "iterations": optimum.iterations,
            "seconds": optimum.seconds,
            "checks": optimum.checks.iter().map(|(m, c)| json!({"method": m, "total_cost": c})).collect::<Vec<_>>(),
        },
        "forward_simulation_us": forward_us,
        "noise_rad": noise,
        "points": json_points,
        "pareto": front.iter().map(|&i| points[i].method.label()).collect::<Vec<_>>(),
        "pareto_by_mean_step": by_mean.iter().map(|&i| points[i].method.label()).collect::<Vec<_>>(),
    });
    if let (Some(map), serde_json::Value::Object(extra)) = (value.as_object_mut(), extra) {
        map.extend(extra);
    }
    out.json(&value);
    out.say(format!(
        "Pareto front (median compute): {}; by the mean compute: {}",
        front
            .iter()
            .map(|&i| points[i].method.label())
            .collect::<Vec<_>>()
            .join(", "),
        by_mean
            .iter()
            .map(|&i| points[i].method.label())
            .collect::<Vec<_>>()
            .join(", ")
    ));
    out.say(format!("wrote {}", out.dir.display()));
    Ok(())
}

/// Compute per sample (log x) against the cost ratio, every point labelled, the
/// Pareto front drawn as a staircase.
fn scatter(
    path: &std::path::Path,
    title: &str,
    optimum: f64,
    points: &[FrontPoint],
    front: &[usize],
) -> std::io::Result<()> {
    let root = SVGBackend::new(path, (1000, 650)).into_drawing_area();
    root.fill(&WHITE).map_err(plot_error)?;
    let finite: Vec<(f64, f64, usize)> = points
        .iter()
        .enumerate()
        .filter_map(|(i, p)| p.total_cost.map(|c| (p.step_us_median, c / optimum, i)))
        .collect();
    let (mut x0, mut x1, mut y0, mut y1) = (f64::INFINITY, 0.0_f64, 1.0_f64, 1.0_f64);
    for &(x, y, _) in &finite {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    if !x0.is_finite() {
        (x0, x1) = (1.0, 10.0);
    }
    let mut chart = ChartBuilder::on(&root)
        .caption(
            title.split(": ").next().unwrap_or(title),
            ("sans-serif", 20),
        )
        .margin(20)
        .x_label_area_size(45)
        .y_label_area_size(70)
        .build_cartesian_2d(
            (x0 / 2.0..x1 * 3.0).log_scale(),
            y0 - 0.05 * (y1 - y0 + 0.1)..y1 + 0.08 * (y1 - y0 + 0.1),
        )
        .map_err(plot_error)?;
    chart
        .configure_mesh()
        .x_desc("compute per sample, median (µs, log)")
        .x_label_formatter(&|v| format!("{v}"))
        .y_desc("closed-loop cost / optimum")
        .draw()
        .map_err(plot_error)?;
    let family = |m: &FrontMethod| match m {
        FrontMethod::Needle {
            order: Order::First,
            over_lqr: false,
            ..
        } => 0,
        FrontMethod::Needle {
            over_lqr: false, ..
        } => 1,
        FrontMethod::Needle {
            order: Order::First,
            over_lqr: true,
            ..
        } => 5,
        FrontMethod::Needle { over_lqr: true, .. } => 6,
        FrontMethod::IlqrMpc { .. } => 2,
        FrontMethod::Mppi { .. } => 3,
        FrontMethod::Panoc { .. } => 4,
    };
    let mut staircase = Vec::new();
    for (k, &i) in front.iter().enumerate() {
        let p = &points[i];
        let y = p.total_cost.unwrap_or(f64::NAN) / optimum;
        if k > 0 {
            staircase.push((
                p.step_us_median,
                staircase.last().map_or(y, |s: &(f64, f64)| s.1),
            ));
        }
        staircase.push((p.step_us_median, y));
    }
    if let Some(&(_, y)) = staircase.last() {
        staircase.push((x1 * 3.0, y));
    }
    chart
        .draw_series(LineSeries::new(staircase, BLACK.stroke_width(2)))
        .map_err(plot_error)?
        .label("Pareto front")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK.stroke_width(2)));
    let present = |f: usize| {
        finite
            .iter()
            .any(|(_, _, i)| family(&points[*i].method) == f)
    };
    for (name, f) in [
        ("needle first order", 0),
        ("needle second order", 1),
        ("iLQR-MPC", 2),
        ("MPPI", 3),
        ("PANOC", 4),
        ("needle first order over LQR", 5),
        ("needle second order over LQR", 6),
    ] {
        if f >= 5 && !present(f) {
            continue;
        }
        let c = if f == 6 {
            RGBColor(140, 86, 75)
        } else {
            colour(f)
        };
        chart
            .draw_series(
                finite
                    .iter()
                    .filter(|(_, _, i)| family(&points[*i].method) == f)
                    .map(|&(x, y, _)| Circle::new((x, y), 6, c.filled())),
            )
            .map_err(plot_error)?
            .label(name)
            .legend(move |(x, y)| Circle::new((x + 10, y), 6, c.filled()));
    }
    // Labels: right of each point, moved up or down a line until no two overlap.
    let mut placed: Vec<(i32, i32, i32, i32)> = Vec::new();
    let mut order: Vec<&(f64, f64, usize)> = finite.iter().collect();
    order.sort_by(|a, b| a.0.total_cmp(&b.0));
    for &&(x, y, i) in &order {
        let label = points[i].method.label();
        let (px, py) = chart.backend_coord(&(x, y));
        let width = 7 * label.chars().count() as i32;
        let dy = [-6, -22, 10, -38, 26, -54, 42]
            .into_iter()
            .find(|&dy| {
                let (l, t) = (px + 10, py + dy);
                !placed
                    .iter()
                    .any(|&(pl, pt, pr, pb)| l < pr && l + width > pl && t < pb && t + 14 > pt)
            })
            .unwrap_or(-6);
        placed.push((px + 10, py + dy, px + 10 + width, py + dy + 14));
        chart
            .plotting_area()
            .draw(
                &(EmptyElement::at((x, y))
                    + PathElement::new(vec![(4, 0), (10, dy + 7)], BLACK.mix(0.35))
                    + Text::new(label, (12, dy), ("sans-serif", 13).into_font())),
            )
            .map_err(plot_error)?;
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperRight)
        .draw()
        .map_err(plot_error)?;
    root.present().map_err(plot_error)?;
    Ok(())
}

/// PANOC offline over the whole of `horizon` on `cost` from `start` (or zero
/// controls), `iterations` at most: an independent check of an offline optimum.
/// Returns ∫ l dt + m (RK4 quadrature) of its controls under `judge` and the
/// iterations used.
#[allow(clippy::too_many_arguments)]
pub fn panoc_offline<M, const NX: usize, const NU: usize>(
    model: &M,
    cost: &QuadraticCost<NX, NU>,
    judge: &QuadraticCost<NX, NU>,
    horizon: Horizon,
    bounds: (SVector<f64, NU>, SVector<f64, NU>),
    x0: &SVector<f64, NX>,
    start: Option<&[SVector<f64, NU>]>,
    iterations: usize,
) -> Result<(f64, usize), Error>
where
    M: ControlAffine<NX, NU> + Clone,
{
    let mut panoc = PanocMpc::new(model.clone(), cost.clone(), horizon, bounds, 1, iterations)?;
    if let Some(start) = start {
        panoc.start_from(start);
    }
    let report = panoc.solve(0.0, x0, iterations)?;
    let nominal = Nominal::from_samples(&horizon, panoc.controls().to_vec())?;
    let rollout = Rollout::new(model, judge, &horizon, *x0, &nominal)?;
    Ok((rollout.cost(), report.iterations))
}
