//! The forward pass: the state and the running cost by RK4, for a rollout, a
//! line-search candidate that may be abandoned early, a closed loop under a feedback
//! law, and a plant advanced over one sample.

use super::{Record, Simulator, all_finite};
use crate::control_law::ControlLaw;
use crate::cost::Cost;
use crate::error::Error;
use crate::system::ControlAffine;
use nalgebra::SVector;

impl<M, C> Simulator<'_, M, C> {
    /// Simulates x forward from `states[0]` with `controls[k]` on step k (node 0 at
    /// absolute time `t0`) and returns J = ∫ l dt + m(x(t_f)), the running cost
    /// integrated by RK4 alongside the state, as `record` asks.
    ///
    /// `states` has one more entry than `controls`.
    #[inline(always)]
    pub(crate) fn simulate<L, const NX: usize, const NU: usize>(
        &self,
        t0: f64,
        controls: &L,
        states: &mut [SVector<f64, NX>],
        record: Record<'_>,
    ) -> Result<f64, Error>
    where
        M: ControlAffine<NX, NU>,
        C: Cost<NX, NU>,
        L: ControlLaw<NX, NU> + ?Sized,
    {
        let never = |_| false;
        let running = self
            .running_until(t0, controls, states, record, never)?
            .expect("a rollout that never gives up runs to the end");
        let n = controls.cells();
        self.plus_terminal(t0 + n as f64 * self.dt, running, &states[n], "cost")
    }

    /// J = `running` + m(x(t_f)), or [`Error::Diverged`] for `what` at `t_final`.
    pub(crate) fn plus_terminal<const NX: usize, const NU: usize>(
        &self,
        t_final: f64,
        running: f64,
        final_state: &SVector<f64, NX>,
        what: &'static str,
    ) -> Result<f64, Error>
    where
        M: ControlAffine<NX, NU>,
        C: Cost<NX, NU>,
    {
        let j = running + self.cost.terminal_cost_at(t_final, final_state);
        if !j.is_finite() {
            return Err(Error::Diverged {
                what,
                time: t_final,
            });
        }
        Ok(j)
    }

    /// Simulates a line-search candidate as [`simulate`](Self::simulate) does and
    /// returns `prefix + J`, unless the running cost accumulated so far already shows
    /// that it cannot be wanted: `Ok(None)` as soon as `prefix + ∫₀ᵗ l` makes `wanted`
    /// false.
    ///
    /// `wanted` must be monotone — once false for a value, false for every larger one.
    /// Giving up early is exact only if every running-cost increment is nonnegative in
    /// floating point ([`Cost::has_nonnegative_terms`]): then the partial sums never
    /// decrease and the final `prefix + J` is at least every one of them, so a
    /// candidate abandoned here would have been rejected after the full simulation
    /// too. For other costs this simulates to the end and applies `wanted` only to the
    /// result. `increments`, if given, receives each step's running cost.
    #[inline(always)]
    pub(crate) fn simulate_candidate<L, const NX: usize, const NU: usize>(
        &self,
        t0: f64,
        controls: &L,
        states: &mut [SVector<f64, NX>],
        prefix: f64,
        increments: Option<&mut [f64]>,
        wanted: impl Fn(f64) -> bool,
    ) -> Result<Option<f64>, Error>
    where
        M: ControlAffine<NX, NU>,
        C: Cost<NX, NU>,
        L: ControlLaw<NX, NU> + ?Sized,
    {
        let give_up_early = self.cost.has_nonnegative_terms();
        let give_up = |running: f64| give_up_early && !wanted(prefix + running);
        let record = Record {
            increments,
            ..Record::default()
        };
        let Some(running) = self.running_until(t0, controls, states, record, give_up)? else {
            return Ok(None);
        };
        let n = controls.cells();
        let j = self.plus_terminal(t0 + n as f64 * self.dt, running, &states[n], "cost")?;
        let total = prefix + j;
        Ok(wanted(total).then_some(total))
    }

    /// The running-cost rollout behind every simulation here, from
    /// `record.running_start`: `Ok(None)` as soon as `give_up` holds for the running
    /// cost accumulated so far (checked after each step).
    ///
    /// Each step adds the RK4 quadrature of ℓ at the stage points and the control cost
    /// at the step's midpoint times dt (exact for a constant u_ref).
    #[inline(always)]
    fn running_until<L, const NX: usize, const NU: usize>(
        &self,
        t0: f64,
        controls: &L,
        states: &mut [SVector<f64, NX>],
        record: Record<'_>,
        give_up: impl Fn(f64) -> bool,
    ) -> Result<Option<f64>, Error>
    where
        M: ControlAffine<NX, NU>,
        C: Cost<NX, NU>,
        L: ControlLaw<NX, NU> + ?Sized,
    {
        let (model, cost, dt) = (self.model, self.cost, self.dt);
        let Record {
            running_start,
            mut cumulative,
            mut increments,
        } = record;
        let mut running = running_start;
        let n = controls.cells();
        for k in 0..n {
            if let Some(c) = cumulative.as_deref_mut() {
                c[k] = running;
            }
            let t = t0 + k as f64 * dt;
            let x = states[k];
            let (next, increment) = if L::FEEDBACK {
                closed_loop_step(model, cost, controls, k, t, dt, &x)?
            } else {
                let u = controls.stored(k);
                let k1 = model.dynamics(&x, u);
                let x2 = x + k1 * (dt / 2.0);
                let k2 = model.dynamics(&x2, u);
                let x3 = x + k2 * (dt / 2.0);
                let k3 = model.dynamics(&x3, u);
                let x4 = x + k3 * dt;
                let k4 = model.dynamics(&x4, u);
                let next = x + (k1 + (k2 + k3) * 2.0 + k4) * (dt / 6.0);
                let l1 = cost.state_cost_at(t, &x);
                let l2 = cost.state_cost_at(t + dt / 2.0, &x2);
                let l3 = cost.state_cost_at(t + dt / 2.0, &x3);
                let l4 = cost.state_cost_at(t + dt, &x4);
                let increment = (l1 + 2.0 * (l2 + l3) + l4) * (dt / 6.0)
                    + cost.control_cost_at(t + dt / 2.0, u) * dt;
                (next, increment)
            };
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
            c[n] = running;
        }
        if !running.is_finite() {
            return Err(Error::Diverged {
                what: "running cost",
                time: t0 + n as f64 * dt,
            });
        }
        Ok(Some(running))
    }
}

/// One RK4 step of the closed loop of cell `k` of a feedback law from (t, x): the law
/// evaluated at every stage, the running cost ℓ + ½‖u − u_ref‖²_R by RK4 quadrature at
/// the stages. A non-finite control is the policy's error.
#[inline(always)]
fn closed_loop_step<M, C, L, const NX: usize, const NU: usize>(
    model: &M,
    cost: &C,
    law: &L,
    k: usize,
    t: f64,
    dt: f64,
    x: &SVector<f64, NX>,
) -> Result<(SVector<f64, NX>, f64), Error>
where
    M: ControlAffine<NX, NU>,
    C: Cost<NX, NU>,
    L: ControlLaw<NX, NU> + ?Sized,
{
    let control = |t: f64, x: &SVector<f64, NX>| finite_control(law, k, t, x);
    let (t_mid, t_end) = (t + dt / 2.0, t + dt);
    let u1 = control(t, x)?;
    let k1 = model.dynamics(x, &u1);
    let x2 = x + k1 * (dt / 2.0);
    let u2 = control(t_mid, &x2)?;
    let k2 = model.dynamics(&x2, &u2);
    let x3 = x + k2 * (dt / 2.0);
    let u3 = control(t_mid, &x3)?;
    let k3 = model.dynamics(&x3, &u3);
    let x4 = x + k3 * dt;
    let u4 = control(t_end, &x4)?;
    let k4 = model.dynamics(&x4, &u4);
    let next = x + (k1 + (k2 + k3) * 2.0 + k4) * (dt / 6.0);
    let l1 = cost.running_cost_at(t, x, &u1);
    let l2 = cost.running_cost_at(t_mid, &x2, &u2);
    let l3 = cost.running_cost_at(t_mid, &x3, &u3);
    let l4 = cost.running_cost_at(t_end, &x4, &u4);
    Ok((next, (l1 + 2.0 * (l2 + l3) + l4) * (dt / 6.0)))
}

/// Cell `k`'s control at (t, x); a non-finite one is the policy's error.
#[inline(always)]
fn finite_control<L, const NX: usize, const NU: usize>(
    law: &L,
    k: usize,
    t: f64,
    x: &SVector<f64, NX>,
) -> Result<SVector<f64, NU>, Error>
where
    L: ControlLaw<NX, NU> + ?Sized,
{
    let u = law.control(k, t, x);
    if all_finite(&u) {
        Ok(u)
    } else {
        Err(Error::PolicyNotFinite { time: t })
    }
}

/// Advances a plant over one sample under `applied` (one control per dt), from
/// `states[0]`, returning the running cost under `cost`; a divergence is the plant's.
pub(crate) fn advance_plant<P, C, const NX: usize, const NU: usize>(
    plant: &P,
    cost: &C,
    t: f64,
    dt: f64,
    applied: &[SVector<f64, NU>],
    states: &mut [SVector<f64, NX>],
) -> Result<f64, Error>
where
    P: ControlAffine<NX, NU>,
    C: Cost<NX, NU>,
{
    let plant = Simulator {
        model: plant,
        cost,
        dt,
    };
    let never = |_| false;
    let running = plant.running_until(t, applied, states, Record::default(), never);
    let running = running.map(|r| r.expect("a rollout that never gives up runs to the end"));
    running.map_err(|e| match e {
        Error::Diverged { time, .. } => Error::Diverged {
            what: "plant state",
            time,
        },
        other => other,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cost::QuadraticCost;
    use crate::test_models::Pendulum;
    use nalgebra::{Matrix2, SMatrix, Vector1, Vector2};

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
            let simulator = Simulator {
                model: &Pendulum,
                cost,
                dt: 0.01,
            };
            let mut states = vec![x0; 101];
            let full = simulator
                .simulate(0.3, &controls[..], &mut states, Record::default())
                .unwrap();
            for fraction in [0.0, 0.1, 0.5, 0.99, 1.0, 1.01, 2.0] {
                let bound = prefix + full * fraction;
                let mut trial = vec![Vector2::new(f64::NAN, f64::NAN); 101];
                trial[0] = x0;
                let got = simulator
                    .simulate_candidate(0.3, &controls[..], &mut trial, prefix, None, |j| j < bound)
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
