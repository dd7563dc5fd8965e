//! The backward pass: ρ and Ω by RK4 on the forward pass's grid, from the model's
//! derivatives at the nodes and the step midpoints, with the Gauss-Newton part of Ω
//! for a step that skips the full second-order term.

mod closed_loop;

use super::{Simulator, all_finite};
use crate::control_law::LawPoint;
use crate::cost::Cost;
use crate::error::Error;
use crate::layout::{DerivativeLayout, DriftAndFields, DynamicsEntries, SMALL_MODEL_STATES};
use crate::system::ControlAffine;
use nalgebra::{SMatrix, SVector};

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
    omega_times_dynamics(point.a, entries, omega, product);
    omega_rate_from_product(model, point, layout, rho, product, rate);
}

/// `product` = Ω·A for A stored as [`DerivativeLayout::dynamics_jacobian`] writes it
/// (densely, or one value per listed position), over its nonzero entries.
#[inline(always)]
fn omega_times_dynamics<const NX: usize>(
    a: &SMatrix<f64, NX, NX>,
    entries: DynamicsEntries<'_>,
    omega: &SMatrix<f64, NX, NX>,
    product: &mut SMatrix<f64, NX, NX>,
) {
    product.as_mut_slice().fill(0.0);
    match entries {
        DynamicsEntries::Dense => {
            for (i, a_column) in a.data.0.iter().enumerate() {
                for (k, &a_ki) in a_column.iter().enumerate() {
                    if a_ki != 0.0 {
                        add_scaled_column(product, omega, k, i, a_ki);
                    }
                }
            }
        }
        DynamicsEntries::Listed(positions) => {
            for (&a_ki, &(k, i)) in a.as_slice().iter().zip(positions) {
                if a_ki != 0.0 {
                    add_scaled_column(product, omega, k, i, a_ki);
                }
            }
        }
    }
}

/// Ω̇ = −(P + Pᵀ) − ∇²ℓ − Σᵢ ρᵢ D²ₓf₁ⁱ into `rate`, from P = ΩDₓf₁ in `product`.
#[inline(always)]
fn omega_rate_from_product<M: ControlAffine<NX, NU>, const NX: usize, const NU: usize>(
    model: &M,
    point: &StagePoint<'_, NX>,
    layout: &DerivativeLayout,
    rho: &SVector<f64, NX>,
    product: &SMatrix<f64, NX, NX>,
    rate: &mut SMatrix<f64, NX, NX>,
) {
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

/// The format in which the layout stores Dₓf₁ for model `M` (dense, or its listed
/// entries).
#[inline(always)]
fn dynamics_entries<M: ControlAffine<NX, NU>, const NX: usize, const NU: usize>(
    layout: &DerivativeLayout,
) -> DynamicsEntries<'_> {
    layout.dynamics_entries(const { crate::layout::dense_dynamics::<M, NX, NU>() })
}

/// Ω at node k into `out` from Ω at node k + 1 (`omega_next`) and the four RK4 stage
/// rates, backward over `dt`; symmetrized unless `symmetric_rates` (then every rate is
/// exactly symmetric and so is the result, which (Ω + Ωᵀ)/2 would return unchanged).
///
/// # Errors
/// [`Error::Diverged`] at `time` if an entry is not finite.
#[inline(always)]
fn omega_backward_step<const NX: usize>(
    omega_next: &SMatrix<f64, NX, NX>,
    [o1, o2, o3, o4]: &[SMatrix<f64, NX, NX>; 4],
    dt: f64,
    symmetric_rates: bool,
    time: f64,
    out: &mut SMatrix<f64, NX, NX>,
) -> Result<(), Error> {
    for (((((o, w), a), b), c), d) in out
        .as_mut_slice()
        .iter_mut()
        .zip(omega_next.as_slice())
        .zip(o1.as_slice())
        .zip(o2.as_slice())
        .zip(o3.as_slice())
        .zip(o4.as_slice())
    {
        *o = w - (a + (b + c) * 2.0 + d) * (dt / 6.0);
    }
    if !symmetric_rates {
        *out = (*out + out.transpose()) * 0.5;
    }
    if !all_finite(out) {
        return Err(Error::Diverged {
            what: "adjoint Ω",
            time,
        });
    }
    Ok(())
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
    /// δx(t_f)ᵀ∇²m·δx(t_f) + ∫ δxᵀ∇²ℓ₁·δx dt along δẋ = Dₓf₁·δx, by Heun's method on the
    /// grid (Dₓf₁ at the nodes from the stored Jacobian entries, with each step's own
    /// control; the last node with the last step's) and the trapezoid rule. Node 0 is
    /// at absolute time `t0`. Allocates nothing.
    ///
    /// Along the closed loop of a feedback default, `closed_loop` holds each cell's
    /// law at its node and g, h at the nodes: then each node's control is the law's,
    /// Dₓf₁ = A₀ + h·Dₓc and ∇²ℓ₁ = ∇²ℓ + DₓcᵀRDₓc (the policy's curvature, like ρ's
    /// D²f term, left out).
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
        closed_loop: Option<(&[LawPoint<NX, NU>], &[DriftAndFields<NX, NU>])>,
    ) -> f64
    where
        M: ControlAffine<NX, NU>,
        C: Cost<NX, NU>,
    {
        let (cost, dt) = (self.cost, self.dt);
        let n = controls.len();
        let r = cost.control_weight();
        // Cell j's law (the last cell's at the last node), and h at node j.
        let law_at = |j: usize| closed_loop.map(|(laws, points)| (&laws[j.min(n - 1)], &points[j]));
        // δxᵀ(DₓcᵀRDₓc)δx of the closed loop's own control cost at node j.
        let policy_weighted = |j: usize, w: &SVector<f64, NX>| match law_at(j) {
            Some((law, _)) => {
                let m = law.jacobian * w;
                m.dot(&(r * m))
            }
            None => 0.0,
        };
        // Dₓf₁·w: the stored A₀ and, along a closed loop, h·(Dₓc·w).
        let closed_times = |j: usize, a: &SMatrix<f64, NX, NX>, w: &SVector<f64, NX>| {
            let open = dynamics_times(a, dynamics_entries::<M, NX, NU>(layout), w);
            match law_at(j) {
                Some((law, point)) => open + point.fields * (law.jacobian * w),
                None => open,
            }
        };
        let entries = dynamics_entries::<M, NX, NU>(layout);
        let len = layout.jacobian_len();
        let constant = cost.constant_state_cost_hessian();
        // A constant diagonal ∇²ℓ (a diagonal Q) weighs entry by entry.
        let diagonal = constant
            .filter(|h| (0..NX).all(|c| (0..NX).all(|r| r == c || h[(r, c)] == 0.0)))
            .map(|h| h.diagonal());
        let state_weighted = |j: usize, w: &SVector<f64, NX>| match (diagonal, constant) {
            (Some(d), _) => w.dot(&d.component_mul(w)),
            (None, Some(h)) => w.dot(&(h * w)),
            (None, None) => {
                let (_, h) = cost.state_cost_gradient_hessian(t0 + j as f64 * dt, &states[j]);
                w.dot(&(h * w))
            }
        };
        let weighted = |j: usize, w: &SVector<f64, NX>| {
            if closed_loop.is_some() {
                state_weighted(j, w) + policy_weighted(j, w)
            } else {
                state_weighted(j, w)
            }
        };
        let jacobian_at = |j: usize, a: &mut SMatrix<f64, NX, NX>| {
            let jacobian = &node_jacobians[j * len..(j + 1) * len];
            let control = match law_at(j) {
                Some((law, _)) => &law.control,
                None => &controls[j.min(n - 1)],
            };
            dynamics_jacobian(self.model, layout, entries, jacobian, control, a);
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
            let r1 = closed_times(j, a_here, &w);
            jacobian_at(j + 1, a_next);
            let r2 = closed_times(j + 1, a_next, &(w + r1 * dt));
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
        let dynamics_entries = dynamics_entries::<M, NX, NU>(layout);
        let n = controls.len();
        let with_omega = omega.is_some();
        let entries = layout.jacobian_len();
        let t_final = t0 + n as f64 * dt;
        let symmetric_hessians = cost.has_symmetric_hessians();
        node_points[n] = layout.evaluate_with_second(
            model,
            &states[n],
            &mut node_jacobians[n * entries..],
            second_next,
            with_omega,
        );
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
            node_points[k] =
                layout.evaluate_with_second(model, x_k, jacobians_k, second_here, with_omega);
            let (point_k, point_next) = (&node_points[k], &node_points[k + 1]);
            let x_mid = hermite_midpoint(
                x_k,
                x_next,
                &point_k.dynamics(v),
                &point_next.dynamics(v),
                dt,
            );
            layout.evaluate_with_second(model, &x_mid, jacobian_mid, second_mid, with_omega);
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
                let (rates, stage, product) = if NX <= SMALL_MODEL_STATES {
                    (&mut local_rates, &mut local_stage, &mut local_product)
                } else {
                    (&mut *stage_rates, &mut *stage, &mut *product)
                };
                let [o1, o2, o3, o4] = &mut *rates;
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
                // With exactly symmetric Hessians of ℓ and m, every stage rate is
                // (−(M + Mᵀ) with M = ΩDₓf₁, the pair terms mirrored), so Ω stays
                // symmetric bit for bit.
                omega_backward_step(omega1, rates, dt, symmetric_hessians, t_k, &mut done[k])?;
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
