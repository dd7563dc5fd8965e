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
//!
//! Dₓf₁ is kept as its two parts: A₀ = Dₓf(x, c) on the layout's entries (sparse for a
//! model that lists them) and the rank-NU term h·Dₓc, never formed densely. So
//! Dₓf₁ᵀρ = A₀ᵀρ + Dₓcᵀ(hᵀρ), and ΩDₓf₁ plus the cross terms Σⱼ aⱼ·Dₓcⱼ are
//! ΩA₀ + (Ωh + [a₁ … a_NU])·Dₓc: O(NX²·NU) per stage instead of a dense O(NX³).

use super::{
    AdjointTrajectory, AdjointWorkspace, StagePoint, dynamics_entries, dynamics_jacobian,
    hermite_midpoint, omega_backward_step, omega_rate_from_product, omega_times_dynamics, rho_rate,
    stage_input,
};
use crate::control_law::{ControlLaw, LawPoint};
use crate::cost::Cost;
use crate::error::Error;
use crate::integrate::{Simulator, all_finite};
use crate::layout::{DerivativeLayout, DriftAndFields, StructuredPoint};
use crate::point::PointJacobians;
use crate::policy::PolicyCurvature;
use crate::system::ControlAffine;
use nalgebra::{SMatrix, SVector};

/// What the closed-loop adjoint rates need at one point of a step, computed once for
/// the RK4 stages that use it (in place, in one of the pass's three slots: a point is
/// several kilobytes on 12 states, and moving it cost more than the policy's terms).
#[derive(Clone, Copy)]
struct ClosedLoopPoint<const NX: usize, const NU: usize> {
    t: f64,
    x: SVector<f64, NX>,
    law: LawPoint<NX, NU>,
    /// A₀ = Dₓf at the point's control, on the layout's entries (dense or listed).
    a: SMatrix<f64, NX, NX>,
    /// ∇ℓ₁.
    gradient: SVector<f64, NX>,
    /// ∇²ℓ of a cost whose state Hessian is not constant (zeros otherwise, or without
    /// Ω). The policy's part of ∇²ℓ₁, DₓcᵀRDₓc, enters the stages through
    /// `half_weighted`, and its second derivatives with each stage's σ.
    hessian: SMatrix<f64, NX, NX>,
    /// ½·DₓcᵀR: ΩDₓf₁'s product gains ½·DₓcᵀR·Dₓc, whose symmetric part is DₓcᵀRDₓc.
    half_weighted: SMatrix<f64, NX, NU>,
    /// R(c − u_ref).
    control_gradient: SVector<f64, NU>,
    /// The law's curvature at the point apart from σ (with Ω, for a law that has one).
    curvature: PolicyCurvature<NX, NU>,
}

impl<const NX: usize, const NU: usize> ClosedLoopPoint<NX, NU> {
    /// A slot before its first point: every entry zero.
    fn zeroed() -> Self {
        ClosedLoopPoint {
            t: 0.0,
            x: SVector::zeros(),
            law: LawPoint::constant(SVector::zeros()),
            a: SMatrix::zeros(),
            gradient: SVector::zeros(),
            hessian: SMatrix::zeros(),
            half_weighted: SMatrix::zeros(),
            control_gradient: SVector::zeros(),
            curvature: PolicyCurvature::Zero,
        }
    }
}

impl<M, C> Simulator<'_, M, C> {
    /// The closed-loop point at (t, x) of cell `k` into `out`: its control and the
    /// rates' terms. `out.hessian` and `out.half_weighted` are written only where the
    /// pass uses them (a slot keeps the zeros it starts with otherwise).
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn closed_loop_point<L, const NX: usize, const NU: usize>(
        &self,
        law: &L,
        k: usize,
        t: f64,
        x: &SVector<f64, NX>,
        jacobian: &[f64],
        layout: &DerivativeLayout,
        with_hessian: bool,
        out: &mut ClosedLoopPoint<NX, NU>,
    ) where
        M: ControlAffine<NX, NU>,
        C: Cost<NX, NU>,
        L: ControlLaw<NX, NU> + ?Sized,
    {
        let cost = self.cost;
        out.law = law.linearize(k, t, x);
        let entries = dynamics_entries::<M, NX, NU>(layout);
        dynamics_jacobian(
            self.model,
            layout,
            entries,
            jacobian,
            &out.law.control,
            &mut out.a,
        );
        let r = cost.control_weight();
        out.control_gradient = r * (out.law.control - cost.control_reference(t));
        let state_gradient = if with_hessian && cost.constant_state_cost_hessian().is_none() {
            let (gradient, hessian) = cost.state_cost_gradient_hessian(t, x);
            out.hessian = hessian;
            gradient
        } else {
            cost.state_cost_gradient(t, x)
        };
        let m = &out.law.jacobian;
        out.gradient = state_gradient + m.tr_mul(&out.control_gradient);
        if with_hessian {
            out.half_weighted = m.tr_mul(&r) * 0.5;
            if law.has_curvature() {
                out.curvature = law.curvature(k, t, x);
            }
        }
        out.t = t;
        out.x = *x;
    }

    /// Integrates ρ (and, if `out.omega` is given, Ω) backward along the closed loop of
    /// `law` on the grid of `states` (node 0 at absolute time `t0`), as
    /// [`adjoints`](Self::adjoints) does for an open-loop law; `node_laws[k]` receives
    /// cell k's control and its derivatives at node k.
    #[inline(always)]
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
        node_points[n] = layout.evaluate_with_second(
            model,
            &states[n],
            &mut node_jacobians[n * entries..],
            second_next,
            with_omega,
        );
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
        let constant_hessian = cost.constant_state_cost_hessian();
        let symmetric_rates = cost.has_symmetric_hessians() && !law.has_curvature();
        // The points of a step: node k's in slot k % 2, node k + 1's in the other (cell
        // k + 1's point there, from the previous pass of the loop, while `later`), the
        // midpoint's in slot 2.
        let mut slots = [ClosedLoopPoint::<NX, NU>::zeroed(); 3];
        let mut later = false;
        for k in (0..n).rev() {
            let (t_k, t_mid, t_next) = (
                t0 + k as f64 * dt,
                t0 + (k as f64 + 0.5) * dt,
                t0 + (k + 1) as f64 * dt,
            );
            let (x_k, x_next) = (&states[k], &states[k + 1]);
            let (jacobians_k, jacobians_next) =
                node_jacobians[k * entries..(k + 2) * entries].split_at_mut(entries);
            node_points[k] =
                layout.evaluate_with_second(model, x_k, jacobians_k, second_here, with_omega);
            let (values_k, values_next) = (&node_points[k], &node_points[k + 1]);
            // Macros rather than closures here and below, so that everything is
            // inlined (and compiled for AVX2 with the step that calls it).
            macro_rules! point {
                ($t:expr, $x:expr, $jacobian:expr, $out:expr) => {
                    self.closed_loop_point(law, k, $t, $x, $jacobian, layout, with_omega, $out)
                };
            }
            let (here_slot, next_slot) = (k % 2, (k + 1) % 2);
            point!(t_k, x_k, jacobians_k, &mut slots[here_slot]);
            // Cell k's point at node k + 1 is cell k + 1's there when the two cells hold
            // the same law (every cell without an action).
            if !(later && k + 1 < n && law.same_cells(k, k + 1)) {
                point!(t_next, x_next, jacobians_next, &mut slots[next_slot]);
            }
            let x_mid = hermite_midpoint(
                x_k,
                x_next,
                &values_k.dynamics(&slots[here_slot].law.control),
                &values_next.dynamics(&slots[next_slot].law.control),
                dt,
            );
            let values_mid =
                layout.evaluate_with_second(model, &x_mid, jacobian_mid, second_mid, with_omega);
            point!(t_mid, &x_mid, jacobian_mid, &mut slots[2]);
            let [even, odd, mid] = &slots;
            let (here, next) = if here_slot == 0 {
                (even, odd)
            } else {
                (odd, even)
            };
            if with_omega {
                second_rows(second_next, &next.law.control, rows_next);
                second_rows(second_mid, &mid.law.control, rows_mid);
                second_rows(second_here, &here.law.control, rows_here);
            }
            let (s_next, s_mid, s_here) = (
                StagePoint {
                    a: &next.a,
                    running_gradient: next.gradient,
                    running_hessian: constant_hessian.unwrap_or(&next.hessian),
                    second_rows: rows_next,
                },
                StagePoint {
                    a: &mid.a,
                    running_gradient: mid.gradient,
                    running_hessian: constant_hessian.unwrap_or(&mid.hessian),
                    second_rows: rows_mid,
                },
                StagePoint {
                    a: &here.a,
                    running_gradient: here.gradient,
                    running_hessian: constant_hessian.unwrap_or(&here.hessian),
                    second_rows: rows_here,
                },
            );
            let a_entries = dynamics_entries::<M, NX, NU>(layout);
            // ρ̇ = −∇ℓ₁ − A₀ᵀρ − Dₓcᵀ(hᵀρ), h from the point's values.
            macro_rules! rho_rate {
                ($p:expr, $s:expr, $values:expr, $r:expr) => {{
                    let (p, values, r): (
                        &ClosedLoopPoint<NX, NU>,
                        &DriftAndFields<NX, NU>,
                        &SVector<f64, NX>,
                    ) = ($p, $values, $r);
                    rho_rate($s, a_entries, r) - p.law.jacobian.tr_mul(&values.fields.tr_mul(r))
                }};
            }
            let rho1 = rho[k + 1];
            let r1 = rho_rate!(&next, &s_next, values_next, &rho1);
            let r2 = rho_rate!(&mid, &s_mid, &values_mid, &(rho1 - r1 * (dt / 2.0)));
            let r3 = rho_rate!(&mid, &s_mid, &values_mid, &(rho1 - r2 * (dt / 2.0)));
            let r4 = rho_rate!(&here, &s_here, values_k, &(rho1 - r3 * dt));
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
                        values: values_next,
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
                        values: values_k,
                        jacobian: jacobians_k,
                        layout,
                    },
                );
                // A macro rather than a closure, so that the rate is inlined (and
                // compiled for AVX2 with the step that calls it).
                macro_rules! rate {
                    ($p:expr, $s:expr, $v:expr, $r_stage:expr, $o:expr, $product:expr, $out:expr $(,)?) => {{
                        let (p, s, v, r_stage, o): (
                            &ClosedLoopPoint<NX, NU>,
                            &StagePoint<'_, NX>,
                            &StructuredPoint<'_, M, NX, NU>,
                            &SVector<f64, NX>,
                            &SMatrix<f64, NX, NX>,
                        ) = ($p, $s, $v, $r_stage, $o);
                        omega_times_dynamics(s.a, a_entries, o, $product);
                        add_policy_product(p, v, r_stage, o, $product);
                        omega_rate_from_product(model, s, layout, r_stage, $product, $out);
                        self.subtract_policy_curvature(law, k, p, v, r_stage, $out);
                    }};
                }
                rate!(&next, &s_next, &v_next, &rho1, omega1, product, o1);
                stage_input(omega1, o1, dt / 2.0, stage);
                rate!(
                    &mid,
                    &s_mid,
                    &v_mid,
                    &(rho1 - r1 * (dt / 2.0)),
                    stage,
                    product,
                    o2,
                );
                stage_input(omega1, o2, dt / 2.0, stage);
                rate!(
                    &mid,
                    &s_mid,
                    &v_mid,
                    &(rho1 - r2 * (dt / 2.0)),
                    stage,
                    product,
                    o3,
                );
                stage_input(omega1, o3, dt, stage);
                rate!(
                    &here,
                    &s_here,
                    &v_here,
                    &(rho1 - r3 * dt),
                    stage,
                    product,
                    o4,
                );
                // As in the open-loop pass: with exactly symmetric Hessians of ℓ and m
                // and no curvature of the law, every stage rate is exactly symmetric
                // (−(M + Mᵀ), the pair terms mirrored), and so is Ω.
                omega_backward_step(omega1, stage_rates, dt, symmetric_rates, t_k, &mut done[k])?;
            }
            rho[k] = rho_k;
            node_gradients[k] = cost.state_cost_gradient(t_k, x_k);
            node_laws[k] = here.law;
            later = true;
            std::mem::swap(second_next, second_here);
        }
        Ok(())
    }

    /// Ω̇ −= Σⱼ σⱼ·D²ₓcⱼ with σ = hᵀρ + R(c − u_ref): the policy's own curvature in
    /// Σᵢ ρᵢ·D²ₓf₁ⁱ and ∇²ℓ₁ (nothing for an affine policy).
    #[inline(always)]
    fn subtract_policy_curvature<L, const NX: usize, const NU: usize>(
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
        // (Zero for a law without curvature, a cell without the policy's share and a
        // closed gate: then σ is not needed either.)
        if matches!(point.curvature, PolicyCurvature::Zero) {
            return;
        }
        let sigma = values.fields().tr_mul(rho) + point.control_gradient;
        if let Some(h) =
            law.weighted_curvature(k, &point.law, &point.curvature, point.t, &point.x, &sigma)
        {
            *rate -= h;
        }
    }
}

/// `product` += (Ωh + [a₁ … a_NU] + ½·DₓcᵀR)·Dₓc with aⱼ = (Dₓhⱼ)ᵀρ: the closed loop's
/// h·Dₓc in ΩDₓf₁, the cross terms Σⱼ aⱼ·Dₓcⱼ of Σᵢ ρᵢ·D²ₓf₁ⁱ and the policy's
/// DₓcᵀRDₓc in ∇²ℓ₁, each through the symmetric part the rate takes, over the rows of
/// Dₓc that are not zero.
#[inline(always)]
fn add_policy_product<M, const NX: usize, const NU: usize>(
    point: &ClosedLoopPoint<NX, NU>,
    values: &StructuredPoint<'_, M, NX, NU>,
    rho: &SVector<f64, NX>,
    omega: &SMatrix<f64, NX, NX>,
    product: &mut SMatrix<f64, NX, NX>,
) where
    M: ControlAffine<NX, NU>,
{
    // Columns as arrays of known length (entry (r, c) is `.data.0[c][r]`), so the
    // loops unroll and vectorize without bounds checks.
    let m = &point.law.jacobian.data.0;
    for j in 0..NU {
        if m.iter().all(|column| column[j] == 0.0) {
            continue;
        }
        // w = Ω·hⱼ + aⱼ + ½·(DₓcᵀR)ⱼ, over the nonzero entries of hⱼ (few, for most
        // models).
        let mut w = values.rho_times(1 + j, rho).data.0[0];
        for (w_r, half) in w.iter_mut().zip(&point.half_weighted.data.0[j]) {
            *w_r += half;
        }
        for (k, &h_kj) in values.fields().data.0[j].iter().enumerate() {
            if h_kj != 0.0 {
                let omega_k = &omega.data.0[k];
                for r in 0..NX {
                    w[r] += omega_k[r] * h_kj;
                }
            }
        }
        for (column, m_column) in product.data.0.iter_mut().zip(m) {
            let m_jc = m_column[j];
            if m_jc != 0.0 {
                for r in 0..NX {
                    column[r] += w[r] * m_jc;
                }
            }
        }
    }
}
