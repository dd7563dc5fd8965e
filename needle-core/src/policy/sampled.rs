//! The LQR of a sampled plant: the zero-order-hold discretization of a linearization
//! and the discrete-time algebraic Riccati equation.
//!
//! A plant that holds each control for a sample time h (a gymnasium or MuJoCo
//! environment's frame skip, a fieldbus cycle) is not the continuous loop the
//! continuous-time LQR is designed for: when the continuous closed loop's poles are fast
//! against 1/h, the continuous gain held for h destabilizes it. The discrete-time LQR of
//! x_{k+1} = A_d x_k + B_d u_k with A_d = e^{Ah}, B_d = ∫₀ʰ e^{As} ds·B and per-sample
//! weights Q·h, R·h is the optimal law for that plant; as h → 0 it tends to the
//! continuous one.

use crate::error::Error;
use nalgebra::{DMatrix, SMatrix};

/// The most doubling steps: each squares the horizon the iterate covers, so 60 cover
/// 2⁶⁰ samples.
const DOUBLINGS: usize = 60;

/// (A_d, B_d) = (e^{Ah}, ∫₀ʰ e^{As} ds·B): x_{k+1} = A_d x_k + B_d u_k is the
/// linearization sampled with the control held for h, from the exponential of the block
/// matrix [[A, B], [0, 0]]·h (Van Loan 1978).
pub fn zero_order_hold<const NX: usize, const NU: usize>(
    a: &SMatrix<f64, NX, NX>,
    b: &SMatrix<f64, NX, NU>,
    h: f64,
) -> (SMatrix<f64, NX, NX>, SMatrix<f64, NX, NU>) {
    let n = NX + NU;
    let mut block = DMatrix::<f64>::zeros(n, n);
    for i in 0..NX {
        for j in 0..NX {
            block[(i, j)] = a[(i, j)] * h;
        }
        for j in 0..NU {
            block[(i, NX + j)] = b[(i, j)] * h;
        }
    }
    let e = block.exp();
    (
        SMatrix::from_fn(|i, j| e[(i, j)]),
        SMatrix::from_fn(|i, j| e[(i, NX + j)]),
    )
}

/// The stabilizing solution P of the discrete-time Riccati equation
/// P = Q + AᵀPA − AᵀPB(R + BᵀPB)⁻¹BᵀPA, the cost-to-go x ↦ xᵀPx of the discrete
/// LQR u = −Kx with K = (R + BᵀPB)⁻¹BᵀPA.
///
/// Solved by the structure-preserving doubling algorithm (Chu, Fan, Lin & Wang 2004):
/// with G = BR⁻¹Bᵀ, A₀ = A, G₀ = G, H₀ = Q and W = (I + GₖHₖ)⁻¹,
/// Aₖ₊₁ = AₖWAₖ, Gₖ₊₁ = Gₖ + AₖWGₖAₖᵀ, Hₖ₊₁ = Hₖ + AₖᵀHₖWAₖ; Hₖ → P quadratically.
///
/// # Errors
/// [`Error::NonFinite`] for a non-finite input; [`Error::InvalidWeight`] for an R that
/// is not symmetric positive definite or a Q that is not symmetric;
/// [`Error::NotStabilizable`] when the iteration does not converge or A − BK has an
/// eigenvalue on or outside the unit circle.
///
/// # Example
/// ```
/// use nalgebra::SMatrix;
/// // x' = 2x + u, Q = R = 1: P solves p² − 4p − 1 = 0, so p = 2 + √5.
/// let one = SMatrix::<f64, 1, 1>::new(1.0);
/// let a = SMatrix::<f64, 1, 1>::new(2.0);
/// let p = needle_core::policy::solve_discrete_riccati(&a, &one, &one, &one)?;
/// assert!((p[(0, 0)] - (2.0 + 5f64.sqrt())).abs() < 1e-12);
/// # Ok::<(), needle_core::Error>(())
/// ```
pub fn solve_discrete_riccati<const NX: usize, const NU: usize>(
    a: &SMatrix<f64, NX, NX>,
    b: &SMatrix<f64, NX, NU>,
    q: &SMatrix<f64, NX, NX>,
    r: &SMatrix<f64, NU, NU>,
) -> Result<SMatrix<f64, NX, NX>, Error> {
    let r_factor = super::riccati::checked_weights(a, b, q, r)?;
    let not_stabilizable = |reason: String| Error::NotStabilizable { reason };
    let identity = SMatrix::<f64, NX, NX>::identity();
    let (mut ak, mut gk, mut hk) = (*a, b * r_factor.solve(&b.transpose()), *q);
    let mut converged = false;
    for _ in 0..DOUBLINGS {
        let Some(w) = (identity + gk * hk).try_inverse() else {
            return Err(not_stabilizable(
                "the doubling iteration met a singular I + GH".into(),
            ));
        };
        let next_a = ak * w * ak;
        let next_g = gk + ak * w * gk * ak.transpose();
        let next_h = hk + ak.transpose() * hk * w * ak;
        let change = (next_h - hk).norm();
        (ak, gk, hk) = (next_a, next_g, next_h);
        if !hk.iter().all(|v| v.is_finite()) {
            return Err(not_stabilizable("the doubling iteration diverged".into()));
        }
        if change <= 1e-14 * hk.norm() {
            converged = true;
            break;
        }
    }
    if !converged {
        return Err(not_stabilizable(
            "the doubling iteration did not converge: (A, B) not stabilizable or (Q, A) not detectable"
                .into(),
        ));
    }
    let p = SMatrix::<f64, NX, NX>::from_fn(|i, j| 0.5 * (hk[(i, j)] + hk[(j, i)]));
    let k = discrete_gain(a, b, r, &p)
        .ok_or_else(|| not_stabilizable("R + BᵀPB is singular".into()))?;
    let closed = a - b * k;
    let radius = DMatrix::from_column_slice(NX, NX, closed.as_slice())
        .complex_eigenvalues()
        .iter()
        .map(|e| e.norm())
        .fold(0.0, f64::max);
    if radius.is_nan() || radius >= 1.0 {
        return Err(not_stabilizable(format!(
            "A − BK is not Schur stable (an eigenvalue of modulus {radius})"
        )));
    }
    Ok(p)
}

/// K = (R + BᵀPB)⁻¹BᵀPA, the discrete LQR's gain for the cost-to-go P.
pub(crate) fn discrete_gain<const NX: usize, const NU: usize>(
    a: &SMatrix<f64, NX, NX>,
    b: &SMatrix<f64, NX, NU>,
    r: &SMatrix<f64, NU, NU>,
    p: &SMatrix<f64, NX, NX>,
) -> Option<SMatrix<f64, NU, NX>> {
    (r + b.transpose() * p * b)
        .cholesky()
        .map(|c| c.solve(&(b.transpose() * p * a)))
}
