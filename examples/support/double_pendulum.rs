//! The swing-up scenario shared by the acrobot and pendubot examples: swing up from
//! hanging and hold upright, needle (both orders, over an LQR default policy) side by
//! side with the one-iteration iLQR-MPC, from hanging and from seeded random starts.

use super::{Output, Series, line_plot, median};
use needle::balance;
use needle::core::cost::wrap_angle;
use needle::core::{Cost, RecedingHorizon};
use needle::nalgebra::{SMatrix, Vector4};
use needle::prelude::*;
use rand::{RngExt, SeedableRng};
use rayon::prelude::*;
use serde_json::json;
use std::time::Instant;

/// How many random starts near hanging.
const RANDOM_STARTS: usize = 25;

/// One closed loop: states at the sample times, the controls applied, the step times.
struct Run {
    times: Vec<f64>,
    states: Vec<Vector4<f64>>,
    controls: Vec<f64>,
    step_us: Vec<f64>,
    total_cost: f64,
}

/// The plant (RK4 of the model, the control held over each sample) under `planner`
/// for `duration` s from `x0`, with the closed-loop cost ∫ l dt + m(x(d)) of `cost`
/// by RK4 quadrature; a failed step keeps the planned control.
fn closed_loop<M, R>(
    model: &M,
    planner: &mut R,
    cost: &QuadraticCost<4, 1>,
    x0: Vector4<f64>,
    duration: f64,
) -> Run
where
    M: ControlAffine<4, 1>,
    R: RecedingHorizon<4, 1>,
{
    let dt = balance::DT;
    let samples = (duration / dt).round() as usize;
    let mut run = Run {
        times: vec![0.0],
        states: vec![x0],
        controls: Vec::with_capacity(samples),
        step_us: Vec::with_capacity(samples),
        total_cost: 0.0,
    };
    let mut x = x0;
    for i in 0..samples {
        let t = i as f64 * dt;
        let start = Instant::now();
        let _ = planner.plan(t, &x);
        run.step_us.push(start.elapsed().as_secs_f64() * 1e6);
        let u = planner.planned_controls()[0];
        let f = |y: &Vector4<f64>| model.dynamics(y, &u);
        let l = |s: f64, y: &Vector4<f64>| cost.running_cost_at(s, y, &u);
        let k1 = f(&x);
        let x2 = x + k1 * (dt / 2.0);
        let k2 = f(&x2);
        let x3 = x + k2 * (dt / 2.0);
        let k3 = f(&x3);
        let x4 = x + k3 * dt;
        let k4 = f(&x4);
        run.total_cost +=
            (l(t, &x) + 2.0 * (l(t + dt / 2.0, &x2) + l(t + dt / 2.0, &x3)) + l(t + dt, &x4))
                * (dt / 6.0);
        x += (k1 + (k2 + k3) * 2.0 + k4) * (dt / 6.0);
        planner.recede();
        run.times.push(t + dt);
        run.states.push(x);
        run.controls.push(u[0]);
    }
    run.total_cost += cost.terminal_cost_at(duration, &x);
    run
}

/// The methods of the comparison.
#[derive(Clone, Copy)]
enum Method {
    Needle(Order),
    /// iLQR-MPC on the task's own cost (P₁ = Q).
    IlqrMpc,
    /// iLQR-MPC with needle's terminal weight (P₁ = the LQR's cost-to-go).
    IlqrMpcLqrTerminal,
}

impl Method {
    fn label(self) -> &'static str {
        match self {
            Method::Needle(Order::First) => "first_order",
            Method::Needle(Order::Second) => "second_order",
            Method::IlqrMpc => "ilqr_mpc_1",
            Method::IlqrMpcLqrTerminal => "ilqr_mpc_1_lqr_terminal",
        }
    }
}

/// One run of `method` from `x0`; every method is scored with `score` (the swing-up
/// cost with P₁ = Q, as the open-loop default's runs were).
fn run_method<M>(model: &M, method: Method, x0: Vector4<f64>, duration: f64) -> Result<Run, Error>
where
    M: ControlAffine<4, 1> + Clone + Send + Sync,
{
    let score = balance::cost(SMatrix::from_diagonal(&Vector4::new(20.0, 10.0, 1.0, 1.0)));
    Ok(match method {
        Method::Needle(order) => {
            let mut controller = balance::balancing_builder(model.clone(), order)?.build()?;
            closed_loop(model, &mut controller, &score, x0, duration)
        }
        Method::IlqrMpc | Method::IlqrMpcLqrTerminal => {
            let terminal = match method {
                Method::IlqrMpcLqrTerminal => *balance::lqr(model)?.cost_to_go(),
                _ => SMatrix::from_diagonal(&Vector4::new(20.0, 10.0, 1.0, 1.0)),
            };
            let mut ilqr = balance::ilqr_mpc(model.clone(), terminal)?.with_settings(
                needle::core::baselines::IlqrSettings {
                    mpc_iterations: 1,
                    ..Default::default()
                },
            )?;
            let mut mpc = ilqr.receding(balance::DT)?;
            closed_loop(model, &mut mpc, &score, x0, duration)
        }
    })
}

/// Runs every method on `model`, writes CSV and SVG, prints the table or JSON.
pub fn swing_up<M>(
    out: &Output,
    name: &str,
    model: M,
    duration: f64,
    seed: u64,
    animate: Option<(f64, f64)>,
) -> Result<(), Box<dyn std::error::Error>>
where
    M: ControlAffine<4, 1> + Clone + Send + Sync,
{
    let mut report = serde_json::Map::new();
    let mut animated = Vec::new();
    let mut distance_series = Vec::new();
    out.say(format!(
        "{name} swing-up and balance from hanging, |τ| ≤ 15, {duration} s: needle (T = {} s, λ₀ = 0.01) over an \
         LQR default policy with P₁ = its cost-to-go; iLQR-MPC (T = {} s, 1 iteration per sample) with P₁ = Q and with P₁ = P",
        balance::HORIZON,
        balance::ILQR_HORIZON
    ));
    out.say(format!(
        "{:<24} {:>16} {:>14} {:>12} {:>18} {:>12} {:>12}",
        "method",
        "balanced from (s)",
        "random starts",
        "total cost",
        "random cost median",
        "median µs",
        "max µs"
    ));
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let starts: Vec<Vector4<f64>> = (0..RANDOM_STARTS)
        .map(|_| {
            Vector4::new(
                rng.random_range(-0.3..0.3),
                rng.random_range(-0.3..0.3),
                rng.random_range(-0.3..0.3),
                rng.random_range(-0.3..0.3),
            )
        })
        .collect();
    let methods = [
        Method::Needle(Order::First),
        Method::Needle(Order::Second),
        Method::IlqrMpc,
        Method::IlqrMpcLqrTerminal,
    ];
    for method in methods {
        let label = method.label();
        let run = run_method(&model, method, Vector4::new(0.1, 0.0, 0.0, 0.0), duration)?;
        let balanced = balance::balanced_from(&run.times, &run.states);
        // Each start's balancing time and closed-loop cost (infinite where the
        // controller failed).
        let random: Vec<(Option<f64>, f64)> = starts
            .par_iter()
            .map(|x0| match run_method(&model, method, *x0, duration) {
                Ok(r) => (balance::balanced_from(&r.times, &r.states), r.total_cost),
                Err(_) => (None, f64::INFINITY),
            })
            .collect();
        let random_balanced = random.iter().filter(|(b, _)| b.is_some()).count();
        let mut random_costs: Vec<f64> = random.iter().map(|(_, c)| *c).collect();
        let random_cost_median = median(&mut random_costs);
        let distances: Vec<f64> = run
            .states
            .iter()
            .map(balance::distance_from_upright)
            .collect();
        let closest = distances.iter().cloned().fold(f64::INFINITY, f64::min);
        let within = distances.iter().filter(|d| **d < 0.3).count() as f64 * balance::DT;
        let mut step_us = run.step_us.clone();
        let step_median = median(&mut step_us);
        let step_max = run.step_us.iter().cloned().fold(0.0, f64::max);
        out.csv(
            &format!("trajectory_{label}"),
            &[
                "t",
                "theta1",
                "theta2",
                "omega1",
                "omega2",
                "tau",
                "distance_from_upright",
                "step_us",
            ],
            run.times
                .iter()
                .zip(&run.states)
                .enumerate()
                .map(|(k, (t, x))| {
                    vec![
                        *t,
                        wrap_angle(x[0]),
                        wrap_angle(x[1]),
                        x[2],
                        x[3],
                        run.controls.get(k).copied().unwrap_or(f64::NAN),
                        distances[k],
                        run.step_us.get(k).copied().unwrap_or(f64::NAN),
                    ]
                }),
        )?;
        distance_series.push(Series::new(
            label.replace('_', " "),
            run.times
                .iter()
                .copied()
                .zip(distances.iter().copied())
                .collect(),
        ));
        if animate.is_some() {
            animated.push(run.states.clone());
        }
        let shown = |b: Option<f64>| b.map_or("never".to_owned(), |t| format!("{t:.2}"));
        out.say(format!(
            "{label:<24} {:>16} {:>11}/{RANDOM_STARTS} {:>12.2} {random_cost_median:>18.2} {step_median:>12.1} {step_max:>12.1}",
            shown(balanced),
            random_balanced,
            run.total_cost
        ));
        report.insert(
            label.to_owned(),
            json!({
                "balanced_from_s": balanced,
                "random_starts_balanced": random_balanced,
                "random_starts": RANDOM_STARTS,
                "total_cost": run.total_cost,
                "random_starts_cost_median": random_cost_median,
                "step_us_median": step_median,
                "step_us_max": step_max,
                "closest_to_upright_rad": closest,
                "time_within_0_3_rad_s": within,
            }),
        );
    }
    report.insert("seed".to_owned(), json!(seed));
    report.insert(
        "balanced_within_rad".to_owned(),
        json!(balance::BALANCED_WITHIN),
    );
    line_plot(
        &out.svg("distance_from_upright"),
        &format!("{name}: max(|θ₁ − π|, |θ₂|) over time"),
        "t (s)",
        "distance from upright (rad)",
        &distance_series,
        false,
    )?;
    if let Some(lengths) = animate {
        let runs: Vec<_> = animated.iter().zip(0..).map(|(s, c)| (&s[..], c)).collect();
        super::animate::double_pendulum(&out.gif("animation"), &runs, lengths, balance::DT)?;
        let order: Vec<&str> = methods.iter().map(|m| m.label()).collect();
        out.say(format!(
            "animation: {} (left to right: {})",
            out.gif("animation").display(),
            order.join(", ")
        ));
    }
    out.json(&serde_json::Value::Object(report));
    out.say(format!("wrote {}", out.dir.display()));
    Ok(())
}
