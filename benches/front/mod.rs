//! The per-step figures of the front (`cart_pendulum -- front`): one planning step of
//! each controller a user would pick, on the Fig. 8 swing-up 1 s in, against the unit
//! (one hand-written forward RK4 simulation of the 1.2 s horizon), in one run.

use super::forward_by_hand;
use super::panoc::PanocMpc;
use criterion::{BatchSize, Criterion};
use needle::core::RecedingHorizon;
use needle::core::baselines::{Ilqr, IlqrSettings, Mppi, MppiSettings};
use needle::models::CartPendulum;
use needle::nalgebra::{SVector, Vector4};
use needle::prelude::*;
use std::hint::black_box;

pub fn peers(c: &mut Criterion) {
    let bounds = (SVector::from([-20.0]), SVector::from([20.0]));
    let cost = needle::paper::cart_pendulum_swing_up_cost(0.3);
    let horizon = Horizon::new(1.2, 0.01).unwrap();
    let x0 = Vector4::new(std::f64::consts::PI, 0.0, 0.0, 0.0);
    // The state and the default control 1 s into the swing-up.
    let mut warm = needle::paper::cart_pendulum_builder(Order::Second, 1.2, 0.3, 2e-2)
        .reuse_rollout(false)
        .build()
        .unwrap();
    let x = *warm.run(x0, 1.0).unwrap().states.last().unwrap();
    let mut group = c.benchmark_group("front_cart_pendulum_T1.2_dt0.01");
    let controls = vec![0.5; 120];
    group.bench_function("forward_rk4_by_hand", |b| {
        b.iter(|| forward_by_hand::cart_forward_by_hand(black_box(x0), black_box(&controls), 0.01))
    });
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        group.bench_function("forward_rk4_by_hand_avx2", |b| {
            // SAFETY: AVX2 was detected just above.
            b.iter(|| unsafe {
                forward_by_hand::cart_forward_by_hand_avx2(
                    black_box(x0),
                    black_box(&controls),
                    0.01,
                )
            })
        });
    }
    for (name, lambda, actions) in [
        ("needle_second_lambda_1e-3", 1e-3, 1),
        ("needle_second_lambda_2e-2", 2e-2, 1),
        ("needle_second_lambda_1e-2_2_actions", 1e-2, 2),
    ] {
        let mut controller = needle::paper::cart_pendulum_builder(Order::Second, 1.2, 0.3, lambda)
            .reuse_rollout(false)
            .actions_per_sample(actions)
            .build()
            .unwrap();
        controller.run(x0, 1.0).unwrap();
        group.bench_function(name, |b| {
            b.iter_batched_ref(
                || controller.clone(),
                |c| c.plan(1.0, black_box(&x)).unwrap(),
                BatchSize::SmallInput,
            )
        });
    }
    let mut ilqr = Ilqr::new(CartPendulum::default(), cost.clone(), horizon, Some(bounds))
        .unwrap()
        .with_settings(IlqrSettings {
            max_iterations: 5,
            ..IlqrSettings::default()
        })
        .unwrap();
    ilqr.solve(&x, Some(&warm.controls()[..120])).unwrap();
    group.bench_function("ilqr_mpc_1_iteration", |b| {
        b.iter_batched_ref(
            || (ilqr.clone(), Vec::with_capacity(1)),
            |(s, log)| s.mpc_step(1.0, black_box(&x), 1, log).unwrap(),
            BatchSize::SmallInput,
        )
    });
    for samples in [64, 256] {
        let settings = MppiSettings {
            samples,
            exploration: SVector::from([5.0]),
            temperature: 1.0,
            seed: 0,
            sample_time: 0.01,
        };
        let mut mppi = Mppi::new(
            CartPendulum::default(),
            cost.clone(),
            horizon,
            Some(bounds),
            settings,
        )
        .unwrap();
        mppi.plan(1.0, &x).unwrap();
        group.bench_function(format!("mppi_K{samples}"), |b| {
            b.iter_batched_ref(
                || mppi.clone(),
                |m| m.plan(1.0, black_box(&x)).unwrap(),
                BatchSize::SmallInput,
            )
        });
    }
    for iterations in [10, 50] {
        let mut panoc = PanocMpc::new(
            CartPendulum::default(),
            cost.clone(),
            horizon,
            bounds,
            1,
            iterations,
        )
        .unwrap();
        let start: Vec<_> = warm.controls()[..120].to_vec();
        panoc.start_from(&start);
        let report = panoc.solve(1.0, &x, iterations).unwrap();
        eprintln!(
            "panoc_{iterations}_iterations: {} iterations, {} cost and {} gradient evaluations, {} rollouts",
            report.iterations,
            report.cost_evaluations,
            report.gradient_evaluations,
            report.rollouts
        );
        group.bench_function(format!("panoc_{iterations}_iterations"), |b| {
            b.iter(|| {
                panoc.start_from(&start);
                panoc.solve(1.0, black_box(&x), iterations).unwrap()
            })
        });
    }
    // PANOC's evaluations: J alone, and J with its gradient at a point other than the
    // last J's (two control sequences alternate); the gradient as the num-dual RK4
    // Jacobians give it, beside.
    let mut shooting = needle::core::baselines::SingleShooting::new(
        CartPendulum::default(),
        cost.clone(),
        horizon,
    )
    .unwrap();
    let controls: Vec<f64> = warm.controls()[..120].iter().map(|u| u[0]).collect();
    let other: Vec<f64> = controls.iter().map(|u| u * 0.999).collect();
    let mut gradient = vec![0.0; 120];
    group.bench_function("single_shooting_objective", |b| {
        b.iter(|| shooting.objective(1.0, black_box(&x), &controls).unwrap())
    });
    let mut flip = false;
    group.bench_function("single_shooting_objective_and_gradient", |b| {
        b.iter(|| {
            flip = !flip;
            let u = if flip { &controls } else { &other };
            shooting
                .objective_and_gradient(1.0, black_box(&x), u, &mut gradient)
                .unwrap()
        })
    });
    let model = CartPendulum::default();
    group.bench_function(
        "single_shooting_objective_and_gradient_by_num_dual_rk4",
        |b| {
            b.iter(|| {
                gradient_by_num_dual_rk4(
                    &model,
                    &cost,
                    1.0,
                    black_box(&x),
                    &controls,
                    &mut gradient,
                )
            })
        },
    );
    group.finish();
}

/// J and its gradient by the discrete adjoint with ∂F/∂x, ∂F/∂u from num-dual through
/// the whole RK4 step, as single shooting computed it before its reverse-mode stages.
fn gradient_by_num_dual_rk4(
    model: &CartPendulum,
    cost: &QuadraticCost<4, 1>,
    t0: f64,
    x0: &Vector4<f64>,
    controls: &[f64],
    gradient: &mut [f64],
) -> f64 {
    use needle::core::Cost;
    use needle::core::derivatives::{Derivatives, rk4_step};
    let dt = 0.01;
    let n = controls.len();
    let mut states = [*x0; 121];
    let mut j = 0.0;
    for k in 0..n {
        let u = SVector::from([controls[k]]);
        j += dt * cost.running_cost_at(t0 + k as f64 * dt, &states[k], &u);
        states[k + 1] = rk4_step(model, &states[k], &u, dt);
    }
    j += cost.terminal_cost_at(t0 + n as f64 * dt, &states[n]);
    let mut lambda = cost.terminal_cost_gradient(t0 + n as f64 * dt, &states[n]);
    for k in (0..n).rev() {
        let u = SVector::from([controls[k]]);
        let (_, a, b) = model.rk4_step_jacobians(&states[k], &u, dt);
        gradient[k] = (cost.control_weight() * u * dt + b.tr_mul(&lambda))[0];
        lambda = cost.state_cost_gradient(t0 + k as f64 * dt, &states[k]) * dt + a.tr_mul(&lambda);
    }
    j
}
