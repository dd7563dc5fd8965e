//! One receding-horizon control step (rollout, adjoints, actions at every grid time,
//! application-time search, line search) against the unit of work, one forward RK4
//! simulation of the same horizon with hand-written f64 dynamics; and the 10 s
//! closed-loop cart-pendulum inversion end to end.
//!
//! `cargo bench --bench control_step`

use criterion::{BatchSize, Criterion, criterion_group, criterion_main};
use needle::models::{CartPendulum, DiffDrive};
use needle::nalgebra::{SMatrix, SVector, Vector3, Vector4};
use needle::prelude::*;
use std::hint::black_box;

fn cart_cost() -> QuadraticCost<4, 1> {
    QuadraticCost::new(
        SMatrix::<f64, 4, 4>::from_diagonal(&Vector4::new(20.0, 0.0, 5.0, 0.0)),
        SMatrix::<f64, 1, 1>::new(0.3),
        SMatrix::<f64, 4, 4>::from_diagonal(&Vector4::new(0.1, 0.0, 5.0, 0.0)),
        Vector4::zeros(),
    )
    .unwrap()
    .with_angles(&[0])
    .unwrap()
}

fn cart_controller(order: Order) -> NeedleController<CartPendulum, 4, 1> {
    NeedleController::builder(CartPendulum::default(), cart_cost())
        .order(order)
        .horizon(1.2)
        .dt(0.01)
        .lambda(1e-3)
        .bounds(SVector::from([-20.0]), SVector::from([20.0]))
        .build()
        .unwrap()
}

/// One forward RK4 simulation of the cart pendulum over `steps` steps, by hand.
fn cart_forward_by_hand(x0: Vector4<f64>, u: &[f64], dt: f64) -> Vector4<f64> {
    let (m, l, b, g) = (0.2, 1.0, 0.01, 9.81);
    let f = |x: &Vector4<f64>, a: f64| {
        let (s, c) = x[0].sin_cos();
        Vector4::new(
            x[1],
            g * s / l - b * x[1] / (m * l * l) + c / l * a,
            x[3],
            a,
        )
    };
    let mut x = x0;
    for &a in u {
        let k1 = f(&x, a);
        let k2 = f(&(x + k1 * (dt / 2.0)), a);
        let k3 = f(&(x + k2 * (dt / 2.0)), a);
        let k4 = f(&(x + k3 * dt), a);
        x += (k1 + (k2 + k3) * 2.0 + k4) * (dt / 6.0);
    }
    x
}

fn bench(c: &mut Criterion) {
    let x0 = Vector4::new(std::f64::consts::PI, 0.0, 0.0, 0.0);
    let mut group = c.benchmark_group("cart_pendulum_T1.2_dt0.01");
    let controls = vec![0.5; 120];
    group.bench_function("forward_rk4_by_hand", |b| {
        b.iter(|| cart_forward_by_hand(black_box(x0), black_box(&controls), 0.01))
    });
    for order in [Order::First, Order::Second] {
        // Warm up 1 s of the swing-up so the default control is realistic.
        let mut warmed = cart_controller(order);
        let run = warmed.run(x0, 1.0).unwrap();
        let x = *run.states.last().unwrap();
        group.bench_function(format!("control_step_{order:?}"), |b| {
            b.iter_batched_ref(
                || warmed.clone(),
                |controller| controller.step(1.0, black_box(&x)).unwrap(),
                BatchSize::SmallInput,
            )
        });
    }
    group.bench_function("closed_loop_10s_Second", |b| {
        b.iter(|| {
            cart_controller(Order::Second)
                .run(black_box(x0), 10.0)
                .unwrap()
        })
    });
    group.finish();

    let mut group = c.benchmark_group("diff_drive_T0.5_dt0.01");
    let cost = QuadraticCost::new(
        SMatrix::<f64, 3, 3>::from_diagonal(&Vector3::new(10.0, 10.0, 1000.0)),
        SMatrix::<f64, 2, 2>::identity() * 0.5,
        SMatrix::<f64, 3, 3>::zeros(),
        Vector3::new(800.0, 1100.0, 0.0),
    )
    .unwrap()
    .with_angles(&[2])
    .unwrap();
    for order in [Order::First, Order::Second] {
        let mut warmed = NeedleController::builder(DiffDrive::paper_millimetres(), cost.clone())
            .order(order)
            .horizon(0.5)
            .dt(0.01)
            .lambda(0.1)
            .build()
            .unwrap();
        let run = warmed.run(Vector3::zeros(), 1.0).unwrap();
        let x = *run.states.last().unwrap();
        group.bench_function(format!("control_step_{order:?}"), |b| {
            b.iter_batched_ref(
                || warmed.clone(),
                |controller| controller.step(1.0, black_box(&x)).unwrap(),
                BatchSize::SmallInput,
            )
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
