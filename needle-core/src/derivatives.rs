//! Exact derivatives of control-affine models by forward-mode automatic differentiation.
//!
//! This module is the only place where num-dual's dual number types are named: every
//! method takes and returns plain `f64` vectors and matrices.
//!
//! Lie brackets follow the convention **[X, Y] = (DₓY)·X − (DₓX)·Y**, the one under
//! which eq. (9) of the paper holds.

pub use crate::ad::seeded_pair;
pub use crate::point::PointDerivatives;
pub use crate::structure::DerivativeStructure;
use crate::system::ControlAffine;
use nalgebra::{SMatrix, SVector};
use num_dual::{Dual2SVec64, DualSVec64, HyperDual64, hessian};

/// Exact derivatives of any [`ControlAffine`] model, implemented for all of them.
///
/// All derivatives come from num-dual (forward mode), none from finite differences.
///
/// # Example
/// ```
/// use needle_core::{ControlAffine, Derivatives, Scalar};
/// use nalgebra::{SMatrix, SVector};
///
/// /// A unicycle: ẋ = cos θ·u₁, ẏ = sin θ·u₁, θ̇ = u₂.
/// struct Unicycle;
/// impl ControlAffine<3, 2> for Unicycle {
///     const STATE_NAMES: [&'static str; 3] = ["x", "y", "theta"];
///     const INPUT_NAMES: [&'static str; 2] = ["speed", "turn"];
///     fn drift<S: Scalar>(&self, _x: &SVector<S, 3>) -> SVector<S, 3> {
///         SVector::from_element(S::from(0.0))
///     }
///     fn fields<S: Scalar>(&self, x: &SVector<S, 3>) -> SMatrix<S, 3, 2> {
///         let (o, l) = (S::from(0.0), S::from(1.0));
///         SMatrix::from_columns(&[
///             SVector::from([x[2].cos(), x[2].sin(), o]),
///             SVector::from([o, o, l]),
///         ])
///     }
/// }
///
/// let x = SVector::from([0.0, 0.0, 0.0]);
/// // [h_speed, h_turn] = (D h_turn) h_speed − (D h_speed) h_turn = −(−sin θ, cos θ, 0)
/// let bracket = Unicycle.lie_bracket_fields(0, 1, &x);
/// assert_eq!(bracket, SVector::from([0.0, -1.0, 0.0]));
/// ```
pub trait Derivatives<const NX: usize, const NU: usize>: ControlAffine<NX, NU> {
    /// g, h, Dₓg and every Dₓhᵢ at `x`, in one forward-mode pass (or by the model's
    /// own [`ControlAffine::derivatives_at`], if it overrides it).
    fn point_derivatives(&self, x: &SVector<f64, NX>) -> PointDerivatives<NX, NU> {
        self.derivatives_at(x)
    }

    /// One fixed RK4 step x⁺ = F(x, u) of duration `dt` with u held constant, and its
    /// exact Jacobians ∂F/∂x and ∂F/∂u (the discretization the iLQR baseline uses).
    fn rk4_step_jacobians(
        &self,
        x: &SVector<f64, NX>,
        u: &SVector<f64, NU>,
        dt: f64,
    ) -> (SVector<f64, NX>, SMatrix<f64, NX, NX>, SMatrix<f64, NX, NU>) {
        let xs = crate::ad::seeded(x);
        let next_x = rk4_step(self, &xs, &u.map(DualSVec64::<NX>::from), dt);
        let us = crate::ad::seeded(u);
        let next_u = rk4_step(self, &x.map(DualSVec64::<NU>::from), &us, dt);
        let mut a = SMatrix::<f64, NX, NX>::zeros();
        let mut b = SMatrix::<f64, NX, NU>::zeros();
        for k in 0..NX {
            if let Some(eps) = &next_x[k].eps.0 {
                a.row_mut(k).copy_from_slice(eps.as_slice());
            }
            if let Some(eps) = &next_u[k].eps.0 {
                b.row_mut(k).copy_from_slice(eps.as_slice());
            }
        }
        (next_x.map(|d| d.re), a, b)
    }

    /// Dₓg(x).
    fn drift_jacobian(&self, x: &SVector<f64, NX>) -> SMatrix<f64, NX, NX> {
        self.point_derivatives(x).drift_jacobian
    }

    /// Dₓhᵢ(x), the Jacobian of the field of input `i`.
    ///
    /// # Panics
    /// If `i ≥ NU`.
    fn field_jacobian(&self, i: usize, x: &SVector<f64, NX>) -> SMatrix<f64, NX, NX> {
        self.point_derivatives(x).field_jacobians[i]
    }

    /// Dₓf(x, u) for f = g + h·u.
    fn dynamics_jacobian(
        &self,
        x: &SVector<f64, NX>,
        u: &SVector<f64, NU>,
    ) -> SMatrix<f64, NX, NX> {
        self.point_derivatives(x).dynamics_jacobian(u)
    }

    /// Σᵢ ρᵢ·D²ₓfⁱ(x, u): the Hessian in x of the scalar ρ·f(x, u) with ρ and u held
    /// fixed, computed in one num-dual `hessian` call.
    fn weighted_hessian(
        &self,
        rho: &SVector<f64, NX>,
        x: &SVector<f64, NX>,
        u: &SVector<f64, NU>,
    ) -> SMatrix<f64, NX, NX> {
        let (_, _, hess) = hessian(
            |xd: SVector<Dual2SVec64<NX>, NX>| {
                let ud = u.map(Dual2SVec64::<NX>::from);
                let f = self.dynamics(&xd, &ud);
                let mut s = Dual2SVec64::<NX>::from(0.0);
                for k in 0..NX {
                    s += f[k] * rho[k];
                }
                s
            },
            x,
        );
        hess
    }

    /// The same Hessian as [`weighted_hessian`](Self::weighted_hessian), one entry at a
    /// time with scalar hyper-dual numbers: NX·(NX+1)/2 cheap evaluations instead of
    /// one evaluation with dense second-order parts.
    fn weighted_hessian_by_pairs(
        &self,
        rho: &SVector<f64, NX>,
        x: &SVector<f64, NX>,
        u: &SVector<f64, NU>,
    ) -> SMatrix<f64, NX, NX> {
        let mut hess = SMatrix::<f64, NX, NX>::zeros();
        for i in 0..NX {
            for j in i..NX {
                let s = self.weighted_second_derivative(rho, x, u, i, j);
                hess[(i, j)] = s;
                hess[(j, i)] = s;
            }
        }
        hess
    }

    /// Σ_c ρ_c ∂²f^c/∂xᵢ∂xⱼ(x, u): one entry of the weighted Hessian, from one
    /// evaluation with scalar hyper-dual numbers.
    fn weighted_second_derivative(
        &self,
        rho: &SVector<f64, NX>,
        x: &SVector<f64, NX>,
        u: &SVector<f64, NU>,
        i: usize,
        j: usize,
    ) -> f64 {
        let xd = seeded_pair(x, i, j);
        let f = self.dynamics(&xd, &u.map(HyperDual64::from));
        (0..NX).map(|c| f[c].eps1eps2 * rho[c]).sum()
    }

    /// The pairs (i, j), i ≤ j, for which some second derivative ∂²F^c/∂xᵢ∂xⱼ of g or of
    /// an hₖ is nonzero at any of `probes` — the structural sparsity of the model's
    /// Hessians, found by evaluating them at a few generic states.
    ///
    /// The DSL's expressions are analytic (or, like `abs`, piecewise analytic with the
    /// same derivatives on each piece), so a second derivative that vanishes at generic
    /// probe states vanishes everywhere; a hand-written model with branches on the
    /// state may not satisfy this, and should use dense Hessians.
    fn hessian_pairs(&self, probes: &[SVector<f64, NX>]) -> Vec<(usize, usize)> {
        let mut pairs = Vec::new();
        for i in 0..NX {
            for j in i..NX {
                let nonzero = probes.iter().any(|x| {
                    let xd = seeded_pair(x, i, j);
                    let g = self.drift(&xd);
                    let h = self.fields(&xd);
                    g.iter().chain(h.iter()).any(|d| d.eps1eps2 != 0.0)
                });
                if nonzero {
                    pairs.push((i, j));
                }
            }
        }
        pairs
    }

    /// [`weighted_hessian`](Self::weighted_hessian) evaluated only on `pairs` (from
    /// [`hessian_pairs`](Self::hessian_pairs)); every other entry is zero. Goes through
    /// [`ControlAffine::pair_second_derivatives_at`], so a hand-written twin is used if
    /// the model has one. Allocates a small buffer (the solvers keep theirs).
    fn weighted_hessian_on_pairs(
        &self,
        rho: &SVector<f64, NX>,
        x: &SVector<f64, NX>,
        u: &SVector<f64, NU>,
        pairs: &[(usize, usize)],
    ) -> SMatrix<f64, NX, NX> {
        let mut values = vec![0.0; pairs.len() * (1 + NU) * NX];
        self.pair_second_derivatives_at(x, pairs, &mut values);
        weighted_hessian_from_pairs(pairs, &values, rho, u)
    }

    /// \[g, hᵢ\](x) = (Dₓhᵢ)·g − (Dₓg)·hᵢ.
    ///
    /// # Panics
    /// If `i ≥ NU`.
    fn lie_bracket_drift(&self, i: usize, x: &SVector<f64, NX>) -> SVector<f64, NX> {
        self.point_derivatives(x).lie_bracket_drift(i)
    }

    /// \[hᵢ, hⱼ\](x) = (Dₓhⱼ)·hᵢ − (Dₓhᵢ)·hⱼ.
    ///
    /// # Panics
    /// If `i ≥ NU` or `j ≥ NU`.
    fn lie_bracket_fields(&self, i: usize, j: usize, x: &SVector<f64, NX>) -> SVector<f64, NX> {
        self.point_derivatives(x).lie_bracket_fields(i, j)
    }
}

impl<T: ControlAffine<NX, NU>, const NX: usize, const NU: usize> Derivatives<NX, NU> for T {}

/// g, h, Dₓg and every Dₓhᵢ of `model` at `x` by one forward-mode num-dual pass: the
/// default of [`ControlAffine::derivatives_at`].
pub fn point_derivatives_by_ad<M, const NX: usize, const NU: usize>(
    model: &M,
    x: &SVector<f64, NX>,
) -> PointDerivatives<NX, NU>
where
    M: ControlAffine<NX, NU> + ?Sized,
{
    crate::ad::point_derivatives(|x| model.drift(x), |x| model.fields(x), x)
}

/// g, h and the Jacobian entries of `model` at `x` that the solvers store (its
/// [`ControlAffine::DERIVATIVE_STRUCTURE`]'s in order, or every entry of Dₓg, then of
/// each Dₓhᵢ, row by row), read off [`ControlAffine::derivatives_at`]: the default of
/// [`ControlAffine::structured_derivatives_at`].
///
/// # Panics
/// If `jacobian` is shorter than the number of entries.
pub fn structured_derivatives_by_ad<M, const NX: usize, const NU: usize>(
    model: &M,
    x: &SVector<f64, NX>,
    jacobian: &mut [f64],
) -> (SVector<f64, NX>, SMatrix<f64, NX, NU>)
where
    M: ControlAffine<NX, NU> + ?Sized,
{
    crate::ad::structured_from_point(
        model.derivatives_at(x),
        model.derivative_structure(),
        jacobian,
    )
}

/// The second derivatives of `model`'s [`ControlAffine::DERIVATIVE_STRUCTURE`] at `x`
/// into `out`, in the order of its entries, one evaluation with scalar hyper-dual
/// numbers per pair: the default of
/// [`ControlAffine::structured_second_derivatives_at`]. Writes nothing for a model
/// without a structure.
///
/// # Panics
/// If `out` is shorter than the structure's `second_derivative_entries`.
pub fn structured_second_derivatives_by_ad<M, const NX: usize, const NU: usize>(
    model: &M,
    x: &SVector<f64, NX>,
    out: &mut [f64],
) where
    M: ControlAffine<NX, NU> + ?Sized,
{
    crate::ad::structured_second_derivatives(
        model.derivative_structure(),
        |x| model.drift(x),
        |x| model.fields(x),
        x,
        out,
    )
}

/// The second derivatives of g and of every hₖ of `model` at `x` on `pairs`, one
/// evaluation with scalar hyper-dual numbers per pair: the default of
/// [`ControlAffine::pair_second_derivatives_at`]. `out[(p·(1 + NU) + f)·NX + c]` is
/// ∂²F_f^c/∂xᵢ∂xⱼ for pair p = (i, j), F₀ = g, F₁₊ₖ = hₖ.
///
/// # Panics
/// If `out` is shorter than `pairs.len()·(1 + NU)·NX`.
pub fn pair_second_derivatives_by_ad<M, const NX: usize, const NU: usize>(
    model: &M,
    x: &SVector<f64, NX>,
    pairs: &[(usize, usize)],
    out: &mut [f64],
) where
    M: ControlAffine<NX, NU> + ?Sized,
{
    crate::ad::pair_second_derivatives(|x| model.drift(x), |x| model.fields(x), x, pairs, out)
}

/// Σ_c ρ_c D²ₓf^c for f = g + h·u, from second derivatives on `pairs` laid out as by
/// [`pair_second_derivatives_by_ad`]; entries off the pairs are zero.
pub fn weighted_hessian_from_pairs<const NX: usize, const NU: usize>(
    pairs: &[(usize, usize)],
    values: &[f64],
    rho: &SVector<f64, NX>,
    u: &SVector<f64, NU>,
) -> SMatrix<f64, NX, NX> {
    let mut hess = SMatrix::<f64, NX, NX>::zeros();
    for (p, &(i, j)) in pairs.iter().enumerate() {
        let s = weighted_pair_value(values, p, rho, u);
        hess[(i, j)] = s;
        hess[(j, i)] = s;
    }
    hess
}

/// Σ_c ρ_c ∂²f^c/∂xᵢ∂xⱼ for pair `p` of the layout of [`pair_second_derivatives_by_ad`].
#[inline]
pub(crate) fn weighted_pair_value<const NX: usize, const NU: usize>(
    values: &[f64],
    p: usize,
    rho: &SVector<f64, NX>,
    u: &SVector<f64, NU>,
) -> f64 {
    let block = &values[p * (1 + NU) * NX..(p + 1) * (1 + NU) * NX];
    let (drift, fields) = block.split_at(NX);
    // d_c = g''_c + Σₖ uₖ·h''ₖ_c, each entry summed in k order as written, across c at
    // once (vectorizable); then Σ_c ρ_c·d_c in c order.
    let mut d = [0.0; NX];
    d.copy_from_slice(drift);
    for (k, field) in fields.chunks_exact(NX).enumerate() {
        for (dc, hc) in d.iter_mut().zip(field) {
            *dc += u[k] * hc;
        }
    }
    let mut s = 0.0;
    for (r, dc) in rho.iter().zip(&d) {
        s += r * dc;
    }
    s
}

/// Generic probe states for [`Derivatives::hessian_pairs`]: four deterministic states
/// with irrational-looking components in (−2, 2), none on a symmetry of the usual
/// trigonometric models.
pub fn probe_states<const NX: usize>() -> [SVector<f64, NX>; 4] {
    std::array::from_fn(|p| {
        SVector::from_fn(|k, _| 1.9 * ((k as f64 + 1.0) * 1.618_034 + p as f64 * 2.414_213_6).sin())
    })
}

/// One RK4 step of ẋ = f(x, u) with u held constant, over any scalar.
pub fn rk4_step<M, S, const NX: usize, const NU: usize>(
    model: &M,
    x: &SVector<S, NX>,
    u: &SVector<S, NU>,
    dt: f64,
) -> SVector<S, NX>
where
    M: ControlAffine<NX, NU> + ?Sized,
    S: crate::system::Scalar,
{
    let k1 = model.dynamics(x, u);
    let x2 = x + k1.map(|v| v * (dt / 2.0));
    let k2 = model.dynamics(&x2, u);
    let x3 = x + k2.map(|v| v * (dt / 2.0));
    let k3 = model.dynamics(&x3, u);
    let x4 = x + k3.map(|v| v * dt);
    let k4 = model.dynamics(&x4, u);
    let mut next = *x;
    for i in 0..NX {
        next[i] += (k1[i] + (k2[i] + k3[i]) * 2.0 + k4[i]) * (dt / 6.0);
    }
    next
}

/// ∇φ(x) of a scalar function written over any scalar, by one forward-mode pass with
/// dual numbers of NX directions: what [`Cost`](crate::Cost)'s gradient defaults use.
pub(crate) fn gradient_by_ad<const NX: usize>(
    phi: impl Fn(&SVector<DualSVec64<NX>, NX>) -> DualSVec64<NX>,
    x: &SVector<f64, NX>,
) -> SVector<f64, NX> {
    let (_, gradient) = num_dual::gradient(|y| phi(&y), x);
    gradient
}

/// μ(x) and Dₓμ(x) of a vector function written over any scalar (a default policy), by
/// one forward-mode pass with dual numbers of NX directions.
pub(crate) fn policy_jacobian_by_ad<const NX: usize, const NU: usize>(
    mu: impl Fn(&SVector<DualSVec64<NX>, NX>) -> SVector<DualSVec64<NX>, NU>,
    x: &SVector<f64, NX>,
) -> (SVector<f64, NU>, SMatrix<f64, NU, NX>) {
    let seeded = crate::ad::seeded(x);
    let u = mu(&seeded);
    let entry = |d: &DualSVec64<NX>, c: usize| d.eps.0.as_ref().map_or(0.0, |eps| eps[c]);
    (u.map(|d| d.re), SMatrix::from_fn(|i, c| entry(&u[i], c)))
}

/// Σⱼ wⱼ·D²ₓμⱼ(x) of a vector function written over any scalar, by one second-order
/// forward-mode pass on the scalar w·μ (made exactly symmetric).
pub(crate) fn policy_weighted_hessian_by_ad<const NX: usize, const NU: usize>(
    mu: impl Fn(&SVector<Dual2SVec64<NX>, NX>) -> SVector<Dual2SVec64<NX>, NU>,
    x: &SVector<f64, NX>,
    weights: &SVector<f64, NU>,
) -> SMatrix<f64, NX, NX> {
    let (_, h) = gradient_hessian_by_ad(
        |y| {
            let u = mu(y);
            let mut s = Dual2SVec64::<NX>::from(0.0);
            for j in 0..NU {
                s += u[j] * weights[j];
            }
            s
        },
        x,
    );
    h
}

/// ∇φ(x) and ∇²φ(x) by one second-order forward-mode pass; the Hessian is made exactly
/// symmetric, (H + Hᵀ)/2, so that the Ω equation keeps Ω symmetric bit for bit.
pub(crate) fn gradient_hessian_by_ad<const NX: usize>(
    phi: impl Fn(&SVector<Dual2SVec64<NX>, NX>) -> Dual2SVec64<NX>,
    x: &SVector<f64, NX>,
) -> (SVector<f64, NX>, SMatrix<f64, NX, NX>) {
    let (_, gradient, h) = hessian(|y| phi(&y), x);
    (gradient, (h + h.transpose()) * 0.5)
}

/// ∇φ(x) and ∇²φ(x) of a function whose second derivatives are known to vanish off
/// `pairs` (i ≤ j), as the derive macro and the run-time cost know for the costs they
/// read. Where `pairs` are more than half of the NX(NX + 1)/2 a Hessian has (a cost that
/// couples a few states densely, a product of factors), one second-order pass
/// (`gradient_hessian_by_ad`); otherwise ∇φ by one forward-mode pass and each pair's
/// entry by one pass with scalar hyper-dual numbers (every other entry zero), a fraction
/// of the dense pass for a cost that couples few pairs. A pass costs about as many
/// numbers per operation as its scalar carries — 1 + NX + NX² for the dense pass, 1 + NX
/// plus 4 per pair for the others, which also evaluate the cost's functions once per
/// pair — hence the crossing near NX²/4 pairs. Measured on the dm_control cartpole's
/// reward (4 states, 6 pairs) read at run time: its swing-up step 1.21–1.74 → 0.96–1.04 ms
/// (seven runs side by side).
/// The three closures are the same function at the three scalar types.
#[doc(hidden)]
pub fn gradient_hessian_on_pairs<const NX: usize>(
    phi_dual: impl Fn(&SVector<DualSVec64<NX>, NX>) -> DualSVec64<NX>,
    phi_hyper_dual: impl Fn(&SVector<HyperDual64, NX>) -> HyperDual64,
    phi_dual2: impl Fn(&SVector<Dual2SVec64<NX>, NX>) -> Dual2SVec64<NX>,
    x: &SVector<f64, NX>,
    pairs: &[(usize, usize)],
) -> (SVector<f64, NX>, SMatrix<f64, NX, NX>) {
    if 4 * pairs.len() > NX * (NX + 1) {
        return gradient_hessian_by_ad(phi_dual2, x);
    }
    let gradient = gradient_by_ad(phi_dual, x);
    let mut hessian = SMatrix::<f64, NX, NX>::zeros();
    for &(i, j) in pairs {
        let h = phi_hyper_dual(&seeded_pair(x, i, j)).eps1eps2;
        hessian[(i, j)] = h;
        hessian[(j, i)] = h;
    }
    (gradient, hessian)
}

/// g and h of `model` over dual numbers seeded by the colouring: state k on direction
/// `colors[k]` (none for `None`).
fn colored_pass<M, const NX: usize, const NU: usize, const NC: usize>(
    model: &M,
    x: &SVector<f64, NX>,
    colors: &[Option<usize>; NX],
) -> (SVector<DualSVec64<NC>, NX>, SMatrix<DualSVec64<NC>, NX, NU>)
where
    M: ControlAffine<NX, NU> + ?Sized,
{
    let seeded = colored_seed::<NX, NC>(x, colors);
    (model.drift(&seeded), model.fields(&seeded))
}

/// x as dual numbers of `NC` directions, state k seeded on direction `colors[k]`
/// (none for `None`): the input of a coloured Jacobian pass.
#[doc(hidden)]
pub fn colored_seed<const NX: usize, const NC: usize>(
    x: &SVector<f64, NX>,
    colors: &[Option<usize>; NX],
) -> SVector<DualSVec64<NC>, NX> {
    SVector::from_fn(|k, _| match colors[k] {
        Some(c) => DualSVec64::new(x[k], crate::ad::unit_derivative::<NC>(c)),
        None => DualSVec64::from(x[k]),
    })
}

/// Direction `c` of a dual number's derivative part (zero if it has none).
#[doc(hidden)]
pub fn dual_part<const NC: usize>(d: &DualSVec64<NC>, c: usize) -> f64 {
    d.eps.0.as_ref().map_or(0.0, |eps| eps[c])
}

/// g, h, Dₓg and every Dₓhᵢ of `model` at `x` by one forward-mode pass with `NC`
/// dual directions instead of NX: the Jacobians compressed by a column colouring known
/// at compile time (what `#[derive(ControlAffine)]` emits from the structure of its
/// expressions). `colors[k]` is the direction state k is seeded on (`None`: no entry
/// depends on it); `nonzeros` lists every entry that may be nonzero as (F, row,
/// column, colour) for F₀ = g, F₁₊ᵢ = hᵢ. Two states of one colour never share an
/// entry, so each listed entry is read straight from its colour's direction, with the
/// same value as the dense pass ([`point_derivatives_by_ad`]); every other entry is
/// zero.
pub fn point_derivatives_by_colored_ad<M, const NX: usize, const NU: usize, const NC: usize>(
    model: &M,
    x: &SVector<f64, NX>,
    colors: &[Option<usize>; NX],
    nonzeros: &[(usize, usize, usize, usize)],
) -> PointDerivatives<NX, NU>
where
    M: ControlAffine<NX, NU> + ?Sized,
{
    let (g, h) = colored_pass::<M, NX, NU, NC>(model, x, colors);
    let mut drift_jacobian = SMatrix::<f64, NX, NX>::zeros();
    let mut field_jacobians = [SMatrix::<f64, NX, NX>::zeros(); NU];
    for &(f, row, column, color) in nonzeros {
        if f == 0 {
            drift_jacobian[(row, column)] = dual_part(&g[row], color);
        } else {
            field_jacobians[f - 1][(row, column)] = dual_part(&h[(row, f - 1)], color);
        }
    }
    PointDerivatives {
        drift: g.map(|d| d.re),
        fields: h.map(|d| d.re),
        drift_jacobian,
        field_jacobians,
    }
}
