//! The continuous-time algebraic Riccati equation, by the matrix sign function of the
//! Hamiltonian and Newton–Kleinman refinement.

use crate::error::Error;
use nalgebra::{DMatrix, SMatrix};

/// The most Newton–Kleinman refinements after the sign function.
const REFINEMENTS: usize = 4;
/// Up to this many states the refinement's Lyapunov equations are solved (by their
/// Kronecker form, NX² unknowns).
const REFINED_STATES: usize = 32;

/// The stabilizing solution P of AᵀP + PA − PBR⁻¹BᵀP + Q = 0, the cost-to-go x ↦ xᵀPx
/// of the infinite-horizon LQR (gain K = R⁻¹BᵀP).
///
/// The stable invariant subspace of the Hamiltonian H = [[A, −BR⁻¹Bᵀ], [−Q, −Aᵀ]] is
/// found by the matrix sign function (Newton's iteration Z ← (cZ + (cZ)⁻¹)/2 with
/// determinant scaling c = |det Z|^(−1/2NX); Roberts 1980, Gardiner & Laub 1986), P
/// from (sign H + I)·[I; P] = 0 in least squares, then polished by Newton–Kleinman
/// steps (each a Lyapunov equation, Kleinman 1968) while they lower the residual.
///
/// # Errors
/// [`Error::NonFinite`] for a non-finite input; [`Error::InvalidWeight`] for an R that
/// is not symmetric positive definite or a Q that is not symmetric;
/// [`Error::NotStabilizable`] when H has eigenvalues on the imaginary axis ((A, B) not
/// stabilizable or (Q, A) not detectable) or A − BK is not Hurwitz.
///
/// # Example
/// ```
/// use nalgebra::{Matrix2, SMatrix};
/// // ẍ = u, Q = I, R = 1: P = [[√3, 1], [1, √3]].
/// let a = Matrix2::new(0.0, 1.0, 0.0, 0.0);
/// let b = SMatrix::<f64, 2, 1>::new(0.0, 1.0);
/// let p = needle_core::policy::solve_continuous_riccati(&a, &b, &Matrix2::identity(), &SMatrix::<f64, 1, 1>::new(1.0))?;
/// assert!((p - Matrix2::new(3f64.sqrt(), 1.0, 1.0, 3f64.sqrt())).norm() < 1e-12);
/// # Ok::<(), needle_core::Error>(())
/// ```
pub fn solve_continuous_riccati<const NX: usize, const NU: usize>(
    a: &SMatrix<f64, NX, NX>,
    b: &SMatrix<f64, NX, NU>,
    q: &SMatrix<f64, NX, NX>,
    r: &SMatrix<f64, NU, NU>,
) -> Result<SMatrix<f64, NX, NX>, Error> {
    let r_factor = checked_weights(a, b, q, r)?;
    let finite = |s: &[f64]| s.iter().all(|v| v.is_finite());
    let g = b * r_factor.solve(&b.transpose());
    let n = NX;
    let mut z = DMatrix::<f64>::zeros(2 * n, 2 * n);
    for i in 0..n {
        for j in 0..n {
            z[(i, j)] = a[(i, j)];
            z[(i, n + j)] = -g[(i, j)];
            z[(n + i, j)] = -q[(i, j)];
            z[(n + i, n + j)] = -a[(j, i)];
        }
    }
    let not_stabilizable = |reason: String| Error::NotStabilizable { reason };
    let mut converged = false;
    for _ in 0..100 {
        let lu = z.clone().lu();
        let u = lu.u();
        let log_det: f64 = (0..2 * n).map(|i| u[(i, i)].abs().ln()).sum();
        if !log_det.is_finite() {
            return Err(not_stabilizable(
                "the Hamiltonian is singular: an eigenvalue on the imaginary axis".into(),
            ));
        }
        let c = (-log_det / (2 * n) as f64).exp();
        let Some(inverse) = lu.try_inverse() else {
            return Err(not_stabilizable("the Hamiltonian is singular".into()));
        };
        let next = (&z * c + inverse / c) * 0.5;
        let change = (&next - &z).norm();
        z = next;
        if !z.iter().all(|v| v.is_finite()) {
            return Err(not_stabilizable(
                "the sign iteration diverged: an eigenvalue on the imaginary axis".into(),
            ));
        }
        if change <= 1e-13 * z.norm() {
            converged = true;
            break;
        }
    }
    if !converged {
        return Err(not_stabilizable(
            "the sign iteration did not converge: eigenvalues near the imaginary axis".into(),
        ));
    }
    // (W + I)[I; P] = 0: [W₁₂; W₂₂ + I]·P = −[W₁₁ + I; W₂₁].
    let mut lhs = DMatrix::<f64>::zeros(2 * n, n);
    let mut rhs = DMatrix::<f64>::zeros(2 * n, n);
    for i in 0..2 * n {
        for j in 0..n {
            lhs[(i, j)] = z[(i, n + j)] + if i == n + j { 1.0 } else { 0.0 };
            rhs[(i, j)] = -(z[(i, j)] + if i == j { 1.0 } else { 0.0 });
        }
    }
    let solution = lhs
        .svd(true, true)
        .solve(&rhs, 1e-14)
        .map_err(|e| not_stabilizable(format!("no stable invariant subspace ({e})")))?;
    let mut p = SMatrix::<f64, NX, NX>::from_fn(|i, j| 0.5 * (solution[(i, j)] + solution[(j, i)]));
    if !finite(p.as_slice()) {
        return Err(not_stabilizable(
            "the stable subspace has no graph [I; P]".into(),
        ));
    }
    if NX <= REFINED_STATES {
        let mut residual = riccati_residual(a, &g, q, &p).norm();
        for _ in 0..REFINEMENTS {
            let Some(refined) = kleinman_step(a, &g, q, &p) else {
                break;
            };
            let refined_residual = riccati_residual(a, &g, q, &refined).norm();
            if refined_residual.is_nan() || refined_residual >= residual {
                break;
            }
            p = refined;
            residual = refined_residual;
        }
    }
    let k = r_factor.solve(&(b.transpose() * p));
    let closed = a - b * k;
    let worst = DMatrix::from_column_slice(NX, NX, closed.as_slice())
        .complex_eigenvalues()
        .iter()
        .map(|e| e.re)
        .fold(f64::NEG_INFINITY, f64::max);
    if worst.is_nan() || worst >= 0.0 {
        return Err(not_stabilizable(format!(
            "A − BK is not Hurwitz (an eigenvalue has real part {worst})"
        )));
    }
    Ok(p)
}

/// The checks both Riccati solvers make of their input: finite entries, R symmetric
/// positive definite (its Cholesky factor returned), Q symmetric.
pub(crate) fn checked_weights<const NX: usize, const NU: usize>(
    a: &SMatrix<f64, NX, NX>,
    b: &SMatrix<f64, NX, NU>,
    q: &SMatrix<f64, NX, NX>,
    r: &SMatrix<f64, NU, NU>,
) -> Result<nalgebra::Cholesky<f64, nalgebra::Const<NU>>, Error> {
    let finite = |s: &[f64]| s.iter().all(|v| v.is_finite());
    if !(finite(a.as_slice())
        && finite(b.as_slice())
        && finite(q.as_slice())
        && finite(r.as_slice()))
    {
        return Err(Error::NonFinite {
            what: "Riccati equation's A, B, Q or R",
        });
    }
    let scale = |m: f64| m.abs().max(f64::MIN_POSITIVE);
    if (r - r.transpose()).amax() > 1e-12 * scale(r.amax()) {
        return Err(Error::InvalidWeight {
            which: "R",
            reason: "is not symmetric".into(),
        });
    }
    let Some(r_factor) = r.cholesky() else {
        return Err(Error::InvalidWeight {
            which: "R",
            reason: "is not positive definite (an LQR needs every input to cost effort)".into(),
        });
    };
    if (q - q.transpose()).amax() > 1e-12 * scale(q.amax()) {
        return Err(Error::InvalidWeight {
            which: "Q",
            reason: "is not symmetric".into(),
        });
    }
    Ok(r_factor)
}

/// AᵀP + PA − PGP + Q with G = BR⁻¹Bᵀ.
pub(crate) fn riccati_residual<const NX: usize>(
    a: &SMatrix<f64, NX, NX>,
    g: &SMatrix<f64, NX, NX>,
    q: &SMatrix<f64, NX, NX>,
    p: &SMatrix<f64, NX, NX>,
) -> SMatrix<f64, NX, NX> {
    a.transpose() * p + p * a - p * g * p + q
}

/// One Newton step on the residual from P (Newton–Kleinman in correction form): with
/// A_c = A − GP and ℛ(P) the residual, the X solving A_cᵀX + XA_c = −ℛ(P) by its
/// Kronecker form, and P + X. The small right-hand side keeps the step's rounding at
/// the residual's scale.
fn kleinman_step<const NX: usize>(
    a: &SMatrix<f64, NX, NX>,
    g: &SMatrix<f64, NX, NX>,
    q: &SMatrix<f64, NX, NX>,
    p: &SMatrix<f64, NX, NX>,
) -> Option<SMatrix<f64, NX, NX>> {
    let closed = a - g * p;
    let right = riccati_residual(a, g, q, p);
    let n = NX;
    // vec(AcᵀX + XAc) = (I ⊗ Acᵀ + Acᵀ ⊗ I)·vec(X), column-major vec.
    let mut system = DMatrix::<f64>::zeros(n * n, n * n);
    for j in 0..n {
        for i in 0..n {
            let row = j * n + i;
            for l in 0..n {
                // (AcᵀX)_ij = Σ_l Ac_li X_lj; (XAc)_ij = Σ_l X_il Ac_lj.
                system[(row, j * n + l)] += closed[(l, i)];
                system[(row, l * n + i)] += closed[(l, j)];
            }
        }
    }
    let rhs = nalgebra::DVector::from_fn(n * n, |row, _| -right[(row % n, row / n)]);
    let x = system.lu().solve(&rhs)?;
    let x = SMatrix::<f64, NX, NX>::from_fn(|i, j| 0.5 * (x[j * n + i] + x[i * n + j]));
    let next = p + x;
    next.iter().all(|v| v.is_finite()).then_some(next)
}
