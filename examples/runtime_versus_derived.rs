//! A control step with a model read from text at run time (`needle::runtime`) against
//! the same step with the derived (compiled) model, for the bundled cart pendulum and
//! quadrotor, both orders:
//! `cargo run --release --example runtime_versus_derived [-- --rounds N]`.
//!
//! Each controller is warmed up as `cargo bench --bench control_step -- runtime_model`
//! warms it (1 s of the swing-up from hanging, or of the hover from (1, 1, −0.5) m with
//! yaw 0.5 rad) and the two closed loops are checked to agree to 1e-9. Then the two steps
//! alternate from the state reached — a batch of steps of one (100 for the cart, 20 for
//! the quadrotor, each on a fresh clone), then a batch of the other — for N rounds (31
//! by default), and the median of the N ratios is printed with its quartiles: on a
//! shared machine whose speed drifts over seconds, a ratio measured within one round is
//! steadier than two medians measured minutes apart.
use needle::core::{ControlAffine, Cost, NeedleControllerBuilder};
use needle::models::{CartPendulum, Quadrotor};
use needle::nalgebra::{SVector, Vector4};
use needle::prelude::*;
use needle::runtime::RuntimeModel;
use std::hint::black_box;
use std::process::ExitCode;
use std::time::Instant;

mod support;

fn main() -> ExitCode {
    support::exit_with(run())
}

fn run() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let rounds = match args.iter().position(|a| a == "--rounds") {
        Some(i) => args
            .get(i + 1)
            .and_then(|v| v.parse::<usize>().ok())
            .filter(|&n| n > 0)
            .ok_or("--rounds takes a positive whole number")?,
        None => 31,
    };
    let cart = CartPendulum::default();
    let cart_text: RuntimeModel<4, 1> = RuntimeModel::parse(
        needle::models::derive_text("CartPendulum").ok_or("no cart pendulum text")?,
        &cart.text_parameters(),
    )?;
    let hanging = Vector4::new(std::f64::consts::PI, 0.0, 0.0, 0.0);
    for order in [Order::First, Order::Second] {
        compare(
            &format!("cart pendulum, {order:?} order"),
            cart_builder(cart.clone(), order),
            cart_builder(cart_text.clone(), order),
            hanging,
            100,
            rounds,
        )?;
    }
    let q = Quadrotor::default();
    let quad_text: RuntimeModel<12, 4> = RuntimeModel::parse(
        needle::models::derive_text("Quadrotor").ok_or("no quadrotor text")?,
        &q.text_parameters(),
    )?;
    let mut start = SVector::<f64, 12>::zeros();
    (start[0], start[1], start[2], start[5]) = (1.0, 1.0, -0.5, 0.5);
    let bounds = needle::quadrotor::quadrotor_bounds(&q);
    for order in [Order::First, Order::Second] {
        let cost = || needle::quadrotor::quadrotor_cost(&q, None);
        compare(
            &format!("quadrotor, {order:?} order"),
            needle::quadrotor::quadrotor_builder(q.clone(), bounds, order, cost()),
            needle::quadrotor::quadrotor_builder(quad_text.clone(), bounds, order, cost()),
            start,
            20,
            rounds,
        )?;
    }
    Ok(())
}

/// The benchmarks' cart-pendulum controller: the swing-up cost, T = 1.2 s, dt = 0.01,
/// λ₀ = 1e-3, |u| ≤ 20.
fn cart_builder<M: ControlAffine<4, 1>>(
    model: M,
    order: Order,
) -> NeedleControllerBuilder<M, 4, 1> {
    NeedleController::builder(model, needle::paper::cart_pendulum_swing_up_cost(0.3))
        .order(order)
        .horizon(1.2)
        .dt(0.01)
        .lambda(1e-3)
        .bounds(SVector::from([-20.0]), SVector::from([20.0]))
}

/// Prints the median ratio of the run-time step to the derived one over `rounds`
/// rounds of `batch` steps each.
fn compare<D, R, C, const NX: usize, const NU: usize>(
    name: &str,
    derived: NeedleControllerBuilder<D, NX, NU, C>,
    runtime: NeedleControllerBuilder<R, NX, NU, C>,
    x0: SVector<f64, NX>,
    batch: usize,
    rounds: usize,
) -> Result<(), needle::Error>
where
    D: ControlAffine<NX, NU> + Clone,
    R: ControlAffine<NX, NU> + Clone,
    C: Cost<NX, NU> + Clone,
{
    let (mut derived, mut runtime) = (derived.build()?, runtime.build()?);
    let x = *derived
        .run(x0, 1.0)?
        .states
        .last()
        .expect("a run has states");
    let x_text = *runtime
        .run(x0, 1.0)?
        .states
        .last()
        .expect("a run has states");
    if (x - x_text).amax() > 1e-9 {
        return Err(needle::Error::InvalidArgument {
            what: "model text",
            reason: format!(
                "its closed loop leaves the derived one's by {:e}",
                (x - x_text).amax()
            ),
        });
    }
    let (mut ratios, mut derived_us, mut runtime_us) = (vec![], vec![], vec![]);
    for _ in 0..rounds {
        let d = seconds_per_step(&derived, &x, batch)?;
        let r = seconds_per_step(&runtime, &x_text, batch)?;
        ratios.push(r / d);
        derived_us.push(d * 1e6);
        runtime_us.push(r * 1e6);
    }
    let (ratio, low, high) = quartiles(&mut ratios);
    println!(
        "{name}: derived {:.1} µs, run time {:.1} µs per step; ratio {ratio:.3} \
         (quartiles {low:.3}–{high:.3}, {rounds} rounds)",
        quartiles(&mut derived_us).0,
        quartiles(&mut runtime_us).0,
    );
    Ok(())
}

/// The mean time of `batch` steps at `x`, each on its own clone of `controller` (the
/// clones made before the clock starts).
fn seconds_per_step<M, C, const NX: usize, const NU: usize>(
    controller: &NeedleController<M, NX, NU, C>,
    x: &SVector<f64, NX>,
    batch: usize,
) -> Result<f64, needle::Error>
where
    M: ControlAffine<NX, NU> + Clone,
    C: Cost<NX, NU> + Clone,
{
    let mut clones: Vec<_> = (0..batch).map(|_| controller.clone()).collect();
    let start = Instant::now();
    for c in &mut clones {
        black_box(c.step(1.0, black_box(x))?);
    }
    Ok(start.elapsed().as_secs_f64() / batch as f64)
}

/// The median, first and third quartile of `values`.
fn quartiles(values: &mut [f64]) -> (f64, f64, f64) {
    values.sort_by(f64::total_cmp);
    let at = |q: usize| values[(values.len() - 1) * q / 4];
    (at(2), at(1), at(3))
}
