//! Receding-horizon inversion of the cart pendulum from θ = π (section IV.B of the
//! paper), first and second order: prints the time to invert and the closed-loop cost.
//!
//! `cargo run --release --example cart_pendulum`
use needle::models::CartPendulum;
use needle::nalgebra::{SMatrix, SVector, Vector4};
use needle::prelude::*;
use std::f64::consts::PI;

fn main() -> Result<(), needle::Error> {
    let cost = QuadraticCost::new(
        SMatrix::<f64, 4, 4>::from_diagonal(&Vector4::new(20.0, 0.0, 5.0, 0.0)),
        SMatrix::<f64, 1, 1>::new(0.3),
        SMatrix::<f64, 4, 4>::from_diagonal(&Vector4::new(0.1, 0.0, 5.0, 0.0)),
        Vector4::zeros(),
    )?
    .with_angles(&[0])?;
    let x0 = Vector4::new(PI, 0.0, 0.0, 0.0);
    println!(
        "cart pendulum, receding horizon T = 1.2 s, ts = 0.01 s, λ₀ = 1e-3, |u| ≤ 20, 10 s from θ = π"
    );
    println!(
        "{:<14} {:>10} {:>18} {:>14}",
        "order", "inverted", "time to invert (s)", "total cost"
    );
    for order in [Order::First, Order::Second] {
        let mut controller = NeedleController::builder(CartPendulum::default(), cost.clone())
            .order(order)
            .horizon(1.2)
            .dt(0.01)
            .sample_time(0.01)
            .lambda(1e-3)
            .bounds(SVector::from([-20.0]), SVector::from([20.0]))
            .build()?;
        let run = controller.run(x0, 10.0)?;
        // Inverted: |θ| (wrapped) stays below 0.3 rad from some time to the end.
        let wrapped: Vec<f64> = run
            .states
            .iter()
            .map(|x| needle::core::cost::wrap_angle(x[0]).abs())
            .collect();
        let last_out = wrapped.iter().rposition(|a| *a >= 0.3);
        let (inverted, time) = match last_out {
            None => (true, 0.0),
            Some(i) if i + 1 < wrapped.len() => (true, run.times[i + 1]),
            Some(_) => (false, f64::NAN),
        };
        println!(
            "{:<14} {:>10} {:>18.2} {:>14.2}",
            format!("{order:?}"),
            inverted,
            time,
            run.total_cost
        );
    }
    Ok(())
}
