//! Feedback default policies: MIG and MIH of an action inserted into the closed loop of
//! a nonlinear policy against finite differences of the simulated J(λ); the LQR's
//! Riccati solution against a hand-solved case and an independent integration; the
//! controller's closed loop against a hand-written one; bad input.

use needle::balance;
use needle::core::policy::{Catch, DefaultPolicy, GatedLqr, Lqr};
use needle::models::{Acrobot, CartPendulum, DiffDrive, Pendubot};
use needle::nalgebra::{Matrix2, SMatrix, SVector, Vector2, Vector4};
use needle::prelude::*;

use crate::support::richardson;

const DT: f64 = 1e-3;
const T: f64 = 1.0;

/// J of the closed loop with a constant u on [τ, τ + λ]: μ(t, x) at every RK4 stage
/// outside the window, the running cost ℓ + ½uᵀRu by RK4 quadrature at the stages.
/// Written here, independently of needle's integrators.
#[allow(clippy::too_many_arguments)]
fn switched_closed_loop_cost<M, P, const NX: usize, const NU: usize>(
    model: &M,
    policy: &P,
    q: &SMatrix<f64, NX, NX>,
    r: &SMatrix<f64, NU, NU>,
    p1: &SMatrix<f64, NX, NX>,
    x0: &SVector<f64, NX>,
    dt: f64,
    tau: f64,
    lambda: f64,
    u: &SVector<f64, NU>,
) -> f64
where
    M: ControlAffine<NX, NU>,
    P: DefaultPolicy<NX, NU>,
{
    let steps = (T / dt).round() as usize;
    let mut breaks: Vec<f64> = (0..=steps).map(|k| k as f64 * dt).collect();
    if lambda > 0.0 {
        breaks.push(tau);
        breaks.push(tau + lambda);
    }
    breaks.sort_by(f64::total_cmp);
    breaks.dedup_by(|a, b| (*a - *b).abs() < 1e-13);
    let (mut x, mut j) = (*x0, 0.0);
    for w in breaks.windows(2) {
        let h = w[1] - w[0];
        let inside = lambda > 0.0 && w[0] >= tau - 1e-12 && w[0] < tau + lambda - 1e-12;
        let control = |t: f64, y: &SVector<f64, NX>| if inside { *u } else { policy.control(t, y) };
        let running = |y: &SVector<f64, NX>, c: &SVector<f64, NU>| {
            0.5 * y.dot(&(q * y)) + 0.5 * c.dot(&(r * c))
        };
        let t = w[0];
        let u1 = control(t, &x);
        let k1 = model.dynamics(&x, &u1);
        let x2 = x + k1 * (h / 2.0);
        let u2 = control(t + h / 2.0, &x2);
        let k2 = model.dynamics(&x2, &u2);
        let x3 = x + k2 * (h / 2.0);
        let u3 = control(t + h / 2.0, &x3);
        let k3 = model.dynamics(&x3, &u3);
        let x4 = x + k3 * h;
        let u4 = control(t + h, &x4);
        let k4 = model.dynamics(&x4, &u4);
        j += (running(&x, &u1)
            + 2.0 * running(&x2, &u2)
            + 2.0 * running(&x3, &u3)
            + running(&x4, &u4))
            * h
            / 6.0;
        x += (k1 + (k2 + k3) * 2.0 + k4) * (h / 6.0);
    }
    j + 0.5 * x.dot(&(p1 * x))
}

/// The worst relative errors of MIG and MIH against the finite differences, over τ
/// and the actions, both simulated on a grid of `dt`.
fn worst_errors<M, P, const NX: usize, const NU: usize>(
    model: &M,
    policy: &P,
    x0: SVector<f64, NX>,
    dt: f64,
    r: f64,
    us: &[SVector<f64, NU>],
) -> (f64, f64)
where
    M: ControlAffine<NX, NU>,
    P: DefaultPolicy<NX, NU>,
{
    let q = SMatrix::<f64, NX, NX>::from_fn(|i, j| if i == j { 1.0 + 0.5 * i as f64 } else { 0.0 });
    let rm = SMatrix::<f64, NU, NU>::identity() * r;
    let p1 = SMatrix::<f64, NX, NX>::identity();
    let cost = QuadraticCost::new(q, rm, p1, SVector::zeros()).unwrap();
    let horizon = Horizon::new(T, dt).unwrap();
    let rollout = Rollout::closed_loop(model, &cost, &horizon, x0, policy, None).unwrap();
    let j0 = switched_closed_loop_cost(model, policy, &q, &rm, &p1, &x0, dt, 0.0, 0.0, &us[0]);
    assert!(
        (j0 - rollout.cost()).abs() < 1e-9 * j0.abs().max(1.0),
        "J0 {j0} vs the rollout's {}",
        rollout.cost()
    );
    let mut pairs = Vec::new();
    for tau in [0.0, 0.25, 0.5] {
        let insertion = rollout.insertion_at(tau).unwrap();
        for u in us {
            // Insertions from 4 ms down: under a high-gain LQR the closed loop's time
            // constants are a few ms, and Richardson from 16 ms was outside the
            // asymptotic range (measured on the gated pendubot below, τ = 0.25 s,
            // u = −2: the MIH 7e-6 relative off from 16 ms, 4e-8 from 4 ms).
            let hs: Vec<f64> = (0..6).map(|i| 4e-3 / f64::powi(2.0, i)).collect();
            let jl =
                |l: f64| switched_closed_loop_cost(model, policy, &q, &rm, &p1, &x0, dt, tau, l, u);
            let d1: Vec<f64> = hs.iter().map(|&h| (jl(h) - j0) / h).collect();
            let d2: Vec<f64> = hs
                .iter()
                .map(|&h| (jl(2.0 * h) - 2.0 * jl(h) + j0) / (h * h))
                .collect();
            let (fd_mig, fd_mih) = (richardson(d1), richardson(d2));
            let (mig, mih) = (insertion.mig(u), insertion.mih(u));
            println!(
                "τ = {tau}, u = {:?}: MIG {mig:.9e} (FD {fd_mig:.9e}), MIH {mih:.9e} (FD {fd_mih:.9e})",
                u.as_slice()
            );
            pairs.push(([mig, mih], [fd_mig, fd_mih]));
        }
    }
    // Relative to the value, with a floor at a tenth of the system's largest |value|:
    // the reference's second difference has an absolute round-off (≈ 3e-5 on the
    // pendubot's MIH of ≈ 100), which a near-zero MIH would otherwise divide by.
    let worst = |i: usize| {
        let scale = pairs.iter().map(|(_, fd)| fd[i].abs()).fold(0.0, f64::max);
        pairs
            .iter()
            .map(|(got, fd)| (got[i] - fd[i]).abs() / fd[i].abs().max(0.1 * scale))
            .fold(0.0, f64::max)
    };
    (worst(0), worst(1))
}

/// A nonlinear, time-varying swing law on the cart pendulum's angle.
struct CartSwing;
impl DefaultPolicy<4, 1> for CartSwing {
    fn control<S: Scalar>(&self, t: f64, x: &SVector<S, 4>) -> SVector<S, 1> {
        let gain = 1.0 + 0.3 * (2.0 * t).sin();
        SVector::from([
            x[0].sin() * (-2.0 * gain) - x[1] * 0.5 + x[2].tanh() * 0.3 - x[3] * x[1] * 0.2
        ])
    }
}

/// A nonlinear law on a double pendulum.
struct DoublePendulumLaw;
impl DefaultPolicy<4, 1> for DoublePendulumLaw {
    fn control<S: Scalar>(&self, _t: f64, x: &SVector<S, 4>) -> SVector<S, 1> {
        SVector::from([x[0].sin() * (-3.0) - x[1] * x[1] * 0.4 - x[2] * 0.5 - x[3].tanh() * 0.2])
    }
    fn is_time_invariant(&self) -> bool {
        true
    }
}

/// A nonlinear two-input law on the differential drive.
struct DriveLaw;
impl DefaultPolicy<3, 2> for DriveLaw {
    fn control<S: Scalar>(&self, _t: f64, x: &SVector<S, 3>) -> SVector<S, 2> {
        SVector::from([
            x[0] * x[2].cos() * (-2.0) + x[1].sin(),
            x[1] * (-1.5) - x[2] * x[0] * 0.5,
        ])
    }
    fn is_time_invariant(&self) -> bool {
        true
    }
}

/// Tolerance 1e-5 relative, as for the open-loop default (the reference's second
/// difference limits it; the printed errors are the measurement). Any missing term of
/// the policy (h·Dₓμ in Dₓf₁, DₓμᵀRDₓμ in ∇²ℓ₁, the cross terms, the MIH's σ term)
/// moves the MIH by 1e-3 or more.
#[test]
fn mig_and_mih_of_a_feedback_default_match_finite_differences_of_the_simulated_cost() {
    let worst = [
        (
            "CartPendulum, time-varying law",
            worst_errors(
                &CartPendulum::default(),
                &CartSwing,
                Vector4::new(2.5, 0.3, 0.1, 0.0),
                DT,
                0.3,
                &[SVector::from([2.0]), SVector::from([-5.0])],
            ),
        ),
        (
            "Acrobot",
            worst_errors(
                &Acrobot::default(),
                &DoublePendulumLaw,
                Vector4::new(0.3, -0.2, 0.1, 0.2),
                DT,
                0.1,
                &[SVector::from([1.0]), SVector::from([-2.0])],
            ),
        ),
        (
            "Pendubot",
            worst_errors(
                &Pendubot::default(),
                &DoublePendulumLaw,
                Vector4::new(0.3, -0.2, 0.1, 0.2),
                DT,
                0.1,
                &[SVector::from([1.0]), SVector::from([-2.0])],
            ),
        ),
        (
            "Pendubot, the gated LQR at upright",
            worst_errors(
                &Pendubot::default(),
                &balance::lqr(&Pendubot::default())
                    .and_then(|lqr| lqr.gated(balance::LQR_GATE))
                    .unwrap(),
                Vector4::new(3.0, 0.1, 0.1, -0.2),
                DT,
                0.1,
                &[SVector::from([1.0]), SVector::from([-2.0])],
            ),
        ),
        (
            // The acrobot's cost-to-go is steep (P reaches 1e4): from here its gate
            // opens from 0.67 to 1 over the horizon, through the gate's curved part.
            "Acrobot, the gated LQR at upright",
            worst_errors(
                &Acrobot::default(),
                &balance::lqr(&Acrobot::default())
                    .and_then(|lqr| lqr.gated(balance::LQR_GATE))
                    .unwrap(),
                Vector4::new(std::f64::consts::PI + 0.004, -0.006, 0.02, 0.02),
                // Its closed loop is the stiffest here: on the 1 ms grid the reference's
                // own discretization was 1.6e-4 off the MIH (needle's value moved by
                // 3e-8 from 1 ms to 0.25 ms, the reference's by 1.6e-4, onto it).
                DT / 4.0,
                0.1,
                &[SVector::from([1.0]), SVector::from([-2.0])],
            ),
        ),
        (
            "DiffDrive",
            worst_errors(
                &DiffDrive::default(),
                &DriveLaw,
                SVector::from([0.1, -0.2, 0.4]),
                DT,
                0.01,
                &[SVector::from([3.0, 1.0]), SVector::from([-2.0, 4.0])],
            ),
        ),
    ];
    for (name, (mig, mih)) in &worst {
        println!("{name}: worst MIG error {mig:.2e}, worst MIH error {mih:.2e}");
    }
    for (name, (mig, mih)) in &worst {
        assert!(
            *mig < 1e-6 && *mih < 1e-5,
            "{name}: MIG {mig:.2e}, MIH {mih:.2e}"
        );
    }
}

/// AᵀP + PA − PBR⁻¹BᵀP + Q.
fn residual<const NX: usize, const NU: usize>(
    a: &SMatrix<f64, NX, NX>,
    b: &SMatrix<f64, NX, NU>,
    q: &SMatrix<f64, NX, NX>,
    r: &SMatrix<f64, NU, NU>,
    p: &SMatrix<f64, NX, NX>,
) -> SMatrix<f64, NX, NX> {
    let g = b * r.try_inverse().unwrap() * b.transpose();
    a.transpose() * p + p * a - p * g * p + q
}

/// The Riccati differential equation Ṗ = AᵀP + PA − PBR⁻¹BᵀP + Q integrated from P = 0
/// by RK4 until it stops changing: the infinite-horizon cost-to-go by a method
/// independent of the sign function and Newton–Kleinman.
fn riccati_by_integration<const NX: usize, const NU: usize>(
    a: &SMatrix<f64, NX, NX>,
    b: &SMatrix<f64, NX, NU>,
    q: &SMatrix<f64, NX, NX>,
    r: &SMatrix<f64, NU, NU>,
    h: f64,
) -> SMatrix<f64, NX, NX> {
    let rate = |p: &SMatrix<f64, NX, NX>| residual(a, b, q, r, p);
    let mut p = SMatrix::<f64, NX, NX>::zeros();
    for _ in 0..10_000_000 {
        let k1 = rate(&p);
        let k2 = rate(&(p + k1 * (h / 2.0)));
        let k3 = rate(&(p + k2 * (h / 2.0)));
        let k4 = rate(&(p + k3 * h));
        let step = (k1 + (k2 + k3) * 2.0 + k4) * (h / 6.0);
        p += step;
        if step.norm() <= 1e-15 * p.norm() {
            break;
        }
    }
    p
}

/// The largest real part of the eigenvalues of a square matrix.
fn spectral_abscissa<const NX: usize>(m: &SMatrix<f64, NX, NX>) -> f64 {
    needle::nalgebra::DMatrix::from_column_slice(NX, NX, m.as_slice())
        .complex_eigenvalues()
        .iter()
        .map(|e| e.re)
        .fold(f64::NEG_INFINITY, f64::max)
}

#[test]
fn the_lqr_of_the_double_integrator_is_the_hand_solved_riccati_solution() {
    // ẍ = u, Q = diag(q1, q2), R = r: P₁₂ = √(q1·r), P₂₂ = √(r(q2 + 2P₁₂)),
    // P₁₁ = P₁₂·P₂₂/r, K = [P₁₂, P₂₂]/r.
    let a = Matrix2::new(0.0, 1.0, 0.0, 0.0);
    let b = SMatrix::<f64, 2, 1>::new(0.0, 1.0);
    for (q1, q2, r) in [(1.0, 1.0, 1.0), (4.0, 0.5, 0.1), (100.0, 3.0, 2.0)] {
        let q = Matrix2::new(q1, 0.0, 0.0, q2);
        let rm = SMatrix::<f64, 1, 1>::new(r);
        let lqr = Lqr::from_linearization(
            &a,
            &b,
            &q,
            &rm,
            Vector2::zeros(),
            SVector::zeros(),
            [false; 2],
        )
        .unwrap();
        let p12 = (q1 * r).sqrt();
        let p22 = (r * (q2 + 2.0 * p12)).sqrt();
        let p11 = p12 * p22 / r;
        let expected = Matrix2::new(p11, p12, p12, p22);
        let p = lqr.cost_to_go();
        assert!(
            (p - expected).norm() <= 1e-12 * expected.norm(),
            "{p} vs {expected}"
        );
        let k = lqr.gain();
        assert!((k[(0, 0)] - p12 / r).abs() < 1e-12 * (p12 / r));
        assert!((k[(0, 1)] - p22 / r).abs() < 1e-12 * (p22 / r));
    }
}

/// A law given by its gain acts as μ = u_goal − K·(x ⊖ x_goal) with the angles wrapped
/// (values by hand), and a non-finite gain, cost-to-go or goal is refused.
#[test]
fn an_lqr_from_a_given_gain_is_that_law_and_refuses_non_finite_parts() {
    let gain = SMatrix::<f64, 1, 2>::new(2.0, 0.5);
    let goal = Vector2::new(std::f64::consts::PI, 0.0);
    let lqr = Lqr::from_gain(
        gain,
        Matrix2::identity(),
        goal,
        SVector::from([1.0]),
        [true, false],
    )
    .unwrap();
    // x = (−π + 0.1, 0.4): the angle error wraps to 0.1, so μ = 1 − 2·0.1 − 0.5·0.4.
    let x = Vector2::new(-std::f64::consts::PI + 0.1, 0.4);
    let mu = lqr.control(0.0, &x)[0];
    assert!((mu - (1.0 - 0.2 - 0.2)).abs() < 1e-12, "{mu}");
    assert_eq!(lqr.angles(), &[true, false]);
    let nan = SMatrix::<f64, 1, 2>::new(f64::NAN, 0.0);
    for result in [
        Lqr::from_gain(nan, Matrix2::zeros(), goal, SVector::zeros(), [false; 2]),
        Lqr::from_gain(
            gain,
            Matrix2::from_element(f64::INFINITY),
            goal,
            SVector::zeros(),
            [false; 2],
        ),
        Lqr::from_gain(
            gain,
            Matrix2::zeros(),
            Vector2::new(f64::NAN, 0.0),
            SVector::zeros(),
            [false; 2],
        ),
    ] {
        assert!(matches!(result, Err(Error::NonFinite { .. })), "{result:?}");
    }
}

/// The scalar discrete Riccati equation solved by hand: p = q + a²p − a²b²p²/(r + b²p)
/// is b²p² + (r − a²r − qb²)p − qr = 0, whose positive root is the solution.
#[test]
fn the_discrete_riccati_solution_of_a_scalar_system_is_the_hand_solved_root() {
    use needle::core::policy::solve_discrete_riccati;
    for (a, b, q, r) in [
        (2.0, 1.0, 1.0, 1.0),
        (0.5, 0.3, 4.0, 0.1),
        (1.05, 0.02, 10.0, 3.0),
    ] {
        let m = |v: f64| SMatrix::<f64, 1, 1>::new(v);
        let p = solve_discrete_riccati(&m(a), &m(b), &m(q), &m(r)).unwrap()[(0, 0)];
        let (qa, qb, qc) = (b * b, r - a * a * r - q * b * b, -q * r);
        let root = (-qb + (qb * qb - 4.0 * qa * qc).sqrt()) / (2.0 * qa);
        assert!((p - root).abs() <= 1e-12 * root, "{p} vs {root}");
    }
}

/// The sampled LQR of the cart pendulum at upright: the zero-order hold against an RK4
/// integration of the linearization with the control held; the discrete Riccati residual;
/// a Schur-stable sampled loop; the continuous LQR as the sample time goes to zero; a
/// bad sample time refused.
#[test]
fn the_sampled_lqr_holds_the_control_for_its_period_and_tends_to_the_continuous_one() {
    use needle::core::Derivatives;
    use needle::core::policy::zero_order_hold;
    let model = CartPendulum::default();
    let cost = needle::paper::cart_pendulum_swing_up_cost(0.3);
    let d = model.point_derivatives(&Vector4::zeros());
    let (a, b) = (d.dynamics_jacobian(&SVector::zeros()), d.fields);
    let h = 0.05;
    let (ad, bd) = zero_order_hold(&a, &b, h);
    // Columns of [A_d, B_d]: the linear ODE from each unit state (u = 0) and from zero
    // under a unit held control, by RK4 with 10⁴ steps.
    let flow = |x0: Vector4<f64>, u: f64| {
        let steps = 10_000;
        let dt = h / steps as f64;
        let f = |x: &Vector4<f64>| a * x + b * u;
        let mut x = x0;
        for _ in 0..steps {
            let k1 = f(&x);
            let k2 = f(&(x + k1 * (dt / 2.0)));
            let k3 = f(&(x + k2 * (dt / 2.0)));
            let k4 = f(&(x + k3 * dt));
            x += (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (dt / 6.0);
        }
        x
    };
    for j in 0..4 {
        let column = flow(Vector4::from_fn(|i, _| if i == j { 1.0 } else { 0.0 }), 0.0);
        assert!((ad.column(j) - column).norm() < 1e-12, "A_d column {j}");
    }
    assert!((bd.column(0) - flow(Vector4::zeros(), 1.0)).norm() < 1e-12);

    let (_, q) = cost.state_cost_gradient_hessian(0.0, &Vector4::zeros());
    let r = cost.control_weight();
    let sampled =
        Lqr::at_equilibrium_sampled(&model, &cost, Vector4::zeros(), SVector::zeros(), h).unwrap();
    let (p, k) = (sampled.cost_to_go(), sampled.gain());
    let (qd, rd) = (q * h, r * h);
    let dare = qd + ad.transpose() * p * ad
        - ad.transpose()
            * p
            * bd
            * (rd + bd.transpose() * p * bd).try_inverse().unwrap()
            * bd.transpose()
            * p
            * ad
        - p;
    assert!(
        dare.norm() <= 1e-10 * p.norm(),
        "DARE residual {}",
        dare.norm()
    );
    let radius = needle::nalgebra::DMatrix::from_column_slice(4, 4, (ad - bd * k).as_slice())
        .complex_eigenvalues()
        .iter()
        .map(|e| e.norm())
        .fold(0.0, f64::max);
    assert!(radius < 1.0, "sampled closed loop radius {radius}");

    let continuous =
        Lqr::at_equilibrium(&model, &cost, Vector4::zeros(), SVector::zeros()).unwrap();
    let mut previous = f64::INFINITY;
    for h in [1e-2, 1e-3, 1e-4] {
        let fine =
            Lqr::at_equilibrium_sampled(&model, &cost, Vector4::zeros(), SVector::zeros(), h)
                .unwrap();
        let gap = (fine.gain() - continuous.gain()).norm() / continuous.gain().norm();
        assert!(
            gap < previous,
            "h = {h}: {gap} did not shrink from {previous}"
        );
        previous = gap;
    }
    assert!(previous < 1e-3, "h = 1e-4: the gains differ by {previous}");
    for bad in [0.0, -0.1, f64::NAN] {
        let result =
            Lqr::at_equilibrium_sampled(&model, &cost, Vector4::zeros(), SVector::zeros(), bad);
        assert!(
            matches!(result, Err(Error::InvalidArgument { .. })),
            "{bad}"
        );
    }
}

/// At the upright equilibria of the bundled double pendulums and the cart pendulum, and
/// at the quadrotor's hover: the residual ≤ 1e-9·‖Q‖, A − BK Hurwitz, and (4 states)
/// P equal to the Riccati ODE integrated to steady state to 1e-7.
#[test]
fn the_lqr_solves_the_riccati_equation_of_the_bundled_models() {
    use needle::core::Derivatives;
    fn check<M: ControlAffine<NX, NU>, const NX: usize, const NU: usize>(
        name: &str,
        model: &M,
        cost: &QuadraticCost<NX, NU>,
        x_goal: SVector<f64, NX>,
        u_goal: SVector<f64, NU>,
        integrate: bool,
    ) {
        let lqr = Lqr::at_equilibrium(model, cost, x_goal, u_goal).unwrap();
        let d = model.point_derivatives(&x_goal);
        let (a, b) = (d.dynamics_jacobian(&u_goal), d.fields);
        let (_, q) = cost.state_cost_gradient_hessian(0.0, &x_goal);
        let r = cost.control_weight();
        let p = lqr.cost_to_go();
        let res = residual(&a, &b, &q, &r, p).norm();
        println!(
            "{name}: ‖residual‖ = {res:.2e}, ‖Q‖ = {:.2e}, ‖A‖ = {:.2e}, ‖P‖ = {:.2e}, ‖PGP‖ = {:.2e}, K = {:?}",
            q.norm(),
            a.norm(),
            p.norm(),
            (p * b * r.try_inverse().unwrap() * b.transpose() * p).norm(),
            lqr.gain().as_slice()
        );
        // The residual's floating-point floor is ε times its terms (‖AᵀP‖ ≈ 5e5 for the
        // acrobot, whose P reaches 1e4); 1e-9·‖Q‖ holds where P is moderate.
        let scale = (a.transpose() * p).norm()
            + (p * b * r.try_inverse().unwrap() * b.transpose() * p).norm()
            + q.norm();
        println!(
            "{name}: ‖residual‖ / ‖Q‖ = {:.2e}, / its terms = {:.2e}",
            res / q.norm(),
            res / scale
        );
        assert!(
            res <= 1e-11 * scale,
            "{name}: residual {res} against terms of {scale}"
        );
        let abscissa = spectral_abscissa(&(a - b * lqr.gain()));
        assert!(
            abscissa < 0.0,
            "{name}: A − BK has an eigenvalue with real part {abscissa}"
        );
        assert!(
            spectral_abscissa(&a) > 0.0,
            "{name}: the goal is unstable without control"
        );
        if integrate {
            let by_ode = riccati_by_integration(&a, &b, &q, &r, 1e-4);
            let error = (p - by_ode).norm() / by_ode.norm();
            println!("{name}: sign function vs the integrated Riccati ODE: {error:.2e}");
            assert!(error < 1e-7, "{name}: {error}");
        }
    }
    let weights = SMatrix::<f64, 4, 4>::from_diagonal(&Vector4::new(20.0, 10.0, 1.0, 1.0));
    let upright = Vector4::new(std::f64::consts::PI, 0.0, 0.0, 0.0);
    let cost = QuadraticCost::new(weights, SMatrix::<f64, 1, 1>::new(0.1), weights, upright)
        .unwrap()
        .with_angles(&[0, 1])
        .unwrap();
    check(
        "Acrobot",
        &Acrobot::default(),
        &cost,
        upright,
        SVector::zeros(),
        true,
    );
    check(
        "Pendubot",
        &Pendubot::default(),
        &cost,
        upright,
        SVector::zeros(),
        true,
    );
    let cart = needle::paper::cart_pendulum_swing_up_cost(0.3);
    // Q = diag(20, 0, 5, 0): (Q, A) detectable at the cart's upright.
    check(
        "CartPendulum",
        &CartPendulum::default(),
        &cart,
        Vector4::zeros(),
        SVector::zeros(),
        true,
    );
    let quadrotor = needle::models::Quadrotor::default();
    let hover = SVector::from([quadrotor.hover_thrust(), 0.0, 0.0, 0.0]);
    let quadrotor_cost = needle::quadrotor::quadrotor_cost(&quadrotor, None);
    check(
        "Quadrotor",
        &quadrotor,
        &quadrotor_cost,
        SVector::zeros(),
        hover,
        false,
    );
}

#[test]
fn an_lqr_refuses_what_has_no_stabilizing_solution() {
    let a = Matrix2::new(0.0, 1.0, 2.0, 0.0); // unstable
    let q = Matrix2::identity();
    let r = SMatrix::<f64, 1, 1>::new(1.0);
    let goal = (Vector2::zeros(), SVector::<f64, 1>::zeros());
    let build = |b: SMatrix<f64, 2, 1>, r: SMatrix<f64, 1, 1>| {
        Lqr::from_linearization(&a, &b, &q, &r, goal.0, goal.1, [false; 2])
    };
    // No input reaches the unstable mode.
    assert!(matches!(
        build(SMatrix::zeros(), r),
        Err(Error::NotStabilizable { .. })
    ));
    assert!(matches!(
        build(SMatrix::<f64, 2, 1>::new(0.0, 1.0), SMatrix::zeros()),
        Err(Error::InvalidWeight { which: "R", .. })
    ));
    assert!(matches!(
        build(SMatrix::<f64, 2, 1>::new(f64::NAN, 1.0), r),
        Err(Error::NonFinite { .. })
    ));
    // Hanging is an equilibrium of the acrobot, 1 rad is not.
    let weights = SMatrix::<f64, 4, 4>::identity();
    let cost = QuadraticCost::new(weights, r, weights, Vector4::zeros()).unwrap();
    let acrobot = Acrobot::default();
    assert!(Lqr::at_equilibrium(&acrobot, &cost, Vector4::zeros(), SVector::zeros()).is_ok());
    assert!(matches!(
        Lqr::at_equilibrium(
            &acrobot,
            &cost,
            Vector4::new(1.0, 0.0, 0.0, 0.0),
            SVector::zeros()
        ),
        Err(Error::NotEquilibrium { .. })
    ));
    assert!(matches!(
        Lqr::at_equilibrium(
            &acrobot,
            &cost,
            Vector4::new(f64::NAN, 0.0, 0.0, 0.0),
            SVector::zeros()
        ),
        Err(Error::NonFinite { .. })
    ));
}

/// The pendubot, the cost Q = P₁ = diag(20, 10, 1, 1), R = 0.1 about upright (angles
/// wrapped) and the LQR at upright; with `lqr_terminal`, P₁ = the LQR's cost-to-go.
fn pendubot_at_upright(lqr_terminal: bool) -> (Pendubot, QuadraticCost<4, 1>, Lqr<4, 1>) {
    let weights = SMatrix::<f64, 4, 4>::from_diagonal(&Vector4::new(20.0, 10.0, 1.0, 1.0));
    let upright = Vector4::new(std::f64::consts::PI, 0.0, 0.0, 0.0);
    let cost = |terminal| {
        QuadraticCost::new(weights, SMatrix::<f64, 1, 1>::new(0.1), terminal, upright)
            .unwrap()
            .with_angles(&[0, 1])
            .unwrap()
    };
    let model = Pendubot::default();
    let lqr = Lqr::at_equilibrium(&model, &cost(weights), upright, SVector::zeros()).unwrap();
    let terminal = if lqr_terminal {
        *lqr.cost_to_go()
    } else {
        weights
    };
    (model, cost(terminal), lqr)
}

/// The plant's control under a feedback default, re-derived by hand from the steps'
/// reports: each accepted action blended into cells of (actions' share s, policy's
/// share p) over its window [τ, τ + d] (`Window::Forward`), the cells shifted after
/// each sample, and u = s₀ + p₀·clamp(μ(t, x)) at the measured state.
#[test]
fn the_plant_receives_the_stored_actions_and_the_policy_elsewhere() {
    let (model, cost, lqr) = pendubot_at_upright(false);
    let (lo, hi) = (-15.0, 15.0);
    let (dt, horizon) = (0.01, 1.0);
    let mut controller = NeedleController::builder(model.clone(), cost)
        .horizon(horizon)
        .dt(dt)
        .window(Window::Forward)
        .line_search(LineSearch::Duration {
            initial: 0.1,
            halvings: 12,
            armijo: 1e-3,
        })
        .bounds(SVector::from([lo]), SVector::from([hi]))
        .default_policy(lqr.clone())
        .build()
        .unwrap();
    let n = (horizon / dt).round() as usize;
    let (mut stored, mut shares) = (vec![0.0; n], vec![1.0; n]);
    let mut x = Vector4::new(0.2, 0.0, 0.0, 0.0);
    let (mut accepted, mut policy_only) = (0, 0);
    for i in 0..300 {
        let t = i as f64 * dt;
        let report = controller.step(t, &x).unwrap();
        if report.accepted {
            accepted += 1;
            let a = report.tau - t;
            let b = a + report.duration;
            for k in 0..n {
                let (c0, c1) = (k as f64 * dt, (k + 1) as f64 * dt);
                let overlap = ((b.min(c1) - a.max(c0)).max(0.0) / dt).min(1.0);
                if overlap > 0.0 {
                    stored[k] += (report.action[0] - stored[k]) * overlap;
                    shares[k] *= 1.0 - overlap;
                }
            }
        }
        let mu = lqr.control(t, &x)[0].clamp(lo, hi);
        let expected = stored[0] + shares[0] * mu;
        if shares[0] == 1.0 {
            policy_only += 1;
        }
        let got = controller.controls()[0][0];
        assert!(
            (got - expected).abs() <= 1e-9 * (1.0 + expected.abs()),
            "step {i}: the plant gets {got}, by hand {expected}"
        );
        x = needle::core::derivatives::rk4_step(&model, &x, &SVector::from([got]), dt);
        controller.advance();
        stored.rotate_left(1);
        shares.rotate_left(1);
        stored[n - 1] = 0.0;
        shares[n - 1] = 1.0;
    }
    assert!(
        accepted > 30 && policy_only > 10,
        "{accepted} actions, {policy_only} policy-only samples"
    );
}

/// A policy that returns NaN is the step's typed error, never a NaN control; a
/// first-order controller with a singular R is refused at build.
#[test]
fn a_non_finite_policy_and_a_singular_first_order_weight_are_typed_errors() {
    struct Broken;
    impl DefaultPolicy<4, 1> for Broken {
        fn control<S: Scalar>(&self, _t: f64, x: &SVector<S, 4>) -> SVector<S, 1> {
            SVector::from([x[0] * f64::NAN])
        }
    }
    let cost = needle::paper::cart_pendulum_swing_up_cost(0.3);
    for order in [Order::First, Order::Second] {
        let mut controller = NeedleController::builder(CartPendulum::default(), cost.clone())
            .order(order)
            .default_policy(Broken)
            .build()
            .unwrap();
        let error = controller
            .step(0.0, &Vector4::new(1.0, 0.0, 0.0, 0.0))
            .unwrap_err();
        assert!(
            matches!(error, Error::PolicyNotFinite { .. }),
            "{order:?}: {error}"
        );
        assert!(controller.controls().iter().all(|u| u[0].is_finite()));
    }
    let singular = QuadraticCost::new(
        SMatrix::<f64, 4, 4>::identity(),
        SMatrix::<f64, 1, 1>::zeros(),
        SMatrix::<f64, 4, 4>::identity(),
        Vector4::zeros(),
    )
    .unwrap();
    let first = NeedleController::builder(CartPendulum::default(), singular.clone())
        .order(Order::First)
        .build();
    assert!(matches!(
        first,
        Err(Error::InvalidWeight { which: "R", .. })
    ));
    // Second order in a box keeps a singular R: the box bounds the action.
    assert!(
        NeedleController::builder(CartPendulum::default(), singular)
            .order(Order::Second)
            .bounds(SVector::from([-20.0]), SVector::from([20.0]))
            .build()
            .is_ok()
    );
}

/// Under a feedback policy a step whose action promises less than
/// `negligible_decrease`·J₀ (−MIG·d₀ with d₀ the first duration) searches nothing and
/// stores nothing; with 0 it searches as Algorithm 1 does; far from the goal the
/// default still acts; a negative or NaN ratio is refused at build.
#[test]
fn a_negligible_decrease_is_not_searched_for() {
    // The LQR's cost-to-go as P₁: near upright the LQR is then nearly optimal.
    let (model, cost, lqr) = pendubot_at_upright(true);
    let upright = *lqr.goal_state();
    let initial = 0.1;
    let builder = |order: Order| {
        NeedleController::builder(model.clone(), cost.clone())
            .order(order)
            .horizon(1.0)
            .line_search(LineSearch::Duration {
                initial,
                halvings: 12,
                armijo: 1e-3,
            })
            .bounds(SVector::from([-15.0]), SVector::from([15.0]))
            .default_policy(lqr.clone())
    };
    let ratio = needle::core::NEGLIGIBLE_DECREASE_WITH_FEEDBACK;
    for order in [Order::First, Order::Second] {
        let (mut skipped, mut searched) = (0, 0);
        for offset in [1e-6, 1e-4, 1e-2, 0.3] {
            let x = upright + Vector4::new(offset, -offset, 0.0, 0.0);
            let by_default = builder(order).build().unwrap().step(0.0, &x).unwrap();
            let always = builder(order)
                .negligible_decrease(0.0)
                .build()
                .unwrap()
                .step(0.0, &x)
                .unwrap();
            assert_eq!(by_default.mig.to_bits(), always.mig.to_bits());
            assert!(always.mig >= 0.0 || always.line_search_trials > 0);
            let negligible = -by_default.mig * initial < ratio * by_default.cost_before;
            if negligible {
                skipped += 1;
                assert_eq!(by_default.line_search_trials, 0, "{order:?} at {offset}");
                assert!(!by_default.accepted);
                assert_eq!(by_default.cost_after, by_default.cost_before);
            } else {
                searched += 1;
                assert_eq!(
                    by_default.line_search_trials, always.line_search_trials,
                    "{order:?} at {offset}"
                );
            }
        }
        // Near the goal the step skips; 0.3 rad off it searches.
        assert!(
            skipped >= 1 && searched >= 1,
            "{order:?}: {skipped} skipped, {searched} searched"
        );
    }
    for bad in [-1e-3, f64::NAN, f64::INFINITY] {
        assert!(matches!(
            builder(Order::Second).negligible_decrease(bad).build(),
            Err(needle::Error::InvalidArgument {
                what: "negligible decrease",
                ..
            })
        ));
    }
}

/// A second-order step after a negligible one may integrate ρ alone and stop when no
/// action can promise a decrease worth searching (every MIG ≥ −½σᵀR⁻¹σ): the closed
/// loop must be the one the steps that integrate Ω every time give, bit for bit, from
/// a start that searches first and holds later, under both application-time rules;
/// the skipped steps report the first-order action (MIH 0), and there must be some.
#[test]
fn skipping_omega_on_negligible_steps_changes_no_closed_loop() {
    let (model, cost, lqr) = pendubot_at_upright(true);
    let start = *lqr.goal_state() + Vector4::new(0.25, -0.2, 0.5, 0.0);
    for application_time in [ApplicationTime::MinimizeModel, ApplicationTime::Fixed(0.0)] {
        let run = |skip: bool| {
            NeedleController::builder(model.clone(), cost.clone())
                .horizon(1.0)
                .application_time(application_time)
                .bounds(SVector::from([-15.0]), SVector::from([15.0]))
                .default_policy(lqr.clone())
                .skip_omega_when_negligible(skip)
                .build()
                .unwrap()
                .run(start, 3.0)
                .unwrap()
        };
        let (skipping, always) = (run(true), run(false));
        let bits = |v: &[f64]| v.iter().map(|c| c.to_bits()).collect::<Vec<_>>();
        for (a, b) in skipping.states.iter().zip(&always.states) {
            assert_eq!(bits(a.as_slice()), bits(b.as_slice()));
        }
        for (a, b) in skipping.controls.iter().zip(&always.controls) {
            assert_eq!(bits(a.as_slice()), bits(b.as_slice()));
        }
        assert_eq!(skipping.total_cost.to_bits(), always.total_cost.to_bits());
        let mut skipped = 0;
        for (a, b) in skipping.reports.iter().zip(&always.reports) {
            assert_eq!(
                (a.accepted, a.line_search_trials, a.duration.to_bits()),
                (b.accepted, b.line_search_trials, b.duration.to_bits())
            );
            assert_eq!(a.cost_after.to_bits(), b.cost_after.to_bits());
            assert_ne!(b.kind, ActionKind::FirstOrder);
            if a.kind == ActionKind::FirstOrder {
                skipped += 1;
                assert!(!a.accepted && a.mih == 0.0 && a.line_search_trials == 0);
            } else {
                assert_eq!(a.mih.to_bits(), b.mih.to_bits());
            }
        }
        let searched = always
            .reports
            .iter()
            .filter(|r| r.line_search_trials > 0)
            .count();
        eprintln!("{application_time:?}: {skipped} steps skipped Ω, {searched} searched");
        assert!(
            skipped > 0 && searched > 0,
            "{application_time:?}: {skipped} steps skipped Ω, {searched} searched"
        );
    }
}

#[test]
fn the_lqr_cost_to_go_as_terminal_weight_replaces_only_p1() {
    let (_, built_with, lqr) = pendubot_at_upright(true);
    let (_, original, _) = pendubot_at_upright(false);
    let replaced = original
        .clone()
        .with_terminal_weight(*lqr.cost_to_go())
        .unwrap();
    // Off upright by an angle that wraps: the terminal term is P's, the running term
    // (and the wrapping) is the original's.
    let x = Vector4::new(-3.0, 0.2, -0.5, 0.4);
    let u = SVector::from([1.5]);
    let error = Vector4::new(
        -3.0 + 2.0 * std::f64::consts::PI - std::f64::consts::PI,
        0.2,
        -0.5,
        0.4,
    );
    let by_hand = 0.5 * (error.transpose() * lqr.cost_to_go() * error)[(0, 0)];
    assert!((replaced.terminal(2.0, &x) - by_hand).abs() <= 1e-12 * by_hand);
    assert_eq!(replaced.terminal(2.0, &x), built_with.terminal(2.0, &x));
    assert_eq!(replaced.running(0.3, &x, &u), original.running(0.3, &x, &u));
    assert_ne!(replaced.terminal(2.0, &x), original.terminal(2.0, &x));
    let mut skew = *lqr.cost_to_go();
    skew[(0, 1)] += 1.0;
    assert!(matches!(
        original.clone().with_terminal_weight(skew),
        Err(needle::Error::InvalidWeight { .. })
    ));
    assert!(matches!(
        original.with_terminal_weight(SMatrix::from_element(f64::NAN)),
        Err(needle::Error::InvalidWeight { .. })
    ));
}

#[test]
fn the_gated_lqr_is_the_lqr_at_the_goal_its_feedforward_far_away_and_smooth_between() {
    let (_, _, lqr) = pendubot_at_upright(false);
    let level = 2.0;
    let gated = lqr.clone().gated(level).unwrap();
    let upright = *lqr.goal_state();
    let cost_to_go = |x: &Vector4<f64>| {
        let e = lqr.error(x);
        0.5 * (e.transpose() * lqr.cost_to_go() * e)[(0, 0)]
    };
    // At the goal the gate is 1; where V = V₀ it is 1/e (by hand: exp(−1)); far away
    // the law is u_goal = 0.
    assert_eq!(gated.gate(&upright), 1.0);
    let direction = Vector4::new(1.0, -0.5, 0.3, 0.2);
    let scale = (level / cost_to_go(&(upright + direction))).sqrt();
    let at_level = upright + direction * scale;
    assert!((cost_to_go(&at_level) - level).abs() < 1e-12 * level);
    assert!((gated.gate(&at_level) - (-1.0_f64).exp()).abs() < 1e-14);
    let lqr_u = lqr.control(0.0, &at_level)[0];
    assert!(
        (gated.control(0.0, &at_level)[0] - lqr_u * (-1.0_f64).exp()).abs() < 1e-12 * lqr_u.abs()
    );
    let far = upright + direction * (4.0 * scale);
    assert!(
        gated.control(0.0, &far)[0].abs()
            < 1e-30 * lqr.control(0.0, &far)[0].abs().max(1.0) + 1e-100
    );
    // Where exp(−(V/V₀)²) underflows (V = 36·V₀) the law is exactly its feedforward,
    // with zero derivatives, over f64 and over dual numbers alike.
    let closed = upright + direction * (6.0 * scale);
    assert_eq!(gated.gate(&closed), 0.0);
    assert_eq!(gated.control(0.0, &closed), *lqr.goal_control());
    let (u, jacobian) = gated.control_and_jacobian(0.0, &closed);
    assert_eq!((u, jacobian), (*lqr.goal_control(), SMatrix::zeros()));
    assert_eq!(
        gated.weighted_hessian(0.0, &closed, &SVector::from([1.7])),
        SMatrix::<f64, 4, 4>::zeros()
    );
    let dual = gated.control(0.0, &closed.map(num_dual::Dual64::from_re))[0];
    assert_eq!((dual.re, dual.eps), (lqr.goal_control()[0], 0.0));
    // The same with a feedforward that is not zero: the quadrotor's hover thrust, 50 m
    // off the hover point.
    let quadrotor = needle::models::Quadrotor::default();
    let hover = needle::quadrotor::hover_lqr(&quadrotor)
        .unwrap()
        .gated(1.0)
        .unwrap();
    let mut off = SVector::<f64, 12>::zeros();
    off[0] = 50.0;
    assert_eq!(hover.gate(&off), 0.0);
    assert_eq!(
        hover.control(0.0, &off),
        needle::quadrotor::hover_control(&quadrotor)
    );
    assert_ne!(hover.control(0.0, &off)[0], 0.0);
    // Dₓμ (num-dual) against central differences, where the gate is changing fastest.
    let (u, jacobian) = gated.control_and_jacobian(0.0, &at_level);
    assert_eq!(u, gated.control(0.0, &at_level));
    let h = 1e-6;
    for k in 0..4 {
        let mut step = Vector4::zeros();
        step[k] = h;
        let fd = (gated.control(0.0, &(at_level + step))[0]
            - gated.control(0.0, &(at_level - step))[0])
            / (2.0 * h);
        assert!(
            (jacobian[(0, k)] - fd).abs() < 1e-6 * (1.0 + fd.abs()),
            "∂μ/∂x{k}: {} vs {fd}",
            jacobian[(0, k)]
        );
    }
    // Σσⱼ D²μⱼ against central differences of σᵀDₓμ.
    let sigma = SVector::from([1.7]);
    let hessian = gated.weighted_hessian(0.0, &at_level, &sigma);
    for k in 0..4 {
        let mut step = Vector4::zeros();
        step[k] = h;
        let row = |x: Vector4<f64>| gated.control_and_jacobian(0.0, &x).1.tr_mul(&sigma);
        let fd = (row(at_level + step) - row(at_level - step)) / (2.0 * h);
        for c in 0..4 {
            assert!(
                (hessian[(c, k)] - fd[c]).abs() < 1e-5 * (1.0 + fd[c].abs()),
                "σᵀ∂²μ/∂x{c}∂x{k}: {} vs {}",
                hessian[(c, k)],
                fd[c]
            );
        }
    }
    for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
        assert!(matches!(
            lqr.clone().gated(bad),
            Err(needle::Error::InvalidArgument { .. })
        ));
    }
}

#[test]
fn a_latched_gate_widens_once_caught_and_lets_go_only_past_its_release() {
    let (_, _, lqr) = pendubot_at_upright(false);
    let built = 1.0;
    let mut gate = lqr
        .clone()
        .gated(built)
        .unwrap()
        .with_catch(Catch::new(10.0, 50.0, 200.0).unwrap());
    let upright = *lqr.goal_state();
    let direction = Vector4::new(1.0, -0.5, 0.3, 0.2);
    // The state on `direction` where V = ½eᵀPe is `v` (V grows as the scale squared).
    let at = |v: f64| {
        let e = lqr.error(&(upright + direction));
        let unit = 0.5 * (e.transpose() * lqr.cost_to_go() * e)[(0, 0)];
        upright + direction * (v / unit).sqrt()
    };
    assert!((gate.cost_to_go_at(&at(30.0)) - 30.0).abs() < 1e-10);
    // Built released: at V = 30 the law is the LQR's times exp(−(30/1)²), i.e. 0.
    assert!(!gate.is_caught() && gate.level() == built);
    assert!(gate.control(0.0, &at(30.0))[0].abs() < 1e-300);
    // Above the engage level nothing changes; at V = 5 the latch engages.
    assert!(!gate.observe(0.0, &at(20.0)) && !gate.is_caught());
    assert!(gate.observe(0.0, &at(5.0)) && gate.is_caught() && gate.level() == 50.0);
    // Now the law at V = 30 is the LQR's times exp(−(30/50)²), by hand.
    let lqr_u = lqr.control(0.0, &at(30.0))[0];
    let by_hand = lqr_u * (-(30.0_f64 / 50.0).powi(2)).exp();
    assert!((gate.control(0.0, &at(30.0))[0] - by_hand).abs() < 1e-12 * by_hand.abs());
    // Past the engage level but not the release one: it holds; past the release, it
    // lets go and the built level returns.
    assert!(!gate.observe(0.0, &at(150.0)) && gate.is_caught());
    assert!(gate.observe(0.0, &at(250.0)) && !gate.is_caught() && gate.level() == built);
    assert!(!gate.observe(0.0, &at(150.0)) && !gate.is_caught());
    // reset_mode lets go too; with_catch again starts released at the built level.
    assert!(gate.observe(0.0, &at(1.0)));
    gate.reset_mode();
    assert!(!gate.is_caught() && gate.level() == built);
    assert!(gate.observe(0.0, &at(1.0)));
    let again = gate.with_catch(Catch::new(3.0, 7.0, f64::INFINITY).unwrap());
    assert!(!again.is_caught() && again.level() == built);
    // A gate without a latch never changes.
    let mut plain = lqr.clone().gated(built).unwrap();
    assert!(!plain.observe(0.0, &at(1e-3)) && plain.level() == built && plain.catch().is_none());
    for (engage, hold, release) in [
        (0.0, 1.0, 2.0),
        (-1.0, 1.0, 2.0),
        (f64::NAN, 1.0, 2.0),
        (f64::INFINITY, 1.0, f64::INFINITY),
        (1.0, 0.0, 2.0),
        (1.0, f64::NAN, 2.0),
        (1.0, f64::INFINITY, 2.0),
        (2.0, 1.0, 1.0),
        (1.0, 1.0, f64::NAN),
    ] {
        assert!(
            matches!(
                Catch::new(engage, hold, release),
                Err(needle::Error::InvalidArgument { .. })
            ),
            "({engage}, {hold}, {release})"
        );
    }
}

/// The cart front's needle point over the LQR: second order, λ₀ = 1e-2, two actions
/// per sample, the LQR's cost-to-go as P₁, behind the gate at V₀ = 1, with `catch`.
fn cart_over_gated_lqr(
    catch: Option<Catch>,
    reuse_rollout: bool,
) -> NeedleController<CartPendulum, 4, 1, QuadraticCost<4, 1>, GatedLqr<4, 1>> {
    let model = CartPendulum::default();
    let cost = needle::paper::cart_pendulum_swing_up_cost(0.3);
    let lqr = Lqr::at_equilibrium(&model, &cost, Vector4::zeros(), SVector::zeros()).unwrap();
    let mut gate = lqr.clone().gated(1.0).unwrap();
    if let Some(catch) = catch {
        gate = gate.with_catch(catch);
    }
    NeedleController::builder(model, cost.with_terminal_weight(*lqr.cost_to_go()).unwrap())
        .horizon(1.2)
        .dt(0.01)
        .lambda(1e-2)
        .bounds(SVector::from([-20.0]), SVector::from([20.0]))
        .actions_per_sample(2)
        .reuse_rollout(reuse_rollout)
        .default_policy(gate)
        .build()
        .unwrap()
}

#[test]
fn a_step_after_the_latch_engages_predicts_under_the_new_law() {
    // Reusing the last prediction is exact only while the law is the same: if the step
    // where the latch engages reused the trajectory of the narrow gate, the closed loop
    // with reuse would differ from the one without.
    let catch = Catch::new(10.0, 50.0, f64::INFINITY).unwrap();
    let x0 = Vector4::new(std::f64::consts::PI, 0.0, 0.0, 0.0);
    let mut reusing = cart_over_gated_lqr(Some(catch), true);
    let mut fresh = cart_over_gated_lqr(Some(catch), false);
    let (a, b) = (reusing.run(x0, 4.0).unwrap(), fresh.run(x0, 4.0).unwrap());
    assert!(reusing.policy().is_caught() && fresh.policy().is_caught());
    let bits = |v: &[f64]| v.iter().map(|c| c.to_bits()).collect::<Vec<_>>();
    for (p, q) in a.states.iter().zip(&b.states) {
        assert_eq!(bits(p.as_slice()), bits(q.as_slice()));
    }
    assert_eq!(a.total_cost.to_bits(), b.total_cost.to_bits());
    // reset lets go of the latch: the same run again is the same closed loop.
    reusing.reset();
    assert!(!reusing.policy().is_caught());
    let again = reusing.run(x0, 4.0).unwrap();
    assert_eq!(again.total_cost.to_bits(), a.total_cost.to_bits());
}

#[test]
fn under_measurement_noise_the_latch_keeps_the_cart_swing_up_caught() {
    // σ = 0.05 rad on the measured angle, the nominal plant, three noise seeds: with
    // the latch every swing-up ends within 0.3 rad of upright for its last 3 s; with
    // the narrow gate alone the noise throws it out of the catch.
    let catch = Catch::new(10.0, 50.0, f64::INFINITY).unwrap();
    let x0 = Vector4::new(std::f64::consts::PI, 0.0, 0.0, 0.0);
    let held = |catch: Option<Catch>, seed: u64| {
        let mut measure = needle::robustness::noisy_measurement(0.05, 0, seed).unwrap();
        let mut controller = cart_over_gated_lqr(catch, true);
        let plant = controller.model().clone();
        let run = controller
            .run_measured(&plant, x0, 10.0, &mut measure, 0, &mut ())
            .unwrap();
        let last = run.states.len() - 300;
        run.states[last..]
            .iter()
            .all(|x| needle::core::cost::wrap_angle(x[0]).abs() <= 0.3)
    };
    let seeds = [1, 2, 3];
    let latched: Vec<bool> = seeds.iter().map(|&s| held(Some(catch), s)).collect();
    let narrow: Vec<bool> = seeds.iter().map(|&s| held(None, s)).collect();
    assert_eq!(latched, [true; 3], "with the latch: {latched:?}");
    assert!(narrow.contains(&false), "without it: {narrow:?}");
}
