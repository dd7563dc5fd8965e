//! The solvers behind the Python classes, with their dimensions erased: one trait object
//! per controller or iLQR, built by dispatching (NX, NU) to a fixed table of
//! instantiations (and the bundled models to their derived types).

use crate::Failure;
use crate::spec::{AnyCost, Bundled, CostSpec, ModelSpec, typed_cost};
use nalgebra::SVector;
use needle_core::baselines::{Ilqr, IlqrSettings};
use needle_core::controller::{
    Acceptance, ApplicationTime, FailurePolicy, LineSearch, NonConvexPolicy, Observer, Window,
};
use needle_core::policy::{Catch, DefaultPolicy, GatedLqr, Lqr, PolicyCurvature};
use needle_core::{ControlAffine, Cost, Horizon, NeedleController, Order, Scalar, StepReport};
use needle_runtime::RuntimeModel;

/// Every (NX, NU) a model read from text can have in Python.
pub const STATE_COUNTS: std::ops::RangeInclusive<usize> = 1..=12;
/// See [`STATE_COUNTS`].
pub const INPUT_COUNTS: std::ops::RangeInclusive<usize> = 1..=4;

/// Calls `$f::<NX, NU>($args)` for the (NX, NU) of the table, or returns the
/// unsupported-dimensions failure.
macro_rules! dispatch {
    ($nx:expr, $nu:expr, $f:ident($($args:expr),*)) => {
        dispatch!(@rows $nx, $nu, $f, ($($args),*),
            1 2 3 4 5 6 7 8 9 10 11 12)
    };
    (@rows $nx:expr, $nu:expr, $f:ident, $args:tt, $($n:literal)*) => {
        match ($nx, $nu) {
            $(
                ($n, 1) => dispatch!(@call $f, $n, 1, $args),
                ($n, 2) => dispatch!(@call $f, $n, 2, $args),
                ($n, 3) => dispatch!(@call $f, $n, 3, $args),
                ($n, 4) => dispatch!(@call $f, $n, 4, $args),
            )*
            (nx, nu) => Err(Failure::Dimensions(nx, nu)),
        }
    };
    (@call $f:ident, $nx:literal, $nu:literal, ($($args:expr),*)) => {
        $f::<$nx, $nu>($($args),*)
    };
}

/// What a control step reports, without dimensions.
pub struct Report {
    pub time: f64,
    pub tau: f64,
    pub action: Vec<f64>,
    pub kind: &'static str,
    pub duration: f64,
    pub mig: f64,
    pub mih: f64,
    pub gradient_norm: f64,
    pub cost_before: f64,
    pub cost_after: f64,
    pub accepted: bool,
    pub line_search_trials: u32,
    pub budget_exhausted: bool,
    /// The step's own time inside Rust (µs); NaN where it was not timed.
    pub compute_us: f64,
}

impl<const NU: usize> From<&StepReport<NU>> for Report {
    fn from(r: &StepReport<NU>) -> Self {
        Report {
            time: r.time,
            tau: r.tau,
            action: r.action.iter().copied().collect(),
            kind: match r.kind {
                needle_core::controller::ActionKind::FirstOrder => "first_order",
                needle_core::controller::ActionKind::SecondOrder => "second_order",
                needle_core::controller::ActionKind::FirstOrderFallback => "first_order_fallback",
            },
            duration: r.duration,
            mig: r.mig,
            mih: r.mih,
            gradient_norm: r.gradient_norm,
            cost_before: r.cost_before,
            cost_after: r.cost_after,
            accepted: r.accepted,
            line_search_trials: r.line_search_trials,
            budget_exhausted: r.budget_exhausted,
            compute_us: f64::NAN,
        }
    }
}

/// A closed loop or a trajectory, row-major.
pub struct Trajectory {
    pub times: Vec<f64>,
    pub states: Vec<f64>,
    pub controls: Vec<f64>,
    pub total_cost: f64,
    pub nx: usize,
    pub nu: usize,
    pub reports: Vec<Report>,
    pub cost: f64,
    pub iterations: usize,
}

/// The controller settings Python can give, each optional (the builder's default).
#[derive(Clone, Debug, Default)]
pub struct Settings {
    pub order: Option<Order>,
    pub horizon: Option<f64>,
    pub dt: Option<f64>,
    pub sample_time: Option<f64>,
    pub lam: Option<f64>,
    pub bounds: Option<(Vec<f64>, Vec<f64>)>,
    pub line_search: Option<LineSearch>,
    pub application_time: Option<ApplicationTime>,
    pub window: Option<Window>,
    pub clipped_newton: Option<bool>,
    pub non_convex: Option<NonConvexPolicy>,
    pub on_failure: Option<FailurePolicy>,
    pub tolerance: Option<f64>,
    pub step_budget: Option<f64>,
    pub actions_per_sample: Option<usize>,
    pub reuse_rollout: Option<bool>,
    pub default_policy: Option<LqrSpec>,
    pub acceptance: Option<Acceptance>,
    pub negligible_decrease: Option<f64>,
    pub skip_omega_when_negligible: Option<bool>,
}

/// An LQR law μ = u_goal − K·(x ⊖ x_goal) without dimensions (K and P row-major).
#[derive(Clone, Debug, PartialEq)]
pub struct LqrSpec {
    pub nx: usize,
    pub nu: usize,
    pub gain: Vec<f64>,
    pub cost_to_go: Vec<f64>,
    pub x_goal: Vec<f64>,
    pub u_goal: Vec<f64>,
    pub angles: Vec<bool>,
    /// The level V₀ of [`Lqr::gated`]'s gate, if the law is gated.
    pub gate: Option<f64>,
    /// The gate's latch ([`GatedLqr::with_catch`]): engage, hold and release levels.
    pub catch: Option<(f64, f64, f64)>,
}

impl LqrSpec {
    fn of<const NX: usize, const NU: usize>(lqr: &Lqr<NX, NU>) -> Self {
        LqrSpec {
            nx: NX,
            nu: NU,
            gain: lqr.gain().transpose().as_slice().to_vec(),
            cost_to_go: lqr.cost_to_go().transpose().as_slice().to_vec(),
            x_goal: lqr.goal_state().as_slice().to_vec(),
            u_goal: lqr.goal_control().as_slice().to_vec(),
            angles: lqr.angles().to_vec(),
            gate: None,
            catch: None,
        }
    }

    /// The typed law as a controller's default policy: the LQR, or the LQR behind its
    /// gate.
    pub fn policy<const NX: usize, const NU: usize>(
        &self,
    ) -> Result<RunTimePolicy<NX, NU>, Failure> {
        let lqr = self.typed::<NX, NU>()?;
        Ok(match (self.gate, self.catch) {
            (None, None) => RunTimePolicy::Lqr(lqr),
            (None, Some(_)) => {
                return Err(needle_core::Error::InvalidArgument {
                    what: "catch",
                    reason: "a latch needs a gated law (gated(level) first)".into(),
                }
                .into());
            }
            (Some(level), None) => RunTimePolicy::GatedLqr(lqr.gated(level)?),
            (Some(level), Some((engage, hold, release))) => RunTimePolicy::GatedLqr(
                lqr.gated(level)?
                    .with_catch(Catch::new(engage, hold, release)?),
            ),
        })
    }

    /// The typed law.
    pub fn typed<const NX: usize, const NU: usize>(&self) -> Result<Lqr<NX, NU>, Failure> {
        if (self.nx, self.nu) != (NX, NU) {
            return Err(Failure::Shape(format!(
                "the LQR is for {} states and {} inputs, the model has {NX} and {NU}",
                self.nx, self.nu
            )));
        }
        let mut angles = [false; NX];
        angles.copy_from_slice(&self.angles);
        Ok(Lqr::from_gain(
            nalgebra::SMatrix::from_row_slice(&self.gain),
            nalgebra::SMatrix::from_row_slice(&self.cost_to_go),
            SVector::from_row_slice(&self.x_goal),
            SVector::from_row_slice(&self.u_goal),
            angles,
        )?)
    }

    /// μ(x), the typed law's (behind its gate if gated).
    ///
    /// # Errors
    /// As [`policy`](Self::policy), and for an `x` of other than NX entries.
    pub fn control(&self, x: &[f64]) -> Result<Vec<f64>, Failure> {
        fn typed<const NX: usize, const NU: usize>(
            spec: &LqrSpec,
            x: &[f64],
        ) -> Result<Vec<f64>, Failure> {
            let u = spec
                .policy::<NX, NU>()?
                .control(0.0, &vector::<NX>(x, "x")?);
            Ok(u.as_slice().to_vec())
        }
        dispatch!(self.nx, self.nu, typed(self, x))
    }
}

/// The default policy of a Python controller, chosen at run time: the paper's open-loop
/// default or an LQR. One type for both, so that each (NX, NU) is instantiated once; with
/// `OpenLoop` the controller takes its open-loop branches.
#[derive(Clone, Debug)]
pub enum RunTimePolicy<const NX: usize, const NU: usize> {
    /// Zero where no action is stored.
    OpenLoop,
    /// μ = u_goal − K·(x ⊖ x_goal).
    Lqr(Lqr<NX, NU>),
    /// The LQR behind a gate on its cost-to-go ([`GatedLqr`]).
    GatedLqr(GatedLqr<NX, NU>),
}

impl<const NX: usize, const NU: usize> DefaultPolicy<NX, NU> for RunTimePolicy<NX, NU> {
    fn control<S: Scalar>(&self, t: f64, x: &SVector<S, NX>) -> SVector<S, NU> {
        match self {
            RunTimePolicy::OpenLoop => SVector::from_element(S::from(0.0)),
            RunTimePolicy::Lqr(l) => l.control(t, x),
            RunTimePolicy::GatedLqr(g) => g.control(t, x),
        }
    }
    fn is_time_invariant(&self) -> bool {
        true
    }
    fn is_affine(&self) -> bool {
        !matches!(self, RunTimePolicy::GatedLqr(_))
    }
    fn weighted_hessian(
        &self,
        t: f64,
        x: &SVector<f64, NX>,
        weights: &SVector<f64, NU>,
    ) -> nalgebra::SMatrix<f64, NX, NX> {
        match self {
            RunTimePolicy::GatedLqr(g) => g.weighted_hessian(t, x, weights),
            _ => nalgebra::SMatrix::zeros(),
        }
    }
    fn curvature(&self, t: f64, x: &SVector<f64, NX>) -> PolicyCurvature<NX, NU> {
        match self {
            RunTimePolicy::GatedLqr(g) => g.curvature(t, x),
            _ => PolicyCurvature::Zero,
        }
    }
    fn control_and_jacobian(
        &self,
        t: f64,
        x: &SVector<f64, NX>,
    ) -> (SVector<f64, NU>, nalgebra::SMatrix<f64, NU, NX>) {
        match self {
            RunTimePolicy::OpenLoop => (SVector::zeros(), nalgebra::SMatrix::zeros()),
            RunTimePolicy::Lqr(l) => l.control_and_jacobian(t, x),
            RunTimePolicy::GatedLqr(g) => g.control_and_jacobian(t, x),
        }
    }
    fn is_feedback(&self) -> bool {
        !matches!(self, RunTimePolicy::OpenLoop)
    }
    fn observe(&mut self, t: f64, x: &SVector<f64, NX>) -> bool {
        match self {
            RunTimePolicy::GatedLqr(g) => g.observe(t, x),
            _ => false,
        }
    }
    fn reset_mode(&mut self) {
        if let RunTimePolicy::GatedLqr(g) = self {
            g.reset_mode();
        }
    }
}

/// A needle controller of some dimensions.
pub trait Controller: Send {
    fn dimensions(&self) -> (usize, usize);
    fn step(&mut self, t: f64, x: &[f64]) -> Result<Report, Failure>;
    fn controls(&self) -> Vec<f64>;
    fn advance(&mut self);
    fn reset(&mut self);
    fn sample_cells(&self) -> usize;
    fn run(
        &mut self,
        x0: &[f64],
        duration: f64,
        plant: Option<&ModelSpec>,
        stop: &mut dyn FnMut(f64) -> bool,
    ) -> Result<Trajectory, Failure>;
}

fn vector<const N: usize>(values: &[f64], what: &'static str) -> Result<SVector<f64, N>, Failure> {
    if values.len() != N {
        return Err(Failure::Shape(format!(
            "{what} has {} entries, expected {N}",
            values.len()
        )));
    }
    Ok(SVector::from_row_slice(values))
}

struct Typed<M: ControlAffine<NX, NU>, const NX: usize, const NU: usize> {
    controller: NeedleController<M, NX, NU, AnyCost<NX, NU>, RunTimePolicy<NX, NU>>,
}

/// Stops a closed loop when `stop` says so.
struct Stopper<'a>(&'a mut dyn FnMut(f64) -> bool);

impl<const NU: usize> Observer<NU> for Stopper<'_> {
    fn should_stop(&mut self, time: f64) -> bool {
        (self.0)(time)
    }
}

fn trajectory<const NX: usize, const NU: usize>(
    run: &needle_core::ClosedLoop<NX, NU>,
) -> Trajectory {
    Trajectory {
        times: run.times.clone(),
        states: run.states.iter().flat_map(|x| x.iter().copied()).collect(),
        controls: run
            .controls
            .iter()
            .flat_map(|u| u.iter().copied())
            .collect(),
        total_cost: run.total_cost,
        nx: NX,
        nu: NU,
        reports: run.reports.iter().map(Report::from).collect(),
        cost: run.total_cost,
        iterations: 0,
    }
}

impl<M, const NX: usize, const NU: usize> Controller for Typed<M, NX, NU>
where
    M: ControlAffine<NX, NU> + Clone + Send,
{
    fn dimensions(&self) -> (usize, usize) {
        (NX, NU)
    }
    fn step(&mut self, t: f64, x: &[f64]) -> Result<Report, Failure> {
        let x = vector::<NX>(x, "the state")?;
        let start = std::time::Instant::now();
        let report = self.controller.step(t, &x)?;
        let compute_us = start.elapsed().as_secs_f64() * 1e6;
        Ok(Report {
            compute_us,
            ..Report::from(&report)
        })
    }
    fn controls(&self) -> Vec<f64> {
        self.controller
            .controls()
            .iter()
            .flat_map(|u| u.iter().copied())
            .collect()
    }
    fn advance(&mut self) {
        self.controller.advance();
    }
    fn reset(&mut self) {
        self.controller.reset();
    }
    fn sample_cells(&self) -> usize {
        self.controller.sample_cells()
    }
    fn run(
        &mut self,
        x0: &[f64],
        duration: f64,
        plant: Option<&ModelSpec>,
        stop: &mut dyn FnMut(f64) -> bool,
    ) -> Result<Trajectory, Failure> {
        let x0 = vector::<NX>(x0, "the initial state")?;
        let mut stopper = Stopper(stop);
        let run = match plant {
            None => {
                let plant = self.controller.model().clone();
                self.controller
                    .run_observed(&plant, x0, duration, &mut stopper)?
            }
            Some(spec) => {
                let plant: RuntimeModel<NX, NU> = RuntimeModel::new(spec.definition())?;
                self.controller
                    .run_observed(&plant, x0, duration, &mut stopper)?
            }
        };
        Ok(trajectory(&run))
    }
}

fn build<M, const NX: usize, const NU: usize>(
    model: M,
    cost: &CostSpec,
    settings: &Settings,
) -> Result<Box<dyn Controller>, Failure>
where
    M: ControlAffine<NX, NU> + Clone + Send + 'static,
{
    let cost = typed_cost::<NX, NU>(cost, &model.state_names())?;
    let policy = match &settings.default_policy {
        None => RunTimePolicy::OpenLoop,
        Some(spec) => spec.policy()?,
    };
    let mut b = NeedleController::builder(model, cost).default_policy(policy);
    // Each setting given goes to the builder method of the same name.
    macro_rules! given {
        ($($setting:ident => $method:ident),*) => {
            $(if let Some(v) = settings.$setting {
                b = b.$method(v);
            })*
        };
    }
    given!(order => order, horizon => horizon, dt => dt, sample_time => sample_time,
        lam => lambda, line_search => line_search, application_time => application_time,
        window => window, clipped_newton => clipped_newton, non_convex => non_convex,
        on_failure => on_failure, tolerance => tolerance,
        actions_per_sample => actions_per_sample, reuse_rollout => reuse_rollout,
        acceptance => acceptance, negligible_decrease => negligible_decrease,
        skip_omega_when_negligible => skip_omega_when_negligible);
    if let Some((lo, hi)) = &settings.bounds {
        b = b.bounds(
            vector::<NU>(lo, "the lower bound")?,
            vector::<NU>(hi, "the upper bound")?,
        );
    }
    if let Some(v) = settings.step_budget {
        if !(v.is_finite() && v > 0.0) {
            return Err(Failure::Value(format!(
                "step_budget must be a positive number of seconds, got {v}"
            )));
        }
        b = b.step_budget(std::time::Duration::from_secs_f64(v));
    }
    Ok(Box::new(Typed {
        controller: b.build()?,
    }))
}

fn build_text<const NX: usize, const NU: usize>(
    model: &ModelSpec,
    cost: &CostSpec,
    settings: &Settings,
) -> Result<Box<dyn Controller>, Failure> {
    let model: RuntimeModel<NX, NU> = RuntimeModel::new(model.definition())?;
    build(model, cost, settings)
}

/// Checks that the cost has the model's dimensions.
fn same_dimensions(model: (usize, usize), cost: &CostSpec) -> Result<(), Failure> {
    let c = cost.dimensions();
    if c != model {
        return Err(Failure::Names(format!(
            "the cost has {} states and {} inputs, the model {} and {}",
            c.0, c.1, model.0, model.1
        )));
    }
    Ok(())
}

/// The controller of `model` and `cost` with `settings`.
pub fn controller(
    model: &ModelSpec,
    cost: &CostSpec,
    settings: &Settings,
) -> Result<Box<dyn Controller>, Failure> {
    match model {
        ModelSpec::Bundled(b, _) => {
            let dims = match b {
                Bundled::CartPendulum(_) | Bundled::Acrobot(_) | Bundled::Pendubot(_) => (4, 1),
                Bundled::DiffDrive(_) | Bundled::KinematicCar(_) => (3, 2),
                Bundled::Quadrotor(_) => (12, 4),
            };
            same_dimensions(dims, cost)?;
            match b.clone() {
                Bundled::CartPendulum(m) => build(m, cost, settings),
                Bundled::Acrobot(m) => build(m, cost, settings),
                Bundled::Pendubot(m) => build(m, cost, settings),
                Bundled::DiffDrive(m) => build(m, cost, settings),
                Bundled::KinematicCar(m) => build(m, cost, settings),
                Bundled::Quadrotor(m) => build(m, cost, settings),
            }
        }
        ModelSpec::Text(d) => {
            let dims = (d.state_count(), d.input_count());
            same_dimensions(dims, cost)?;
            dispatch!(dims.0, dims.1, build_text(model, cost, settings))
        }
    }
}

/// An iLQR of some dimensions.
pub trait Optimizer: Send {
    fn solve(&mut self, x0: &[f64], initial: Option<&[f64]>) -> Result<Trajectory, Failure>;
}

struct TypedIlqr<M: ControlAffine<NX, NU>, const NX: usize, const NU: usize> {
    ilqr: Ilqr<M, NX, NU, AnyCost<NX, NU>>,
    dt: f64,
}

impl<M, const NX: usize, const NU: usize> Optimizer for TypedIlqr<M, NX, NU>
where
    M: ControlAffine<NX, NU> + Send,
{
    fn solve(&mut self, x0: &[f64], initial: Option<&[f64]>) -> Result<Trajectory, Failure> {
        let x0 = vector::<NX>(x0, "the initial state")?;
        let initial: Option<Vec<SVector<f64, NU>>> = match initial {
            None => None,
            Some(values) => {
                if values.len() % NU != 0 {
                    return Err(Failure::Shape(format!(
                        "the initial controls have {} entries, not a multiple of {NU}",
                        values.len()
                    )));
                }
                Some(values.chunks(NU).map(SVector::from_row_slice).collect())
            }
        };
        let sol = self.ilqr.solve(&x0, initial.as_deref())?;
        Ok(Trajectory {
            times: (0..sol.states.len()).map(|k| k as f64 * self.dt).collect(),
            states: sol.states.iter().flat_map(|x| x.iter().copied()).collect(),
            controls: sol
                .controls
                .iter()
                .flat_map(|u| u.iter().copied())
                .collect(),
            total_cost: sol.total_cost,
            nx: NX,
            nu: NU,
            reports: Vec::new(),
            cost: sol.cost,
            iterations: sol.iterations.len(),
        })
    }
}

/// iLQR's settings from Python.
#[derive(Clone, Debug)]
pub struct IlqrOptions {
    pub horizon: f64,
    pub dt: f64,
    pub bounds: Option<(Vec<f64>, Vec<f64>)>,
    pub max_iterations: Option<usize>,
}

fn build_ilqr<M, const NX: usize, const NU: usize>(
    model: M,
    cost: &CostSpec,
    options: &IlqrOptions,
) -> Result<Box<dyn Optimizer>, Failure>
where
    M: ControlAffine<NX, NU> + Send + 'static,
{
    let cost = typed_cost::<NX, NU>(cost, &model.state_names())?;
    let horizon = Horizon::new(options.horizon, options.dt)?;
    let bounds = match &options.bounds {
        None => None,
        Some((lo, hi)) => Some((
            vector::<NU>(lo, "the lower bound")?,
            vector::<NU>(hi, "the upper bound")?,
        )),
    };
    let mut ilqr = Ilqr::new(model, cost, horizon, bounds)?;
    if let Some(n) = options.max_iterations {
        ilqr = ilqr.with_settings(IlqrSettings {
            max_iterations: n,
            ..IlqrSettings::default()
        })?;
    }
    Ok(Box::new(TypedIlqr {
        ilqr,
        dt: options.dt,
    }))
}

fn build_ilqr_text<const NX: usize, const NU: usize>(
    model: &ModelSpec,
    cost: &CostSpec,
    options: &IlqrOptions,
) -> Result<Box<dyn Optimizer>, Failure> {
    let model: RuntimeModel<NX, NU> = RuntimeModel::new(model.definition())?;
    build_ilqr(model, cost, options)
}

/// The iLQR of `model` and `cost`.
pub fn ilqr(
    model: &ModelSpec,
    cost: &CostSpec,
    options: &IlqrOptions,
) -> Result<Box<dyn Optimizer>, Failure> {
    match model {
        ModelSpec::Bundled(b, _) => match b.clone() {
            Bundled::CartPendulum(m) => build_ilqr(m, cost, options),
            Bundled::Acrobot(m) => build_ilqr(m, cost, options),
            Bundled::Pendubot(m) => build_ilqr(m, cost, options),
            Bundled::DiffDrive(m) => build_ilqr(m, cost, options),
            Bundled::KinematicCar(m) => build_ilqr(m, cost, options),
            Bundled::Quadrotor(m) => build_ilqr(m, cost, options),
        },
        ModelSpec::Text(d) => {
            let dims = (d.state_count(), d.input_count());
            same_dimensions(dims, cost)?;
            dispatch!(dims.0, dims.1, build_ilqr_text(model, cost, options))
        }
    }
}

/// g, h, their Jacobians and f = g + h·u of a model at one point, row-major (h column by
/// column), exact (num-dual): a bundled model's by its compiled type.
pub struct Point {
    pub drift: Vec<f64>,
    pub fields: Vec<f64>,
    pub drift_jacobian: Vec<f64>,
    pub field_jacobians: Vec<Vec<f64>>,
    pub dynamics: Vec<f64>,
}

fn point_of<M: ControlAffine<NX, NU>, const NX: usize, const NU: usize>(
    model: &M,
    x: &[f64],
    u: &[f64],
) -> Result<Point, Failure> {
    let x = vector::<NX>(x, "x")?;
    let u = vector::<NU>(u, "u")?;
    let p = needle_core::derivatives::point_derivatives_by_ad(model, &x);
    let rows = |m: &nalgebra::SMatrix<f64, NX, NX>| m.transpose().as_slice().to_vec();
    Ok(Point {
        drift: p.drift.as_slice().to_vec(),
        fields: p.fields.as_slice().to_vec(),
        drift_jacobian: rows(&p.drift_jacobian),
        field_jacobians: p.field_jacobians.iter().map(rows).collect(),
        dynamics: model.dynamics(&x, &u).as_slice().to_vec(),
    })
}

fn point_of_text<const NX: usize, const NU: usize>(
    definition: &needle_runtime::ModelDefinition,
    x: &[f64],
    u: &[f64],
) -> Result<Point, Failure> {
    let model: RuntimeModel<NX, NU> = RuntimeModel::new(definition.clone())?;
    point_of(&model, x, u)
}

/// [`Point`] of `model` at (x, u).
pub fn point(model: &ModelSpec, x: &[f64], u: &[f64]) -> Result<Point, Failure> {
    match model {
        ModelSpec::Bundled(b, _) => match b {
            Bundled::CartPendulum(m) => point_of(m, x, u),
            Bundled::Acrobot(m) => point_of(m, x, u),
            Bundled::Pendubot(m) => point_of(m, x, u),
            Bundled::DiffDrive(m) => point_of(m, x, u),
            Bundled::KinematicCar(m) => point_of(m, x, u),
            Bundled::Quadrotor(m) => point_of(m, x, u),
        },
        ModelSpec::Text(d) => dispatch!(d.state_count(), d.input_count(), point_of_text(d, x, u)),
    }
}

fn lqr_of<M: ControlAffine<NX, NU>, const NX: usize, const NU: usize>(
    model: &M,
    cost: &CostSpec,
    x_goal: &[f64],
    u_goal: &[f64],
    sample_time: Option<f64>,
) -> Result<LqrSpec, Failure> {
    let cost: AnyCost<NX, NU> = typed_cost::<NX, NU>(cost, &model.state_names())?;
    let (x_goal, u_goal) = (
        vector::<NX>(x_goal, "x_goal")?,
        vector::<NU>(u_goal, "u_goal")?,
    );
    let lqr = match sample_time {
        None => Lqr::at_equilibrium(model, &cost, x_goal, u_goal)?,
        Some(h) => Lqr::at_equilibrium_sampled(model, &cost, x_goal, u_goal, h)?,
    };
    debug_assert_eq!(lqr.angles(), &cost.angle_states());
    Ok(LqrSpec::of(&lqr))
}

fn lqr_of_text<const NX: usize, const NU: usize>(
    definition: &needle_runtime::ModelDefinition,
    cost: &CostSpec,
    x_goal: &[f64],
    u_goal: &[f64],
    sample_time: Option<f64>,
) -> Result<LqrSpec, Failure> {
    let model: RuntimeModel<NX, NU> = RuntimeModel::new(definition.clone())?;
    lqr_of(&model, cost, x_goal, u_goal, sample_time)
}

/// The LQR of `model` under `cost` at the equilibrium (x_goal, u_goal), continuous or
/// for a plant sampled every `sample_time` seconds.
pub fn lqr(
    model: &ModelSpec,
    cost: &CostSpec,
    x_goal: &[f64],
    u_goal: &[f64],
    sample_time: Option<f64>,
) -> Result<LqrSpec, Failure> {
    match model {
        ModelSpec::Bundled(b, d) => {
            same_dimensions((d.state_count(), d.input_count()), cost)?;
            match b {
                Bundled::CartPendulum(m) => lqr_of(m, cost, x_goal, u_goal, sample_time),
                Bundled::Acrobot(m) => lqr_of(m, cost, x_goal, u_goal, sample_time),
                Bundled::Pendubot(m) => lqr_of(m, cost, x_goal, u_goal, sample_time),
                Bundled::DiffDrive(m) => lqr_of(m, cost, x_goal, u_goal, sample_time),
                Bundled::KinematicCar(m) => lqr_of(m, cost, x_goal, u_goal, sample_time),
                Bundled::Quadrotor(m) => lqr_of(m, cost, x_goal, u_goal, sample_time),
            }
        }
        ModelSpec::Text(d) => {
            let dims = (d.state_count(), d.input_count());
            same_dimensions(dims, cost)?;
            dispatch!(
                dims.0,
                dims.1,
                lqr_of_text(d, cost, x_goal, u_goal, sample_time)
            )
        }
    }
}

/// Checks an LQR given by its gain: shapes and finiteness.
pub fn check_lqr(spec: &LqrSpec) -> Result<(), Failure> {
    fn checked<const NX: usize, const NU: usize>(spec: &LqrSpec) -> Result<(), Failure> {
        spec.policy::<NX, NU>().map(|_| ())
    }
    dispatch!(spec.nx, spec.nu, checked(spec))
}
