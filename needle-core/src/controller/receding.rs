//! One closed loop for every receding-horizon controller: needle's, the iLQR-MPC and
//! MPPI baselines, or a user's own (an NMPC solver, a learned policy).
//!
//! Each sample: the controller sees the (possibly noisy) measured state and plans the
//! controls of its horizon; the first sample's cells go to the plant (after the
//! actuator delay); the plant advances one sample; the controller recedes by one
//! sample. The closed-loop cost is the RK4-quadrature functional of the plant's
//! trajectory under the controller's cost, so every controller is charged the same way.

use super::{ClosedLoop, MAX_SAMPLES, step::check_finite};
use crate::cost::Cost;
use crate::error::Error;
use crate::integrate::{self, Simulator};
use crate::system::ControlAffine;
use nalgebra::SVector;

/// A controller that plans over a receding horizon: what
/// [`run_receding_horizon`] needs to close the loop around it.
///
/// Implemented by [`NeedleController`](crate::NeedleController),
/// [`Ilqr`](crate::baselines::Ilqr) (with
/// [`IlqrSettings::mpc_iterations`](crate::baselines::IlqrSettings::mpc_iterations)
/// iterations per sample) and [`Mppi`](crate::baselines::Mppi).
pub trait RecedingHorizon<const NX: usize, const NU: usize> {
    /// What one planning step reports.
    type Report;
    /// The cost the controller pursues; the closed loop is charged by it.
    type Cost: Cost<NX, NU>;

    /// The cost.
    fn cost(&self) -> &Self::Cost;
    /// The step of the control grid (s).
    fn dt(&self) -> f64;
    /// How many control cells one sample time spans (≥ 1).
    fn sample_cells(&self) -> usize;
    /// The sample time (s): by default [`sample_cells`](Self::sample_cells) × dt.
    fn sample_time(&self) -> f64 {
        self.sample_cells() as f64 * self.dt()
    }
    /// Plans from the measured state `x` at absolute time `t`.
    ///
    /// # Errors
    /// The controller's own; see [`falls_back_on`](Self::falls_back_on).
    fn plan(&mut self, t: f64, x: &SVector<f64, NX>) -> Result<Self::Report, Error>;
    /// The horizon cost a report states (before the planning step improved it), for
    /// [`ClosedLoop::horizon_costs`].
    fn horizon_cost(report: &Self::Report) -> f64;
    /// Whether a failed [`plan`](Self::plan) is survivable: the plant then receives the
    /// controls planned before, and the failure is listed in
    /// [`ClosedLoop::fallbacks`]. No error is, unless the controller says so.
    fn falls_back_on(&self, error: &Error) -> bool {
        let _ = error;
        false
    }
    /// The controls over the horizon, one per cell, the first sample's first.
    fn planned_controls(&self) -> &[SVector<f64, NU>];
    /// Moves the plan on by one sample time.
    fn recede(&mut self);
}

/// The receding-horizon loop of `controller` against `plant` from `x0` for `duration`:
/// each step sees `measure(t, x)` instead of the plant's state x, and the plant
/// receives the control `delay` samples late (zero for the first `delay` samples).
/// `on_plan(t, outcome)` sees every successful plan's report as `Ok` and every
/// survivable failure (see [`RecedingHorizon::falls_back_on`]) as `Err`.
///
/// # Errors
/// [`Error::InvalidArgument`] for a duration that is not a positive whole number of
/// sample times; [`Error::NonFinite`] for a non-finite `x0`; [`Error::Diverged`] for
/// a non-finite planned control or plant state (with the time); any error of
/// [`RecedingHorizon::plan`] it does not fall back on.
#[allow(clippy::too_many_arguments)]
pub fn run_receding_horizon<R, P, const NX: usize, const NU: usize>(
    controller: &mut R,
    plant: &P,
    x0: SVector<f64, NX>,
    duration: f64,
    measure: impl FnMut(f64, &SVector<f64, NX>) -> SVector<f64, NX>,
    delay: usize,
    on_plan: impl FnMut(f64, Result<R::Report, &Error>),
) -> Result<ClosedLoop<NX, NU>, Error>
where
    R: RecedingHorizon<NX, NU> + ?Sized,
    P: ControlAffine<NX, NU>,
{
    run_receding_horizon_until(
        controller,
        plant,
        x0,
        duration,
        measure,
        delay,
        on_plan,
        |_| false,
    )
}

/// [`run_receding_horizon`] that asks `stop(t)` before each sample whether to stop
/// there (a user's interrupt, a deadline).
///
/// # Errors
/// As [`run_receding_horizon`]; [`Error::Interrupted`] with the time if `stop` said so.
#[allow(clippy::too_many_arguments)]
pub fn run_receding_horizon_until<R, P, const NX: usize, const NU: usize>(
    controller: &mut R,
    plant: &P,
    x0: SVector<f64, NX>,
    duration: f64,
    mut measure: impl FnMut(f64, &SVector<f64, NX>) -> SVector<f64, NX>,
    delay: usize,
    mut on_plan: impl FnMut(f64, Result<R::Report, &Error>),
    mut stop: impl FnMut(f64) -> bool,
) -> Result<ClosedLoop<NX, NU>, Error>
where
    R: RecedingHorizon<NX, NU> + ?Sized,
    P: ControlAffine<NX, NU>,
{
    check_finite("initial state", &x0)?;
    let dt = controller.dt();
    let cells = controller.sample_cells();
    let ts = controller.sample_time();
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
    let capacity = samples.min(1 << 16);
    let mut run = ClosedLoop {
        times: Vec::with_capacity(capacity + 1),
        states: Vec::with_capacity(capacity + 1),
        controls: Vec::with_capacity(capacity),
        horizon_costs: Vec::with_capacity(capacity),
        total_cost: 0.0,
        reports: Vec::new(),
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
        if stop(t) {
            return Err(Error::Interrupted { time: t });
        }
        let measured = measure(t, &x);
        match controller.plan(t, &measured) {
            Ok(report) => {
                run.horizon_costs.push(R::horizon_cost(&report));
                on_plan(t, Ok(report));
            }
            Err(error) if controller.falls_back_on(&error) => {
                on_plan(t, Err(&error));
                run.fallbacks.push((t, error));
            }
            Err(error) => return Err(error),
        }
        let planned = &controller.planned_controls()[..cells];
        if planned.iter().any(|u| u.iter().any(|v| !v.is_finite())) {
            return Err(Error::Diverged {
                what: "control",
                time: t,
            });
        }
        pipeline.rotate_left(cells);
        let end = pipeline.len();
        pipeline[end - cells..].copy_from_slice(planned);
        let applied = &pipeline[..cells];
        run.controls.push(applied[0]);
        plant_states[0] = x;
        running +=
            integrate::advance_plant(plant, controller.cost(), t, dt, applied, &mut plant_states)?;
        x = plant_states[cells];
        controller.recede();
        run.times.push((i + 1) as f64 * ts);
        run.states.push(x);
    }
    run.total_cost = Simulator {
        model: plant,
        cost: controller.cost(),
        dt,
    }
    .plus_terminal(samples as f64 * ts, running, &x, "closed-loop cost")?;
    Ok(run)
}
