//! Model predictive path integral control (MPPI: Williams, Drews, Goldfain, Rehg &
//! Theodorou, *Information-theoretic model predictive control: theory and
//! applications to autonomous driving*, IEEE T-RO 2018; the receding-horizon scheme of
//! their ICRA 2017 paper), on the same model, cost and RK4 step as needle.
//!
//! Each sample: K control sequences around the current plan U, vₖ = clamp(U + εₖ)
//! with εₖ ~ N(0, diag σ²) per cell and input (sequence 0 is U itself, unperturbed);
//! each simulated by the RK4 map and charged Sₖ = Σⱼ dt·l(tⱼ, xⱼ, vₖⱼ) + m(x_N) (the
//! rectangle rule of the iLQR baseline, with the control cost of the sampled controls,
//! so no separate γ·uᵀRε term is needed); weights wₖ = exp(−(Sₖ − minₖ S)/λ) with the
//! temperature λ; the plan moves to U + Σₖ wₖ(vₖ − U) / Σₖ wₖ, which stays in the
//! box. Diverging samples get zero weight.
//!
//! Seeded (ChaCha8) and reproducible: the same settings, seed and measured states give
//! the same controls bit for bit. Every buffer is allocated by [`Mppi::new`]; a
//! planning step does not allocate. Samples run on one thread.

use crate::cost::{Cost, QuadraticCost, check_cost_for_model};
use crate::error::Error;
use crate::horizon::Horizon;
use crate::system::ControlAffine;
use nalgebra::SVector;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

/// Settings of [`Mppi`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MppiSettings<const NU: usize> {
    /// K, the control sequences sampled per planning step (≥ 1; the first is the
    /// current plan itself).
    pub samples: usize,
    /// σ of the Gaussian exploration noise of each input, per cell (≥ 0).
    pub exploration: SVector<f64, NU>,
    /// λ, the temperature of the exponential weights, in units of the cost (> 0):
    /// small λ follows the best sample, large λ averages them all.
    pub temperature: f64,
    /// The seed of the noise stream.
    pub seed: u64,
    /// The sample time of the receding horizon (s): a positive whole multiple of dt
    /// within the horizon.
    pub sample_time: f64,
}

impl<const NU: usize> Default for MppiSettings<NU> {
    /// K = 256, σ = 1 per input, λ = 1, seed 0, sample time 0.01 s.
    fn default() -> Self {
        MppiSettings {
            samples: 256,
            exploration: SVector::from_element(1.0),
            temperature: 1.0,
            seed: 0,
            sample_time: 0.01,
        }
    }
}

/// What one MPPI planning step did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MppiReport {
    /// S of the plan before the step (sample 0).
    pub cost_before: f64,
    /// The lowest S among the samples.
    pub best_sample_cost: f64,
    /// The effective sample size (Σw)² / Σw² of the weights, in [1, K].
    pub effective_samples: f64,
}

/// Sampling-based MPC (MPPI) on a [`ControlAffine`] model with any [`Cost`].
///
/// # Example
/// ```
/// use needle_core::baselines::{Mppi, MppiSettings};
/// use needle_core::{ControlAffine, Horizon, QuadraticCost, RecedingHorizon, Scalar};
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
/// let bounds = Some((SVector::from([-2.0]), SVector::from([2.0])));
/// let settings = MppiSettings { samples: 64, temperature: 0.01, ..MppiSettings::default() };
/// let mut mppi = Mppi::new(Integrator, cost, Horizon::new(1.0, 0.01)?, bounds, settings)?;
/// let x = SVector::from([1.0]);
/// let first = mppi.plan(0.0, &x)?;
/// assert!(first.best_sample_cost <= first.cost_before);
/// let mut last = first;
/// for _ in 0..30 {
///     last = mppi.plan(0.0, &x)?;
/// }
/// // The plan improves, and it pushes x towards the origin.
/// assert!(last.cost_before < 0.9 * first.cost_before);
/// let mean: f64 = mppi.planned_controls()[..20].iter().map(|u| u[0]).sum::<f64>() / 20.0;
/// assert!(mean < 0.0);
/// # Ok::<(), needle_core::Error>(())
/// ```
#[derive(Clone, Debug)]
pub struct Mppi<S, const NX: usize, const NU: usize, C = QuadraticCost<NX, NU>> {
    model: S,
    cost: C,
    horizon: Horizon,
    bounds: Option<(SVector<f64, NU>, SVector<f64, NU>)>,
    settings: MppiSettings<NU>,
    cells: usize,
    rng: ChaCha8Rng,
    controls: Vec<SVector<f64, NU>>,
    /// vₖ − U of every sample and cell, sample-major.
    perturbations: Vec<SVector<f64, NU>>,
    sample_costs: Vec<f64>,
    states: Vec<SVector<f64, NX>>,
}

impl<S, C, const NX: usize, const NU: usize> Mppi<S, NX, NU, C>
where
    S: ControlAffine<NX, NU>,
    C: Cost<NX, NU>,
{
    /// A sampler on `horizon` with optional input bounds, starting from zero controls.
    ///
    /// # Errors
    /// [`Error::InvalidBounds`] for min > max or NaN bounds; [`Error::InvalidArgument`]
    /// for settings out of range (no samples, a negative or non-finite σ, a
    /// non-positive temperature, a sample time that is not a whole multiple of dt
    /// within the horizon); the cost's errors as [`Ilqr::new`](super::Ilqr::new).
    pub fn new(
        model: S,
        cost: C,
        horizon: Horizon,
        bounds: Option<(SVector<f64, NU>, SVector<f64, NU>)>,
        settings: MppiSettings<NU>,
    ) -> Result<Self, Error> {
        crate::system::validate_input_bounds(bounds.as_ref())?;
        check_cost_for_model::<S, C, NX, NU>(&model, &cost)?;
        let cells = settings.sample_time / horizon.dt();
        let whole = cells.is_finite()
            && cells >= 1.0 - 1e-9
            && (cells - cells.round()).abs() <= 1e-9 * cells
            && cells.round() as usize <= horizon.steps();
        if settings.samples == 0
            || settings
                .exploration
                .iter()
                .any(|s| !(s.is_finite() && *s >= 0.0))
            || !(settings.temperature.is_finite() && settings.temperature > 0.0)
            || !whole
        {
            return Err(Error::InvalidArgument {
                what: "MPPI settings",
                reason: format!(
                    "{settings:?}: K ≥ 1, σ finite and ≥ 0, λ finite and > 0, and the sample \
                     time a whole multiple of dt {} within the horizon",
                    horizon.dt()
                ),
            });
        }
        let n = horizon.steps();
        Ok(Mppi {
            model,
            cost,
            horizon,
            bounds,
            cells: cells.round() as usize,
            rng: ChaCha8Rng::seed_from_u64(settings.seed),
            controls: vec![SVector::zeros(); n],
            perturbations: vec![SVector::zeros(); n * settings.samples],
            sample_costs: vec![0.0; settings.samples],
            states: vec![SVector::zeros(); n + 1],
            settings,
        })
    }

    /// The settings.
    pub fn settings(&self) -> &MppiSettings<NU> {
        &self.settings
    }

    /// Restarts the noise stream from `seed` and the plan from zero controls.
    pub fn reset(&mut self, seed: u64) {
        self.rng = ChaCha8Rng::seed_from_u64(seed);
        self.controls.fill(SVector::zeros());
    }

    fn clamp(&self, u: SVector<f64, NU>) -> SVector<f64, NU> {
        match &self.bounds {
            Some((lo, hi)) => u.sup(lo).inf(hi),
            None => u,
        }
    }

    /// S of sample `k` (its perturbations already drawn), or +∞ if it diverges.
    fn sample_cost(&mut self, t0: f64, x: &SVector<f64, NX>, k: usize) -> f64 {
        let n = self.controls.len();
        self.states[0] = *x;
        let (controls, perturbations) = (&self.controls, &self.perturbations);
        let s = super::shooting::rectangle_rule_objective(
            &self.model,
            &self.cost,
            self.horizon.dt(),
            t0,
            n,
            |j| controls[j] + perturbations[k * n + j],
            &mut self.states,
            "MPPI sample",
        )
        .unwrap_or(f64::INFINITY);
        if s.is_finite() { s } else { f64::INFINITY }
    }
}

impl<S, C, const NX: usize, const NU: usize> crate::controller::RecedingHorizon<NX, NU>
    for Mppi<S, NX, NU, C>
where
    S: ControlAffine<NX, NU>,
    C: Cost<NX, NU>,
{
    type Report = MppiReport;
    type Cost = C;

    fn cost(&self) -> &C {
        &self.cost
    }

    fn dt(&self) -> f64 {
        self.horizon.dt()
    }

    fn sample_cells(&self) -> usize {
        self.cells
    }

    fn sample_time(&self) -> f64 {
        self.settings.sample_time
    }

    /// One MPPI update of the plan from `x` at absolute time `t`.
    ///
    /// # Errors
    /// [`Error::NonFinite`] for a non-finite `x`; [`Error::Diverged`] if every sample
    /// diverges.
    fn plan(&mut self, t: f64, x: &SVector<f64, NX>) -> Result<MppiReport, Error> {
        if x.iter().any(|v| !v.is_finite()) {
            return Err(Error::NonFinite { what: "MPPI state" });
        }
        let n = self.controls.len();
        let k_total = self.settings.samples;
        for k in 0..k_total {
            for j in 0..n {
                let perturbation = if k == 0 {
                    SVector::zeros()
                } else {
                    let sigma = self.settings.exploration;
                    let noise = SVector::<f64, NU>::from_fn(|i, _| {
                        let z: f64 = StandardNormal.sample(&mut self.rng);
                        sigma[i] * z
                    });
                    self.clamp(self.controls[j] + noise) - self.controls[j]
                };
                self.perturbations[k * n + j] = perturbation;
            }
            self.sample_costs[k] = self.sample_cost(t, x, k);
        }
        let best = self
            .sample_costs
            .iter()
            .copied()
            .fold(f64::INFINITY, f64::min);
        if !best.is_finite() {
            return Err(Error::Diverged {
                what: "every MPPI sample",
                time: t,
            });
        }
        let cost_before = self.sample_costs[0];
        let lambda = self.settings.temperature;
        let (mut sum, mut sum_squares) = (0.0, 0.0);
        for s in &mut self.sample_costs {
            *s = (-(*s - best) / lambda).exp();
            sum += *s;
            sum_squares += *s * *s;
        }
        for j in 0..n {
            let mut step = SVector::<f64, NU>::zeros();
            for k in 0..k_total {
                step += self.perturbations[k * n + j] * (self.sample_costs[k] / sum);
            }
            self.controls[j] = self.clamp(self.controls[j] + step);
        }
        Ok(MppiReport {
            cost_before,
            best_sample_cost: best,
            effective_samples: sum * sum / sum_squares,
        })
    }

    fn horizon_cost(report: &MppiReport) -> f64 {
        report.cost_before
    }

    fn planned_controls(&self) -> &[SVector<f64, NU>] {
        &self.controls
    }

    /// Drops the first sample's cells of the plan and repeats the last control.
    fn recede(&mut self) {
        let n = self.controls.len();
        let cells = self.cells.min(n);
        let last = self.controls[n - 1];
        self.controls.rotate_left(cells);
        self.controls[n - cells..].fill(last);
    }
}
