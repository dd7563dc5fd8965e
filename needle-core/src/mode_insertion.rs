//! The mode insertion gradient (MIG, eq. 4) and Hessian (MIH, eq. 5) at one
//! application time, and the actions built on them (eqs. 9, 10).

use crate::control_law::LawPoint;
use crate::derivatives::PointDerivatives;
use crate::error::Error;
use crate::point::PointJacobians;
use nalgebra::{DMatrix, SMatrix, SVector};

/// The smallest eigenvalue of a symmetric matrix (on the heap: nalgebra's eigen
/// decomposition is not available for generic const dimensions). Not for hot paths.
pub(crate) fn min_symmetric_eigenvalue<const N: usize>(m: &SMatrix<f64, N, N>) -> f64 {
    DMatrix::from_column_slice(N, N, m.as_slice())
        .symmetric_eigenvalues()
        .min()
}

/// What the mode insertion formulas need at one application time τ: x(τ), ρ(τ), Ω(τ),
/// the default control v(τ⁺), the model's derivatives at x(τ), ∇ℓ(τ), R, and the
/// control reference u_ref(τ) with its rate (zero unless
/// [`with_control_reference`](Self::with_control_reference) sets them).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ModeInsertion<const NX: usize, const NU: usize> {
    tau: f64,
    x: SVector<f64, NX>,
    rho: SVector<f64, NX>,
    omega: SMatrix<f64, NX, NX>,
    v: SVector<f64, NU>,
    derivatives: PointDerivatives<NX, NU>,
    running_gradient: SVector<f64, NX>,
    r: SMatrix<f64, NU, NU>,
    control_reference: SVector<f64, NU>,
    control_reference_rate: SVector<f64, NU>,
    policy: Option<LawPoint<NX, NU>>,
}

/// Up to this many inputs [`QuadraticModel::minimize_in_box`] enumerates the 3^NU faces
/// of the box for every model (9 for NU = 2): exact, and as cheap as any iteration.
pub const ENUMERATED_INPUTS: usize = 2;

/// Up to this many inputs a non-convex model is minimized by enumeration (729 faces
/// for NU = 6); beyond, by [`QuadraticModel::local_minimum_in_box`].
pub const ENUMERATED_NONCONVEX_INPUTS: usize = 6;

/// The Newton step on the inputs not `held`, −K_ff⁻¹∇_f, zero on the held ones; `None`
/// if K_ff is not positive definite. With no input held the system is K itself, and
/// `full` (K's own factorization) solves it.
fn masked_newton_step<const NU: usize>(
    k: &SMatrix<f64, NU, NU>,
    full: &nalgebra::Cholesky<f64, nalgebra::Const<NU>>,
    grad: &SVector<f64, NU>,
    held: &[bool; NU],
) -> Option<SVector<f64, NU>> {
    if !held.contains(&true) {
        return Some(full.solve(&-grad));
    }
    let mut masked = SMatrix::<f64, NU, NU>::identity();
    let mut rhs = SVector::<f64, NU>::zeros();
    for i in 0..NU {
        if held[i] {
            continue;
        }
        rhs[i] = -grad[i];
        for j in 0..NU {
            masked[(i, j)] = if held[j] { 0.0 } else { k[(i, j)] };
        }
    }
    Some(masked.cholesky()?.solve(&rhs))
}

/// The quadratic model J̃(u) − J₀ = λ·MIG(u) + λ²/2·MIH(u) of eq. (7), written in
/// δ = u − v as gᵀδ + ½δᵀKδ. It is exactly quadratic because f is affine in u.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct QuadraticModel<const NU: usize> {
    /// The default control v(τ) at which δ = 0.
    pub v: SVector<f64, NU>,
    /// g = ∇ᵤJ̃ at u = v: λ(hᵀρ + Rv) + λ²/2·b.
    pub gradient: SVector<f64, NU>,
    /// K = ∇²ᵤJ̃ = λR + λ²/2·H₂.
    pub hessian: SMatrix<f64, NU, NU>,
}

impl<const NU: usize> QuadraticModel<NU> {
    /// J̃(u) − J₀.
    pub fn value(&self, u: &SVector<f64, NU>) -> f64 {
        let d = u - self.v;
        self.gradient.dot(&d) + 0.5 * d.dot(&(self.hessian * d))
    }

    /// ∇ᵤJ̃(u).
    pub fn gradient_at(&self, u: &SVector<f64, NU>) -> SVector<f64, NU> {
        self.gradient + self.hessian * (u - self.v)
    }

    /// The unconstrained minimizer, if the model is strictly convex (K ≻ 0).
    pub fn minimizer(&self) -> Option<SVector<f64, NU>> {
        let chol = self.hessian.cholesky()?;
        Some(self.v - chol.solve(&self.gradient))
    }

    /// The minimizer over the box [u_min, u_max], convex or not, by the method that
    /// suits NU and the model:
    ///
    /// - NU ≤ [`ENUMERATED_INPUTS`]: every face ([`minimize_in_box_by_enumeration`]),
    ///   exact, 3^NU small solves;
    /// - larger NU, K ≻ 0 (strictly convex): projected Newton
    ///   ([`minimize_convex_in_box`]), exact once its active set settles, a few
    ///   Cholesky solves; if it does not settle, enumeration;
    /// - larger NU, not convex: enumeration up to [`ENUMERATED_NONCONVEX_INPUTS`],
    ///   beyond it the local method [`local_minimum_in_box`] from the best vertex and
    ///   the clipped default control.
    ///
    /// [`minimize_in_box_by_enumeration`]: Self::minimize_in_box_by_enumeration
    /// [`minimize_convex_in_box`]: Self::minimize_convex_in_box
    /// [`local_minimum_in_box`]: Self::local_minimum_in_box
    pub fn minimize_in_box(
        &self,
        u_min: &SVector<f64, NU>,
        u_max: &SVector<f64, NU>,
    ) -> SVector<f64, NU> {
        if NU <= ENUMERATED_INPUTS {
            return self.minimize_in_box_by_enumeration(u_min, u_max);
        }
        if let Some(u) = self.minimize_convex_in_box(u_min, u_max) {
            return u;
        }
        if NU <= ENUMERATED_NONCONVEX_INPUTS {
            return self.minimize_in_box_by_enumeration(u_min, u_max);
        }
        self.local_minimum_in_box(u_min, u_max)
    }

    /// A lower bound on J̃(u) − J₀ over the box [u_min, u_max], convex or not, far cheaper
    /// than [`minimize_in_box`](Self::minimize_in_box): no computed minimizer's
    /// [`value`](Self::value) falls below it, rounding included.
    ///
    /// With δ = u − v confined to [lo, hi] = [u_min − v, u_max − v], each term of
    /// gᵀδ + ½δᵀKδ is bounded on its own: gᵢδᵢ and a pair's ½(Kᵢⱼ + Kⱼᵢ)δᵢδⱼ at a corner
    /// of their interval or rectangle, a square ½Kᵢᵢδᵢ² at the interval's point nearest
    /// 0 (Kᵢᵢ ≥ 0) or farthest from it (Kᵢᵢ < 0). For a strictly convex model the
    /// unconstrained minimum −½gᵀK̄⁻¹g = −½‖L⁻¹g‖² (K̄ = (K + Kᵀ)/2 = LLᵀ) bounds it
    /// too, and the larger of the two is returned. Both are lowered by a margin that
    /// covers the rounding of either bound and of a value computed in the box (10⁻¹² of
    /// the largest magnitude the terms reach in the box, plus 10⁻⁹ of the unconstrained
    /// minimum).
    ///
    /// −∞ where a bound of the box is infinite or the model is not finite: no bound then.
    pub fn lower_bound_in_box(&self, u_min: &SVector<f64, NU>, u_max: &SVector<f64, NU>) -> f64 {
        let Some((separable, rounding)) = self.separable_bound_in_box(u_min, u_max) else {
            return f64::NEG_INFINITY;
        };
        match self.unconstrained_bound() {
            Some(minimum) => separable.max(minimum) - rounding,
            None => separable - rounding,
        }
    }

    /// Whether the model's minimum over the box is certainly above `level`:
    /// [`lower_bound_in_box`](Self::lower_bound_in_box) > `level`, with the separable
    /// bound tried before the unconstrained one (which needs a factorization). The test
    /// by which the controller skips minimizing a node that cannot beat an earlier one.
    pub fn exceeds_in_box(
        &self,
        u_min: &SVector<f64, NU>,
        u_max: &SVector<f64, NU>,
        level: f64,
    ) -> bool {
        let Some((separable, rounding)) = self.separable_bound_in_box(u_min, u_max) else {
            return false;
        };
        separable - rounding > level
            || self
                .unconstrained_bound()
                .is_some_and(|minimum| minimum - rounding > level)
    }

    /// The separable bound of [`lower_bound_in_box`](Self::lower_bound_in_box) and the
    /// rounding margin (10⁻¹² of the largest magnitude the terms reach in the box);
    /// `None` where the model, the box or either result is not finite.
    #[inline(always)]
    fn separable_bound_in_box(
        &self,
        u_min: &SVector<f64, NU>,
        u_max: &SVector<f64, NU>,
    ) -> Option<(f64, f64)> {
        let (lo, hi) = (u_min - self.v, u_max - self.v);
        // `min` and `max` pass a NaN over, so a NaN anywhere must be caught here: a node
        // with a NaN model is then minimized (and reported), never skipped.
        let finite = |entries: &[f64]| entries.iter().fold(true, |f, e| f & e.is_finite());
        if !(finite(lo.as_slice())
            && finite(hi.as_slice())
            && finite(self.gradient.as_slice())
            && finite(self.hessian.as_slice()))
        {
            return None;
        }
        let reach: [f64; NU] = std::array::from_fn(|i| lo[i].abs().max(hi[i].abs()));
        let mut separable = 0.0;
        // The largest magnitude any term reaches in the box: the rounding's scale.
        let mut magnitude = 0.0;
        for i in 0..NU {
            let (l, h) = (lo[i], hi[i]);
            let g = self.gradient[i];
            separable += (g * l).min(g * h);
            magnitude += g.abs() * reach[i];
            let k = self.hessian[(i, i)];
            let square = if k < 0.0 {
                reach[i] * reach[i]
            } else if l <= 0.0 && h >= 0.0 {
                0.0
            } else {
                (l * l).min(h * h)
            };
            separable += 0.5 * (k * square);
            magnitude += 0.5 * k.abs() * reach[i] * reach[i];
            // Kᵢⱼ and Kⱼᵢ multiply the same δᵢδⱼ: one bilinear term per pair.
            for j in i + 1..NU {
                let k = 0.5 * (self.hessian[(i, j)] + self.hessian[(j, i)]);
                let (lj, hj) = (lo[j], hi[j]);
                separable += (k * (l * lj))
                    .min(k * (l * hj))
                    .min(k * (h * lj))
                    .min(k * (h * hj));
                magnitude += k.abs() * reach[i] * reach[j];
            }
        }
        (separable.is_finite() && magnitude.is_finite()).then_some((separable, 1e-12 * magnitude))
    }

    /// The unconstrained minimum −½‖L⁻¹g‖² (LLᵀ = (K + Kᵀ)/2) of a strictly convex model, lowered by 10⁻⁹ of
    /// itself for rounding; `None` if K is not positive definite or it is not finite.
    #[inline(always)]
    fn unconstrained_bound(&self) -> Option<f64> {
        // The quadratic form's own matrix, (K + Kᵀ)/2: a factorization reads one triangle.
        let symmetric = (self.hessian + self.hessian.transpose()) * 0.5;
        let chol = symmetric.cholesky()?;
        let scaled = chol
            .l_dirty()
            .solve_lower_triangular_unchecked(&self.gradient);
        let minimum = -0.5 * scaled.norm_squared();
        let bound = minimum - 1e-9 * minimum.abs();
        bound.is_finite().then_some(bound)
    }

    /// The exact minimizer over the box of a strictly convex model (K ≻ 0) by projected
    /// Newton (Tassa, Mansard & Todorov, *Control-limited differential dynamic
    /// programming*, ICRA 2014): at each iterate, the inputs at a bound whose gradient
    /// pushes outward are held, a Newton step is taken on the others, and the step is
    /// projected on the box with a backtracking line search. Stops when the Newton step
    /// on the free inputs vanishes, and returns the point only if it satisfies the
    /// optimality (KKT) conditions, which for a convex quadratic make it the global
    /// minimizer; `None` if K is not positive definite or the iteration did not settle
    /// (at most 4·NU + 20 iterations).
    pub fn minimize_convex_in_box(
        &self,
        u_min: &SVector<f64, NU>,
        u_max: &SVector<f64, NU>,
    ) -> Option<SVector<f64, NU>> {
        let full = self.hessian.cholesky()?;
        let lo = u_min - self.v;
        let hi = u_max - self.v;
        let clamp = |d: SVector<f64, NU>| d.sup(&lo).inf(&hi);
        let value = |d: &SVector<f64, NU>| self.gradient.dot(d) + 0.5 * d.dot(&(self.hessian * d));
        let scale = 1.0 + self.gradient.abs().max() + self.hessian.abs().max();
        let mut delta = clamp(SVector::zeros());
        let mut current = value(&delta);
        for _ in 0..4 * NU + 20 {
            let grad = self.gradient + self.hessian * delta;
            let held: [bool; NU] = std::array::from_fn(|i| {
                (delta[i] <= lo[i] && grad[i] > 0.0) || (delta[i] >= hi[i] && grad[i] < 0.0)
            });
            let step = masked_newton_step(&self.hessian, &full, &grad, &held)?;
            let size = step.abs().max();
            if size <= 1e-15 * (1.0 + delta.abs().max()) {
                return self
                    .satisfies_box_kkt(&delta, &lo, &hi, scale)
                    .then(|| (self.v + delta).sup(u_min).inf(u_max));
            }
            // Backtracking on the projected step (Armijo with c = 1e-12: any decrease).
            let mut alpha = 1.0;
            let mut moved = false;
            for _ in 0..40 {
                let trial = clamp(delta + step * alpha);
                let v = value(&trial);
                if v < current || (alpha == 1.0 && v <= current) {
                    delta = trial;
                    current = v;
                    moved = true;
                    break;
                }
                alpha *= 0.5;
            }
            if !moved {
                return self
                    .satisfies_box_kkt(&delta, &lo, &hi, scale)
                    .then(|| (self.v + delta).sup(u_min).inf(u_max));
            }
        }
        None
    }

    /// Whether δ satisfies the optimality conditions of min gᵀδ + ½δᵀKδ over
    /// [lo, hi]: ∇ = g + Kδ vanishes on the inputs strictly inside, is ≥ 0 at a lower
    /// bound and ≤ 0 at an upper bound (to 10⁻⁹ of the model's scale).
    fn satisfies_box_kkt(
        &self,
        delta: &SVector<f64, NU>,
        lo: &SVector<f64, NU>,
        hi: &SVector<f64, NU>,
        scale: f64,
    ) -> bool {
        let grad = self.gradient + self.hessian * delta;
        let tol = 1e-9 * scale * (1.0 + delta.abs().max());
        (0..NU).all(|i| {
            let at_lo = delta[i] <= lo[i];
            let at_hi = delta[i] >= hi[i];
            match (at_lo, at_hi) {
                (true, true) => true,
                (true, false) => grad[i] >= -tol,
                (false, true) => grad[i] <= tol,
                (false, false) => grad[i].abs() <= tol,
            }
        })
    }

    /// A local minimizer over the box for any model, convex or not, in polynomial time:
    /// exact coordinate minimization (each input's one-dimensional quadratic minimized
    /// over its interval in turn, until no input moves), started from the best of the
    /// clipped default control, the clipped unconstrained minimizer (if the model is
    /// convex) and every vertex of the box (2^NU, for NU ≤ 12; beyond, the two
    /// vertices nearest and farthest along −g). Exact for a convex model up to the
    /// coordinate descent's convergence; for a non-convex one the best local minimum
    /// among those starts.
    pub fn local_minimum_in_box(
        &self,
        u_min: &SVector<f64, NU>,
        u_max: &SVector<f64, NU>,
    ) -> SVector<f64, NU> {
        let lo = u_min - self.v;
        let hi = u_max - self.v;
        let clamp = |d: SVector<f64, NU>| d.sup(&lo).inf(&hi);
        let value = |d: &SVector<f64, NU>| self.gradient.dot(d) + 0.5 * d.dot(&(self.hessian * d));
        let finite_or = |b: f64, fallback: f64| if b.is_finite() { b } else { fallback };
        let mut best = clamp(SVector::zeros());
        let mut best_value = value(&best);
        let consider = |d: SVector<f64, NU>, best: &mut SVector<f64, NU>, best_value: &mut f64| {
            let v = value(&d);
            if v < *best_value {
                *best = d;
                *best_value = v;
            }
        };
        if let Some(chol) = self.hessian.cholesky() {
            consider(
                clamp(-chol.solve(&self.gradient)),
                &mut best,
                &mut best_value,
            );
        }
        let vertex = |bits: u64| {
            SVector::<f64, NU>::from_fn(|i, _| {
                if bits >> i & 1 == 1 {
                    finite_or(hi[i], 0.0)
                } else {
                    finite_or(lo[i], 0.0)
                }
            })
        };
        if NU <= 12 {
            for bits in 0..(1u64 << NU) {
                consider(clamp(vertex(bits)), &mut best, &mut best_value);
            }
        } else {
            let downhill = (0..NU).fold(0u64, |b, i| b | (u64::from(self.gradient[i] < 0.0) << i));
            consider(clamp(vertex(downhill)), &mut best, &mut best_value);
            consider(clamp(vertex(!downhill)), &mut best, &mut best_value);
        }
        let mut delta = best;
        for _ in 0..100 * NU {
            let mut moved = false;
            for i in 0..NU {
                // Minimize over δᵢ ∈ [loᵢ, hiᵢ] with the others held.
                let gi =
                    self.gradient[i] + (self.hessian * delta)[i] - self.hessian[(i, i)] * delta[i];
                let kii = self.hessian[(i, i)];
                let candidate = if kii > 0.0 {
                    (-gi / kii).clamp(lo[i], hi[i])
                } else {
                    // Concave or linear along δᵢ: the better end.
                    let at = |x: f64| gi * x + 0.5 * kii * x * x;
                    let (a, b) = (finite_or(lo[i], delta[i]), finite_or(hi[i], delta[i]));
                    if at(a) <= at(b) { a } else { b }
                };
                let mut trial = delta;
                trial[i] = candidate;
                if value(&trial) < value(&delta) {
                    delta = trial;
                    moved = true;
                }
            }
            if !moved {
                break;
            }
        }
        (self.v + delta).sup(u_min).inf(u_max)
    }

    /// The exact minimizer over the box [u_min, u_max], convex or not, by enumeration.
    ///
    /// Every face of the box (each input free, at its lower or at its upper bound: 3^NU
    /// faces) is tried: where the model restricted to the face is strictly convex, its
    /// stationary point is a candidate if it lies in the face; the best candidate wins.
    /// A minimum over a compact box is attained at such a point of some face (a
    /// vertex being a face with no free input), so the result is exact. Faces with the
    /// same free inputs share one Cholesky factor (2^NU factorizations instead of one
    /// per face, up to 6 inputs); the faces are tried in the same order either way.
    pub fn minimize_in_box_by_enumeration(
        &self,
        u_min: &SVector<f64, NU>,
        u_max: &SVector<f64, NU>,
    ) -> SVector<f64, NU> {
        let lo = u_min - self.v;
        let hi = u_max - self.v;
        let mut best = self.v.sup(u_min).inf(u_max);
        let mut best_value = self.value(&best);
        let faces = 3usize.pow(NU as u32);
        // The masked system depends only on which inputs are free: its Cholesky factor
        // is computed once per free set (2^NU of them, against 3^NU faces) and reused,
        // up to 6 inputs (beyond, once per face). `None` not yet computed, `Some(None)`
        // not positive definite.
        const CACHED_FREE_SETS: usize = 1 << ENUMERATED_NONCONVEX_INPUTS;
        let mut factors: [Option<Option<nalgebra::linalg::Cholesky<f64, nalgebra::Const<NU>>>>;
            CACHED_FREE_SETS] = std::array::from_fn(|_| None);
        for face in 0..faces {
            // Role of each input: 0 free, 1 at lower bound, 2 at upper bound.
            let mut code = face;
            let mut fixed = [0u8; NU];
            for f in fixed.iter_mut() {
                *f = (code % 3) as u8;
                code /= 3;
            }
            // A face on an infinite bound does not exist.
            if (0..NU).any(|i| {
                (fixed[i] == 1 && !lo[i].is_finite()) || (fixed[i] == 2 && !hi[i].is_finite())
            }) {
                continue;
            }
            let mut delta = SVector::<f64, NU>::zeros();
            for i in 0..NU {
                match fixed[i] {
                    1 => delta[i] = lo[i],
                    2 => delta[i] = hi[i],
                    _ => {}
                }
            }
            // Masked system: K on the free block, identity on fixed rows.
            let masked = || {
                let mut p = SMatrix::<f64, NU, NU>::identity();
                for i in (0..NU).filter(|&i| fixed[i] == 0) {
                    for j in 0..NU {
                        p[(i, j)] = if fixed[j] == 0 {
                            self.hessian[(i, j)]
                        } else {
                            0.0
                        };
                    }
                }
                p
            };
            let mut rhs = delta;
            for i in 0..NU {
                if fixed[i] != 0 {
                    continue;
                }
                let mut r = -self.gradient[i];
                for j in 0..NU {
                    if fixed[j] != 0 {
                        r -= self.hessian[(i, j)] * delta[j];
                    }
                }
                rhs[i] = r;
            }
            // A corner (every input fixed) is its own solution: no system to solve.
            let delta = if fixed.iter().all(|&f| f != 0) {
                delta
            } else {
                let free_set = (0..NU)
                    .filter(|&i| fixed[i] == 0)
                    .fold(0, |m, i| m | 1 << i);
                let solved = match factors.get_mut(free_set) {
                    Some(cached) => cached
                        .get_or_insert_with(|| masked().cholesky())
                        .as_ref()
                        .map(|chol| chol.solve(&rhs)),
                    None => masked().cholesky().map(|chol| chol.solve(&rhs)),
                };
                let Some(solved) = solved else {
                    continue;
                };
                solved
            };
            let inside = (0..NU).all(|i| {
                let slack = 1e-12 * (1.0 + lo[i].abs().max(hi[i].abs()));
                delta[i] >= lo[i] - slack && delta[i] <= hi[i] + slack
            });
            if !inside {
                continue;
            }
            let u = (self.v + delta).sup(u_min).inf(u_max);
            let value = self.value(&u);
            if value < best_value {
                best = u;
                best_value = value;
            }
        }
        best
    }
}

impl<const NX: usize, const NU: usize> ModeInsertion<NX, NU> {
    /// Bundles the quantities at one application time.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        tau: f64,
        x: SVector<f64, NX>,
        rho: SVector<f64, NX>,
        omega: SMatrix<f64, NX, NX>,
        v: SVector<f64, NU>,
        derivatives: PointDerivatives<NX, NU>,
        running_gradient: SVector<f64, NX>,
        r: SMatrix<f64, NU, NU>,
    ) -> Self {
        ModeInsertion {
            tau,
            x,
            rho,
            omega,
            v,
            derivatives,
            running_gradient,
            r,
            control_reference: SVector::zeros(),
            control_reference_rate: SVector::zeros(),
            policy: None,
        }
    }

    /// The same insertion into a feedback default v = μ(t, x) (a
    /// [`DefaultPolicy`](crate::policy::DefaultPolicy)) whose Jacobian Dₓv and rate ∂ₜv at
    /// τ are given (zero rows where μ is clamped). `rho` and `omega` must then be the
    /// closed loop's, as a [`Rollout::closed_loop`](crate::Rollout::closed_loop) gives
    /// them. MIG keeps its form; MIH gains σᵀ(Dₓv·(f₁ − 2f₂) − ∂ₜv) with
    /// σ = hᵀρ + R(v − u_ref).
    pub fn with_default_policy(
        mut self,
        jacobian: SMatrix<f64, NU, NX>,
        rate: SVector<f64, NU>,
    ) -> Self {
        self.policy = Some(LawPoint {
            control: self.v,
            jacobian,
            rate,
        });
        self
    }

    /// MIH(v), the second derivative for inserting the default's own value v(τ): zero
    /// for an open-loop default, −σᵀ(Dₓv·f₁ + ∂ₜv) for a feedback one (holding v(τ)
    /// constant is not following the policy). The quadratic model's value at u is
    /// [`QuadraticModel::value`] plus λ²/2 times this.
    pub fn default_control_mih(&self) -> f64 {
        self.terms().mih_at_default()
    }

    /// The same insertion for a cost that measures the control effort from u_ref(t):
    /// `control_reference` is u_ref(τ) and `rate` is u̇_ref(τ) (zero for a constant
    /// reference). MIG's control term becomes ½‖u − u_ref‖²_R − ½‖v − u_ref‖²_R, MIH
    /// gains −u̇_refᵀR(u − v), and the actions move accordingly.
    pub fn with_control_reference(
        mut self,
        control_reference: SVector<f64, NU>,
        rate: SVector<f64, NU>,
    ) -> Self {
        self.control_reference = control_reference;
        self.control_reference_rate = rate;
        self
    }

    /// The application time τ.
    pub fn tau(&self) -> f64 {
        self.tau
    }
    /// x(τ).
    pub fn state(&self) -> &SVector<f64, NX> {
        &self.x
    }
    /// ρ(τ).
    pub fn rho(&self) -> &SVector<f64, NX> {
        &self.rho
    }
    /// Ω(τ).
    pub fn omega(&self) -> &SMatrix<f64, NX, NX> {
        &self.omega
    }
    /// v(τ⁺), the default control of the piece that starts at τ.
    pub fn default_control(&self) -> &SVector<f64, NU> {
        &self.v
    }

    /// The quantities of this insertion, borrowed, as the formulas below take them.
    fn terms(&self) -> InsertionTerms<'_, &PointDerivatives<NX, NU>, NX, NU> {
        InsertionTerms {
            rho: &self.rho,
            omega: &self.omega,
            v: &self.v,
            derivatives: &self.derivatives,
            running_gradient: &self.running_gradient,
            r: &self.r,
            r_factor: None,
            control_reference: self.control_reference,
            control_reference_rate: self.control_reference_rate,
            policy: self.policy.as_ref(),
        }
    }

    /// MIG, eq. (4): dJ/dλ⁺ = ρᵀ(f₂ − f₁) + ½‖u − u_ref‖²_R − ½‖v − u_ref‖²_R for the
    /// constant u inserted on [τ, τ + λ].
    pub fn mig(&self, u: &SVector<f64, NU>) -> f64 {
        self.terms().mig(u)
    }

    /// MIH, eq. (5): d²J/dλ⁺² = (f₂ − f₁)ᵀΩ(f₂ − f₁) + ρᵀ(Dₓf₂·f₂ + Dₓf₁·f₁ − 2Dₓf₁·f₂)
    /// − ∇ℓ·(f₂ − f₁), and − u̇_refᵀR(u − v) where the control reference varies.
    pub fn mih(&self, u: &SVector<f64, NU>) -> f64 {
        self.terms().mih(u)
    }

    /// hᵀρ + R·(v − u_ref): ∇ᵤMIG at u = v.
    pub fn default_control_mig_gradient(&self) -> SVector<f64, NU> {
        self.terms().mig_gradient_at_default()
    }

    /// The quadratic model (7) for duration λ.
    pub fn quadratic_model(&self, lambda: f64) -> QuadraticModel<NU> {
        self.terms().quadratic_model(lambda)
    }

    /// The first-order action, eq. (10): u = u_ref − R⁻¹hᵀρ (independent of v),
    /// unsaturated.
    ///
    /// Where R is singular the Moore–Penrose pseudo-inverse is used: an input with no
    /// control cost gets u_ref, since the first-order model has no finite minimizer
    /// along it.
    pub fn first_order_action(&self) -> SVector<f64, NU> {
        self.terms().first_order_action()
    }

    /// The second-order action: the minimizer in u of J₀ + λ·MIG(u) + λ²/2·MIH(u)
    /// (eqs. 7–8), by the closed form of eq. (9):
    /// u* = v − (R + λ/2·H₂)⁻¹(hᵀρ + R·(v − u_ref) + λ/2·b).
    ///
    /// # Errors
    /// [`Error::NotConvex`] where R + λ/2·H₂ is not positive definite, so the quadratic
    /// has no minimizer; [`Error::InvalidArgument`] for λ not finite and > 0;
    /// [`Error::Diverged`] (at τ) if the action overflows.
    pub fn second_order_action(&self, lambda: f64) -> Result<SVector<f64, NU>, Error> {
        if !lambda.is_finite() || lambda <= 0.0 {
            return Err(Error::InvalidArgument {
                what: "lambda",
                reason: format!("{lambda} must be finite and > 0"),
            });
        }
        let terms = self.terms();
        let (h2, b) = terms.mih_terms();
        let k = self.r + h2 * (0.5 * lambda);
        let rhs = terms.mig_gradient_at_default() + b * (0.5 * lambda);
        match k.cholesky() {
            Some(chol) => {
                let u = self.v - chol.solve(&rhs);
                if u.iter().all(|c| c.is_finite()) {
                    Ok(u)
                } else {
                    Err(Error::Diverged {
                        what: "second-order action",
                        time: self.tau,
                    })
                }
            }
            None => Err(Error::NotConvex {
                tau: self.tau,
                lambda,
                min_eigenvalue: min_symmetric_eigenvalue(&k),
            }),
        }
    }
}

/// The quantities a mode insertion is computed from, borrowed where they are stored:
/// what [`ModeInsertion`]'s formulas take, so that the controller can evaluate them at
/// every node of its own buffers without copying them into a [`ModeInsertion`] first.
#[derive(Clone, Copy, Debug)]
pub(crate) struct InsertionTerms<'a, D, const NX: usize, const NU: usize> {
    /// ρ(τ).
    pub(crate) rho: &'a SVector<f64, NX>,
    /// Ω(τ).
    pub(crate) omega: &'a SMatrix<f64, NX, NX>,
    /// v(τ⁺).
    pub(crate) v: &'a SVector<f64, NU>,
    /// The model's derivatives at x(τ).
    pub(crate) derivatives: D,
    /// Dₓl(τ)ᵀ.
    pub(crate) running_gradient: &'a SVector<f64, NX>,
    /// R.
    pub(crate) r: &'a SMatrix<f64, NU, NU>,
    /// R's Cholesky factor, where the caller keeps one; `None`: R is factored where
    /// needed.
    pub(crate) r_factor: Option<&'a nalgebra::Cholesky<f64, nalgebra::Const<NU>>>,
    /// u_ref(τ).
    pub(crate) control_reference: SVector<f64, NU>,
    /// u̇_ref(τ).
    pub(crate) control_reference_rate: SVector<f64, NU>,
    /// Dₓv and ∂ₜv of a feedback default at τ (`None` for an open-loop default).
    pub(crate) policy: Option<&'a LawPoint<NX, NU>>,
}

/// Whether a vector is zero: the control-reference terms are skipped then, so that a
/// cost without a reference computes exactly what the formulas without it compute
/// (adding a zero would turn a −0 into +0).
fn is_zero<const N: usize>(v: &SVector<f64, N>) -> bool {
    v.as_slice().iter().all(|c| *c == 0.0)
}

/// The nonzero entries of h, column by column, in row order: h itself for a small model
/// ([`SMALL_MODEL_STATES`](crate::layout::SMALL_MODEL_STATES)), else a list made once
/// per point. The same sums in the same order either way.
enum NonzeroFields<'a, const NX: usize, const NU: usize> {
    /// h itself: its zeros are skipped as they are met.
    Dense(&'a SMatrix<f64, NX, NU>),
    /// (row, value) of column j's nonzero entries in `entries[j][..counts[j]]`.
    Listed {
        entries: [[(usize, f64); NX]; NU],
        counts: [usize; NU],
    },
}

impl<'a, const NX: usize, const NU: usize> NonzeroFields<'a, NX, NU> {
    #[inline(always)]
    fn new(h: &'a SMatrix<f64, NX, NU>) -> Self {
        if NX <= crate::layout::SMALL_MODEL_STATES {
            return NonzeroFields::Dense(h);
        }
        let mut entries = [[(0, 0.0); NX]; NU];
        let mut counts = [0; NU];
        for j in 0..NU {
            for r in 0..NX {
                let entry = h[(r, j)];
                if entry != 0.0 {
                    entries[j][counts[j]] = (r, entry);
                    counts[j] += 1;
                }
            }
        }
        NonzeroFields::Listed { entries, counts }
    }

    /// `visit(r, h_rj)` for the nonzero entries of column j, in row order.
    #[inline(always)]
    fn for_each_in_column(&self, j: usize, mut visit: impl FnMut(usize, f64)) {
        match self {
            NonzeroFields::Dense(h) => {
                for (r, &entry) in h.data.0[j].iter().enumerate() {
                    if entry != 0.0 {
                        visit(r, entry);
                    }
                }
            }
            NonzeroFields::Listed { entries, counts } => {
                for &(r, entry) in &entries[j][..counts[j]] {
                    visit(r, entry);
                }
            }
        }
    }

    /// Σᵣ hᵣⱼ·wᵣ over the nonzero entries of column j, in row order.
    #[inline(always)]
    fn dot(&self, j: usize, w: &[f64; NX]) -> f64 {
        let mut sum = 0.0;
        self.for_each_in_column(j, |r, entry| sum += entry * w[r]);
        sum
    }
}

/// a·b in index order.
fn dot_in_order<const N: usize>(a: &SVector<f64, N>, b: &SVector<f64, N>) -> f64 {
    let mut sum = 0.0;
    for (x, y) in a.as_slice().iter().zip(b.as_slice()) {
        sum += x * y;
    }
    sum
}

/// ρᵀDₓg and ρᵀDₓhᵢ for every input: the products every second-order term is made of.
struct RhoJacobians<const NX: usize, const NU: usize> {
    drift: SVector<f64, NX>,
    fields: [SVector<f64, NX>; NU],
}

impl<const NX: usize, const NU: usize> RhoJacobians<NX, NU> {
    /// ρᵀDₓf(x, w) = ρᵀDₓg + Σᵢ wᵢ·ρᵀDₓhᵢ.
    fn dynamics(&self, w: &SVector<f64, NU>) -> SVector<f64, NX> {
        let mut a = self.drift;
        for (wi, field) in w.as_slice().iter().zip(&self.fields) {
            for (ac, fc) in a.as_mut_slice().iter_mut().zip(field.as_slice()) {
                *ac += fc * wi;
            }
        }
        a
    }
}

impl<D: PointJacobians<NX, NU>, const NX: usize, const NU: usize> InsertionTerms<'_, D, NX, NU> {
    /// MIG, eq. (4): dJ/dλ⁺ = ρᵀ(f₂ − f₁) + ½‖u − u_ref‖²_R − ½‖v − u_ref‖²_R for the constant u
    /// inserted on [τ, τ + λ].
    pub(crate) fn mig(&self, u: &SVector<f64, NU>) -> f64 {
        let d = &self.derivatives;
        let f1 = d.dynamics(self.v);
        let f2 = d.dynamics(u);
        let (du, dv) = (u - self.control_reference, self.v - self.control_reference);
        self.rho.dot(&(f2 - f1)) + 0.5 * du.dot(&(self.r * du)) - 0.5 * dv.dot(&(self.r * dv))
    }

    /// ρᵀDₓg and every ρᵀDₓhᵢ.
    fn rho_jacobians(&self) -> RhoJacobians<NX, NU> {
        let d = &self.derivatives;
        RhoJacobians {
            drift: d.rho_times(0, self.rho),
            fields: std::array::from_fn(|i| d.rho_times(1 + i, self.rho)),
        }
    }

    /// MIH, eq. (5): d²J/dλ⁺² = (f₂ − f₁)ᵀΩ(f₂ − f₁) + ρᵀ(Dₓf₂·f₂ + Dₓf₁·f₁ − 2Dₓf₁·f₂)
    /// − Dₓl·(f₂ − f₁), the middle term as (ρᵀDₓf₂)·f₂ + (ρᵀDₓf₁)·(f₁ − 2f₂).
    pub(crate) fn mih(&self, u: &SVector<f64, NU>) -> f64 {
        let d = &self.derivatives;
        let f1 = d.dynamics(self.v);
        let f2 = d.dynamics(u);
        let products = self.rho_jacobians();
        let (rho_a1, rho_a2) = (products.dynamics(self.v), products.dynamics(u));
        let df = f2 - f1;
        let mih = df.dot(&(self.omega * df))
            + (dot_in_order(&rho_a2, &f2) + dot_in_order(&rho_a1, &(f1 - f2 * 2.0)))
            - self.running_gradient.dot(&df);
        let mih = if is_zero(&self.control_reference_rate) {
            mih
        } else {
            mih - self.control_reference_rate.dot(&(self.r * (u - self.v)))
        };
        match self.policy {
            // σᵀ(Dₓv·(f₁ − 2f₂) − ∂ₜv), σ = hᵀρ + R(v − u_ref).
            Some(policy) => {
                let sigma = self.mig_gradient_at_default();
                mih + sigma.dot(&(policy.jacobian * (f1 - f2 * 2.0) - policy.rate))
            }
            None => mih,
        }
    }

    /// MIH(v): zero for an open-loop default; −σᵀ(Dₓv·f₁ + ∂ₜv) for a feedback one
    /// (holding v(τ) constant is not following the policy).
    pub(crate) fn mih_at_default(&self) -> f64 {
        match self.policy {
            Some(policy) => {
                let sigma = self.mig_gradient_at_default();
                let f1 = self.derivatives.dynamics(self.v);
                -sigma.dot(&(policy.jacobian * f1 + policy.rate))
            }
            None => 0.0,
        }
    }

    /// hᵀρ + R·(v − u_ref): ∇ᵤMIG at u = v.
    pub(crate) fn mig_gradient_at_default(&self) -> SVector<f64, NU> {
        self.gradient_from(&self.derivatives.fields().tr_mul(self.rho))
    }

    /// hᵀρ + R·(v − u_ref) from hᵀρ.
    fn gradient_from(&self, htrho: &SVector<f64, NU>) -> SVector<f64, NU> {
        htrho + self.r * (self.v - self.control_reference)
    }

    /// H₂ = hᵀ(Ω + Ωᵀ)h + S + Sᵀ with S_kj = ρᵀ(Dₓh_k)h_j, and
    /// b_j = ρᵀ[f₁, h_j] − (hᵀ∇ℓ)_j − (R·u̇_ref)_j: MIH(v + δ) = ½δᵀH₂δ + bᵀδ.
    ///
    /// The Lie brackets enter only through ρ: ρᵀ[f₁, h_j] = (ρᵀDₓh_j)·f₁ − (ρᵀDₓf₁)·h_j
    /// with ρᵀDₓf₁ = ρᵀDₓg + Σᵢ vᵢ·ρᵀDₓhᵢ, so the NU + 1 products ρᵀDₓF that S needs
    /// anyway give every bracket term ([g, h_j] + Σᵢ vᵢ[hᵢ, h_j], expanded); and
    /// hᵀ(Ω + Ωᵀ)h is M + Mᵀ for M = hᵀ(Ωh). Every sum runs in index order over the
    /// nonzero terms only.
    pub(crate) fn mih_terms(&self) -> (SMatrix<f64, NU, NU>, SVector<f64, NU>) {
        let d = &self.derivatives;
        let h = d.fields();
        let products = self.rho_jacobians();
        let rho_a = products.dynamics(self.v);
        let f1 = d.dynamics(self.v);
        let h = NonzeroFields::new(h);
        // Ω·h column by column, Σ_c Ω[:, c]·h_cj.
        let mut omega_h = SMatrix::<f64, NX, NU>::zeros();
        for j in 0..NU {
            let target = &mut omega_h.data.0[j];
            h.for_each_in_column(j, |c, entry| {
                let column = &self.omega.data.0[c];
                for r in 0..NX {
                    target[r] += column[r] * entry;
                }
            });
        }
        let mut m = SMatrix::<f64, NU, NU>::zeros();
        let mut s = SMatrix::<f64, NU, NU>::zeros();
        let mut b = SVector::<f64, NU>::zeros();
        // A vector's entries (or a column's) as an array of known length.
        fn entries<const N: usize>(v: &SVector<f64, N>) -> &[f64; N] {
            &v.data.0[0]
        }
        for k in 0..NU {
            let rho_dhk = entries(&products.fields[k]);
            for j in 0..NU {
                m[(k, j)] = h.dot(k, &omega_h.data.0[j]);
                s[(k, j)] = h.dot(j, rho_dhk);
            }
            b[k] = dot_in_order(&products.fields[k], &f1)
                - h.dot(k, entries(&rho_a))
                - h.dot(k, entries(self.running_gradient));
        }
        let h2 = m + m.transpose() + s + s.transpose();
        if !is_zero(&self.control_reference_rate) {
            b -= self.r * self.control_reference_rate;
        }
        if let Some(policy) = self.policy {
            // −2σᵀDₓv·h·δ.
            let sigma = self.gradient_from(&d.fields().tr_mul(self.rho));
            b -= (policy.jacobian * d.fields()).tr_mul(&sigma) * 2.0;
        }
        (h2, b)
    }

    /// The quadratic model (7) for duration λ.
    pub(crate) fn quadratic_model(&self, lambda: f64) -> QuadraticModel<NU> {
        let (h2, b) = self.mih_terms();
        QuadraticModel {
            v: *self.v,
            gradient: self.mig_gradient_at_default() * lambda + b * (0.5 * lambda * lambda),
            hessian: self.r * lambda + h2 * (0.5 * lambda * lambda),
        }
    }

    /// The first-order action, eq. (10): u = u_ref − R⁻¹hᵀρ (independent of v),
    /// unsaturated; with the pseudo-inverse where R is singular.
    pub(crate) fn first_order_action(&self) -> SVector<f64, NU> {
        self.first_order_action_from(&self.derivatives.fields().tr_mul(self.rho))
    }

    /// The first-order action and ∇ᵤMIG at u = v
    /// ([`mig_gradient_at_default`](Self::mig_gradient_at_default)), hᵀρ computed once.
    pub(crate) fn first_order_action_and_gradient(&self) -> (SVector<f64, NU>, SVector<f64, NU>) {
        let htrho = self.derivatives.fields().tr_mul(self.rho);
        (
            self.first_order_action_from(&htrho),
            self.gradient_from(&htrho),
        )
    }

    /// The first-order action from hᵀρ.
    fn first_order_action_from(&self, htrho: &SVector<f64, NU>) -> SVector<f64, NU> {
        let mut u = self.action_from_zero_reference(htrho);
        if !is_zero(&self.control_reference) {
            u += self.control_reference;
        }
        u
    }

    /// −R⁻¹hᵀρ, the first-order action for u_ref = 0.
    fn action_from_zero_reference(&self, htrho: &SVector<f64, NU>) -> SVector<f64, NU> {
        let factored_here;
        let factor = match self.r_factor {
            Some(factor) => Some(factor),
            None => {
                factored_here = self.r.cholesky();
                factored_here.as_ref()
            }
        };
        match factor {
            Some(chol) => -chol.solve(htrho),
            None => {
                let r = DMatrix::from_column_slice(NU, NU, self.r.as_slice());
                let eps = 1e-12 * self.r.abs().max().max(f64::MIN_POSITIVE);
                match r.pseudo_inverse(eps) {
                    Ok(pinv) => {
                        let mut u = SVector::<f64, NU>::zeros();
                        for i in 0..NU {
                            for j in 0..NU {
                                u[i] -= pinv[(i, j)] * htrho[j];
                            }
                        }
                        u
                    }
                    Err(_) => SVector::zeros(),
                }
            }
        }
    }
}
