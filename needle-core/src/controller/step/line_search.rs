//! Step 4 of Algorithm 1: the line search over the duration (or magnitude) of the
//! chosen action, with the models that guide it.

use super::super::{LineSearch, NeedleController, Order, StepReport, Window};
use crate::control_law::ClosedLoopLaw;
use crate::cost::Cost;
use crate::integrate::Simulator;
use crate::mode_insertion::InsertionTerms;
use crate::point::PointJacobians;
use crate::policy::DefaultPolicy;
use crate::system::ControlAffine;
use nalgebra::SVector;

/// The best line-search candidate: its J, stored duration and first cell, and whether
/// it passed the acceptance test (rather than only lowering J).
pub(super) struct BestCandidate {
    pub(super) cost: f64,
    pub(super) duration: f64,
    pub(super) first: usize,
    pub(super) accepted: bool,
}

/// How many leading durations initial·½ʲ of a [`LineSearch::ModelGuidedDuration`] to
/// skip: those longer than `trust` times the longest duration whose second-order
/// prediction J₀ + d·MIG + ½d²·MIH passes the Armijo test, at most `halvings`.
pub(super) fn first_plausible_halving(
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

impl<S, C, P, const NX: usize, const NU: usize> NeedleController<S, NX, NU, C, P>
where
    S: ControlAffine<NX, NU>,
    C: Cost<NX, NU>,
    P: DefaultPolicy<NX, NU>,
{
    /// Blends `u` into `controls` over [a, b] (relative times) into `out`, scaling the
    /// change by `gamma`: a cell covered by a fraction φ of its length gets
    /// v + φ·γ·(u − v).
    pub(super) fn blend(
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

    /// The policy's shares after blending an action over [a, b] with scale `gamma`: a
    /// cell covered by a fraction φ keeps (1 − φ·γ) of its share.
    pub(super) fn blend_shares(
        dt: f64,
        shares: &[f64],
        out: &mut [f64],
        a: f64,
        b: f64,
        gamma: f64,
    ) {
        out.copy_from_slice(shares);
        let first = ((a / dt).floor().max(0.0)) as usize;
        let last = ((b / dt).ceil() as usize).min(shares.len());
        for k in first..last {
            let (c0, c1) = (k as f64 * dt, (k + 1) as f64 * dt);
            let overlap = (b.min(c1) - a.max(c0)).max(0.0) / dt;
            if overlap > 0.0 {
                out[k] = shares[k] * (1.0 - overlap.min(1.0) * gamma);
            }
        }
    }

    /// The longest duration the line search tries: its initial one (λ₀ for
    /// [`LineSearch::Magnitude`], whose candidates all last λ₀).
    pub(super) fn longest_duration(&self) -> f64 {
        match self.settings.options.line_search {
            LineSearch::Duration { initial, .. }
            | LineSearch::ModelGuidedDuration { initial, .. }
            | LineSearch::SensitivityGuidedDuration { initial, .. } => initial,
            LineSearch::Magnitude { .. } => self.settings.options.lambda,
        }
    }

    /// The MIH that guides the line search (J₀ + d·MIG + ½d²·MIH): second order's own;
    /// under [`LineSearch::SensitivityGuidedDuration`] first order's estimate (its
    /// Ω term by a forward sensitivity); otherwise 0, which guides nothing.
    pub(super) fn duration_curvature(
        &self,
        t0: f64,
        k: usize,
        u: &SVector<f64, NU>,
        report: &StepReport<NU>,
    ) -> f64 {
        match (
            self.settings.options.order,
            self.settings.options.line_search,
        ) {
            (Order::Second, _) => report.mih,
            (Order::First, LineSearch::SensitivityGuidedDuration { .. }) => {
                let estimate = self.estimated_mih(t0, k, u);
                if estimate.is_finite() { estimate } else { 0.0 }
            }
            (Order::First, _) => 0.0,
        }
    }

    /// First order's estimate of MIH(u) at node `k`: eq. (5) with (f₂ − f₁)ᵀΩ(f₂ − f₁)
    /// replaced by its forward-sensitivity (Gauss–Newton) value.
    pub(super) fn estimated_mih(&self, t0: f64, k: usize, u: &SVector<f64, NU>) -> f64 {
        let horizon = &self.settings.horizon;
        let tau = horizon.time(k);
        let no_omega = nalgebra::SMatrix::<f64, NX, NX>::zeros();
        let insertion = InsertionTerms {
            omega: &no_omega,
            ..self.insertion_at_node(k, self.control_reference_at(t0 + tau))
        };
        let point = self.node_view(k);
        let feedback = self.policy.is_feedback();
        let default = if feedback {
            &self.node_laws[k].control
        } else {
            &self.controls[k]
        };
        let delta = point.dynamics(u) - point.dynamics(default);
        let along = Simulator {
            model: &self.model,
            cost: &self.cost,
            dt: horizon.dt(),
        }
        .gauss_newton_omega(
            t0,
            k,
            &delta,
            &self.controls,
            &self.states,
            &self.node_jacobians,
            &self.adjoint_workspace.layout,
            feedback.then_some((&self.node_laws[..], &self.node_points[..])),
        );
        insertion.mih(u) + along
    }

    /// Step 4: the line search over the duration (or magnitude) of `u` stored around
    /// node `k`, each candidate simulated from its window on; the best candidate stays
    /// in `best_candidate` (and its trajectory in `best_candidate_states`).
    #[inline(always)]
    pub(super) fn search_duration(
        &mut self,
        t0: f64,
        k: usize,
        u: &SVector<f64, NU>,
        predicting: bool,
        deadline: Option<std::time::Instant>,
        report: &mut StepReport<NU>,
    ) -> BestCandidate {
        let horizon = self.settings.horizon;
        let (dt, n) = (horizon.dt(), horizon.steps());
        let (tau, length) = (horizon.time(k), horizon.length());
        let (j0, mig) = (report.cost_before, report.mig);
        let curvature = self.duration_curvature(t0, k, u, report);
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
            }
            | LineSearch::SensitivityGuidedDuration {
                initial,
                halvings,
                armijo,
                ..
            } => (initial, false, armijo, halvings),
            LineSearch::Magnitude { halvings, armijo } => {
                (self.settings.options.lambda, true, armijo, halvings)
            }
        };
        let mut best = BestCandidate {
            cost: j0,
            duration: 0.0,
            first: 0,
            accepted: false,
        };
        // Candidates the model J₀ + d·MIG + ½d²·MIH (first order: its estimated MIH)
        // rules out by more than `trust` are skipped.
        let skipped = match self.settings.options.line_search {
            LineSearch::ModelGuidedDuration { trust, .. }
            | LineSearch::SensitivityGuidedDuration { trust, .. } => {
                first_plausible_halving(durations, halvings, armijo, mig, curvature, trust)
            }
            _ => 0,
        };
        let mut scale = 0.5f64.powi(skipped as i32);
        for _ in skipped..=halvings {
            if report.line_search_trials > 0
                && deadline.is_some_and(|d| std::time::Instant::now() >= d)
            {
                report.budget_exhausted = true;
                break;
            }
            report.line_search_trials += 1;
            let (d, gamma) = if gammas {
                (durations, scale)
            } else {
                (durations * scale, 1.0)
            };
            let (a, b) = window(d);
            Self::blend(dt, &self.controls, &mut self.candidate, a, b, u, gamma);
            if self.policy.is_feedback() {
                Self::blend_shares(dt, &self.shares, &mut self.candidate_shares, a, b, gamma);
            }
            // Cells before the window are the default control's: start from its state
            // and running cost there.
            let first = ((a / dt).floor().max(0.0) as usize).min(n - 1);
            self.candidate_states[first] = self.states[first];
            let sufficient_change = armijo * (b - a) * gamma * mig.min(0.0);
            // A candidate matters if it is the best so far or is accepted at once; both
            // tests fail for every larger J, so the simulation may stop early.
            let best_j = best.cost;
            let bound = self.contractive_bound;
            let passes = |j: f64| j < j0 && j - j0 <= sufficient_change && j <= bound;
            let wanted = |j: f64| j < best_j || passes(j);
            let simulator = Simulator {
                model: &self.model,
                cost: &self.cost,
                dt,
            };
            let increments = predicting.then_some(&mut self.candidate_increments[first..]);
            let trial = if self.policy.is_feedback() {
                let law = ClosedLoopLaw {
                    policy: &self.policy,
                    stored: &self.candidate[first..],
                    shares: &self.candidate_shares[first..],
                    bounds: self.settings.options.bounds.as_ref(),
                };
                simulator.simulate_candidate(
                    t0 + first as f64 * dt,
                    &law,
                    &mut self.candidate_states[first..],
                    self.running_before[first],
                    increments,
                    wanted,
                )
            } else {
                simulator.simulate_candidate(
                    t0 + first as f64 * dt,
                    &self.candidate[first..],
                    &mut self.candidate_states[first..],
                    self.running_before[first],
                    increments,
                    wanted,
                )
            };
            if let Ok(Some(j)) = trial {
                if j < best.cost {
                    best.cost = j;
                    best.duration = b - a;
                    best.first = first;
                    std::mem::swap(&mut self.best_candidate, &mut self.candidate);
                    if self.policy.is_feedback() {
                        std::mem::swap(&mut self.best_candidate_shares, &mut self.candidate_shares);
                    }
                    std::mem::swap(&mut self.best_candidate_states, &mut self.candidate_states);
                    std::mem::swap(
                        &mut self.best_candidate_increments,
                        &mut self.candidate_increments,
                    );
                }
                if passes(j) {
                    best.accepted = true;
                    break;
                }
            }
            scale *= 0.5;
        }
        best
    }
}
