//! Fixed-step RK4: the state forward, the adjoints ρ and Ω backward on the same grid.
//!
//! Both passes work on caller-owned slices, so a controller that keeps its buffers
//! performs no allocation.

use crate::cost::QuadraticCost;
use crate::derivatives::{Derivatives, PointDerivatives, weighted_hessian_from_pairs};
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

/// Advances a plant over one sample under `applied` (one control per dt), from
/// `states[0]`, returning the running cost; a divergence is the plant's.
pub(crate) fn advance_plant<P, const NX: usize, const NU: usize>(
    plant: &P,
    cost: &QuadraticCost<NX, NU>,
    t: f64,
    dt: f64,
    applied: &[SVector<f64, NU>],
    states: &mut [SVector<f64, NX>],
) -> Result<f64, Error>
where
    P: ControlAffine<NX, NU>,
{
    simulate_running(plant, cost, t, dt, applied, states, None).map_err(|e| match e {
        Error::Diverged { time, .. } => Error::Diverged {
            what: "plant state",
            time,
        },
        other => other,
    })
}

/// Buffers of the backward pass: the second derivatives on the Hessian pairs at the
/// two ends and the midpoint of the current step, allocated once.
#[derive(Clone, Debug)]
pub(crate) struct AdjointWorkspace {
    next: Vec<f64>,
    current: Vec<f64>,
    mid: Vec<f64>,
}

impl AdjointWorkspace {
    pub(crate) fn new(pairs: usize, nx: usize, nu: usize) -> Self {
        let len = pairs * (1 + nu) * nx;
        AdjointWorkspace {
            next: vec![0.0; len],
            current: vec![0.0; len],
            mid: vec![0.0; len],
        }
    }
}

/// What the adjoint rates need at one point of a step, computed once for all the RK4
/// stages that use the point: Dₓf₁ (with the step's control) and Dₓlᵀ.
struct StagePoint<const NX: usize> {
    a: SMatrix<f64, NX, NX>,
    running_gradient: SVector<f64, NX>,
}

/// The right-hand side of the adjoint equations at one point:
/// ρ̇ = −Dₓlᵀ − Dₓf₁ᵀρ and Ω̇ = −Dₓf₁ᵀΩ − ΩDₓf₁ − Q − Σᵢ ρᵢ D²ₓf₁ⁱ, the last term
/// contracted from the point's second derivatives on the Hessian pairs.
#[allow(clippy::too_many_arguments)]
fn adjoint_rates<const NX: usize, const NU: usize>(
    cost: &QuadraticCost<NX, NU>,
    point: &StagePoint<NX>,
    second: &[f64],
    pairs: &[(usize, usize)],
    v: &SVector<f64, NU>,
    rho: &SVector<f64, NX>,
    omega: Option<&SMatrix<f64, NX, NX>>,
) -> (SVector<f64, NX>, SMatrix<f64, NX, NX>) {
    let rho_dot = -point.running_gradient - point.a.tr_mul(rho);
    let omega_dot = match omega {
        Some(omega) => {
            let weighted = weighted_hessian_from_pairs(pairs, second, rho, v);
            let a_t_omega = point.a.tr_mul(omega);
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
/// `omega[k]`) and `node_derivatives[k]` for every node.
///
/// The model's derivatives are evaluated once per node and once per step midpoint:
/// Jacobians, and for Ω the second derivatives on `hessian_pairs` (the model's
/// structural sparsity, [`Derivatives::hessian_pairs`]) into `workspace`, contracted
/// with each RK4 stage's ρ.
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
    workspace: &mut AdjointWorkspace,
) -> Result<(), Error>
where
    S: ControlAffine<NX, NU>,
{
    let n = controls.len();
    let with_omega = omega.is_some();
    let pairs = if with_omega { hessian_pairs } else { &[] };
    let t_final = t0 + n as f64 * dt;
    node_derivatives[n] = model.point_derivatives(&states[n]);
    model.pair_second_derivatives_at(&states[n], pairs, &mut workspace.next);
    let mut next_gradient = cost.running_gradient(t_final, &states[n]);
    rho[n] = cost.terminal_gradient(t_final, &states[n]);
    if let Some(omega) = omega.as_deref_mut() {
        omega[n] = *cost.p1();
    }
    for k in (0..n).rev() {
        let v = &controls[k];
        let (t_k, t_mid) = (t0 + k as f64 * dt, t0 + (k as f64 + 0.5) * dt);
        let (x_k, x_next) = (&states[k], &states[k + 1]);
        node_derivatives[k] = model.point_derivatives(x_k);
        model.pair_second_derivatives_at(x_k, pairs, &mut workspace.current);
        let (pd_k, pd_next) = (node_derivatives[k], node_derivatives[k + 1]);
        let x_mid = hermite_midpoint(x_k, x_next, &pd_k.dynamics(v), &pd_next.dynamics(v), dt);
        let pd_mid = model.point_derivatives(&x_mid);
        model.pair_second_derivatives_at(&x_mid, pairs, &mut workspace.mid);
        let k_gradient = cost.running_gradient(t_k, x_k);
        let next = StagePoint {
            a: pd_next.dynamics_jacobian(v),
            running_gradient: next_gradient,
        };
        let mid = StagePoint {
            a: pd_mid.dynamics_jacobian(v),
            running_gradient: cost.running_gradient(t_mid, &x_mid),
        };
        let here = StagePoint {
            a: pd_k.dynamics_jacobian(v),
            running_gradient: k_gradient,
        };
        let rho1 = rho[k + 1];
        let omega1 = match omega.as_deref() {
            Some(o) => o[k + 1],
            None => SMatrix::zeros(),
        };
        let om = |o: SMatrix<f64, NX, NX>| if with_omega { Some(o) } else { None };
        let rates = |point: &StagePoint<NX>,
                     second: &[f64],
                     r: &SVector<f64, NX>,
                     o: SMatrix<f64, NX, NX>| {
            adjoint_rates(cost, point, second, pairs, v, r, om(o).as_ref())
        };
        let (r1, o1) = rates(&next, &workspace.next, &rho1, omega1);
        let (r2, o2) = rates(
            &mid,
            &workspace.mid,
            &(rho1 - r1 * (dt / 2.0)),
            omega1 - o1 * (dt / 2.0),
        );
        let (r3, o3) = rates(
            &mid,
            &workspace.mid,
            &(rho1 - r2 * (dt / 2.0)),
            omega1 - o2 * (dt / 2.0),
        );
        let (r4, o4) = rates(
            &here,
            &workspace.current,
            &(rho1 - r3 * dt),
            omega1 - o3 * dt,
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
        next_gradient = k_gradient;
        std::mem::swap(&mut workspace.next, &mut workspace.current);
    }
    Ok(())
}
