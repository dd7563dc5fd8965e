//! Finite differences and comparison helpers, independent of needle's num-dual code.

use needle::nalgebra::{SMatrix, SVector};
use needle::prelude::*;

/// Central-difference Jacobian of `f` at `x` with step `h`: truncation O(h²), round-off
/// O(ε/h).
pub fn fd_jacobian<const NX: usize, const NY: usize>(
    f: impl Fn(&SVector<f64, NX>) -> SVector<f64, NY>,
    x: &SVector<f64, NX>,
    h: f64,
) -> SMatrix<f64, NY, NX> {
    let mut jac = SMatrix::<f64, NY, NX>::zeros();
    for j in 0..NX {
        let mut xp = *x;
        let mut xm = *x;
        xp[j] += h;
        xm[j] -= h;
        jac.set_column(j, &((f(&xp) - f(&xm)) / (2.0 * h)));
    }
    jac
}

/// Central second differences of a scalar function: H_ij ≈ [φ(++) − φ(+−) − φ(−+) + φ(−−)]/4h².
pub fn fd_hessian<const NX: usize>(
    phi: impl Fn(&SVector<f64, NX>) -> f64,
    x: &SVector<f64, NX>,
    h: f64,
) -> SMatrix<f64, NX, NX> {
    let mut hess = SMatrix::<f64, NX, NX>::zeros();
    for i in 0..NX {
        for j in 0..NX {
            let at = |si: f64, sj: f64| {
                let mut y = *x;
                y[i] += si * h;
                y[j] += sj * h;
                phi(&y)
            };
            hess[(i, j)] =
                (at(1.0, 1.0) - at(1.0, -1.0) - at(-1.0, 1.0) + at(-1.0, -1.0)) / (4.0 * h * h);
        }
    }
    hess
}

/// The largest entrywise |a − b| / (1 + |b|): relative for large entries, absolute near 0.
pub fn mixed_error<const R: usize, const C: usize>(
    a: &SMatrix<f64, R, C>,
    b: &SMatrix<f64, R, C>,
) -> f64 {
    a.iter()
        .zip(b.iter())
        .map(|(x, y)| (x - y).abs() / (1.0 + y.abs()))
        .fold(0.0, f64::max)
}

/// Field `i` of a model as a plain function of the state.
pub fn field_fn<M: ControlAffine<NX, NU>, const NX: usize, const NU: usize>(
    model: &M,
    i: usize,
) -> impl Fn(&SVector<f64, NX>) -> SVector<f64, NX> + '_ {
    move |x| model.fields(x).column(i).into_owned()
}

/// Richardson extrapolation of estimates at h, h/2, h/4, … whose error is a power
/// series in h. Builds the whole tableau and returns the diagonal entry that changed
/// least from its predecessor: deeper levels cancel truncation error, but amplify
/// round-off, and this picks the level where the two balance.
pub fn richardson(estimates: Vec<f64>) -> f64 {
    let n = estimates.len();
    let mut table = vec![estimates];
    for level in 1..n {
        let factor = f64::powi(2.0, level as i32);
        let prev = &table[level - 1];
        let next: Vec<f64> = prev
            .windows(2)
            .map(|w| (factor * w[1] - w[0]) / (factor - 1.0))
            .collect();
        table.push(next);
    }
    let diagonal: Vec<f64> = (0..n).map(|level| *table[level].last().unwrap()).collect();
    let mut best = diagonal[1];
    let mut best_change = f64::INFINITY;
    for w in diagonal.windows(2).skip(1) {
        let change = (w[1] - w[0]).abs();
        if change < best_change {
            best_change = change;
            best = w[1];
        }
    }
    best
}
