//! The iLQR baseline against a discrete Riccati recursion and an adjoint optimality
//! check.

use needle::core::baselines::{Ilqr, IlqrSettings};
use needle::models::CartPendulum;
use needle::nalgebra::{Matrix2, SMatrix, SVector, Vector2, Vector4};
use needle::prelude::*;

/// ẍ = −k·x − c·ẋ + u: a linear system written with the DSL.
#[derive(ControlAffine, Clone, Debug)]
#[state(x, v)]
#[input(u)]
#[drift(x = v, v = -k * x - c * v)]
#[field(u: v = 1.0)]
struct Oscillator {
    k: f64,
    c: f64,
}

#[test]
fn one_iteration_on_a_linear_quadratic_problem_is_the_lqr_solution() {
    let (k, c, dt, n) = (2.0, 0.3, 0.01, 150);
    let q = Matrix2::new(3.0, 0.5, 0.5, 1.0);
    let r = SMatrix::<f64, 1, 1>::new(0.2);
    let p1 = Matrix2::new(5.0, 0.0, 0.0, 2.0);
    let cost = QuadraticCost::new(q, r, p1, Vector2::zeros()).unwrap();
    let horizon = Horizon::new(n as f64 * dt, dt).unwrap();
    let settings = IlqrSettings {
        max_iterations: 1,
        mu_initial: 0.0,
        ..IlqrSettings::default()
    };
    let mut ilqr = Ilqr::new(Oscillator { k, c }, cost, horizon, None)
        .unwrap()
        .with_settings(settings)
        .unwrap();
    let x0 = Vector2::new(1.0, -0.5);
    let solution = ilqr.solve(&x0, None).unwrap();

    // RK4 of ẋ = Ax + Bu with u held is x⁺ = Φx + Γu with the truncated exponential
    // series; the stage cost is dt·(½xᵀQx + ½uᵀRu).
    let a = Matrix2::new(0.0, 1.0, -k, -c);
    let b = Vector2::new(0.0, 1.0);
    let ha = a * dt;
    let phi =
        Matrix2::identity() + ha + ha * ha / 2.0 + ha * ha * ha / 6.0 + ha * ha * ha * ha / 24.0;
    let gamma = (Matrix2::identity() + ha / 2.0 + ha * ha / 6.0 + ha * ha * ha / 24.0) * b * dt;
    let mut p = p1;
    let mut gains = vec![SMatrix::<f64, 1, 2>::zeros(); n];
    for kk in (0..n).rev() {
        let s = r[(0, 0)] * dt + (gamma.transpose() * p * gamma)[(0, 0)];
        let gain = (gamma.transpose() * p * phi) / s;
        p = q * dt + phi.transpose() * p * phi - phi.transpose() * p * gamma * gain;
        p = (p + p.transpose()) * 0.5;
        gains[kk] = gain;
    }
    let mut x = x0;
    for (kk, gain) in gains.iter().enumerate() {
        let u = -(gain * x)[(0, 0)];
        let got = solution.controls[kk][0];
        assert!(
            (got - u).abs() < 1e-9 * (1.0 + u.abs()),
            "step {kk}: iLQR {got} vs LQR {u}"
        );
        x = phi * x + gamma * u;
    }
    assert_eq!(solution.iterations.len(), 1);
}

#[test]
fn cart_pendulum_cost_decreases_to_a_stationary_point() {
    let cost = needle::paper::cart_pendulum_swing_up_cost(0.3);
    let horizon = Horizon::new(4.0, 0.01).unwrap();
    let bounds = (SVector::from([-20.0]), SVector::from([20.0]));
    let settings = IlqrSettings {
        max_iterations: 300,
        ..IlqrSettings::default()
    };
    let mut ilqr = Ilqr::new(CartPendulum::default(), cost, horizon, Some(bounds))
        .unwrap()
        .with_settings(settings)
        .unwrap();
    let solution = ilqr
        .solve(&Vector4::new(std::f64::consts::PI, 0.0, 0.0, 0.0), None)
        .unwrap();
    let costs: Vec<f64> = solution.iterations.iter().map(|i| i.cost).collect();
    for w in costs.windows(2) {
        assert!(w[1] <= w[0], "cost rose: {} → {}", w[0], w[1]);
    }
    assert!(
        solution.cost < 0.5 * costs[0],
        "{} vs initial {}",
        solution.cost,
        costs[0]
    );
    // Optimality, without finite differences: the adjoint gradient of the discretized
    // objective vanishes at unsaturated steps (relative to its initial size).
    let gradient = ilqr.control_gradient();
    let initial = solution.iterations[0].gradient_norm;
    let mut worst: f64 = 0.0;
    for (u, g) in solution.controls.iter().zip(&gradient) {
        if u[0].abs() < 20.0 - 1e-6 {
            worst = worst.max(g[0].abs());
        }
    }
    println!(
        "iLQR: {} iterations, cost {} → {}, worst unsaturated |∇J| {worst:e} (initial ‖∇J‖ {initial:e})",
        costs.len(),
        costs[0],
        solution.cost
    );
    assert!(worst < 1e-5 * initial, "{worst:e}");
    assert!(
        solution.controls.iter().any(|u| u[0].abs() >= 20.0 - 1e-9),
        "the bounds should be active somewhere"
    );
}

#[test]
fn mpc_with_two_iterations_per_step_holds_the_pendulum_up() {
    let cost = QuadraticCost::new(
        SMatrix::<f64, 4, 4>::from_diagonal(&Vector4::new(20.0, 1.0, 5.0, 1.0)),
        SMatrix::<f64, 1, 1>::new(0.3),
        SMatrix::<f64, 4, 4>::from_diagonal(&Vector4::new(20.0, 1.0, 5.0, 1.0)),
        Vector4::zeros(),
    )
    .unwrap()
    .with_angles(&[0])
    .unwrap();
    let bounds = (SVector::from([-20.0]), SVector::from([20.0]));
    let mut mpc = Ilqr::new(
        CartPendulum::default(),
        cost,
        Horizon::new(1.2, 0.01).unwrap(),
        Some(bounds),
    )
    .unwrap();
    assert!(matches!(
        mpc.run_mpc(&CartPendulum::default(), Vector4::zeros(), 1.0, 0.015, 2),
        Err(Error::InvalidArgument { .. })
    ));
    let x0 = Vector4::new(0.5, 0.0, 0.2, 0.0);
    let run = mpc
        .run_mpc(&CartPendulum::default(), x0, 4.0, 0.01, 2)
        .unwrap();
    assert_eq!(run.states.len(), 401);
    let end = run.states.last().unwrap();
    // From 0.5 rad the pendulum is brought upright (after a full turn: θ is compared
    // wrapped) and the cart home.
    let theta = needle::core::cost::wrap_angle(end[0]);
    assert!(theta.abs() < 0.02 && end[2].abs() < 0.05, "{end}");
    assert!(run.total_cost.is_finite());
}

/// The swing-up yardstick found from zero controls is at least 14 % below the 104.65
/// that iLQR on the wrapped cost reaches warm-started from a needle closed loop (and far
/// below its 301 from zero), and a finer grid agrees with it.
#[test]
fn the_swing_up_optimum_from_zero_controls_is_fourteen_percent_below_the_warm_started_one() {
    let optimum = needle::paper::cart_pendulum_swing_up_optimum().unwrap();
    let j = optimum.solution.total_cost;
    println!(
        "optimum J = {j:.4} by {} in {} iterations, {:.2} s",
        optimum.method, optimum.iterations, optimum.seconds
    );
    assert!(j <= 0.86 * 104.65, "{j}");
    let cold = needle::paper::cart_pendulum_ilqr_offline(None).unwrap();
    assert!(j < 0.5 * cold.total_cost, "{j} vs cold {}", cold.total_cost);
    // The same solver on a grid twice as fine: the optimum is the grid's, not the
    // discretization's (agreement to 0.1 %).
    let wrapped = needle::paper::cart_pendulum_swing_up_cost(0.3);
    let unwrapped =
        QuadraticCost::new(*wrapped.q(), *wrapped.r(), *wrapped.p1(), Vector4::zeros()).unwrap();
    let settings = IlqrSettings {
        max_iterations: 800,
        ..IlqrSettings::default()
    };
    let bounds = Some((SVector::from([-20.0]), SVector::from([20.0])));
    let finer = Ilqr::new(
        CartPendulum::default(),
        unwrapped,
        Horizon::new(10.0, 0.005).unwrap(),
        bounds,
    )
    .unwrap()
    .with_settings(settings)
    .unwrap()
    .solve(&Vector4::new(std::f64::consts::PI, 0.0, 0.0, 0.0), None)
    .unwrap();
    println!("dt = 0.005: J = {:.4}", finer.total_cost);
    assert!(
        (finer.total_cost - j).abs() < 1e-3 * j,
        "{} vs {j}",
        finer.total_cost
    );
}
