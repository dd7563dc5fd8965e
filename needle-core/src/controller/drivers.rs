//! The drivers around the step: the fixed-horizon mode (`optimize`) and the
//! receding-horizon closed loops (`run`, `run_with_plant`, `run_observed`,
//! `run_measured`), with the receding of the stored control (`advance`).

use super::receding::{RecedingHorizon, run_receding_horizon_until};
use super::{
    ClosedLoop, FailurePolicy, FixedHorizonRun, IterationRecord, NeedleController, Observer,
    StepReport,
};
use crate::control_law::ClosedLoopLaw;
use crate::cost::Cost;
use crate::error::Error;
use crate::integrate::{Record, Simulator};
use crate::policy::DefaultPolicy;
use crate::system::ControlAffine;
use nalgebra::SVector;

impl<S, C, P, const NX: usize, const NU: usize> NeedleController<S, NX, NU, C, P>
where
    S: ControlAffine<NX, NU>,
    C: Cost<NX, NU>,
    P: DefaultPolicy<NX, NU>,
{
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
        let simulator = Simulator {
            model: &self.model,
            cost: &self.cost,
            dt: self.settings.horizon.dt(),
        };
        let final_cost = if self.policy.is_feedback() {
            let law = ClosedLoopLaw {
                policy: &self.policy,
                stored: &self.controls,
                shares: &self.shares,
                bounds: self.settings.options.bounds.as_ref(),
            };
            simulator.simulate(0.0, &law, &mut self.states, record)?
        } else {
            simulator.simulate(0.0, &self.controls[..], &mut self.states, record)?
        };
        self.apply_policy(0.0);
        self.prediction = (self.settings.options.reuse_rollout
            && self.cost.is_time_invariant()
            && (!self.policy.is_feedback() || self.policy.is_time_invariant()))
        .then_some(0);
        Ok(FixedHorizonRun {
            iterations: records,
            controls: self.controls().to_vec(),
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
    pub fn run_with_plant<Plant>(
        &mut self,
        plant: &Plant,
        x0: SVector<f64, NX>,
        duration: f64,
    ) -> Result<ClosedLoop<NX, NU>, Error>
    where
        Plant: ControlAffine<NX, NU>,
    {
        self.run_observed(plant, x0, duration, &mut ())
    }

    /// [`run_with_plant`](Self::run_with_plant), reporting every step to `observer`.
    ///
    /// # Errors
    /// As [`run_with_plant`](Self::run_with_plant).
    pub fn run_observed<Plant>(
        &mut self,
        plant: &Plant,
        x0: SVector<f64, NX>,
        duration: f64,
        observer: &mut impl Observer<NU>,
    ) -> Result<ClosedLoop<NX, NU>, Error>
    where
        Plant: ControlAffine<NX, NU>,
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
    pub fn run_measured<Plant>(
        &mut self,
        plant: &Plant,
        x0: SVector<f64, NX>,
        duration: f64,
        measure: impl FnMut(f64, &SVector<f64, NX>) -> SVector<f64, NX>,
        delay: usize,
        observer: &mut impl Observer<NU>,
    ) -> Result<ClosedLoop<NX, NU>, Error>
    where
        Plant: ControlAffine<NX, NU>,
    {
        // One report per sample, as the loop's own vectors are sized.
        let samples = duration / self.settings.sample_time;
        let capacity = if samples.is_finite() && samples > 0.0 {
            (samples as usize).min(1 << 16)
        } else {
            0
        };
        let mut reports = Vec::with_capacity(capacity);
        let observer = std::cell::RefCell::new(observer);
        let mut run = run_receding_horizon_until(
            self,
            plant,
            x0,
            duration,
            measure,
            delay,
            |t, outcome| match outcome {
                Ok(report) => {
                    observer.borrow_mut().on_step(&report);
                    reports.push(report);
                }
                Err(error) => observer.borrow_mut().on_fallback(t, error),
            },
            |t| observer.borrow_mut().should_stop(t),
        )?;
        run.reports = reports;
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
        if self.policy.is_feedback() {
            // The cells that enter the horizon are the policy's.
            self.shares.rotate_left(cells);
            self.shares[n - cells..].fill(1.0);
            self.applied.rotate_left(cells);
        }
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

impl<S, C, P, const NX: usize, const NU: usize> RecedingHorizon<NX, NU>
    for NeedleController<S, NX, NU, C, P>
where
    S: ControlAffine<NX, NU>,
    C: Cost<NX, NU>,
    P: DefaultPolicy<NX, NU>,
{
    type Report = StepReport<NU>;
    type Cost = C;

    fn cost(&self) -> &C {
        &self.cost
    }

    fn dt(&self) -> f64 {
        self.settings.horizon.dt()
    }

    fn sample_cells(&self) -> usize {
        NeedleController::sample_cells(self)
    }

    fn sample_time(&self) -> f64 {
        self.settings.sample_time
    }

    /// [`actions_per_sample`](crate::NeedleControllerBuilder::actions_per_sample)
    /// steps from `x` (fewer if one is not accepted); the report is the last step's,
    /// with the horizon cost before the first.
    fn plan(&mut self, t: f64, x: &SVector<f64, NX>) -> Result<StepReport<NU>, Error> {
        let mut report = self.step(t, x)?;
        let cost_before = report.cost_before;
        for _ in 1..self.settings.options.actions_per_sample {
            if !report.accepted {
                break;
            }
            report = self.step(t, x)?;
        }
        report.cost_before = cost_before;
        Ok(report)
    }

    fn horizon_cost(report: &StepReport<NU>) -> f64 {
        report.cost_before
    }

    /// Under [`FailurePolicy::KeepDefaultControl`], a step that failed on a non-finite
    /// value (a NaN measurement, a diverging rollout).
    fn falls_back_on(&self, error: &Error) -> bool {
        self.settings.options.failure == FailurePolicy::KeepDefaultControl
            && matches!(
                error,
                Error::Diverged { .. } | Error::NonFinite { .. } | Error::PolicyNotFinite { .. }
            )
    }

    fn planned_controls(&self) -> &[SVector<f64, NU>] {
        self.controls()
    }

    fn recede(&mut self) {
        self.advance();
    }
}
