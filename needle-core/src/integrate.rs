//! Fixed-step RK4: the state forward, the adjoints ρ and Ω backward on the same grid.
//!
//! Both passes work on caller-owned slices, so a controller that keeps its buffers
//! performs no allocation.

use crate::cost::QuadraticCost;
use crate::derivatives::{Derivatives, PointDerivatives, weighted_pair_value};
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
    simulate_recorded(model, cost, t0, dt, controls, states, 0.0, cumulative, None)
}

/// As [`simulate`], with the running cost starting from `running_start` (the steps
/// before `states[0]`, if this continues a rollout) and, if `increments` is given (one
/// entry per control), each step's own running cost written down as it is added —
/// what lets the next control step reuse this rollout exactly.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub(crate) fn simulate_recorded<S, const NX: usize, const NU: usize>(
    model: &S,
    cost: &QuadraticCost<NX, NU>,
    t0: f64,
    dt: f64,
    controls: &[SVector<f64, NU>],
    states: &mut [SVector<f64, NX>],
    running_start: f64,
    cumulative: Option<&mut [f64]>,
    increments: Option<&mut [f64]>,
) -> Result<f64, Error>
where
    S: ControlAffine<NX, NU>,
{
    let never = |_| false;
    let running = running_until(
        model,
        cost,
        t0,
        dt,
        controls,
        states,
        running_start,
        cumulative,
        increments,
        never,
    )?
    .expect("a rollout that never gives up runs to the end");
    let n = controls.len();
    plus_terminal(cost, t0 + n as f64 * dt, running, &states[n], "cost")
}

/// J = `running` + m(x(t_f)), or [`Error::Diverged`] for `what` at `t_final`.
pub(crate) fn plus_terminal<const NX: usize, const NU: usize>(
    cost: &QuadraticCost<NX, NU>,
    t_final: f64,
    running: f64,
    final_state: &SVector<f64, NX>,
    what: &'static str,
) -> Result<f64, Error> {
    let j = running + cost.terminal(t_final, final_state);
    if !j.is_finite() {
        return Err(Error::Diverged {
            what,
            time: t_final,
        });
    }
    Ok(j)
}

/// Simulates a line-search candidate as [`simulate`] does and returns `prefix + J`,
/// unless the running cost accumulated so far already shows that it cannot be
/// wanted: `Ok(None)` as soon as `prefix + ∫₀ᵗ l` makes `wanted` false.
///
/// `wanted` must be monotone — once false for a value, false for every larger one.
/// Giving up early is exact only if every running-cost increment is nonnegative in
/// floating point ([`QuadraticCost::has_nonnegative_terms`]): then the partial sums
/// never decrease and the final `prefix + J` is at least every one of them, so a
/// candidate abandoned here would have been rejected after the full simulation too.
/// For other costs this simulates to the end and applies `wanted` only to the result.
/// `increments`, if given, receives each step's running cost as [`simulate_recorded`]'s.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub(crate) fn simulate_candidate<S, const NX: usize, const NU: usize>(
    model: &S,
    cost: &QuadraticCost<NX, NU>,
    t0: f64,
    dt: f64,
    controls: &[SVector<f64, NU>],
    states: &mut [SVector<f64, NX>],
    prefix: f64,
    increments: Option<&mut [f64]>,
    wanted: impl Fn(f64) -> bool,
) -> Result<Option<f64>, Error>
where
    S: ControlAffine<NX, NU>,
{
    let give_up_early = cost.has_nonnegative_terms();
    let give_up = |running: f64| give_up_early && !wanted(prefix + running);
    let Some(running) = running_until(
        model, cost, t0, dt, controls, states, 0.0, None, increments, give_up,
    )?
    else {
        return Ok(None);
    };
    let n = controls.len();
    let j = plus_terminal(cost, t0 + n as f64 * dt, running, &states[n], "cost")?;
    let total = prefix + j;
    Ok(wanted(total).then_some(total))
}

/// The running-cost rollout behind every simulation here, from `running_start`:
/// `Ok(None)` as soon as `give_up` holds for the running cost accumulated so far
/// (checked after each step).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn running_until<S, const NX: usize, const NU: usize>(
    model: &S,
    cost: &QuadraticCost<NX, NU>,
    t0: f64,
    dt: f64,
    controls: &[SVector<f64, NU>],
    states: &mut [SVector<f64, NX>],
    running_start: f64,
    mut cumulative: Option<&mut [f64]>,
    mut increments: Option<&mut [f64]>,
    give_up: impl Fn(f64) -> bool,
) -> Result<Option<f64>, Error>
where
    S: ControlAffine<NX, NU>,
{
    let mut running = running_start;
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
        let increment = (l1 + 2.0 * (l2 + l3) + l4) * (dt / 6.0) + cost.control_energy(u) * dt;
        if let Some(record) = increments.as_deref_mut() {
            record[k] = increment;
        }
        running += increment;
        if !all_finite(&next) {
            return Err(Error::Diverged {
                what: "state",
                time: t + dt,
            });
        }
        states[k + 1] = next;
        if give_up(running) {
            return Ok(None);
        }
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
    Ok(Some(running))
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
    let never = |_| false;
    let running = running_until(plant, cost, t, dt, applied, states, 0.0, None, None, never);
    let running = running.map(|r| r.expect("a rollout that never gives up runs to the end"));
    running.map_err(|e| match e {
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
///
/// The products skip the entries of Dₓf₁ that are zero at this point (most of a
/// mechanical model's Jacobian); ΩDₓf₁ is formed by contiguous columns and Dₓf₁ᵀΩ is its
/// transpose, Ω being symmetric.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn adjoint_rates<const NX: usize, const NU: usize>(
    cost: &QuadraticCost<NX, NU>,
    point: &StagePoint<NX>,
    second: &[f64],
    pairs: &[(usize, usize)],
    v: &SVector<f64, NU>,
    rho: &SVector<f64, NX>,
    omega: Option<&SMatrix<f64, NX, NX>>,
) -> (SVector<f64, NX>, SMatrix<f64, NX, NX>) {
    let a = &point.a;
    let mut a_t_rho = SVector::<f64, NX>::zeros();
    // Ω·Dₓf₁ column by column, Σₖ Ω[:, k]·aₖᵢ over the nonzero aₖᵢ: it is (Dₓf₁ᵀΩ)ᵀ for
    // the symmetric Ω, with contiguous columns.
    let mut omega_a = SMatrix::<f64, NX, NX>::zeros();
    for i in 0..NX {
        for k in 0..NX {
            let a_ki = a[(k, i)];
            if a_ki == 0.0 {
                continue;
            }
            a_t_rho[i] += a_ki * rho[k];
            if let Some(omega) = omega {
                let column = omega.column(k);
                let mut target = omega_a.column_mut(i);
                for j in 0..NX {
                    target[j] += column[j] * a_ki;
                }
            }
        }
    }
    let rho_dot = -point.running_gradient - a_t_rho;
    let omega_dot = match omega {
        Some(_) => {
            let mut rate = -(omega_a.transpose() + omega_a) - cost.q();
            for (p, &(i, j)) in pairs.iter().enumerate() {
                let s = weighted_pair_value(second, p, rho, v);
                rate[(i, j)] -= s;
                if i != j {
                    rate[(j, i)] -= s;
                }
            }
            rate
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
/// `omega[k]`), `node_derivatives[k]` and `node_gradients[k]` = Dₓl(t_k, x_k)ᵀ for every
/// node.
///
/// The model's derivatives are evaluated once per node and once per step midpoint:
/// Jacobians, and for Ω the second derivatives on `hessian_pairs` (the model's
/// structural sparsity, [`Derivatives::hessian_pairs`]) into `workspace`, contracted
/// with each RK4 stage's ρ.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub(crate) fn adjoints<S, const NX: usize, const NU: usize>(
    model: &S,
    cost: &QuadraticCost<NX, NU>,
    t0: f64,
    dt: f64,
    controls: &[SVector<f64, NU>],
    states: &[SVector<f64, NX>],
    node_derivatives: &mut [PointDerivatives<NX, NU>],
    node_gradients: &mut [SVector<f64, NX>],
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
    let symmetric_weights = cost.has_exactly_symmetric_state_weights();
    node_derivatives[n] = model.point_derivatives(&states[n]);
    model.pair_second_derivatives_at(&states[n], pairs, &mut workspace.next);
    node_gradients[n] = cost.running_gradient(t_final, &states[n]);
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
        let (pd_k, pd_next) = (&node_derivatives[k], &node_derivatives[k + 1]);
        let x_mid = hermite_midpoint(x_k, x_next, &pd_k.dynamics(v), &pd_next.dynamics(v), dt);
        let pd_mid = model.point_derivatives(&x_mid);
        model.pair_second_derivatives_at(&x_mid, pairs, &mut workspace.mid);
        let k_gradient = cost.running_gradient(t_k, x_k);
        let next = StagePoint {
            a: pd_next.dynamics_jacobian(v),
            running_gradient: node_gradients[k + 1],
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
            // With Q and P₁ exactly symmetric, every stage rate is (−(M + Mᵀ) with
            // M = ΩDₓf₁, the pair terms mirrored), so Ω stays symmetric bit for bit and
            // (Ω + Ωᵀ)/2 would return it unchanged.
            let o = if symmetric_weights {
                o
            } else {
                (o + o.transpose()) * 0.5
            };
            if !all_finite(&o) {
                return Err(Error::Diverged {
                    what: "adjoint Ω",
                    time: t_k,
                });
            }
            omega[k] = o;
        }
        node_gradients[k] = k_gradient;
        std::mem::swap(&mut workspace.next, &mut workspace.current);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_models::Pendulum;
    use nalgebra::{Matrix2, Vector1, Vector2};

    fn cost(q: Matrix2<f64>) -> QuadraticCost<2, 1> {
        QuadraticCost::new(
            q,
            SMatrix::from_element(0.2),
            Matrix2::identity(),
            Vector2::zeros(),
        )
        .unwrap()
    }

    /// The candidate's total, or `None`, must be what the full simulation and the bound
    /// decide, bit for bit, whether or not the simulation stopped early.
    #[test]
    fn a_candidate_abandoned_early_would_have_been_rejected_at_the_end() {
        let diagonal = cost(Matrix2::new(3.0, 0.0, 0.0, 1.0));
        let coupled = cost(Matrix2::new(3.0, 0.5, 0.5, 1.0));
        assert!(diagonal.has_nonnegative_terms());
        assert!(!coupled.has_nonnegative_terms());
        let controls: Vec<_> = (0..100)
            .map(|k| Vector1::new((k as f64 * 0.37).sin() * 2.0))
            .collect();
        let x0 = Vector2::new(2.5, -1.0);
        let prefix = 0.75;
        for cost in [&diagonal, &coupled] {
            let mut states = vec![x0; 101];
            let full = simulate(&Pendulum, cost, 0.3, 0.01, &controls, &mut states, None).unwrap();
            for fraction in [0.0, 0.1, 0.5, 0.99, 1.0, 1.01, 2.0] {
                let bound = prefix + full * fraction;
                let mut trial = vec![Vector2::new(f64::NAN, f64::NAN); 101];
                trial[0] = x0;
                let got = simulate_candidate(
                    &Pendulum,
                    cost,
                    0.3,
                    0.01,
                    &controls,
                    &mut trial,
                    prefix,
                    None,
                    |j| j < bound,
                )
                .unwrap();
                let expected = prefix + full;
                assert_eq!(got, (expected < bound).then_some(expected), "bound {bound}");
                let stopped_early = trial[100][0].is_nan();
                assert_eq!(
                    stopped_early,
                    cost.has_nonnegative_terms() && fraction < 0.99,
                    "fraction {fraction}"
                );
            }
        }
    }
}
