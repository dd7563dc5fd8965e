//! NMPC with `optimization_engine`'s PANOC (Stella, Themelis, Sopasakis & Patrinos,
//! CDC 2017) on needle's model and cost: single shooting over the horizon's controls
//! under the input box, cost and gradient from needle's own
//! [`SingleShooting`](needle::core::baselines::SingleShooting) (RK4 map, discrete
//! adjoint), warm-started from the previous solution shifted by one sample, with a
//! fixed iteration budget per sample. (A dev-dependency of the examples and benchmarks
//! only: needle itself does not depend on optimization_engine.)

use nalgebra::SVector;
use needle::core::baselines::SingleShooting;
use needle::core::{ControlAffine, Cost, Error, Horizon, RecedingHorizon};
use optimization_engine::SolverError;
use optimization_engine::constraints::Rectangle;
use optimization_engine::core::Problem;
use optimization_engine::core::panoc::{PANOCCache, PANOCOptimizer};
use std::cell::RefCell;

/// What one PANOC solve reported.
#[derive(Clone, Copy, Debug)]
pub struct PanocReport {
    /// J of the warm start, before the solve.
    pub cost_before: f64,
    /// J after the solve.
    pub cost_after: f64,
    /// PANOC iterations used.
    pub iterations: usize,
    /// Whether PANOC met its tolerance within the budget.
    pub converged: bool,
    /// Cost evaluations PANOC asked for.
    pub cost_evaluations: usize,
    /// Gradient evaluations PANOC asked for.
    pub gradient_evaluations: usize,
    /// Simulations of the horizon they took (a gradient at the point of the last cost
    /// evaluation reuses its rollout), the warm start's cost included.
    pub rollouts: u64,
}

/// A receding-horizon PANOC controller.
pub struct PanocMpc<M, C, const NX: usize, const NU: usize> {
    shooting: RefCell<SingleShooting<M, NX, NU, C>>,
    cost: C,
    cache: PANOCCache,
    lower: Vec<f64>,
    upper: Vec<f64>,
    /// The decision variables: the horizon's controls, cell-major.
    u: Vec<f64>,
    planned: Vec<SVector<f64, NU>>,
    cells: usize,
    max_iterations: usize,
}

/// PANOC's tolerance on the fixed-point residual: small enough that the iteration
/// budget, not the tolerance, ends every solve of the front.
pub const PANOC_TOLERANCE: f64 = 1e-8;

/// L-BFGS memory of PANOC.
pub const PANOC_LBFGS_MEMORY: usize = 10;

impl<M, C, const NX: usize, const NU: usize> PanocMpc<M, C, NX, NU>
where
    M: ControlAffine<NX, NU>,
    C: Cost<NX, NU> + Clone,
{
    /// PANOC on `horizon` under the box [lo, hi], `max_iterations` per sample, one
    /// sample every `cells` cells of dt, starting from zero controls.
    pub fn new(
        model: M,
        cost: C,
        horizon: Horizon,
        bounds: (SVector<f64, NU>, SVector<f64, NU>),
        cells: usize,
        max_iterations: usize,
    ) -> Result<Self, Error> {
        let shooting = SingleShooting::new(model, cost.clone(), horizon)?;
        let n = horizon.steps();
        let lower = (0..n).flat_map(|_| bounds.0.iter().copied()).collect();
        let upper = (0..n).flat_map(|_| bounds.1.iter().copied()).collect();
        Ok(PanocMpc {
            cache: PANOCCache::new(n * NU, PANOC_TOLERANCE, PANOC_LBFGS_MEMORY),
            shooting: RefCell::new(shooting),
            cost,
            lower,
            upper,
            u: vec![0.0; n * NU],
            planned: vec![SVector::zeros(); n],
            cells,
            max_iterations,
        })
    }

    /// Solves from `x` at `t` with `max_iterations`, from the current decision
    /// variables.
    pub fn solve(
        &mut self,
        t: f64,
        x: &SVector<f64, NX>,
        max_iterations: usize,
    ) -> Result<PanocReport, Error> {
        let rollouts_before = self.shooting.borrow().rollouts();
        let cost_before = self.shooting.borrow_mut().objective(t, x, &self.u)?;
        let shooting = &self.shooting;
        let failed = |_: Error| SolverError::Cost("needle's single-shooting rollout failed");
        let (costs, gradients) = (std::cell::Cell::new(0), std::cell::Cell::new(0));
        let f = |u: &[f64], value: &mut f64| -> Result<(), SolverError> {
            costs.set(costs.get() + 1);
            *value = shooting.borrow_mut().objective(t, x, u).map_err(failed)?;
            Ok(())
        };
        let df = |u: &[f64], gradient: &mut [f64]| -> Result<(), SolverError> {
            gradients.set(gradients.get() + 1);
            shooting
                .borrow_mut()
                .objective_and_gradient(t, x, u, gradient)
                .map_err(failed)?;
            Ok(())
        };
        let constraint = Rectangle::new(Some(&self.lower), Some(&self.upper));
        let problem = Problem::new(&constraint, df, f);
        let status = PANOCOptimizer::new(problem, &mut self.cache)
            .with_max_iter(max_iterations)
            .solve(&mut self.u)
            .map_err(|e| Error::Diverged {
                what: match e {
                    SolverError::NotFiniteComputation(_) => "PANOC: a non-finite value",
                    _ => "PANOC solve",
                },
                time: t,
            })?;
        for (k, u) in self.planned.iter_mut().enumerate() {
            *u = SVector::from_column_slice(&self.u[k * NU..(k + 1) * NU]);
        }
        Ok(PanocReport {
            cost_before,
            cost_after: status.cost_value(),
            iterations: status.iterations(),
            converged: status.has_converged(),
            cost_evaluations: costs.get(),
            gradient_evaluations: gradients.get(),
            rollouts: self.shooting.borrow().rollouts() - rollouts_before,
        })
    }

    /// Sets the decision variables (the next solve's start) to `controls`.
    pub fn start_from(&mut self, controls: &[SVector<f64, NU>]) {
        for (k, u) in controls.iter().enumerate().take(self.planned.len()) {
            self.u[k * NU..(k + 1) * NU].copy_from_slice(u.as_slice());
            self.planned[k] = *u;
        }
    }

    /// The horizon's controls of the last solve.
    pub fn controls(&self) -> &[SVector<f64, NU>] {
        &self.planned
    }
}

impl<M, C, const NX: usize, const NU: usize> RecedingHorizon<NX, NU> for PanocMpc<M, C, NX, NU>
where
    M: ControlAffine<NX, NU>,
    C: Cost<NX, NU> + Clone,
{
    type Report = PanocReport;
    type Cost = C;

    fn cost(&self) -> &C {
        &self.cost
    }

    fn dt(&self) -> f64 {
        self.shooting.borrow().horizon().dt()
    }

    fn sample_cells(&self) -> usize {
        self.cells
    }

    fn plan(&mut self, t: f64, x: &SVector<f64, NX>) -> Result<PanocReport, Error> {
        self.solve(t, x, self.max_iterations)
    }

    fn horizon_cost(report: &PanocReport) -> f64 {
        report.cost_before
    }

    fn planned_controls(&self) -> &[SVector<f64, NU>] {
        &self.planned
    }

    /// Shifts the warm start by one sample, repeating the last control.
    fn recede(&mut self) {
        let n = self.planned.len();
        let cells = self.cells.min(n);
        let last = self.planned[n - 1];
        self.u.rotate_left(cells * NU);
        for k in n - cells..n {
            self.u[k * NU..(k + 1) * NU].copy_from_slice(last.as_slice());
        }
        self.planned.rotate_left(cells);
        self.planned[n - cells..].fill(last);
    }
}
