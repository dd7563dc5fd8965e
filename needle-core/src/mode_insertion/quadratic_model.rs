//! The quadratic model of eq. (7) in the inserted control, and its minimization over
//! the input box: the closed form, the convex active-set iteration, the enumeration of
//! the box's faces, and the local search for a non-convex model.

use nalgebra::{SMatrix, SVector};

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
