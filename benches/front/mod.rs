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
        group.bench_function(format!("panoc_{iterations}_iterations"), |b| {
            b.iter(|| {
                panoc.start_from(&start);
                panoc.solve(1.0, black_box(&x), iterations).unwrap()
            })
        });
    }
    group.finish();
}
