//! Fixed-step RK4: the state forward, the adjoints ρ and Ω backward on the same grid.
//!
//! Both passes work on caller-owned slices, so a controller that keeps its buffers
//! performs no allocation. A [`Simulator`] carries what every pass shares: the model,
//! the cost and the step dt.

mod closed_loop;

use crate::control_law::ControlLaw;
use crate::cost::Cost;
use crate::error::Error;
use crate::layout::{DerivativeLayout, DriftAndFields, DynamicsEntries, SMALL_MODEL_STATES};
use crate::system::ControlAffine;
use nalgebra::{SMatrix, SVector};

/// Whether every entry of `m` is finite, as one pass without a branch per entry (and
/// without a chain of dependent additions), which the compiler vectorizes.
#[inline(always)]
fn all_finite<const R: usize, const C: usize>(m: &SMatrix<f64, R, C>) -> bool {
    m.as_slice()
        .iter()
        .fold(true, |finite, v| finite & v.is_finite())
}

/// The model, the cost and the integration step that every pass here shares.
pub(crate) struct Simulator<'a, M, C> {
    pub(crate) model: &'a M,
    pub(crate) cost: &'a C,
    pub(crate) dt: f64,
}

/// What a forward simulation writes down besides the states, and where its running
/// cost starts.
#[derive(Default)]
pub(crate) struct Record<'a> {
    /// The running cost of the steps before `states[0]` (if this continues a rollout).
    pub(crate) running_start: f64,
    /// If given (one more entry than controls): the running cost accumulated before
    /// each node.
    pub(crate) cumulative: Option<&'a mut [f64]>,
    /// If given (one entry per control): each step's own running cost, as added — what
    /// lets the next control step reuse this rollout exactly.
    pub(crate) increments: Option<&'a mut [f64]>,
}

/// What the backward pass fills at every node: g and h, the Jacobian entries of the
/// workspace's layout (`layout.jacobian_len()` per node, node after node),
/// Dₓl(t_k, x_k)ᵀ, ρ and (for second order) Ω.
pub(crate) struct AdjointTrajectory<'a, const NX: usize, const NU: usize> {
    pub(crate) node_points: &'a mut [DriftAndFields<NX, NU>],
    pub(crate) node_jacobians: &'a mut [f64],
    pub(crate) node_gradients: &'a mut [SVector<f64, NX>],
    pub(crate) rho: &'a mut [SVector<f64, NX>],
    pub(crate) omega: Option<&'a mut [SMatrix<f64, NX, NX>]>,
}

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
    let control = |t: f64, x: &SVector<f64, NX>| {
        let u = law.control(k, t, x);
        if all_finite(&u) {
            Ok(u)
        } else {
            Err(Error::PolicyNotFinite { time: t })
        }
    };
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

/// The layout of the model's derivatives ([`DerivativeLayout`]) and the backward
/// pass's buffers for the current step: the second derivatives and Dₓf₁ at its two
/// ends and its midpoint, and the midpoint's Jacobian entries. Allocated once.
#[derive(Clone, Debug)]
pub(crate) struct AdjointWorkspace<const NX: usize> {
    pub(crate) layout: DerivativeLayout,
    second_next: Vec<f64>,
    second_here: Vec<f64>,
    second_mid: Vec<f64>,
    /// Dₓf₁ at the two ends and the midpoint (see [`DerivativeLayout::dynamics_jacobian`]).
    dynamics_next: SMatrix<f64, NX, NX>,
    dynamics_here: SMatrix<f64, NX, NX>,
    dynamics_mid: SMatrix<f64, NX, NX>,
    jacobian_mid: Vec<f64>,
    /// The second derivatives of f₁ (with the step's control) on the pairs' rows at the
    /// two ends and the midpoint.
    rows_next: Vec<f64>,
    rows_here: Vec<f64>,
    rows_mid: Vec<f64>,
    /// Ω̇ at the four RK4 stages, a stage's Ω, and ΩDₓf₁.
    stage_rates: [SMatrix<f64, NX, NX>; 4],
    stage: SMatrix<f64, NX, NX>,
    product: SMatrix<f64, NX, NX>,
}

impl<const NX: usize> AdjointWorkspace<NX> {
    pub(crate) fn new<M: ControlAffine<NX, NU>, const NU: usize>(model: &M) -> Self {
        let layout = DerivativeLayout::new(model);
        let (second, jacobian, rows) = (
            layout.second_len(),
            layout.jacobian_len(),
            layout.second_rows_len(),
        );
        AdjointWorkspace {
            second_next: vec![0.0; second],
            second_here: vec![0.0; second],
            second_mid: vec![0.0; second],
            dynamics_next: SMatrix::zeros(),
            dynamics_here: SMatrix::zeros(),
            dynamics_mid: SMatrix::zeros(),
            jacobian_mid: vec![0.0; jacobian],
            rows_next: vec![0.0; rows],
            rows_here: vec![0.0; rows],
            rows_mid: vec![0.0; rows],
            stage_rates: [SMatrix::zeros(); 4],
            stage: SMatrix::zeros(),
            product: SMatrix::zeros(),
            layout,
        }
    }
}

/// What the adjoint rates need at one point of a step, computed once for all the RK4
/// stages that use the point: Dₓf₁ and (for Ω) its second derivatives on the pairs'
/// rows, both with the step's control, ∇ℓ and (for Ω) ∇²ℓ.
struct StagePoint<'a, const NX: usize> {
    a: &'a SMatrix<f64, NX, NX>,
    running_gradient: SVector<f64, NX>,
    running_hessian: &'a SMatrix<f64, NX, NX>,
    second_rows: &'a [f64],
}

/// ρ̇ = −∇ℓ − Dₓf₁ᵀρ at one point, over the entries of Dₓf₁ that can be nonzero (and
/// are nonzero here).
#[inline(always)]
fn rho_rate<const NX: usize>(
    point: &StagePoint<'_, NX>,
    entries: DynamicsEntries<'_>,
    rho: &SVector<f64, NX>,
) -> SVector<f64, NX> {
    let mut a_t_rho = SVector::<f64, NX>::zeros();
    match entries {
        DynamicsEntries::Dense => {
            // Column i of Dₓf₁ is `.data.0[i]`.
            for (i, column) in point.a.data.0.iter().enumerate() {
                for (k, &a_ki) in column.iter().enumerate() {
                    if a_ki != 0.0 {
                        a_t_rho[i] += a_ki * rho[k];
                    }
                }
            }
        }
        DynamicsEntries::Listed(positions) => {
            for (&a_ki, &(k, i)) in point.a.as_slice().iter().zip(positions) {
                if a_ki != 0.0 {
                    a_t_rho[i] += a_ki * rho[k];
                }
            }
        }
    }
    let mut rho_dot = SVector::<f64, NX>::zeros();
    for ((out, g), a) in rho_dot
        .as_mut_slice()
        .iter_mut()
        .zip(point.running_gradient.as_slice())
        .zip(a_t_rho.as_slice())
    {
        *out = -g - a;
    }
    rho_dot
}

/// Ω̇ = −Dₓf₁ᵀΩ − ΩDₓf₁ − ∇²ℓ − Σᵢ ρᵢ D²ₓf₁ⁱ at one point into `rate`, the last term
/// contracted from the point's second derivatives on the layout's pairs; `product`
/// is scratch for M = ΩDₓf₁.
///
/// M is formed column by column over the entries of Dₓf₁ that can be nonzero (and are
/// nonzero here), Σₖ Ω[:, k]·aₖᵢ; Dₓf₁ᵀΩ is Mᵀ, Ω being symmetric.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn omega_rate<M: ControlAffine<NX, NU>, const NX: usize, const NU: usize>(
    model: &M,
    point: &StagePoint<'_, NX>,
    entries: DynamicsEntries<'_>,
    layout: &DerivativeLayout,
    rho: &SVector<f64, NX>,
    omega: &SMatrix<f64, NX, NX>,
    product: &mut SMatrix<f64, NX, NX>,
    rate: &mut SMatrix<f64, NX, NX>,
) {
    product.as_mut_slice().fill(0.0);
    match entries {
        DynamicsEntries::Dense => {
            for (i, a_column) in point.a.data.0.iter().enumerate() {
                for (k, &a_ki) in a_column.iter().enumerate() {
                    if a_ki != 0.0 {
                        add_scaled_column(product, omega, k, i, a_ki);
                    }
                }
            }
        }
        DynamicsEntries::Listed(positions) => {
            for (&a_ki, &(k, i)) in point.a.as_slice().iter().zip(positions) {
                if a_ki != 0.0 {
                    add_scaled_column(product, omega, k, i, a_ki);
                }
            }
        }
    }
    // Entry (r, c) of a matrix is `.data.0[c][r]`: columns as arrays of known length,
    // so these loops unroll and vectorize without bounds checks (cheaper, even on 12
    // states, than one triangle mirrored).
    let (p, h) = (&product.data.0, &point.running_hessian.data.0);
    let entries = &mut rate.data.0;
    for c in 0..NX {
        for r in 0..NX {
            entries[c][r] = -(p[r][c] + p[c][r]) - h[c][r];
        }
    }
    let mut subtract = |i: usize, j: usize, s: f64| {
        entries[j][i] -= s;
        if i != j {
            entries[i][j] -= s;
        }
    };
    if !(layout.structured_second()
        && model.structured_weighted_pairs(point.second_rows, rho, &mut subtract))
    {
        layout.for_each_weighted_pair(point.second_rows, rho, subtract);
    }
}

/// Column `i` of `product` += column `k` of `omega` · `a`, the columns as arrays of
/// known length (one bounds check each).
#[inline(always)]
fn add_scaled_column<const NX: usize>(
    product: &mut SMatrix<f64, NX, NX>,
    omega: &SMatrix<f64, NX, NX>,
    k: usize,
    i: usize,
    a: f64,
) {
    let column = &omega.data.0[k];
    let target = &mut product.data.0[i];
    for j in 0..NX {
        target[j] += column[j] * a;
    }
}

/// `out` = `base` − `rate`·`h`, entry by entry: an RK4 stage's state of Ω.
fn stage_input<const NX: usize>(
    base: &SMatrix<f64, NX, NX>,
    rate: &SMatrix<f64, NX, NX>,
    h: f64,
    out: &mut SMatrix<f64, NX, NX>,
) {
    for ((o, b), r) in out
        .as_mut_slice()
        .iter_mut()
        .zip(base.as_slice())
        .zip(rate.as_slice())
    {
        *o = b - r * h;
    }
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

/// Dₓf₁ = Dₓg + Σᵢ vᵢ·Dₓhᵢ from a point's stored Jacobian entries into `out`, densely or
/// on the listed positions as `entries` says: the model's straight-line sums where it has
/// them, the layout's term lists otherwise (the same numbers).
#[inline(always)]
fn dynamics_jacobian<M: ControlAffine<NX, NU>, const NX: usize, const NU: usize>(
    model: &M,
    layout: &DerivativeLayout,
    entries: DynamicsEntries<'_>,
    jacobian: &[f64],
    v: &SVector<f64, NU>,
    out: &mut SMatrix<f64, NX, NX>,
) {
    if matches!(entries, DynamicsEntries::Dense) {
        match model.structured_dynamics_jacobian(jacobian, v) {
            Some(a) => *out = a,
            None => layout.dynamics_jacobian(jacobian, v, out),
        }
    } else {
        let listed = layout.dynamics_values();
        if !model.structured_dynamics_entries(jacobian, v, &mut out.as_mut_slice()[..listed]) {
            layout.dynamics_jacobian(jacobian, v, out);
        }
    }
}

/// A·w for Dₓf₁ stored as [`DerivativeLayout::dynamics_jacobian`] writes it (densely,
/// or one value per listed position).
#[inline(always)]
fn dynamics_times<const NX: usize>(
    a: &SMatrix<f64, NX, NX>,
    entries: DynamicsEntries<'_>,
    w: &SVector<f64, NX>,
) -> SVector<f64, NX> {
    match entries {
        DynamicsEntries::Dense => a * w,
        DynamicsEntries::Listed(positions) => {
            let mut out = SVector::<f64, NX>::zeros();
            for (&a_ki, &(k, i)) in a.as_slice().iter().zip(positions) {
                out[k] += a_ki * w[i];
            }
            out
        }
    }
}

impl<M, C> Simulator<'_, M, C> {
    /// δxᵀΩ(t_k)δx without Ω's Σᵢ ρᵢ·D²ₓf₁ⁱ term, for δx(t_k) = `delta`:
    /// δx(t_f)ᵀ∇²m·δx(t_f) + ∫ δxᵀ∇²ℓ·δx dt along δẋ = Dₓf₁·δx, by Heun's method on the
    /// grid (Dₓf₁ at the nodes from the stored Jacobian entries, with each step's own
    /// control; the last node with the last step's) and the trapezoid rule. Node 0 is
    /// at absolute time `t0`. Allocates nothing.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn gauss_newton_omega<const NX: usize, const NU: usize>(
        &self,
        t0: f64,
        k: usize,
        delta: &SVector<f64, NX>,
        controls: &[SVector<f64, NU>],
        states: &[SVector<f64, NX>],
        node_jacobians: &[f64],
        layout: &DerivativeLayout,
    ) -> f64
    where
        M: ControlAffine<NX, NU>,
        C: Cost<NX, NU>,
    {
        let (cost, dt) = (self.cost, self.dt);
        let n = controls.len();
        let entries =
            layout.dynamics_entries(const { crate::layout::dense_dynamics::<M, NX, NU>() });
        let len = layout.jacobian_len();
        let constant = cost.constant_state_cost_hessian();
        // A constant diagonal ∇²ℓ (a diagonal Q) weighs entry by entry.
        let diagonal = constant
            .filter(|h| (0..NX).all(|c| (0..NX).all(|r| r == c || h[(r, c)] == 0.0)))
            .map(|h| h.diagonal());
        let weighted = |j: usize, w: &SVector<f64, NX>| match (diagonal, constant) {
            (Some(d), _) => w.dot(&d.component_mul(w)),
            (None, Some(h)) => w.dot(&(h * w)),
            (None, None) => {
                let (_, h) = cost.state_cost_gradient_hessian(t0 + j as f64 * dt, &states[j]);
                w.dot(&(h * w))
            }
        };
        let jacobian_at = |j: usize, a: &mut SMatrix<f64, NX, NX>| {
            let jacobian = &node_jacobians[j * len..(j + 1) * len];
            dynamics_jacobian(
                self.model,
                layout,
                entries,
                jacobian,
                &controls[j.min(n - 1)],
                a,
            );
        };
        // Dₓf₁ at node j is `a[j % 2]` (no copy from one step to the next).
        let mut a = [SMatrix::<f64, NX, NX>::zeros(); 2];
        jacobian_at(k, &mut a[k % 2]);
        let mut w = *delta;
        let mut integral = 0.0;
        let mut here = weighted(k, &w);
        for j in k..n {
            let [even, odd] = &mut a;
            let (a_here, a_next) = if j % 2 == 0 {
                (&*even, odd)
            } else {
                (&*odd, even)
            };
            let r1 = dynamics_times(a_here, entries, &w);
            jacobian_at(j + 1, a_next);
            let r2 = dynamics_times(a_next, entries, &(w + r1 * dt));
            w += (r1 + r2) * (dt / 2.0);
            let next = weighted(j + 1, &w);
            integral += (here + next) * (dt / 2.0);
            here = next;
        }
        let (_, terminal) = cost.terminal_cost_gradient_hessian(t0 + n as f64 * dt, &states[n]);
        integral + w.dot(&(terminal * w))
    }

    /// ∇ℓ at (t, x), and ∇²ℓ into `hessian` unless the pass has a fixed one (a
    /// constant ∇²ℓ, or none needed).
    #[inline(always)]
    fn running_derivatives<const NX: usize, const NU: usize>(
        &self,
        t: f64,
        x: &SVector<f64, NX>,
        fixed_hessian: bool,
        hessian: &mut SMatrix<f64, NX, NX>,
    ) -> SVector<f64, NX>
    where
        M: ControlAffine<NX, NU>,
        C: Cost<NX, NU>,
    {
        if fixed_hessian {
            self.cost.state_cost_gradient(t, x)
        } else {
            let (gradient, h) = self.cost.state_cost_gradient_hessian(t, x);
            *hessian = h;
            gradient
        }
    }

    /// Integrates ρ (and, if `out.omega` is given, Ω) backward with RK4 from
    /// ρ(t_f) = ∇m, Ω(t_f) = ∇²m on the grid of `states` (node 0 at absolute time
    /// `t0`), filling every node of `out`.
    ///
    /// The model's derivatives are evaluated once per node and once per step midpoint,
    /// only the entries of the workspace's layout: the Jacobian entries and for Ω the
    /// second derivatives, contracted with each RK4 stage's ρ; so are ∇ℓ and (for Ω)
    /// ∇²ℓ.
    #[inline(always)]
    pub(crate) fn adjoints<const NX: usize, const NU: usize>(
        &self,
        t0: f64,
        controls: &[SVector<f64, NU>],
        states: &[SVector<f64, NX>],
        out: AdjointTrajectory<'_, NX, NU>,
        workspace: &mut AdjointWorkspace<NX>,
    ) -> Result<(), Error>
    where
        M: ControlAffine<NX, NU>,
        C: Cost<NX, NU>,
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
            dynamics_next,
            dynamics_here,
            dynamics_mid,
            jacobian_mid,
            rows_next,
            rows_here,
            rows_mid,
            stage_rates,
            stage,
            product,
        } = workspace;
        let layout: &DerivativeLayout = layout;
        let dynamics_entries =
            layout.dynamics_entries(const { crate::layout::dense_dynamics::<M, NX, NU>() });
        let n = controls.len();
        let with_omega = omega.is_some();
        let entries = layout.jacobian_len();
        let t_final = t0 + n as f64 * dt;
        let symmetric_hessians = cost.has_symmetric_hessians();
        node_points[n] = layout.evaluate(model, &states[n], &mut node_jacobians[n * entries..]);
        if with_omega {
            layout.evaluate_second(model, &states[n], second_next);
        }
        // ∇²ℓ read in place where the pass needs none (ρ only) or the cost's is constant.
        let no_hessian = SMatrix::<f64, NX, NX>::zeros();
        let fixed_hessian = if with_omega {
            cost.constant_state_cost_hessian()
        } else {
            Some(&no_hessian)
        };
        let fixed = fixed_hessian.is_some();
        let (mut next_hessian, mut k_hessian, mut mid_hessian) =
            (SMatrix::zeros(), SMatrix::zeros(), SMatrix::zeros());
        node_gradients[n] = self.running_derivatives(t_final, &states[n], fixed, &mut next_hessian);
        if let Some(omega) = omega.as_deref_mut() {
            let (terminal_gradient, terminal_hessian) =
                cost.terminal_cost_gradient_hessian(t_final, &states[n]);
            rho[n] = terminal_gradient;
            omega[n] = terminal_hessian;
        } else {
            rho[n] = cost.terminal_cost_gradient(t_final, &states[n]);
        }
        for k in (0..n).rev() {
            let v = &controls[k];
            let (t_k, t_mid) = (t0 + k as f64 * dt, t0 + (k as f64 + 0.5) * dt);
            let (x_k, x_next) = (&states[k], &states[k + 1]);
            let (jacobians_k, jacobians_next) =
                node_jacobians[k * entries..(k + 2) * entries].split_at_mut(entries);
            node_points[k] = layout.evaluate(model, x_k, jacobians_k);
            if with_omega {
                layout.evaluate_second(model, x_k, second_here);
            }
            let (point_k, point_next) = (&node_points[k], &node_points[k + 1]);
            let x_mid = hermite_midpoint(
                x_k,
                x_next,
                &point_k.dynamics(v),
                &point_next.dynamics(v),
                dt,
            );
            layout.evaluate(model, &x_mid, jacobian_mid);
            if with_omega {
                layout.evaluate_second(model, &x_mid, second_mid);
            }
            let k_gradient = self.running_derivatives(t_k, x_k, fixed, &mut k_hessian);
            let mid_gradient = self.running_derivatives(t_mid, &x_mid, fixed, &mut mid_hessian);
            let dynamics_jacobian = |jacobian: &[f64], out: &mut SMatrix<f64, NX, NX>| {
                dynamics_jacobian(model, layout, dynamics_entries, jacobian, v, out)
            };
            dynamics_jacobian(jacobians_next, dynamics_next);
            dynamics_jacobian(jacobian_mid, dynamics_mid);
            dynamics_jacobian(jacobians_k, dynamics_here);
            if with_omega {
                // The model's straight-line sums where it has them (the same numbers).
                let structured = layout.structured_second();
                let second_rows = |second: &[f64], rows: &mut [f64]| {
                    if !(structured && model.structured_second_rows(second, v, rows)) {
                        layout.second_with_control(second, v, rows);
                    }
                };
                second_rows(second_next, rows_next);
                second_rows(second_mid, rows_mid);
                second_rows(second_here, rows_here);
            }
            let next = StagePoint {
                a: dynamics_next,
                running_gradient: node_gradients[k + 1],
                running_hessian: fixed_hessian.unwrap_or(&next_hessian),
                second_rows: rows_next,
            };
            let mid = StagePoint {
                a: dynamics_mid,
                running_gradient: mid_gradient,
                running_hessian: fixed_hessian.unwrap_or(&mid_hessian),
                second_rows: rows_mid,
            };
            let here = StagePoint {
                a: dynamics_here,
                running_gradient: k_gradient,
                running_hessian: fixed_hessian.unwrap_or(&k_hessian),
                second_rows: rows_here,
            };
            let rho1 = rho[k + 1];
            let r1 = rho_rate(&next, dynamics_entries, &rho1);
            let r2 = rho_rate(&mid, dynamics_entries, &(rho1 - r1 * (dt / 2.0)));
            let r3 = rho_rate(&mid, dynamics_entries, &(rho1 - r2 * (dt / 2.0)));
            let r4 = rho_rate(&here, dynamics_entries, &(rho1 - r3 * dt));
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
                // A small model's stage matrices as locals, which the compiler keeps in
                // registers; a larger one's in the workspace.
                let mut local_rates = [SMatrix::<f64, NX, NX>::zeros(); 4];
                let (mut local_stage, mut local_product) = (SMatrix::zeros(), SMatrix::zeros());
                let ([o1, o2, o3, o4], stage, product) = if NX <= SMALL_MODEL_STATES {
                    (&mut local_rates, &mut local_stage, &mut local_product)
                } else {
                    (&mut *stage_rates, &mut *stage, &mut *product)
                };
                let rate = |point: &StagePoint<'_, NX>,
                            r: &SVector<f64, NX>,
                            o: &SMatrix<f64, NX, NX>,
                            product: &mut SMatrix<f64, NX, NX>,
                            out: &mut SMatrix<f64, NX, NX>| {
                    omega_rate(model, point, dynamics_entries, layout, r, o, product, out)
                };
                rate(&next, &rho1, omega1, product, o1);
                stage_input(omega1, o1, dt / 2.0, stage);
                rate(&mid, &(rho1 - r1 * (dt / 2.0)), stage, product, o2);
                stage_input(omega1, o2, dt / 2.0, stage);
                rate(&mid, &(rho1 - r2 * (dt / 2.0)), stage, product, o3);
                stage_input(omega1, o3, dt, stage);
                rate(&here, &(rho1 - r3 * dt), stage, product, o4);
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
                // With exactly symmetric Hessians of ℓ and m, every stage rate is
                // (−(M + Mᵀ) with M = ΩDₓf₁, the pair terms mirrored), so Ω stays
                // symmetric bit for bit and (Ω + Ωᵀ)/2 would return it unchanged.
                if !symmetric_hessians {
                    *o = (*o + o.transpose()) * 0.5;
                }
                if !all_finite(o) {
                    return Err(Error::Diverged {
                        what: "adjoint Ω",
                        time: t_k,
                    });
                }
            }
            rho[k] = rho_k;
            node_gradients[k] = k_gradient;
            if !fixed {
                next_hessian = k_hessian;
            }
            std::mem::swap(second_next, second_here);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cost::QuadraticCost;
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
