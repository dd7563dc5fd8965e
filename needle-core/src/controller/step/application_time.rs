//! Step 3 of Algorithm 1: the order's action at every candidate node, and the node τ
//! whose quadratic model predicts the largest decrease.

use super::super::{
    ActionKind, ApplicationTime, NeedleController, NonConvexPolicy, Order, StepReport,
};
use crate::cost::Cost;
use crate::error::Error;
use crate::layout::StructuredPoint;
use crate::mode_insertion::InsertionTerms;
use crate::policy::DefaultPolicy;
use crate::system::ControlAffine;
use nalgebra::SVector;

/// The action the order's model gives at one node: u, its kind, the change in cost the
/// model predicts for it, and the model's gradient at the default control (whose norm
/// the step reports).
pub(super) struct NodeAction<const NU: usize> {
    pub(super) u: SVector<f64, NU>,
    pub(super) kind: ActionKind,
    pub(super) predicted: f64,
    pub(super) gradient: SVector<f64, NU>,
}

/// The control reference u_ref at one application time and its rate u̇_ref.
#[derive(Clone, Copy)]
pub(super) struct ControlReference<const NU: usize> {
    pub(super) value: SVector<f64, NU>,
    pub(super) rate: SVector<f64, NU>,
}

impl<S, C, P, const NX: usize, const NU: usize> NeedleController<S, NX, NU, C, P>
where
    S: ControlAffine<NX, NU>,
    C: Cost<NX, NU>,
    P: DefaultPolicy<NX, NU>,
{
    /// The action at one node (application time `tau`), or `None` where a second-order
    /// model minimized over the input box cannot predict less than `incumbent` (the
    /// best prediction at an earlier node): its lower bound over the box is above it, so
    /// the minimization is skipped.
    #[inline(always)]
    pub(super) fn action_at(
        &self,
        insertion: &InsertionTerms<'_, StructuredPoint<'_, S, NX, NU>, NX, NU>,
        tau: f64,
        incumbent: f64,
    ) -> Result<Option<NodeAction<NU>>, Error> {
        let lambda = self.settings.options.lambda;
        match self.settings.options.order {
            Order::First => Ok(Some(self.first_order_action_at(insertion).0)),
            Order::Second => {
                let model = insertion.quadratic_model(lambda);
                // A feedback default's MIH(v) ≠ 0: the model's value at δ = 0.
                let offset = if self.policy.is_feedback() {
                    0.5 * lambda * lambda * insertion.mih_at_default()
                } else {
                    0.0
                };
                let boxed = match (
                    &self.settings.options.bounds,
                    self.settings.options.clipped_newton,
                ) {
                    (Some((lo, hi)), false) => {
                        let level = if self.policy.is_feedback() {
                            incumbent - offset
                        } else {
                            incumbent
                        };
                        if model.exceeds_in_box(lo, hi, level) {
                            return Ok(None);
                        }
                        Some(model.minimize_in_box(lo, hi))
                    }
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
                let value = model.value(&u);
                Ok(Some(NodeAction {
                    u,
                    kind,
                    predicted: if self.policy.is_feedback() {
                        value + offset
                    } else {
                        value
                    },
                    gradient: model.gradient,
                }))
            }
        }
    }

    /// Eq. (10) saturated at one node, and ∇ᵤMIG at u = v (σ = hᵀρ + R(v − u_ref)).
    #[inline(always)]
    fn first_order_action_at(
        &self,
        insertion: &InsertionTerms<'_, StructuredPoint<'_, S, NX, NU>, NX, NU>,
    ) -> (NodeAction<NU>, SVector<f64, NU>) {
        let (action, gradient) = insertion.first_order_action_and_gradient();
        let u = self.saturate(action);
        let node_action = NodeAction {
            u,
            kind: ActionKind::FirstOrder,
            predicted: insertion.mig(&u),
            gradient: gradient * self.settings.options.lambda,
        };
        (node_action, gradient)
    }

    /// The nodes τ may be chosen at.
    fn candidate_nodes(&self) -> std::ops::Range<usize> {
        let horizon = &self.settings.horizon;
        match self.settings.options.application_time {
            ApplicationTime::MinimizeModel => 0..horizon.steps(),
            ApplicationTime::Fixed(tau) => {
                let k = horizon.step_at(tau);
                k..k + 1
            }
        }
    }

    /// From ρ alone: the first-order action at the candidate node where it predicts
    /// the largest decrease, and the largest decrease any action could promise to first
    /// order at any candidate node, since MIG(u) = σᵀ(u − v) + ½(u − v)ᵀR(u − v) with
    /// σ = hᵀρ + R(v − u_ref): the smaller of ½σᵀR⁻¹σ (the unconstrained minimum's
    /// decrease) and, with an input box, the box's bound with its rounding
    /// ([`QuadraticModel::lower_bound_in_box`](crate::QuadraticModel::lower_bound_in_box)). `None` without R's factor or where a value is not finite.
    pub(super) fn first_order_choice(&self, t0: f64) -> Option<(usize, NodeAction<NU>, f64)> {
        let factor = self.control_weight_factor.as_ref()?;
        let horizon = &self.settings.horizon;
        let constant = self
            .cost
            .is_time_invariant()
            .then(|| self.control_reference_at(t0));
        let mut best: Option<(usize, NodeAction<NU>)> = None;
        let mut largest_promise = 0.0f64;
        for k in self.candidate_nodes() {
            let reference =
                constant.unwrap_or_else(|| self.control_reference_at(t0 + horizon.time(k)));
            let insertion = self.insertion_at_node(k, reference);
            let (action, sigma) = self.first_order_action_at(&insertion);
            // Each bound holds; the box's is the tighter where the box binds (a
            // saturated default), the unconstrained one near a goal (its rounding
            // margin is not scaled to the box).
            let unconstrained = 0.5 * sigma.dot(&factor.solve(&sigma));
            let promise = match &self.settings.options.bounds {
                Some((lo, hi)) => unconstrained.min(
                    -crate::mode_insertion::QuadraticModel {
                        v: *insertion.v,
                        gradient: sigma,
                        hessian: self.control_weight,
                    }
                    .lower_bound_in_box(lo, hi),
                ),
                None => unconstrained,
            };
            if !(promise.is_finite() && action.predicted.is_finite()) {
                return None;
            }
            largest_promise = largest_promise.max(promise);
            if best
                .as_ref()
                .is_none_or(|(_, b)| action.predicted < b.predicted)
            {
                best = Some((k, action));
            }
        }
        best.map(|(k, action)| (k, action, largest_promise))
    }

    /// Step 3: the order's action at every candidate node and the node where its model
    /// predicts the largest decrease (the first such node). A node whose box-constrained
    /// model is bounded below by an earlier node's prediction is not minimized: it could
    /// neither win nor tie, so the choice is the one every node's minimization makes.
    #[inline(always)]
    pub(super) fn choose_application_time(
        &self,
        t0: f64,
    ) -> Result<(usize, NodeAction<NU>), Error> {
        let horizon = &self.settings.horizon;
        let nodes = self.candidate_nodes();
        // A time-invariant cost has one u_ref for the whole horizon (and u̇_ref = 0).
        let constant = self
            .cost
            .is_time_invariant()
            .then(|| self.control_reference_at(t0));
        let mut best: Option<(usize, NodeAction<NU>)> = None;
        for k in nodes {
            let reference =
                constant.unwrap_or_else(|| self.control_reference_at(t0 + horizon.time(k)));
            let insertion = self.insertion_at_node(k, reference);
            let incumbent = best.as_ref().map_or(f64::INFINITY, |(_, b)| b.predicted);
            let Some(action) = self.action_at(&insertion, horizon.time(k), incumbent)? else {
                continue;
            };
            if !action.predicted.is_finite() || action.u.as_slice().iter().any(|v| !v.is_finite()) {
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
        best.ok_or_else(|| Error::InvalidArgument {
            what: "horizon",
            reason: "has no grid node".into(),
        })
    }

    /// The report of the action chosen at node `k`: its MIG and MIH at τ, before any
    /// line search.
    #[inline(always)]
    pub(super) fn report_at(
        &self,
        t0: f64,
        j0: f64,
        k: usize,
        action: &NodeAction<NU>,
    ) -> Result<StepReport<NU>, Error> {
        let tau = self.settings.horizon.time(k);
        let insertion = self.insertion_at_node(k, self.control_reference_at(t0 + tau));
        let u = action.u;
        let mig = insertion.mig(&u);
        let mih = if self.settings.options.order == Order::Second
            && action.kind != ActionKind::FirstOrder
        {
            insertion.mih(&u)
        } else {
            0.0
        };
        let gradient_norm = action.gradient.norm();
        if !(mig.is_finite() && mih.is_finite() && gradient_norm.is_finite()) {
            return Err(Error::Diverged {
                what: "mode insertion gradient or Hessian",
                time: t0 + tau,
            });
        }
        Ok(StepReport {
            time: t0,
            tau: t0 + tau,
            action: u,
            kind: action.kind,
            duration: 0.0,
            mig,
            mih,
            gradient_norm,
            cost_before: j0,
            cost_after: j0,
            accepted: false,
            line_search_trials: 0,
            budget_exhausted: false,
        })
    }

    /// The mode insertion at node `k` of the last rollout (of the horizon that starts
    /// at absolute time `t0`), borrowed from the buffers.
    pub(super) fn insertion_at_node(
        &self,
        k: usize,
        reference: ControlReference<NU>,
    ) -> InsertionTerms<'_, StructuredPoint<'_, S, NX, NU>, NX, NU> {
        let (v, policy) = if self.policy.is_feedback() {
            (&self.node_laws[k].control, Some(&self.node_laws[k]))
        } else {
            (&self.controls[k], None)
        };
        InsertionTerms {
            policy,
            rho: &self.rho[k],
            omega: &self.omega[k],
            v,
            derivatives: self.node_view(k),
            running_gradient: &self.node_gradients[k],
            r: &self.control_weight,
            r_factor: self.control_weight_factor.as_ref(),
            control_reference: reference.value,
            control_reference_rate: reference.rate,
        }
    }

    /// g, h and the stored Jacobian entries at node `k` of the last rollout.
    pub(super) fn node_view(&self, k: usize) -> StructuredPoint<'_, S, NX, NU> {
        let layout = &self.adjoint_workspace.layout;
        let entries = layout.jacobian_len();
        StructuredPoint {
            model: &self.model,
            values: &self.node_points[k],
            jacobian: &self.node_jacobians[k * entries..(k + 1) * entries],
            layout,
        }
    }

    /// u_ref and u̇_ref at absolute time t.
    #[inline(always)]
    pub(super) fn control_reference_at(&self, t: f64) -> ControlReference<NU> {
        ControlReference {
            value: self.cost.control_reference(t),
            rate: self.cost.control_reference_rate(t),
        }
    }
}
