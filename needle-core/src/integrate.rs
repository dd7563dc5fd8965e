//! Fixed-step RK4: the state forward, the adjoints ρ and Ω backward on the same grid.
//!
//! Both passes work on caller-owned slices, so a controller that keeps its buffers
//! performs no allocation.

use crate::cost::QuadraticCost;
use crate::derivatives::{Derivatives, PointDerivatives};
use crate::error::Error;
use crate::system::ControlAffine;
use nalgebra::{SMatrix, SVector};

fn all_finite<const R: usize, const C: usize>(m: &SMatrix<f64, R, C>) -> bool {
    m.iter().all(|v| v.is_finite())
}

/// Simulates x forward from `states[0]` with `controls[k]` on step k and returns the
/// cost J = ∫ l dt + m(x(t_f)), the running cost integrated by RK4 alongside the state.
///
/// `states` has one more entry than `controls`; `t0` is the absolute time of node 0.
/// If `cumulative` is given (one more entry than `controls`), `cumulative[k]` receives
/// the running cost accumulated before step k.
pub(crate) fn simulate<S, const NX: usize, const NU: usize>(
    model: &S,
    cost: &QuadraticCost<NX, NU>,
    t0: f64,
    dt: f64,
    controls: &[SVector<f64, NU>],
    states: &mut [SVector<f64, NX>],
    cumulative: Option<&mut [f64]>,
) -> Result<f64, Error>
where
    S: ControlAffine<NX, NU>,
{
    let running = simulate_running(model, cost, t0, dt, controls, states, cumulative)?;
    let n = controls.len();
    let j = running + cost.terminal(t0 + n as f64 * dt, &states[n]);
    if !j.is_finite() {
        return Err(Error::Diverged {
            what: "cost",
            time: t0 + n as f64 * dt,
        });
    }
    Ok(j)
}

/// As [`simulate`], returning only the running part ∫ l dt.
pub(crate) fn simulate_running<S, const NX: usize, const NU: usize>(
    model: &S,
    cost: &QuadraticCost<NX, NU>,
    t0: f64,
    dt: f64,
    controls: &[SVector<f64, NU>],
    states: &mut [SVector<f64, NX>],
    mut cumulative: Option<&mut [f64]>,
) -> Result<f64, Error>
where
    S: ControlAffine<NX, NU>,
{
    let mut running = 0.0;
    for (k, u) in controls.iter().enumerate() {
        if let Some(c) = cumulative.as_deref_mut() {
            c[k] = running;
        }
        let t = t0 + k as f64 * dt;
        let x = states[k];
        let k1 = model.dynamics(&x, u);
        let x2 = x + k1 * (dt / 2.0);
        let k2 = model.dynamics(&x2, u);
        let x3 = x + k2 * (dt / 2.0);
        let k3 = model.dynamics(&x3, u);
        let x4 = x + k3 * dt;
        let k4 = model.dynamics(&x4, u);
        let next = x + (k1 + (k2 + k3) * 2.0 + k4) * (dt / 6.0);
        let l1 = cost.running_state(t, &x);
        let l2 = cost.running_state(t + dt / 2.0, &x2);
        let l3 = cost.running_state(t + dt / 2.0, &x3);
        let l4 = cost.running_state(t + dt, &x4);
        running += (l1 + 2.0 * (l2 + l3) + l4) * (dt / 6.0) + cost.control_energy(u) * dt;
        if !all_finite(&next) {
            return Err(Error::Diverged {
                what: "state",
                time: t + dt,
            });
        }
        states[k + 1] = next;
    }
    if let Some(c) = cumulative {
        c[controls.len()] = running;
    }
    if !running.is_finite() {
        return Err(Error::Diverged {
            what: "running cost",
            time: t0 + controls.len() as f64 * dt,
        });
    }
    Ok(running)
}

/// The right-hand side of the adjoint equations at one point:
/// ρ̇ = −Dₓlᵀ − Dₓf₁ᵀρ and Ω̇ = −Dₓf₁ᵀΩ − ΩDₓf₁ − Q − Σᵢ ρᵢ D²ₓf₁ⁱ.
#[allow(clippy::too_many_arguments)]
fn adjoint_rates<S, const NX: usize, const NU: usize>(
    model: &S,
    cost: &QuadraticCost<NX, NU>,
    t: f64,
    x: &SVector<f64, NX>,
    derivatives: &PointDerivatives<NX, NU>,
    v: &SVector<f64, NU>,
    rho: &SVector<f64, NX>,
    omega: Option<&SMatrix<f64, NX, NX>>,
    hessian_pairs: &[(usize, usize)],
) -> (SVector<f64, NX>, SMatrix<f64, NX, NX>)
where
    S: ControlAffine<NX, NU>,
{
    let a = derivatives.dynamics_jacobian(v);
    let rho_dot = -cost.running_gradient(t, x) - a.tr_mul(rho);
    let omega_dot = match omega {
        Some(omega) => {
            let weighted = model.weighted_hessian_on_pairs(rho, x, v, hessian_pairs);
            let a_t_omega = a.tr_mul(omega);
            -(a_t_omega + a_t_omega.transpose()) - cost.q() - weighted
        }
        None => SMatrix::zeros(),
    };
    (rho_dot, omega_dot)
}

/// x at the midpoint of step k by cubic Hermite interpolation from x and f at its ends
/// (f with the step's own control): fourth-order accurate, as RK4 needs.
fn hermite_midpoint<const NX: usize>(
    x0: &SVector<f64, NX>,
    x1: &SVector<f64, NX>,
    f0: &SVector<f64, NX>,
    f1: &SVector<f64, NX>,
    dt: f64,
) -> SVector<f64, NX> {
    (x0 + x1) * 0.5 + (f0 - f1) * (dt / 8.0)
}

/// Integrates ρ (and, if `omega` is given, Ω) backward with RK4 from
/// ρ(t_f) = Dₓmᵀ, Ω(t_f) = D²ₓm = P₁ on the grid of `states`, filling `rho[k]` (and
/// `omega[k]`) and `node_derivatives[k]` for every node. The weighted Hessians of the
/// Ω equation are evaluated on `hessian_pairs` only (the model's structural sparsity,
/// [`Derivatives::hessian_pairs`]).
#[allow(clippy::too_many_arguments)]
pub(crate) fn adjoints<S, const NX: usize, const NU: usize>(
    model: &S,
    cost: &QuadraticCost<NX, NU>,
    t0: f64,
    dt: f64,
    controls: &[SVector<f64, NU>],
    states: &[SVector<f64, NX>],
    node_derivatives: &mut [PointDerivatives<NX, NU>],
    rho: &mut [SVector<f64, NX>],
    mut omega: Option<&mut [SMatrix<f64, NX, NX>]>,
    hessian_pairs: &[(usize, usize)],
) -> Result<(), Error>
where
    S: ControlAffine<NX, NU>,
{
    let n = controls.len();
    for (pd, x) in node_derivatives.iter_mut().zip(states) {
        *pd = model.point_derivatives(x);
    }
    let t_final = t0 + n as f64 * dt;
    rho[n] = cost.terminal_gradient(t_final, &states[n]);
    if let Some(omega) = omega.as_deref_mut() {
        omega[n] = *cost.p1();
    }
    let with_omega = omega.is_some();
    for k in (0..n).rev() {
        let v = &controls[k];
        let (t_k, t_mid, t_next) = (
            t0 + k as f64 * dt,
            t0 + (k as f64 + 0.5) * dt,
            t0 + (k + 1) as f64 * dt,
        );
        let (x_k, x_next) = (&states[k], &states[k + 1]);
        let (pd_k, pd_next) = (&node_derivatives[k], &node_derivatives[k + 1]);
        let x_mid = hermite_midpoint(x_k, x_next, &pd_k.dynamics(v), &pd_next.dynamics(v), dt);
        let pd_mid = model.point_derivatives(&x_mid);
        let rho1 = rho[k + 1];
        let omega1 = match omega.as_deref() {
            Some(o) => o[k + 1],
            None => SMatrix::zeros(),
        };
        let om = |o: SMatrix<f64, NX, NX>| if with_omega { Some(o) } else { None };
        let (r1, o1) = adjoint_rates(
            model,
            cost,
            t_next,
            x_next,
            pd_next,
            v,
            &rho1,
            om(omega1).as_ref(),
            hessian_pairs,
        );
        let (rho2, omega2) = (rho1 - r1 * (dt / 2.0), omega1 - o1 * (dt / 2.0));
        let (r2, o2) = adjoint_rates(
            model,
            cost,
            t_mid,
            &x_mid,
            &pd_mid,
            v,
            &rho2,
            om(omega2).as_ref(),
            hessian_pairs,
        );
        let (rho3, omega3) = (rho1 - r2 * (dt / 2.0), omega1 - o2 * (dt / 2.0));
        let (r3, o3) = adjoint_rates(
            model,
            cost,
            t_mid,
            &x_mid,
            &pd_mid,
            v,
            &rho3,
            om(omega3).as_ref(),
            hessian_pairs,
        );
        let (rho4, omega4) = (rho1 - r3 * dt, omega1 - o3 * dt);
        let (r4, o4) = adjoint_rates(
            model,
            cost,
            t_k,
            x_k,
            pd_k,
            v,
            &rho4,
            om(omega4).as_ref(),
            hessian_pairs,
        );
        let rho_k = rho1 - (r1 + (r2 + r3) * 2.0 + r4) * (dt / 6.0);
        if !all_finite(&rho_k) {
            return Err(Error::Diverged {
                what: "adjoint ρ",
                time: t_k,
            });
        }
        rho[k] = rho_k;
        if let Some(omega) = omega.as_deref_mut() {
            let o = omega1 - (o1 + (o2 + o3) * 2.0 + o4) * (dt / 6.0);
            let o = (o + o.transpose()) * 0.5;
            if !all_finite(&o) {
                return Err(Error::Diverged {
                    what: "adjoint Ω",
                    time: t_k,
                });
            }
            omega[k] = o;
        }
    }
    Ok(())
}
