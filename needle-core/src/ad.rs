//! The forward-mode passes behind a model's default derivatives, written over its drift
//! and fields evaluated at dual numbers: the code that both [`ControlAffine`]'s default
//! methods and the public `*_by_ad` functions of [`derivatives`] run.
//!
//! [`ControlAffine`]: crate::ControlAffine
//! [`derivatives`]: crate::derivatives

use crate::point::PointDerivatives;
use crate::structure::DerivativeStructure;
use nalgebra::{Const, SMatrix, SVector, U1};
use num_dual::{Derivative, DualSVec64, HyperDual64};

/// The unit vectors of `N` directions as a constant table: a seed is then one read of
/// read-only memory, not a zeroed vector with a one stored into it and read back whole
/// (a store that the wider read cannot forward from, which stalled every seeded
/// evaluation).
struct UnitVectors<const N: usize>;

impl<const N: usize> UnitVectors<N> {
    const TABLE: [[f64; N]; N] = {
        let mut table = [[0.0; N]; N];
        let mut i = 0;
        while i < N {
            table[i][i] = 1.0;
            i += 1;
        }
        table
    };
}

/// The dual part of a number seeded on direction `i` of `N`: what
/// `Derivative::derivative_generic(Const::<N>, U1, i)` builds.
#[inline(always)]
pub(crate) fn unit_derivative<const N: usize>(i: usize) -> Derivative<f64, Const<N>, U1> {
    Derivative::some(SVector::from(UnitVectors::<N>::TABLE[i]))
}

/// x seeded with one dual direction per state, as the Jacobian pass evaluates g and h.
type Jet<const NX: usize> = SVector<DualSVec64<NX>, NX>;

/// `x` as dual numbers, entry k seeded on direction k: the first derivatives of
/// whatever is evaluated on it, in one pass.
#[inline(always)]
pub(crate) fn seeded<const N: usize>(x: &SVector<f64, N>) -> SVector<DualSVec64<N>, N> {
    SVector::from_fn(|k, _| DualSVec64::new(x[k], unit_derivative::<N>(k)))
}

/// g, h, Dₓg and every Dₓhᵢ at `x` from one evaluation of `drift` and `fields` on
/// dual numbers seeded with one direction per state.
#[inline(always)]
pub(crate) fn point_derivatives<const NX: usize, const NU: usize>(
    drift: impl FnOnce(&Jet<NX>) -> Jet<NX>,
    fields: impl FnOnce(&Jet<NX>) -> SMatrix<DualSVec64<NX>, NX, NU>,
    x: &SVector<f64, NX>,
) -> PointDerivatives<NX, NU> {
    let seeded = seeded(x);
    let g = drift(&seeded);
    let h = fields(&seeded);
    // Each Jacobian entry written once, straight from the dual parts (an entry whose
    // dual part is absent is zero): no zeroed matrices filled afterwards.
    let entry = |d: &DualSVec64<NX>, c: usize| d.eps.0.as_ref().map_or(0.0, |eps| eps[c]);
    let drift_jacobian = SMatrix::<f64, NX, NX>::from_fn(|k, c| entry(&g[k], c));
    let field_jacobians: [SMatrix<f64, NX, NX>; NU] =
        std::array::from_fn(|i| SMatrix::from_fn(|k, c| entry(&h[(k, i)], c)));
    PointDerivatives {
        drift: g.map(|d| d.re),
        fields: h.map(|d| d.re),
        drift_jacobian,
        field_jacobians,
    }
}

/// g, h and the Jacobian entries the solvers store, read off `d`: `structure`'s
/// entries in order, or every entry of Dₓg, then of each Dₓhᵢ, row by row.
#[inline(always)]
pub(crate) fn structured_from_point<const NX: usize, const NU: usize>(
    d: PointDerivatives<NX, NU>,
    structure: Option<DerivativeStructure>,
    jacobian: &mut [f64],
) -> (SVector<f64, NX>, SMatrix<f64, NX, NU>) {
    let of = |f: usize| {
        if f == 0 {
            &d.drift_jacobian
        } else {
            &d.field_jacobians[f - 1]
        }
    };
    match structure {
        Some(structure) => {
            for (out, &(f, r, c)) in jacobian.iter_mut().zip(structure.jacobian_entries) {
                *out = of(f)[(r, c)];
            }
        }
        None => {
            let mut out = jacobian.iter_mut();
            for f in 0..=NU {
                for r in 0..NX {
                    for c in 0..NX {
                        *out.next().expect("a buffer for every entry") = of(f)[(r, c)];
                    }
                }
            }
        }
    }
    (d.drift, d.fields)
}

/// The second derivatives of `structure`'s entries at `x` into `out`, one evaluation of
/// `drift` and `fields` on hyper-dual numbers per pair; nothing without a structure.
#[inline(always)]
pub(crate) fn structured_second_derivatives<const NX: usize, const NU: usize>(
    structure: Option<DerivativeStructure>,
    drift: impl Fn(&SVector<HyperDual64, NX>) -> SVector<HyperDual64, NX>,
    fields: impl Fn(&SVector<HyperDual64, NX>) -> SMatrix<HyperDual64, NX, NU>,
    x: &SVector<f64, NX>,
    out: &mut [f64],
) {
    let Some(structure) = structure else {
        return;
    };
    let mut out = out.iter_mut();
    for same_pair in structure
        .second_derivative_entries
        .chunk_by(|a, b| (a.0, a.1) == (b.0, b.1))
    {
        let xd = seeded_pair(x, same_pair[0].0, same_pair[0].1);
        let (g, h) = (drift(&xd), fields(&xd));
        for &(_, _, f, c) in same_pair {
            let value = if f == 0 { g[c] } else { h[(c, f - 1)] };
            *out.next().expect("a buffer for every entry") = value.eps1eps2;
        }
    }
}

/// The second derivatives of g and of every hₖ at `x` on `pairs` into `out` (laid out
/// as [`pair_second_derivatives_by_ad`](crate::derivatives::pair_second_derivatives_by_ad)
/// says), one evaluation of `drift` and `fields` on hyper-dual numbers per pair.
#[inline(always)]
pub(crate) fn pair_second_derivatives<const NX: usize, const NU: usize>(
    drift: impl Fn(&SVector<HyperDual64, NX>) -> SVector<HyperDual64, NX>,
    fields: impl Fn(&SVector<HyperDual64, NX>) -> SMatrix<HyperDual64, NX, NU>,
    x: &SVector<f64, NX>,
    pairs: &[(usize, usize)],
    out: &mut [f64],
) {
    for (p, &(i, j)) in pairs.iter().enumerate() {
        let xd = seeded_pair(x, i, j);
        let g = drift(&xd);
        let h = fields(&xd);
        let base = p * (1 + NU) * NX;
        for c in 0..NX {
            out[base + c] = g[c].eps1eps2;
            for k in 0..NU {
                out[base + (1 + k) * NX + c] = h[(c, k)].eps1eps2;
            }
        }
    }
}

/// x as hyper-dual numbers seeded for ∂²/∂xᵢ∂xⱼ (ε₁ on xᵢ, ε₂ on xⱼ): also what the
/// second derivatives that `#[derive(ControlAffine)]` emits per pair are evaluated on.
pub fn seeded_pair<const NX: usize>(
    x: &SVector<f64, NX>,
    i: usize,
    j: usize,
) -> SVector<HyperDual64, NX> {
    SVector::from_fn(|k, _| {
        HyperDual64::new(
            x[k],
            if k == i { 1.0 } else { 0.0 },
            if k == j { 1.0 } else { 0.0 },
            0.0,
        )
    })
}
