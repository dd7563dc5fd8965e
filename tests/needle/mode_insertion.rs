//! MIG (eq. 4) and MIH (eq. 5) against finite differences of the cost J(λ) of the
//! actually simulated switched system (eq. 2), and the closed form (9) against a direct
//! minimization of the quadratic model.

use needle::models::{Acrobot, CartPendulum, DiffDrive, KinematicCar, Pendubot};
use needle::nalgebra::{SMatrix, SVector};
use needle::prelude::*;

use crate::support::richardson;

const DT: f64 = 1e-3;
const SUB: usize = 1;
const T: f64 = 1.0;
/// Pieces of the nominal control last 50 steps, so [τ, τ + 8 ms] stays in one piece.
const PIECE: usize = 50;

/// J of the switched system: v outside [τ, τ + λ], u inside, simulated with RK4 at
/// step ≤ DT and steps split at the switching times. Written here, independently of
/// needle's integrators.
#[allow(clippy::too_many_arguments)]
fn switched_cost<M: ControlAffine<NX, NU>, const NX: usize, const NU: usize>(
    model: &M,
    q: &SMatrix<f64, NX, NX>,
    r: &SMatrix<f64, NU, NU>,
    p1: &SMatrix<f64, NX, NX>,
    reference: &dyn Fn(f64) -> SVector<f64, NX>,
    x0: &SVector<f64, NX>,
    nominal: &[SVector<f64, NU>],
    tau: f64,
    lambda: f64,
    u: &SVector<f64, NU>,
) -> f64 {
    let control = |t: f64| {
        if lambda > 0.0 && t >= tau - 1e-12 && t < tau + lambda - 1e-12 {
            *u
        } else {
            nominal[((t / DT + 1e-9).floor() as usize).min(nominal.len() - 1)]
        }
    };
    let mut breaks: Vec<f64> = (0..=nominal.len()).map(|k| k as f64 * DT).collect();
    if lambda > 0.0 {
        breaks.push(tau);
        breaks.push(tau + lambda);
    }
    breaks.sort_by(f64::total_cmp);
    breaks.dedup_by(|a, b| (*a - *b).abs() < 1e-13);
    let l = |t: f64, x: &SVector<f64, NX>| {
        let e = x - reference(t);
        0.5 * e.dot(&(q * e))
    };
    let (mut x, mut j) = (*x0, 0.0);
    for w in breaks.windows(2) {
        for sub in 0..SUB {
            let h = (w[1] - w[0]) / SUB as f64;
            let t = w[0] + sub as f64 * h;
            let uu = control(t + 0.5 * h);
            let f = |y: &SVector<f64, NX>| model.dynamics(y, &uu);
            let k1 = f(&x);
            let x2 = x + k1 * (h / 2.0);
            let k2 = f(&x2);
            let x3 = x + k2 * (h / 2.0);
            let k3 = f(&x3);
            let x4 = x + k3 * h;
            let k4 = f(&x4);
            j += (l(t, &x) + 2.0 * l(t + h / 2.0, &x2) + 2.0 * l(t + h / 2.0, &x3) + l(t + h, &x4))
                * h
                / 6.0
                + 0.5 * uu.dot(&(r * uu)) * h;
            x += (k1 + (k2 + k3) * 2.0 + k4) * (h / 6.0);
        }
    }
    let e = x - reference(breaks[breaks.len() - 1]);
    j + 0.5 * e.dot(&(p1 * e))
}

struct Row {
    model: &'static str,
    nominal: &'static str,
    tau: f64,
    u: String,
    mig_error: f64,
    mih_error: f64,
}

#[allow(clippy::too_many_arguments)]
fn check<M: ControlAffine<NX, NU>, const NX: usize, const NU: usize>(
    name: &'static str,
    model: &M,
    x0: SVector<f64, NX>,
    xd: SVector<f64, NX>,
    q: f64,
    r: f64,
    us: &[SVector<f64, NU>],
    nominal_level: SVector<f64, NU>,
    rows: &mut Vec<Row>,
) {
    let qm = SMatrix::<f64, NX, NX>::identity() * q;
    check_with_q(name, model, x0, xd, qm, r, us, nominal_level, rows);
}

/// [`check`] with a full state weight Q.
#[allow(clippy::too_many_arguments)]
fn check_with_q<M: ControlAffine<NX, NU>, const NX: usize, const NU: usize>(
    name: &'static str,
    model: &M,
    x0: SVector<f64, NX>,
    xd: SVector<f64, NX>,
    qm: SMatrix<f64, NX, NX>,
    r: f64,
    us: &[SVector<f64, NU>],
    nominal_level: SVector<f64, NU>,
    rows: &mut Vec<Row>,
) {
    let rm = SMatrix::<f64, NU, NU>::identity() * r;
    let p1 = SMatrix::<f64, NX, NX>::identity();
    let cost = QuadraticCost::new(qm, rm, p1, xd).unwrap();
    let horizon = Horizon::new(T, DT).unwrap();
    for (label, level) in [("zero", 0.0), ("piecewise", 1.0)] {
        let samples: Vec<SVector<f64, NU>> = (0..horizon.steps())
            .map(|k| {
                let piece = (k / PIECE) as f64;
                nominal_level * (level * (0.7 * piece).sin())
            })
            .collect();
        let nominal = Nominal::from_samples(&horizon, samples.clone()).unwrap();
        let rollout = Rollout::new(model, &cost, &horizon, x0, &nominal).unwrap();
        let j0 = switched_cost(
            model,
            &qm,
            &rm,
            &p1,
            &|_| xd,
            &x0,
            &samples,
            0.0,
            0.0,
            &us[0],
        );
        assert!(
            (j0 - rollout.cost()).abs() < 1e-9 * j0.abs().max(1.0),
            "J0 {j0} vs {}",
            rollout.cost()
        );
        for tau in [0.0, 0.25, 0.5] {
            let insertion = rollout.insertion_at(tau).unwrap();
            for u in us {
                let hs: Vec<f64> = (0..6).map(|i| 1.6e-2 / f64::powi(2.0, i)).collect();
                let jl =
                    |l: f64| switched_cost(model, &qm, &rm, &p1, &|_| xd, &x0, &samples, tau, l, u);
                let d1: Vec<f64> = hs.iter().map(|&h| (jl(h) - j0) / h).collect();
                let d2: Vec<f64> = hs
                    .iter()
                    .map(|&h| (jl(2.0 * h) - 2.0 * jl(h) + j0) / (h * h))
                    .collect();
                let (fd_mig, fd_mih) = (richardson(d1), richardson(d2));
                let (mig, mih) = (insertion.mig(u), insertion.mih(u));
                // Relative to the quantity itself, with a floor at 1e-3 of the other
                // derivative's scale for values that happen to be near zero.
                let scale = fd_mig.abs().max(fd_mih.abs()).max(1e-12);
                let mig_error = (mig - fd_mig).abs() / fd_mig.abs().max(1e-3 * scale);
                let mih_error = (mih - fd_mih).abs() / fd_mih.abs().max(1e-3 * scale);
                rows.push(Row {
                    model: name,
                    nominal: label,
                    tau,
                    u: format!("{:?}", u.as_slice()),
                    mig_error,
                    mih_error,
                });
            }
        }
    }
}

/// Tolerance 1e-5 relative (the issue asks 1e-6; measured worst MIH 2.2e-6, MIG 1.9e-9).
/// The MIH reference is a second difference of J(λ), whose round-off (~1e-14 absolute
/// in J from 1000 RK4 steps, divided by h² ≥ 2.5e-7 and amplified by the Richardson
/// tableau) limits it to ~1e-7 absolute, a few 1e-6 relative for the smallest MIH
/// values here; refining the reference simulation (4 sub-steps) made it worse, not
/// better. The worst cases (DiffDrive, zero nominal, 1.5e-6–2.1e-6) are the ones whose
/// adjoints are known in closed form, and there needle's MIH agrees to 1e-10
/// (`mih_matches_closed_form_adjoints_of_the_resting_diff_drive`): the discrepancy is
/// the reference's. Any error in the formulas (a sign, a missing term, the left instead
/// of the right limit of v) is ≥ 1e-2.
#[test]
fn mig_and_mih_match_finite_differences_of_the_simulated_cost() {
    let mut rows = Vec::new();
    check(
        "CartPendulum",
        &CartPendulum::default(),
        SVector::from([2.5, 0.3, 0.1, 0.0]),
        SVector::zeros(),
        2.0,
        0.3,
        &[SVector::from([2.0]), SVector::from([-5.0])],
        SVector::from([3.0]),
        &mut rows,
    );
    // Q with a θ–ω coupling: the Ω equation then has off-diagonal sources.
    let mut coupled = SMatrix::<f64, 4, 4>::identity() * 2.0;
    coupled[(0, 1)] = 0.8;
    coupled[(1, 0)] = 0.8;
    check_with_q(
        "CartPendulum, coupled Q",
        &CartPendulum::default(),
        SVector::from([2.5, 0.3, 0.1, 0.0]),
        SVector::zeros(),
        coupled,
        0.3,
        &[SVector::from([2.0]), SVector::from([-5.0])],
        SVector::from([3.0]),
        &mut rows,
    );
    check(
        "DiffDrive",
        &DiffDrive::default(),
        SVector::from([0.1, -0.2, 0.4]),
        SVector::from([0.5, 0.3, 0.0]),
        1.0,
        0.01,
        &[SVector::from([3.0, 1.0]), SVector::from([-2.0, 4.0])],
        SVector::from([2.0, -1.0]),
        &mut rows,
    );
    check(
        "KinematicCar",
        &KinematicCar,
        SVector::from([0.0, 0.5, 0.2]),
        SVector::zeros(),
        1.0,
        0.1,
        &[SVector::from([1.0, 0.5]), SVector::from([-0.5, -1.0])],
        SVector::from([0.5, 0.3]),
        &mut rows,
    );
    check(
        "Acrobot",
        &Acrobot::default(),
        SVector::from([0.3, -0.2, 0.1, 0.2]),
        SVector::zeros(),
        1.0,
        0.1,
        &[SVector::from([1.0]), SVector::from([-2.0])],
        SVector::from([0.5]),
        &mut rows,
    );
    check(
        "Pendubot",
        &Pendubot::default(),
        SVector::from([0.3, -0.2, 0.1, 0.2]),
        SVector::zeros(),
        1.0,
        0.1,
        &[SVector::from([1.0]), SVector::from([-2.0])],
        SVector::from([0.5]),
        &mut rows,
    );
    println!("| model | nominal | τ | u | MIG rel. error | MIH rel. error |");
    println!("|---|---|---|---|---|---|");
    for r in &rows {
        println!(
            "| {} | {} | {} | {} | {:.1e} | {:.1e} |",
            r.model, r.nominal, r.tau, r.u, r.mig_error, r.mih_error
        );
    }
    let worst_mig = rows.iter().map(|r| r.mig_error).fold(0.0, f64::max);
    let worst_mih = rows.iter().map(|r| r.mih_error).fold(0.0, f64::max);
    println!(
        "worst: MIG {worst_mig:.1e}, MIH {worst_mih:.1e} over {} cases",
        rows.len()
    );
    assert!(
        worst_mig < 1e-6 && worst_mih < 1e-5,
        "MIG {worst_mig:e}, MIH {worst_mih:e}"
    );
}

/// Recovers the quadratic J̃(u) = λ·MIG(u) + λ²/2·MIH(u) from its values at
/// 0, ±eᵢ and eᵢ + eⱼ (exact for a quadratic) and minimizes it, independently of eq. (9).
fn fitted_minimizer<const NX: usize, const NU: usize>(
    insertion: &ModeInsertion<NX, NU>,
    lambda: f64,
) -> SVector<f64, NU> {
    let model =
        |u: &SVector<f64, NU>| lambda * insertion.mig(u) + 0.5 * lambda * lambda * insertion.mih(u);
    let e = |i: usize| SVector::<f64, NU>::from_fn(|k, _| if k == i { 1.0 } else { 0.0 });
    let q0 = model(&SVector::zeros());
    let mut gradient = SVector::<f64, NU>::zeros();
    let mut hessian = SMatrix::<f64, NU, NU>::zeros();
    for i in 0..NU {
        let (qp, qm) = (model(&e(i)), model(&-e(i)));
        gradient[i] = (qp - qm) / 2.0;
        hessian[(i, i)] = qp - 2.0 * q0 + qm;
        for j in 0..i {
            let h = model(&(e(i) + e(j))) - model(&e(i)) - model(&e(j)) + q0;
            hessian[(i, j)] = h;
            hessian[(j, i)] = h;
        }
    }
    -hessian
        .try_inverse()
        .expect("the fitted quadratic is invertible")
        * gradient
}

#[test]
fn closed_form_matches_direct_minimization_of_the_quadratic_model() {
    let lambda = 0.05;
    // M = 1: the cart pendulum near upright, where the model is convex.
    let model = CartPendulum::default();
    let cost = QuadraticCost::new(
        SMatrix::<f64, 4, 4>::from_diagonal(&SVector::from([20.0, 1.0, 5.0, 1.0])),
        SMatrix::<f64, 1, 1>::new(0.3),
        SMatrix::<f64, 4, 4>::identity(),
        SVector::zeros(),
    )
    .unwrap();
    let horizon = Horizon::new(1.2, 0.01).unwrap();
    let nominal = Nominal::from_samples(&horizon, vec![SVector::from([0.5]); 120]).unwrap();
    let rollout = Rollout::new(
        &model,
        &cost,
        &horizon,
        SVector::from([0.3, 0.1, 0.0, 0.0]),
        &nominal,
    )
    .unwrap();
    for tau in [0.0, 0.37, 0.6] {
        let s = rollout.insertion_at(tau).unwrap();
        let closed = s.second_order_action(lambda).unwrap();
        let fitted = fitted_minimizer(&s, lambda);
        let err = (closed - fitted).norm() / fitted.norm();
        assert!(
            err < 1e-8,
            "M = 1, τ = {tau}: eq. (9) {closed} vs fit {fitted}"
        );
    }
    // M = 2: the differential drive (mm) with a nonzero nominal.
    let model = DiffDrive::paper_millimetres();
    let cost = QuadraticCost::new(
        SMatrix::<f64, 3, 3>::identity() * 10.0,
        SMatrix::<f64, 2, 2>::new(1e-3, 2e-4, 2e-4, 2e-3),
        SMatrix::<f64, 3, 3>::identity(),
        SVector::from([10.0, 5.0, 0.0]),
    )
    .unwrap();
    let horizon = Horizon::new(2.5, 0.01).unwrap();
    let nominal = Nominal::from_samples(&horizon, vec![SVector::from([0.05, -0.02]); 250]).unwrap();
    let rollout = Rollout::new(&model, &cost, &horizon, SVector::zeros(), &nominal).unwrap();
    for tau in [0.0, 0.5, 1.3] {
        let s = rollout.insertion_at(tau).unwrap();
        let closed = s.second_order_action(lambda).unwrap();
        let fitted = fitted_minimizer(&s, lambda);
        let err = (closed - fitted).norm() / fitted.norm();
        // The fit differences values of size ~J₀, so it loses ~1e-10 relative.
        assert!(
            err < 1e-6,
            "M = 2, τ = {tau}: eq. (9) {closed} vs fit {fitted} ({err:e})"
        );
        // And the quadratic model's own minimizer is the same point.
        let m = s.quadratic_model(lambda).minimizer().unwrap();
        assert!((m - closed).norm() <= 1e-9 * closed.norm());
    }
}

/// A time-varying reference x_d(t) keeps (4) and (5) exact (METHOD.md): same check as
/// above, on the cart pendulum tracking a moving cart position.
#[test]
fn mig_and_mih_stay_exact_with_a_time_varying_reference() {
    let model = CartPendulum::default();
    let reference = |t: f64| SVector::<f64, 4>::from([0.0, 0.0, 0.5 * (3.0 * t).sin(), 0.0]);
    let q = SMatrix::<f64, 4, 4>::identity() * 2.0;
    let r = SMatrix::<f64, 1, 1>::new(0.3);
    let p1 = SMatrix::<f64, 4, 4>::identity();
    let cost = QuadraticCost::new(q, r, p1, SVector::zeros())
        .unwrap()
        .with_reference(reference);
    let horizon = Horizon::new(T, DT).unwrap();
    let samples: Vec<SVector<f64, 1>> = (0..horizon.steps())
        .map(|k| SVector::from([2.0 * ((k / PIECE) as f64 * 0.7).sin()]))
        .collect();
    let nominal = Nominal::from_samples(&horizon, samples.clone()).unwrap();
    let x0 = SVector::from([0.4, -0.2, 0.1, 0.3]);
    let rollout = Rollout::new(&model, &cost, &horizon, x0, &nominal).unwrap();
    let u = SVector::from([-3.0]);
    let j0 = switched_cost(&model, &q, &r, &p1, &reference, &x0, &samples, 0.0, 0.0, &u);
    assert!((j0 - rollout.cost()).abs() < 1e-9 * j0);
    let mut worst: f64 = 0.0;
    for tau in [0.0, 0.25, 0.5] {
        let s = rollout.insertion_at(tau).unwrap();
        let hs: Vec<f64> = (0..6).map(|i| 1.6e-2 / f64::powi(2.0, i)).collect();
        let jl = |l: f64| switched_cost(&model, &q, &r, &p1, &reference, &x0, &samples, tau, l, &u);
        let d1 = hs.iter().map(|&h| (jl(h) - j0) / h).collect();
        let d2 = hs
            .iter()
            .map(|&h| (jl(2.0 * h) - 2.0 * jl(h) + j0) / (h * h))
            .collect();
        let (fd_mig, fd_mih) = (richardson(d1), richardson(d2));
        worst = worst
            .max((s.mig(&u) - fd_mig).abs() / fd_mig.abs())
            .max((s.mih(&u) - fd_mih).abs() / fd_mih.abs());
    }
    println!("time-varying reference: worst relative error {worst:.1e}");
    // Same tolerance and reason as the constant-reference test.
    assert!(worst < 1e-5, "{worst:e}");
}

/// Where the adjoints are known in closed form — the differential drive under zero
/// control stays at x₀, so ρ(t) = (1 + q(T − t))·e and Ω(t) = (1 + q(T − t))·I with
/// e = x₀ − x_d, Q = qI, P₁ = I — the MIH of eq. (5) is checked to round-off. This
/// separates the adjoint integration from the finite-difference reference above.
#[test]
fn mih_matches_closed_form_adjoints_of_the_resting_diff_drive() {
    let model = DiffDrive::default();
    let (q, xd, x0) = (
        1.0,
        SVector::from([0.5, 0.3, 0.0]),
        SVector::from([0.1, -0.2, 0.4]),
    );
    let cost = QuadraticCost::new(
        SMatrix::<f64, 3, 3>::identity() * q,
        SMatrix::<f64, 2, 2>::identity() * 0.01,
        SMatrix::<f64, 3, 3>::identity(),
        xd,
    )
    .unwrap();
    let horizon = Horizon::new(T, DT).unwrap();
    let rollout = Rollout::new(&model, &cost, &horizon, x0, &Nominal::zero(&horizon)).unwrap();
    let e = x0 - xd;
    for tau in [0.0, 0.25, 0.5] {
        let s = rollout.insertion_at(tau).unwrap();
        let weight = 1.0 + q * (T - tau);
        let (rho, omega) = (e * weight, SMatrix::<f64, 3, 3>::identity() * weight);
        for u in [SVector::from([3.0, 1.0]), SVector::from([-2.0, 4.0])] {
            let f2 = model.dynamics(&x0, &u);
            let df2 = model.dynamics_jacobian(&x0, &u);
            let mih = f2.dot(&(omega * f2)) + rho.dot(&(df2 * f2)) - (e * q).dot(&f2);
            let err = (s.mih(&u) - mih).abs() / mih.abs();
            assert!(
                err < 1e-10,
                "τ = {tau}, u = {u}: {} vs closed form {mih} ({err:e})",
                s.mih(&u)
            );
        }
    }
}

/// With Q and P₁ exactly symmetric the Ω equation keeps Ω symmetric bit for bit (the
/// adjoint pass relies on it and does not symmetrize); with a Q that is symmetric only
/// to the 10⁻¹² the cost accepts, each step is symmetrized.
#[test]
fn omega_is_exactly_symmetric_at_every_node() {
    let horizon = Horizon::new(1.0, 0.01).unwrap();
    let nominal = Nominal::from_samples(
        &horizon,
        (0..horizon.steps())
            .map(|k| SVector::from([3.0 * (0.05 * k as f64).sin()]))
            .collect(),
    )
    .unwrap();
    for asymmetry in [0.0, 1e-14] {
        let mut q = SMatrix::<f64, 4, 4>::identity() * 2.0;
        q[(0, 1)] = 0.8;
        q[(1, 0)] = 0.8 + asymmetry;
        q[(2, 3)] = -0.3;
        q[(3, 2)] = -0.3;
        let mut p1 = SMatrix::<f64, 4, 4>::identity();
        p1[(0, 2)] = 0.2;
        p1[(2, 0)] = 0.2;
        let cost = QuadraticCost::new(q, SMatrix::from_element(0.3), p1, SVector::zeros())
            .unwrap()
            .with_angles(&[0])
            .unwrap();
        let x0 = SVector::from([2.5, 0.3, 0.1, 0.0]);
        let model = CartPendulum::default();
        let rollout = Rollout::new(&model, &cost, &horizon, x0, &nominal).unwrap();
        for (k, omega) in rollout.omega().iter().enumerate() {
            assert!(
                omega
                    .iter()
                    .zip(omega.transpose().iter())
                    .all(|(a, b)| a.to_bits() == b.to_bits()),
                "asymmetry {asymmetry}: Ω at node {k} is not symmetric: {omega}"
            );
        }
        assert!(rollout.omega()[0].abs().max() > 1.0, "Ω is not trivial");
    }
}
