//! The adjoints ρ and Ω backward along the closed loop of a feedback default policy.
//!
//! With u₁ = c(t, x) the cell's control (a policy's share plus stored actions), the
//! adjoint equations of the open-loop pass hold with
//! - Dₓf₁ = Dₓg + Σᵢ cᵢ·Dₓhᵢ + h·Dₓc,
//! - ∇ℓ₁ = ∇ℓ + Dₓcᵀ·R(c − u_ref), ∇²ℓ₁ = ∇²ℓ + DₓcᵀRDₓc + Σⱼ [R(c − u_ref)]ⱼ·D²ₓcⱼ,
//! - Σᵢ ρᵢ·D²ₓf₁ⁱ = Σᵢ ρᵢ·D²ₓfⁱ(x, c) + Σⱼ (aⱼ·Dₓcⱼ + Dₓcⱼᵀ·aⱼᵀ) + Σⱼ (hᵀρ)ⱼ·D²ₓcⱼ with
//!   aⱼ = (Dₓhⱼ)ᵀρ,
//!
//! the Hessian of ρ·(g + h·c(x)) with ρ fixed (`METHOD.md`, "A feedback default
//! policy"). The same RK4 on the same grid as the open-loop pass, with x at the step's
//! midpoint by cubic Hermite interpolation of the closed loop.

use super::{
    AdjointTrajectory, AdjointWorkspace, StagePoint, dynamics_jacobian, hermite_midpoint,
    omega_rate, rho_rate, stage_input,
};
use crate::control_law::{ControlLaw, LawPoint};
use crate::cost::Cost;
use crate::error::Error;
use crate::integrate::{Simulator, all_finite};
use crate::layout::{DerivativeLayout, DriftAndFields, DynamicsEntries, StructuredPoint};
use crate::point::PointJacobians;
use crate::system::ControlAffine;
use nalgebra::{SMatrix, SVector};

/// What the closed-loop adjoint rates need at one point of a step, computed once for
/// the RK4 stages that use it.
struct ClosedLoopPoint<const NX: usize, const NU: usize> {
    t: f64,
    x: SVector<f64, NX>,
    law: LawPoint<NX, NU>,
    /// Dₓf₁ of the closed loop, dense.
    a: SMatrix<f64, NX, NX>,
    /// ∇ℓ₁ and ∇²ℓ₁ (without the policy's second derivatives, which the stages add with
    /// their σ).
    gradient: SVector<f64, NX>,
    hessian: SMatrix<f64, NX, NX>,
    /// R(c − u_ref).
    control_gradient: SVector<f64, NU>,
}

/// Dₓf at the point's control, dense, from its stored Jacobian entries, plus h·Dₓc.
fn closed_loop_jacobian<M, const NX: usize, const NU: usize>(
    model: &M,
    layout: &DerivativeLayout,
    jacobian: &[f64],
    values: &DriftAndFields<NX, NU>,
    law: &LawPoint<NX, NU>,
) -> SMatrix<f64, NX, NX>
where
    M: ControlAffine<NX, NU>,
{
    let entries = layout.dynamics_entries(const { crate::layout::dense_dynamics::<M, NX, NU>() });
    let mut stored = SMatrix::<f64, NX, NX>::zeros();
    dynamics_jacobian(model, layout, entries, jacobian, &law.control, &mut stored);
    let mut a = match entries {
        DynamicsEntries::Dense => stored,
        DynamicsEntries::Listed(positions) => {
            let mut a = SMatrix::<f64, NX, NX>::zeros();
            for (&value, &(row, column)) in stored.as_slice().iter().zip(positions) {
                a[(row, column)] = value;
            }
            a
        }
    };
    a += values.fields * law.jacobian;
    a
}

impl<M, C> Simulator<'_, M, C> {
    /// The closed-loop point at (t, x) of cell `k`: its control and the rates' terms.
    #[allow(clippy::too_many_arguments)]
    fn closed_loop_point<L, const NX: usize, const NU: usize>(
        &self,
        law: &L,
        k: usize,
        t: f64,
        x: &SVector<f64, NX>,
        values: &DriftAndFields<NX, NU>,
        jacobian: &[f64],
        layout: &DerivativeLayout,
        with_hessian: bool,
    ) -> ClosedLoopPoint<NX, NU>
    where
        M: ControlAffine<NX, NU>,
        C: Cost<NX, NU>,
        L: ControlLaw<NX, NU> + ?Sized,
    {
        let cost = self.cost;
        let point = law.linearize(k, t, x);
        let a = closed_loop_jacobian(self.model, layout, jacobian, values, &point);
        let r = cost.control_weight();
        let control_gradient = r * (point.control - cost.control_reference(t));
        let (state_gradient, state_hessian) = if with_hessian {
            match cost.constant_state_cost_hessian() {
                Some(h) => (cost.state_cost_gradient(t, x), *h),
                None => cost.state_cost_gradient_hessian(t, x),
            }
        } else {
            (cost.state_cost_gradient(t, x), SMatrix::zeros())
        };
        let m = &point.jacobian;
        ClosedLoopPoint {
            t,
            x: *x,
            law: point,
            gradient: state_gradient + m.tr_mul(&control_gradient),
            hessian: if with_hessian {
                state_hessian + m.tr_mul(&(r * m))
            } else {
                state_hessian
            },
            a,
            control_gradient,
        }
    }

    /// Integrates ρ (and, if `out.omega` is given, Ω) backward along the closed loop of
    /// `law` on the grid of `states` (node 0 at absolute time `t0`), as
    /// [`adjoints`](Self::adjoints) does for an open-loop law; `node_laws[k]` receives
    /// cell k's control and its derivatives at node k.
    pub(crate) fn closed_loop_adjoints<L, const NX: usize, const NU: usize>(
        &self,
        t0: f64,
        law: &L,
        states: &[SVector<f64, NX>],
        out: AdjointTrajectory<'_, NX, NU>,
        node_laws: &mut [LawPoint<NX, NU>],
        workspace: &mut AdjointWorkspace<NX>,
    ) -> Result<(), Error>
    where
        M: ControlAffine<NX, NU>,
        C: Cost<NX, NU>,
        L: ControlLaw<NX, NU> + ?Sized,
    {
        let (model, cost, dt) = (self.model, self.cost, self.dt);
        let AdjointTrajectory {
            node_points,
            node_jacobians,
            node_gradients,
            rho,
            mut omega,
        } = out;
        let AdjointWorkspace {
            layout,
            second_next,
            second_here,
            second_mid,
            jacobian_mid,
            rows_next,
            rows_here,
            rows_mid,
            stage_rates,
            stage,
            product,
            ..
        } = workspace;
        let layout: &DerivativeLayout = layout;
        let n = law.cells();
        let with_omega = omega.is_some();
        let entries = layout.jacobian_len();
        let t_final = t0 + n as f64 * dt;
        node_points[n] = layout.evaluate(model, &states[n], &mut node_jacobians[n * entries..]);
        if with_omega {
            layout.evaluate_second(model, &states[n], second_next);
        }
        node_gradients[n] = cost.state_cost_gradient(t_final, &states[n]);
        if let Some(omega) = omega.as_deref_mut() {
            let (terminal_gradient, terminal_hessian) =
                cost.terminal_cost_gradient_hessian(t_final, &states[n]);
            rho[n] = terminal_gradient;
            omega[n] = terminal_hessian;
        } else {
            rho[n] = cost.terminal_cost_gradient(t_final, &states[n]);
        }
        let second_rows = |second: &[f64], v: &SVector<f64, NU>, rows: &mut [f64]| {
            if !(layout.structured_second() && model.structured_second_rows(second, v, rows)) {
                layout.second_with_control(second, v, rows);
            }
        };
        for k in (0..n).rev() {
            let (t_k, t_mid, t_next) = (
                t0 + k as f64 * dt,
                t0 + (k as f64 + 0.5) * dt,
                t0 + (k + 1) as f64 * dt,
            );
            let (x_k, x_next) = (&states[k], &states[k + 1]);
            let (jacobians_k, jacobians_next) =
                node_jacobians[k * entries..(k + 2) * entries].split_at_mut(entries);
            node_points[k] = layout.evaluate(model, x_k, jacobians_k);
            if with_omega {
                layout.evaluate_second(model, x_k, second_here);
            }
            let (values_k, values_next) = (node_points[k], node_points[k + 1]);
            let point = |t: f64, x: &SVector<f64, NX>, values, jacobian: &[f64]| {
                self.closed_loop_point(law, k, t, x, values, jacobian, layout, with_omega)
            };
            let here = point(t_k, x_k, &values_k, jacobians_k);
            let next = point(t_next, x_next, &values_next, jacobians_next);
            let x_mid = hermite_midpoint(
                x_k,
                x_next,
                &values_k.dynamics(&here.law.control),
                &values_next.dynamics(&next.law.control),
                dt,
            );
            let values_mid = layout.evaluate(model, &x_mid, jacobian_mid);
            if with_omega {
                layout.evaluate_second(model, &x_mid, second_mid);
            }
            let mid = point(t_mid, &x_mid, &values_mid, jacobian_mid);
            if with_omega {
                second_rows(second_next, &next.law.control, rows_next);
                second_rows(second_mid, &mid.law.control, rows_mid);
                second_rows(second_here, &here.law.control, rows_here);
            }
            let (s_next, s_mid, s_here) = (
                StagePoint {
                    a: &next.a,
                    running_gradient: next.gradient,
                    running_hessian: &next.hessian,
                    second_rows: rows_next,
                },
                StagePoint {
                    a: &mid.a,
                    running_gradient: mid.gradient,
                    running_hessian: &mid.hessian,
                    second_rows: rows_mid,
                },
                StagePoint {
                    a: &here.a,
                    running_gradient: here.gradient,
                    running_hessian: &here.hessian,
                    second_rows: rows_here,
                },
            );
            let dense = DynamicsEntries::Dense;
            let rho1 = rho[k + 1];
            let r1 = rho_rate(&s_next, dense, &rho1);
            let r2 = rho_rate(&s_mid, dense, &(rho1 - r1 * (dt / 2.0)));
            let r3 = rho_rate(&s_mid, dense, &(rho1 - r2 * (dt / 2.0)));
            let r4 = rho_rate(&s_here, dense, &(rho1 - r3 * dt));
            let rho_k = rho1 - (r1 + (r2 + r3) * 2.0 + r4) * (dt / 6.0);
            if !all_finite(&rho_k) {
                return Err(Error::Diverged {
                    what: "adjoint ρ",
                    time: t_k,
                });
            }
            if let Some(omega) = omega.as_deref_mut() {
                let (done, ahead) = omega.split_at_mut(k + 1);
                let omega1 = &ahead[0];
                let [o1, o2, o3, o4] = &mut *stage_rates;
                let (v_next, v_mid, v_here) = (
                    StructuredPoint {
                        model,
                        values: &values_next,
                        jacobian: jacobians_next,
                        layout,
                    },
                    StructuredPoint {
                        model,
                        values: &values_mid,
                        jacobian: jacobian_mid,
                        layout,
                    },
                    StructuredPoint {
                        model,
                        values: &values_k,
                        jacobian: jacobians_k,
                        layout,
                    },
                );
                let rate = |p: &ClosedLoopPoint<NX, NU>,
                            s: &StagePoint<'_, NX>,
                            v: &StructuredPoint<'_, M, NX, NU>,
                            r_stage: &SVector<f64, NX>,
                            o: &SMatrix<f64, NX, NX>,
                            product: &mut SMatrix<f64, NX, NX>,
                            out: &mut SMatrix<f64, NX, NX>| {
                    omega_rate(model, s, dense, layout, r_stage, o, product, out);
                    self.subtract_policy_terms(law, k, p, v, r_stage, out);
                };
                rate(&next, &s_next, &v_next, &rho1, omega1, product, o1);
                stage_input(omega1, o1, dt / 2.0, stage);
                rate(
                    &mid,
                    &s_mid,
                    &v_mid,
                    &(rho1 - r1 * (dt / 2.0)),
                    stage,
                    product,
                    o2,
                );
                stage_input(omega1, o2, dt / 2.0, stage);
                rate(
                    &mid,
                    &s_mid,
                    &v_mid,
                    &(rho1 - r2 * (dt / 2.0)),
                    stage,
                    product,
                    o3,
                );
                stage_input(omega1, o3, dt, stage);
                rate(
                    &here,
                    &s_here,
                    &v_here,
                    &(rho1 - r3 * dt),
                    stage,
                    product,
                    o4,
                );
                let o = &mut done[k];
                for (((((out, w), a), b), c), d) in o
                    .as_mut_slice()
                    .iter_mut()
                    .zip(omega1.as_slice())
                    .zip(o1.as_slice())
                    .zip(o2.as_slice())
                    .zip(o3.as_slice())
                    .zip(o4.as_slice())
                {
                    *out = w - (a + (b + c) * 2.0 + d) * (dt / 6.0);
                }
                *o = (*o + o.transpose()) * 0.5;
                if !all_finite(o) {
                    return Err(Error::Diverged {
                        what: "adjoint Ω",
                        time: t_k,
                    });
                }
            }
            rho[k] = rho_k;
            node_gradients[k] = cost.state_cost_gradient(t_k, x_k);
            node_laws[k] = here.law;
            std::mem::swap(second_next, second_here);
        }
        Ok(())
    }

    /// Ω̇ −= the policy's terms of Σᵢ ρᵢ·D²ₓf₁ⁱ and ∇²ℓ₁ that depend on the stage's ρ:
    /// Σⱼ (aⱼ·Dₓcⱼ + Dₓcⱼᵀ·aⱼᵀ) with aⱼ = (Dₓhⱼ)ᵀρ, and Σⱼ σⱼ·D²ₓcⱼ with
    /// σ = hᵀρ + R(c − u_ref).
    #[allow(clippy::too_many_arguments)]
    fn subtract_policy_terms<L, const NX: usize, const NU: usize>(
        &self,
        law: &L,
        k: usize,
        point: &ClosedLoopPoint<NX, NU>,
        values: &StructuredPoint<'_, M, NX, NU>,
        rho: &SVector<f64, NX>,
        rate: &mut SMatrix<f64, NX, NX>,
    ) where
        M: ControlAffine<NX, NU>,
        L: ControlLaw<NX, NU> + ?Sized,
    {
        let m = &point.law.jacobian;
        for j in 0..NU {
            let row = m.row(j);
            if row.iter().all(|v| *v == 0.0) {
                continue;
            }
            let a = values.rho_times(1 + j, rho);
            for c in 0..NX {
                for r in 0..NX {
                    rate[(r, c)] -= a[r] * row[c] + row[r] * a[c];
                }
            }
        }
        let sigma = values.fields().tr_mul(rho) + point.control_gradient;
        if let Some(h) = law.weighted_hessian(k, point.t, &point.x, &sigma) {
            *rate -= h;
        }
    }
}
