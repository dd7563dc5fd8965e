//! Runs 3000 control steps of the cart-pendulum swing-up (second order, or first with
//! `--first`) for profilers: `valgrind --tool=callgrind target/release/examples/profile_step`.
use needle::nalgebra::Vector4;
use needle::paper;
use needle::prelude::*;

fn main() -> Result<(), needle::Error> {
    let order = if std::env::args().any(|a| a == "--first") {
        Order::First
    } else {
        Order::Second
    };
    let mut controller = paper::cart_pendulum_controller(order, 1.2, 0.3, 1e-3)?;
    let run = controller.run(Vector4::new(std::f64::consts::PI, 0.0, 0.0, 0.0), 30.0)?;
    let steps = run.reports.len() as f64;
    let duration: f64 = run.reports.iter().map(|r| r.duration).sum::<f64>() / steps;
    let trials: u32 = run.reports.iter().map(|r| r.line_search_trials).sum();
    let accepted = run.reports.iter().filter(|r| r.accepted).count();
    println!(
        "{steps} steps, {accepted} accepted, mean stored duration {duration:.4} s, mean line-search trials {:.2}",
        f64::from(trials) / steps
    );
    Ok(())
}
