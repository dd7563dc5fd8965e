//! One control step of Algorithm 1: the nominal rollout (simulated, or reused from the
//! previous step's prediction), the adjoints, the action at every node and the choice
//! of τ, the line search over the duration, and storing the action.

mod application_time;
mod line_search;

use line_search::BestCandidate;

use super::{Acceptance, NeedleController, Order, StepReport};
use crate::control_law::{ClosedLoopLaw, ControlLaw, same_bits};
use crate::cost::Cost;
use crate::error::Error;
use crate::integrate::{AdjointTrajectory, Record, Simulator};
use crate::policy::DefaultPolicy;
use crate::system::ControlAffine;
use nalgebra::SVector;

/// The share of the negligible decrease that the first-order bound must stay below
/// for a step to skip Ω: the rest absorbs the rounding of the MIG that the step with Ω
/// would compute (its terms cancel near a goal).
const ROUNDING_SHARE: f64 = 0.999;

pub(super) fn check_finite<const N: usize>(
    what: &'static str,
    x: &SVector<f64, N>,
) -> Result<(), Error> {
    if x.as_slice().iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(Error::NonFinite { what })
    }
}

impl<S, C, P, const NX: usize, const NU: usize> NeedleController<S, NX, NU, C, P>
where
    S: ControlAffine<NX, NU>,
    C: Cost<NX, NU>,
    P: DefaultPolicy<NX, NU>,
{
    fn saturate(&self, u: SVector<f64, NU>) -> SVector<f64, NU> {
        match &self.settings.options.bounds {
            Some((lo, hi)) => u.sup(lo).inf(hi),
            None => u,
        }
    }

    /// One control step on the horizon that starts at absolute time `t0` in state
    /// `x0`: synthesizes one action and stores it in the default control. Allocates
    /// nothing.
    ///
    /// # Errors
    /// [`Error::NonFinite`] for a non-finite `x0` or `t0`; [`Error::Diverged`] if the
    /// default control's rollout diverges; [`Error::NotConvex`] under
    /// [`NonConvexPolicy::Error`](super::NonConvexPolicy::Error).
    ///
    /// On an x86-64 processor with AVX2 the step runs as code compiled for it (chosen
    /// at run time, with the default feature `avx2`); the numbers are the same bit for
    /// bit, only the time differs (`docs/performance.md`).
    pub fn step(&mut self, t0: f64, x0: &SVector<f64, NX>) -> Result<StepReport<NU>, Error> {
        #[cfg(all(target_arch = "x86_64", feature = "avx2"))]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the processor supports AVX2, as just checked.
            return unsafe { self.step_with_avx2(t0, x0) };
        }
        self.step_portable(t0, x0)
    }

    /// [`step`](Self::step) compiled for AVX2: IEEE arithmetic is the same at every
    /// vector width and nothing is contracted into fused multiply-adds, so the results
    /// equal [`step_portable`](Self::step_portable)'s bit for bit.
    #[cfg(all(target_arch = "x86_64", feature = "avx2"))]
    #[target_feature(enable = "avx2")]
    fn step_with_avx2(&mut self, t0: f64, x0: &SVector<f64, NX>) -> Result<StepReport<NU>, Error> {
        self.step_portable(t0, x0)
    }

    /// [`step`](Self::step) for the baseline instruction set of the target.
    #[inline(always)]
    fn step_portable(&mut self, t0: f64, x0: &SVector<f64, NX>) -> Result<StepReport<NU>, Error> {
        let deadline = self
            .settings
            .options
            .step_budget
            .and_then(|budget| std::time::Instant::now().checked_add(budget));
        check_finite("state", x0)?;
        if !t0.is_finite() {
            return Err(Error::NonFinite { what: "time" });
        }
        if self.policy.observe(t0, x0) {
            // A new law: the last prediction and its J are of the old one.
            self.prediction = None;
            self.last_prediction = None;
        }
        // Whether this step keeps its trajectory for the next one to reuse.
        let predicting = self.settings.options.reuse_rollout
            && self.cost.is_time_invariant()
            && (!self.policy.is_feedback() || self.policy.is_time_invariant());
        self.contractive_bound = self.contractive_bound_at(t0);
        let j0 = self.simulate_nominal(t0, x0, predicting)?;
        if let Some(report) = self.negligible_by_first_order_bound(t0, j0) {
            return Ok(self.finish(t0, predicting, report));
        }
        self.integrate_adjoints(t0)?;
        let (k, action) = self.choose_application_time(t0)?;
        let mut report = self.report_at(t0, j0, k, &action)?;
        let ratio = self.settings.negligible_decrease;
        let negligible = ratio > 0.0 && -report.mig * self.longest_duration() < ratio * j0.abs();
        self.last_step_negligible = negligible;
        if (action.predicted >= 0.0 && report.mig >= 0.0) || negligible {
            return Ok(self.finish(t0, predicting, report));
        }
        let best = self.search_duration(t0, k, &action.u, predicting, deadline, &mut report);
        self.store(best, predicting, &mut report);
        Ok(self.finish(t0, predicting, report))
    }

    /// The end of every step: the prediction kept for the next one (from node 0), the
    /// plant's controls along the new default, and the step's prediction remembered.
    #[inline(always)]
    fn finish(&mut self, t0: f64, predicting: bool, report: StepReport<NU>) -> StepReport<NU> {
        self.prediction = predicting.then_some(0);
        self.apply_policy(t0);
        self.remember_prediction(t0, &report);
        report
    }

    /// Under [`Acceptance::Contractive`]: the previous step's predicted J if that step
    /// was at `t0` or one sample time before it, else +∞.
    fn contractive_bound_at(&self, t0: f64) -> f64 {
        match (self.settings.options.acceptance, self.last_prediction) {
            (Acceptance::Contractive, Some((t, j))) => {
                let elapsed = t0 - t;
                let ts = self.settings.sample_time;
                if (-1e-9 * ts..=ts * (1.0 + 1e-9)).contains(&elapsed) {
                    j
                } else {
                    f64::INFINITY
                }
            }
            _ => f64::INFINITY,
        }
    }

    fn remember_prediction(&mut self, t0: f64, report: &StepReport<NU>) {
        if self.settings.options.acceptance == Acceptance::Contractive {
            self.last_prediction = Some((t0, report.cost_after));
        }
    }

    /// Under a feedback default: what the plant receives, each cell's control along
    /// the stored trajectory of the new default (nothing to do for an open-loop one).
    #[inline(always)]
    pub(super) fn apply_policy(&mut self, t0: f64) {
        if !self.policy.is_feedback() {
            return;
        }
        let dt = self.settings.horizon.dt();
        let law = ClosedLoopLaw {
            policy: &self.policy,
            stored: &self.controls,
            shares: &self.shares,
            bounds: self.settings.options.bounds.as_ref(),
        };
        for (k, applied) in self.applied.iter_mut().enumerate() {
            *applied = law.control(k, t0 + k as f64 * dt, &self.states[k]);
        }
    }

    /// Step 1: x and the running cost under the default control from `x0`, reused from
    /// the previous step's prediction where it is exact; returns J₀.
    #[inline(always)]
    fn simulate_nominal(
        &mut self,
        t0: f64,
        x0: &SVector<f64, NX>,
        predicting: bool,
    ) -> Result<f64, Error> {
        let n = self.settings.horizon.steps();
        match self.prediction.take() {
            Some(shift) if predicting && shift <= n && same_bits(&self.states[shift], x0) => {
                self.rollout_from_prediction(t0, shift)
            }
            _ => {
                self.states[0] = *x0;
                let record = Record {
                    running_start: 0.0,
                    cumulative: Some(&mut self.running_before),
                    increments: predicting.then_some(&mut self.running_increments[..]),
                };
                let simulator = Simulator {
                    model: &self.model,
                    cost: &self.cost,
                    dt: self.settings.horizon.dt(),
                };
                if self.policy.is_feedback() {
                    let law = ClosedLoopLaw {
                        policy: &self.policy,
                        stored: &self.controls,
                        shares: &self.shares,
                        bounds: self.settings.options.bounds.as_ref(),
                    };
                    simulator.simulate(t0, &law, &mut self.states, record)
                } else {
                    simulator.simulate(t0, &self.controls[..], &mut self.states, record)
                }
            }
        }
    }

    /// Step 2: ρ (and for second order Ω) backward along the nominal trajectory.
    #[inline(always)]
    fn integrate_adjoints(&mut self, t0: f64) -> Result<(), Error> {
        self.integrate_adjoints_with(t0, self.settings.options.order == Order::Second)
    }

    /// Under [`skip_omega_when_negligible`](crate::NeedleControllerBuilder::skip_omega_when_negligible),
    /// after a negligible step: ρ alone, and the report of a step that stores nothing
    /// if no action can promise a decrease worth searching at any candidate node;
    /// `None` (ρ to be integrated again, with Ω) otherwise.
    ///
    /// No action in the box has a MIG below the first-order bound of
    /// [`first_order_choice`](Self::first_order_choice), so −MIG·d₀ < ratio·|J₀|, the
    /// test the step applies to its action, holds for the second-order action whatever
    /// Ω is when the bound's decrease times d₀ is below [`ROUNDING_SHARE`] of
    /// ratio·|J₀|. Where
    /// the second-order action could fail (a non-convex model under
    /// [`NonConvexPolicy::Error`](super::NonConvexPolicy::Error), outside a box) the
    /// step is left to find out, and an error in this pass is left to the full one.
    /// After a step whose bound did not show the decrease negligible, the next step
    /// does not try (a run of such steps pays for ρ twice only every other step).
    #[inline(always)]
    fn negligible_by_first_order_bound(&mut self, t0: f64, j0: f64) -> Option<StepReport<NU>> {
        let options = &self.settings.options;
        let ratio = self.settings.negligible_decrease;
        let second_order_cannot_fail = options.non_convex
            == super::NonConvexPolicy::FirstOrderFallback
            || (options.bounds.is_some() && !options.clipped_newton);
        let retry = !std::mem::take(&mut self.last_bound_failed);
        if !(options.order == Order::Second
            && options.skip_omega_when_negligible
            && self.last_step_negligible
            && retry
            && ratio > 0.0
            && second_order_cannot_fail
            && self.control_weight_factor.is_some())
        {
            return None;
        }
        let report = self.integrate_adjoints_with(t0, false).ok().and_then(|()| {
            let (k, action, promise) = self.first_order_choice(t0)?;
            (promise * self.longest_duration() < ROUNDING_SHARE * ratio * j0.abs())
                .then(|| self.report_at(t0, j0, k, &action).ok())?
        });
        self.last_bound_failed = report.is_none();
        report
    }

    /// ρ (and Ω if `with_omega`) backward along the nominal trajectory.
    #[inline(always)]
    fn integrate_adjoints_with(&mut self, t0: f64, with_omega: bool) -> Result<(), Error> {
        let simulator = Simulator {
            model: &self.model,
            cost: &self.cost,
            dt: self.settings.horizon.dt(),
        };
        let trajectory = AdjointTrajectory {
            node_points: &mut self.node_points,
            node_jacobians: &mut self.node_jacobians,
            node_gradients: &mut self.node_gradients,
            rho: &mut self.rho,
            omega: if with_omega {
                Some(&mut self.omega)
            } else {
                None
            },
        };
        if self.policy.is_feedback() {
            let law = ClosedLoopLaw {
                policy: &self.policy,
                stored: &self.controls,
                shares: &self.shares,
                bounds: self.settings.options.bounds.as_ref(),
            };
            simulator.closed_loop_adjoints(
                t0,
                &law,
                &self.states,
                trajectory,
                &mut self.node_laws,
                &mut self.adjoint_workspace,
            )
        } else {
            simulator.adjoints(
                t0,
                &self.controls,
                &self.states,
                trajectory,
                &mut self.adjoint_workspace,
            )
        }
    }

    /// Step 5: the best candidate, if it lowers J, becomes the default control (and its
    /// trajectory the prediction for the next step).
    #[inline(always)]
    fn store(&mut self, best: BestCandidate, predicting: bool, report: &mut StepReport<NU>) {
        let lowers = best.cost < report.cost_before && best.cost <= self.contractive_bound;
        let accepted = best.accepted || lowers;
        if lowers {
            std::mem::swap(&mut self.controls, &mut self.best_candidate);
            if self.policy.is_feedback() {
                std::mem::swap(&mut self.shares, &mut self.best_candidate_shares);
            }
            // The new default control's trajectory: the nominal one up to the
            // candidate's first cell, the candidate's from there (a feedback default's
            // applied controls are read off it).
            let first = best.first;
            if predicting || self.policy.is_feedback() {
                self.states[first..].copy_from_slice(&self.best_candidate_states[first..]);
            }
            if predicting {
                self.running_increments[first..]
                    .copy_from_slice(&self.best_candidate_increments[first..]);
            }
        }
        report.accepted = accepted;
        if accepted {
            report.cost_after = best.cost;
            report.duration = best.duration;
        }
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
        let simulator = Simulator {
            model: &self.model,
            cost: &self.cost,
            dt,
        };
        if self.policy.is_feedback() {
            let law = ClosedLoopLaw {
                policy: &self.policy,
                stored: &self.controls[kept..],
                shares: &self.shares[kept..],
                bounds: self.settings.options.bounds.as_ref(),
            };
            simulator.simulate(
                t0 + kept as f64 * dt,
                &law,
                &mut self.states[kept..],
                record,
            )
        } else {
            simulator.simulate(
                t0 + kept as f64 * dt,
                &self.controls[kept..],
                &mut self.states[kept..],
                record,
            )
        }
    }
}

#[cfg(test)]
mod tests {
    use super::line_search::first_plausible_halving;
    use super::*;
    use crate::controller::LineSearch;
    use crate::test_models::{Pendulum, pendulum_swing_up_cost};
    use nalgebra::Vector2;

    /// The AVX2 build of a step must compute what the portable one computes, bit for
    /// bit: 300 receding-horizon steps of a pendulum swing-up through each, compared by
    /// their reports and stored controls printed exactly.
    #[cfg(all(target_arch = "x86_64", feature = "avx2"))]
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

    /// The node choice with the box-bound skip is the choice of minimizing the model
    /// over the box at every node (the first lowest prediction), bit for bit, over 300
    /// steps of a bounded pendulum swing-up — and the skip did skip nodes.
    #[test]
    fn skipping_bounded_nodes_chooses_what_minimizing_every_node_chooses() {
        let (lo, hi) = (SVector::from([-2.0]), SVector::from([2.0]));
        let mut c = NeedleController::builder(Pendulum, pendulum_swing_up_cost())
            .order(Order::Second)
            .horizon(1.0)
            .bounds(lo, hi)
            .build()
            .unwrap();
        let mut x = Vector2::new(0.0, 0.0);
        let mut skipped = 0;
        for i in 0..300 {
            let t = i as f64 * 0.01;
            c.simulate_nominal(t, &x, false).unwrap();
            c.integrate_adjoints(t).unwrap();
            let (k, action) = c.choose_application_time(t).unwrap();
            let lambda = c.settings.options.lambda;
            let mut every: Option<(usize, SVector<f64, 1>, f64)> = None;
            for node in 0..c.settings.horizon.steps() {
                let insertion = c.insertion_at_node(node, c.control_reference_at(t));
                let model = insertion.quadratic_model(lambda);
                let u = model.minimize_in_box(&lo, &hi);
                let predicted = model.value(&u);
                if let Some((_, _, best)) = every
                    && model.exceeds_in_box(&lo, &hi, best)
                {
                    skipped += 1;
                }
                if every.is_none_or(|(_, _, best)| predicted < best) {
                    every = Some((node, u, predicted));
                }
            }
            let (k_every, u_every, predicted_every) = every.unwrap();
            assert_eq!(
                (k, action.u, action.predicted.to_bits()),
                (k_every, u_every, predicted_every.to_bits()),
                "step {i}"
            );
            c.step(t, &x).unwrap();
            x = crate::derivatives::rk4_step(&Pendulum, &x, &c.controls()[0], 0.01);
            c.advance();
        }
        assert!(skipped > 1000, "{skipped} nodes skipped");
    }

    /// ẋᵢ = xᵢ₊₁ − 0.2·xᵢ (the last: −x₀ − 0.2·x_{N−1}), u on the last and half of it on
    /// the first: linear, so D²f = 0 and Ω has no ρᵀD²f term.
    #[derive(Clone, Debug)]
    struct LinearChain<const N: usize>;

    impl<const N: usize> ControlAffine<N, 1> for LinearChain<N> {
        const STATE_NAMES: [&'static str; N] = ["x"; N];
        const INPUT_NAMES: [&'static str; 1] = ["u"];
        fn drift<S: crate::system::Scalar>(&self, x: &SVector<S, N>) -> SVector<S, N> {
            SVector::from_fn(|i, _| {
                let next = if i + 1 < N { x[i + 1] } else { -x[0] };
                next - x[i] * 0.2
            })
        }
        fn fields<S: crate::system::Scalar>(
            &self,
            _x: &SVector<S, N>,
        ) -> nalgebra::SMatrix<S, N, 1> {
            nalgebra::SMatrix::from_fn(|i, _| {
                S::from(match i {
                    0 => 0.5,
                    i if i + 1 == N => 1.0,
                    _ => 0.0,
                })
            })
        }
    }

    /// For a linear model the first-order estimate of the MIH (eq. 5 with Ω's term from a
    /// forward sensitivity) is the MIH itself up to the two discretizations (Heun and the
    /// trapezoid rule forward, against RK4 for Ω backward): compared with the public
    /// `Rollout`'s MIH (whose Ω the tests of `mode_insertion` check against finite
    /// differences of J), to 2e-4 relative (seen: ≤ 5e-5), at several τ and u — on 2
    /// states (a dense Dₓf₁) and 8 (the listed visit).
    #[test]
    fn the_first_order_mih_estimate_is_the_mih_of_a_linear_model() {
        fn check<const N: usize>() {
            let cost = crate::cost::QuadraticCost::new(
                nalgebra::SMatrix::<f64, N, N>::from_fn(
                    |i, j| if i == j { 1.0 + i as f64 } else { 0.0 },
                ),
                nalgebra::SMatrix::from_element(0.1),
                nalgebra::SMatrix::<f64, N, N>::identity() * 2.0,
                SVector::zeros(),
            )
            .unwrap();
            let mut controller = NeedleController::builder(LinearChain::<N>, cost.clone())
                .order(Order::First)
                .horizon(1.0)
                .reuse_rollout(false)
                .line_search(LineSearch::SensitivityGuidedDuration {
                    initial: 0.1,
                    halvings: 12,
                    armijo: 1e-3,
                    trust: 4.0,
                })
                .build()
                .unwrap();
            let x0 = SVector::<f64, N>::from_fn(|i, _| (1.0 + i as f64 * 0.7).sin());
            controller.simulate_nominal(0.0, &x0, false).unwrap();
            controller.integrate_adjoints(0.0).unwrap();
            let horizon = controller.settings.horizon;
            let nominal =
                crate::horizon::Nominal::from_samples(&horizon, controller.controls.clone())
                    .unwrap();
            let rollout =
                crate::rollout::Rollout::new(&LinearChain::<N>, &cost, &horizon, x0, &nominal)
                    .unwrap();
            for k in [0, 17, 50, 93] {
                for u in [-3.0, 0.4, 2.5] {
                    let u = SVector::from([u]);
                    let estimate = controller.estimated_mih(0.0, k, &u);
                    let exact = rollout.insertion_at(horizon.time(k)).unwrap().mih(&u);
                    let relative = (estimate - exact).abs() / exact.abs().max(1e-9);
                    assert!(
                        relative < 2e-4,
                        "N = {N}, node {k}, u = {u}: estimate {estimate}, MIH {exact}"
                    );
                }
            }
        }
        check::<2>();
        check::<8>();
    }

    /// The same along the closed loop of a linear feedback default μ = −Kx: the
    /// estimate's Dₓf₁ = A − BK and ∇²ℓ₁ = Q + KᵀRK make it the MIH of that linear closed
    /// loop (the `Rollout`'s, from its closed-loop Ω), to 1e-3 relative on a grid of
    /// 2.5 ms (seen: ≤ 5.2e-4; on 10 ms ≤ 8.3e-3, 16× more: the second-order error of
    /// Heun's method and the trapezoid rule). Without h·Dₓμ in Dₓf₁ every case is off by
    /// 2.5e-2 or more, without DₓμᵀRDₓμ in ∇²ℓ₁ by 1.6e-3 or more.
    #[test]
    fn the_first_order_mih_estimate_is_the_mih_of_a_linear_closed_loop() {
        fn check<const N: usize>() {
            let cost = crate::cost::QuadraticCost::new(
                nalgebra::SMatrix::<f64, N, N>::from_fn(
                    |i, j| if i == j { 1.0 + i as f64 } else { 0.0 },
                ),
                nalgebra::SMatrix::from_element(0.1),
                nalgebra::SMatrix::<f64, N, N>::identity() * 2.0,
                SVector::zeros(),
            )
            .unwrap();
            let gain = nalgebra::SMatrix::<f64, 1, N>::from_fn(|_, j| 0.8 + 0.3 * j as f64);
            let policy = crate::policy::Lqr::from_gain(
                gain,
                nalgebra::SMatrix::zeros(),
                SVector::zeros(),
                SVector::zeros(),
                [false; N],
            )
            .unwrap();
            let mut controller = NeedleController::builder(LinearChain::<N>, cost.clone())
                .order(Order::First)
                .horizon(1.0)
                .dt(0.0025)
                .reuse_rollout(false)
                .default_policy(policy.clone())
                .build()
                .unwrap();
            let x0 = SVector::<f64, N>::from_fn(|i, _| (1.0 + i as f64 * 0.7).sin());
            controller.simulate_nominal(0.0, &x0, false).unwrap();
            controller.integrate_adjoints(0.0).unwrap();
            let horizon = controller.settings.horizon;
            let rollout = crate::rollout::Rollout::closed_loop(
                &LinearChain::<N>,
                &cost,
                &horizon,
                x0,
                &policy,
                None,
            )
            .unwrap();
            for k in [0, 68, 200, 372] {
                for u in [-3.0, 0.4, 2.5] {
                    let u = SVector::from([u]);
                    let estimate = controller.estimated_mih(0.0, k, &u);
                    let exact = rollout.insertion_at(horizon.time(k)).unwrap().mih(&u);
                    let relative = (estimate - exact).abs() / exact.abs().max(1e-9);
                    assert!(
                        relative < 1e-3,
                        "N = {N}, node {k}, u = {u}: estimate {estimate}, MIH {exact}"
                    );
                }
            }
        }
        check::<2>();
        check::<8>();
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
