//! A 12-state, 4-input quadrotor (not in the paper): hover from an offset position and
//! yaw, and tracking a horizontal circle, for first order, second order and iLQR-MPC,
//! each run in the control loop a robot would run (measure, step, apply the first cell,
//! advance) with every step timed.
//!
//! `cargo run --release --example quadrotor -- hover` (or `track`; add `--json`, `--out DIR`).

mod support;

use support::quadrotor_by_hand::forward_by_hand;

use clap::{Parser, Subcommand};
use cpu_time::ThreadTime;
use needle::core::baselines::Ilqr;
use needle::core::derivatives::rk4_step;
use needle::models::Quadrotor;
use needle::nalgebra::SVector;
use needle::paper;
use needle::prelude::*;
use needle::{quadrotor, robustness};
use rayon::prelude::*;
use serde_json::json;
use std::time::Instant;
use support::{AcceptanceArg, Output, Series, line_plot, median, path_plot, time_us};

#[derive(Parser)]
#[command(about = "Quadrotor: hover and circle tracking with needle variations and iLQR-MPC")]
struct Cli {
    #[command(subcommand)]
    scenario: Scenario,
    #[command(flatten)]
    output: support::OutputArgs,
}

#[derive(Subcommand)]
enum Scenario {
    /// From (1, 1, −0.5) m (1.5 m off) with yaw 0.5 rad to hover at the origin, 8 s,
    /// then from seeded random starts: needle of both orders over the LQR at hover
    /// (and over the open-loop default) and iLQR-MPC
    Hover {
        /// Also write `animation.gif`: top view (x, y) and side view (x, z), every
        /// method with its trail
        #[arg(long)]
        animate: bool,
        /// How many random starts (offsets ≤ 1.2 m, yaw ≤ 1 rad, tilt ≤ 0.2 rad) every
        /// method flies from; 0 for none
        #[arg(long, default_value_t = quadrotor::RANDOM_HOVER_STARTS)]
        random_starts: usize,
        /// The seed of the random starts
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Which line-search candidates needle over the LQR stores: any that lowers J
        /// (`decrease`), or only those also no higher than the previous step's
        /// prediction (`contractive`, iSAC's test)
        #[arg(long, value_enum, default_value_t = AcceptanceArg::Decrease)]
        acceptance: AcceptanceArg,
    },
    /// Along a horizontal circle of radius 1 m at 1 rad/s (a time-varying reference), 8 s
    Track,
}

/// A state reference x_d(t), if the scenario tracks one.
type Reference = Option<fn(f64) -> SVector<f64, 12>>;

const DURATION: f64 = 8.0;
/// A tilt above which a flight counts as flipped (rad).
const FLIP_TILT: f64 = 1.2;
const STEPS: usize = (DURATION / paper::DT) as usize;

/// One closed loop: the plant's states, the applied controls and every step's time,
/// on the wall clock and in CPU time of the thread (which leaves out the time the
/// operating system gave to other processes in the middle of a step).
struct Run {
    name: &'static str,
    states: Vec<SVector<f64, 12>>,
    controls: Vec<SVector<f64, 4>>,
    step_us: Vec<f64>,
    step_cpu_us: Vec<f64>,
    /// One hand-written forward simulation of the horizon timed after every step: the
    /// unit, measured side by side with the steps (the machine's speed drifts).
    forward_us: Vec<f64>,
}

impl Run {
    fn new(name: &'static str, x0: SVector<f64, 12>) -> Self {
        Run {
            name,
            states: vec![x0],
            controls: Vec::with_capacity(STEPS),
            step_us: Vec::with_capacity(STEPS),
            step_cpu_us: Vec::with_capacity(STEPS),
            forward_us: Vec::with_capacity(STEPS),
        }
    }

    /// Runs and times one step — wall clock and thread CPU time (NaN where the thread's
    /// CPU clock cannot be read) — then, with `unit`, times one run of the unit beside it.
    fn timed<T>(&mut self, unit: bool, step: impl FnOnce() -> T) -> T {
        let cpu = ThreadTime::try_now().ok();
        let start = Instant::now();
        let result = step();
        self.step_us.push(start.elapsed().as_secs_f64() * 1e6);
        let cpu_us = cpu
            .and_then(|c| c.try_elapsed().ok())
            .map_or(f64::NAN, |d| d.as_secs_f64() * 1e6);
        self.step_cpu_us.push(cpu_us);
        if unit {
            self.forward_us.push(time_forward_once());
        }
        result
    }
}

/// A controller of the comparison: needle of either order over the LQR at hover or over
/// the open-loop default, or iLQR as MPC.
#[derive(Clone, Copy)]
enum Method {
    /// Needle over [`quadrotor::hovering_controller`]'s LQR default policy, with the
    /// acceptance test given.
    NeedleOverLqr(Order, Acceptance),
    /// Needle over the open-loop default ([`quadrotor::quadrotor_controller`]).
    NeedleOpenLoop(Order),
    /// iLQR as MPC, warm-started and shifted.
    IlqrMpc,
}

/// One sample of a controller: from the measured state at time t, the control the
/// plant holds for the next sample (the controller then moves on by one sample).
type Planner = Box<dyn FnMut(f64, &SVector<f64, 12>) -> Result<SVector<f64, 4>, needle::Error>>;

/// The controller of `method` as the loop a robot runs with it: measure (here: the
/// simulated plant's state), step, apply the first control cell, advance.
fn planner(method: Method, reference: Reference) -> Result<Planner, needle::Error> {
    let model = Quadrotor::default();
    Ok(match method {
        Method::NeedleOverLqr(order, acceptance) => {
            let mut c = quadrotor::hovering_builder(order)?
                .acceptance(acceptance)
                .build()?;
            Box::new(move |t, x| {
                c.step(t, x)?;
                let u = c.controls()[0];
                c.advance();
                Ok(u)
            })
        }
        Method::NeedleOpenLoop(order) => {
            let mut c = quadrotor::quadrotor_controller(
                order,
                quadrotor::quadrotor_cost(&model, reference),
            )?;
            Box::new(move |t, x| {
                c.step(t, x)?;
                let u = c.controls()[0];
                c.advance();
                Ok(u)
            })
        }
        Method::IlqrMpc => {
            let bounds = quadrotor::quadrotor_bounds(&model);
            let cost = quadrotor::quadrotor_cost(&model, reference);
            let mut ilqr = Ilqr::new(model, cost, Horizon::new(1.0, paper::DT)?, Some(bounds))?;
            let mut log = Vec::with_capacity(robustness::ILQR_MPC_ITERATIONS);
            Box::new(move |t, x| {
                ilqr.mpc_step(t, x, robustness::ILQR_MPC_ITERATIONS, &mut log)?;
                let u = ilqr.controls()[0];
                ilqr.shift(1);
                Ok(u)
            })
        }
    })
}

/// The closed loop of `method` from `x0` for the scenario's duration on the plant
/// (RK4 of the model), every step timed; with `unit`, one run of the unit is timed
/// after every step.
fn fly(
    (method, name): (Method, &'static str),
    x0: SVector<f64, 12>,
    reference: Reference,
    unit: bool,
) -> Result<Run, needle::Error> {
    let model = Quadrotor::default();
    let mut plan = planner(method, reference)?;
    let mut run = Run::new(name, x0);
    let mut x = x0;
    for i in 0..STEPS {
        let t = i as f64 * paper::DT;
        let u = run.timed(unit, || plan(t, &x))?;
        x = rk4_step(&model, &x, &u, paper::DT);
        run.controls.push(u);
        run.states.push(x);
    }
    Ok(run)
}

/// From when the distance stays below 5 cm to the end (s), if it does.
fn within_5cm_from(distances: &[f64]) -> Option<f64> {
    match distances.iter().rposition(|d| *d >= 0.05) {
        None => Some(0.0),
        Some(k) if k + 1 < distances.len() => Some((k + 1) as f64 * paper::DT),
        Some(_) => None,
    }
}

/// The time of one [`forward_by_hand`] from a fixed state (µs).
fn time_forward_once() -> f64 {
    let m = Quadrotor::default();
    let (x0, u) = forward_start(&m);
    let start = Instant::now();
    std::hint::black_box(forward_by_hand(&m, std::hint::black_box(&x0), &u));
    start.elapsed().as_secs_f64() * 1e6
}

/// The state and input the unit simulates from.
fn forward_start(m: &Quadrotor) -> ([f64; 12], [f64; 4]) {
    (
        [
            0.1, -0.2, 0.3, 0.05, -0.04, 0.3, 0.1, 0.0, -0.1, 0.2, -0.1, 0.05,
        ],
        [m.hover_thrust(), 0.001, -0.001, 0.0005],
    )
}

/// The median time of [`forward_by_hand`] (µs), over 301 batches of 20 runs.
fn forward_simulation_us() -> f64 {
    let m = Quadrotor::default();
    let (x0, u) = forward_start(&m);
    time_us(301, 20, || {
        std::hint::black_box(forward_by_hand(&m, std::hint::black_box(&x0), &u));
    })
}

fn main() -> std::process::ExitCode {
    support::exit_with(run())
}

/// The scenario the command line asks for.
fn run() -> Result<(), Box<dyn std::error::Error>> {
    let cli = Cli::parse();
    let (animate, random_starts, seed, acceptance) = match cli.scenario {
        Scenario::Hover {
            animate,
            random_starts,
            seed,
            acceptance,
        } => (animate, random_starts, seed, acceptance.into()),
        Scenario::Track => (false, 0, 0, Acceptance::Decrease),
    };
    let (scenario, x0, reference): (&str, SVector<f64, 12>, Reference) = match cli.scenario {
        Scenario::Hover { .. } => {
            let mut x0 = SVector::zeros();
            x0[0] = 1.0;
            x0[1] = 1.0;
            x0[2] = -0.5;
            x0[5] = 0.5;
            ("hover", x0, None)
        }
        Scenario::Track => (
            "track",
            quadrotor::quadrotor_circle(0.0),
            Some(quadrotor::quadrotor_circle),
        ),
    };
    let out = Output::new("quadrotor", scenario, &cli.output)?;
    let forward = forward_simulation_us();
    let methods: Vec<(Method, &'static str)> = if reference.is_none() {
        vec![
            (
                Method::NeedleOverLqr(Order::First, acceptance),
                "first_order",
            ),
            (
                Method::NeedleOverLqr(Order::Second, acceptance),
                "second_order",
            ),
            (
                Method::NeedleOpenLoop(Order::First),
                "first_order_open_loop_default",
            ),
            (
                Method::NeedleOpenLoop(Order::Second),
                "second_order_open_loop_default",
            ),
            (Method::IlqrMpc, "ilqr_mpc"),
        ]
    } else {
        // An LQR at hover would pull toward the origin, off the circle.
        vec![
            (Method::NeedleOpenLoop(Order::First), "first_order"),
            (Method::NeedleOpenLoop(Order::Second), "second_order"),
            (Method::IlqrMpc, "ilqr_mpc"),
        ]
    };
    let runs = methods
        .iter()
        .map(|m| fly(*m, x0, reference, true))
        .collect::<Result<Vec<Run>, _>>()?;
    let target = |t: f64| reference.map_or(SVector::zeros(), |f| f(t));
    let distance = |k: usize, x: &SVector<f64, 12>| {
        (x.fixed_rows::<3>(0) - target(k as f64 * paper::DT).fixed_rows::<3>(0)).norm()
    };
    out.say(format!(
        "quadrotor {scenario}: T = 1 s, dt = tₛ = 0.01 s, λ₀ = 1e-3, {DURATION} s; one hand-written forward RK4 simulation of the horizon: {forward:.1} µs before the runs (× forward: the median step over the same simulation timed after every step of the run; reaching: over the steps before the run is first within 5 cm)"
    ));
    out.say(format!(
        "{:<30} {:>14} {:>16} {:>13} {:>14} {:>12} {:>10} {:>10} {:>10} {:>13}",
        "method",
        "final dist (m)",
        "within 5 cm (s)",
        "max tilt (rad)",
        "rms error (m)",
        "median µs",
        "max µs",
        "× forward",
        "reaching",
        "max/median"
    ));
    let mut report = serde_json::Map::new();
    let mut top = Vec::new();
    let mut side = Vec::new();
    let mut thrusts = Vec::new();
    for run in &runs {
        let distances: Vec<f64> = run
            .states
            .iter()
            .enumerate()
            .map(|(k, x)| distance(k, x))
            .collect();
        let within = within_5cm_from(&distances);
        let tilt = run.states.iter().map(quadrotor::tilt).fold(0.0, f64::max);
        let rms = (distances.iter().map(|d| d * d).sum::<f64>() / distances.len() as f64).sqrt();
        // The steps before the run is first within 5 cm (every step if never): what
        // reaching the goal costs, apart from holding it.
        let reaching = within.map_or(run.step_us.len(), |t| (t / paper::DT).round() as usize);
        let mut reaching_times = run.step_us[..reaching.clamp(1, run.step_us.len())].to_vec();
        let reaching_median = median(&mut reaching_times);
        let mut times = run.step_us.clone();
        let step_median = median(&mut times);
        let step_max = times.iter().copied().fold(0.0, f64::max);
        let mut forward_times = run.forward_us.clone();
        let run_forward = median(&mut forward_times);
        let mut cpu_times = run.step_cpu_us.clone();
        let cpu_median = median(&mut cpu_times);
        let cpu_max = cpu_times.iter().copied().fold(0.0, f64::max);
        let final_distance = *distances.last().expect("states");
        out.say(format!(
            "{:<30} {final_distance:>14.4} {:>16} {tilt:>13.3} {rms:>14.4} {step_median:>12.1} {step_max:>10.1} {:>10.1} {:>10.1} {:>13}",
            run.name,
            within.map_or("-".to_owned(), |t| format!("{t:.2}")),
            step_median / run_forward,
            reaching_median / run_forward,
            format!("{:.2} ({:.2} cpu)", step_max / step_median, cpu_max / cpu_median),
        ));
        report.insert(
            run.name.to_owned(),
            json!({
                "final_distance_m": final_distance,
                "time_within_5cm_s": within,
                "max_tilt_rad": tilt,
                "rms_tracking_error_m": rms,
                "step_us_median": step_median,
                "step_us_max": step_max,
                "step_over_forward": step_median / run_forward,
                "reaching_step_over_forward": reaching_median / run_forward,
                "forward_us_median": run_forward,
                "worst_over_median": step_max / step_median,
                "step_cpu_us_median": cpu_median,
                "step_cpu_us_max": cpu_max,
                "cpu_worst_over_median": cpu_max / cpu_median,
            }),
        );
        out.csv(
            &format!("trajectory_{}", run.name),
            &[
                "t",
                "px",
                "py",
                "pz",
                "phi",
                "theta",
                "psi",
                "vx",
                "vy",
                "vz",
                "p",
                "q",
                "r",
                "thrust",
                "tau_x",
                "tau_y",
                "tau_z",
                "step_us",
                "step_cpu_us",
            ],
            run.states.iter().enumerate().map(|(k, x)| {
                let mut row = vec![k as f64 * paper::DT];
                row.extend(x.iter());
                let u = run
                    .controls
                    .get(k)
                    .copied()
                    .unwrap_or(SVector::from([f64::NAN; 4]));
                row.extend(u.iter());
                row.push(run.step_us.get(k).copied().unwrap_or(f64::NAN));
                row.push(run.step_cpu_us.get(k).copied().unwrap_or(f64::NAN));
                row
            }),
        )?;
        let label = run.name.replace('_', " ");
        top.push(Series::new(
            label.clone(),
            run.states.iter().map(|x| (x[0], x[1])).collect(),
        ));
        side.push(Series::new(
            label.clone(),
            run.states.iter().map(|x| (x[0], x[2])).collect(),
        ));
        thrusts.push(Series::new(
            label,
            run.controls
                .iter()
                .enumerate()
                .map(|(k, u)| (k as f64 * paper::DT, u[0]))
                .collect(),
        ));
    }
    if let Some(f) = reference {
        let circle: Vec<SVector<f64, 12>> = (0..=STEPS).map(|k| f(k as f64 * paper::DT)).collect();
        top.push(Series::new(
            "reference",
            circle.iter().map(|x| (x[0], x[1])).collect(),
        ));
        side.push(Series::new(
            "reference",
            circle.iter().map(|x| (x[0], x[2])).collect(),
        ));
    }
    let goal = reference.is_none().then_some((0.0, 0.0));
    path_plot(
        &out.svg("path_top"),
        &format!("Quadrotor {scenario}: path seen from above (x, y)"),
        "m",
        &top,
        &[],
        goal,
        None,
    )?;
    path_plot(
        &out.svg("path_side"),
        &format!("Quadrotor {scenario}: path seen from the side (x, z)"),
        "m",
        &side,
        &[],
        goal,
        None,
    )?;
    line_plot(
        &out.svg("thrust"),
        "Thrust",
        "t (s)",
        "T (N)",
        &thrusts,
        false,
    )?;
    let second = &runs[1];
    let torques: Vec<Series> = ["τ_x", "τ_y", "τ_z"]
        .iter()
        .enumerate()
        .map(|(i, name)| {
            Series::new(
                *name,
                second
                    .controls
                    .iter()
                    .enumerate()
                    .map(|(k, u)| (k as f64 * paper::DT, u[1 + i]))
                    .collect(),
            )
        })
        .collect();
    line_plot(
        &out.svg("torques_second_order"),
        "Body torques, second order",
        "t (s)",
        "τ (N·m)",
        &torques,
        false,
    )?;
    report.insert("forward_simulation_us".to_owned(), json!(forward));
    report.insert(
        "needle_acceptance".to_owned(),
        json!(format!("{acceptance:?}").to_lowercase()),
    );
    if random_starts > 0 {
        let starts = quadrotor::random_hover_starts(seed, random_starts);
        out.say(format!(
            "from {random_starts} random starts (seed {seed}; offsets ≤ 1.2 m, yaw ≤ 1 rad, tilt ≤ 0.2 rad, at rest), {DURATION} s each:"
        ));
        out.say(format!(
            "{:<30} {:>8} {:>22} {:>16}",
            "method", "flips", "within 5 cm by 4 s", "final dist max"
        ));
        let mut random = serde_json::Map::new();
        for &(method, name) in &methods {
            let flights: Vec<Option<(f64, Option<f64>, f64)>> = starts
                .par_iter()
                .map(|x0| {
                    fly((method, name), *x0, None, false).ok().map(|run| {
                        let distances: Vec<f64> = run
                            .states
                            .iter()
                            .map(|x| x.fixed_rows::<3>(0).norm())
                            .collect();
                        let tilt = run.states.iter().map(quadrotor::tilt).fold(0.0, f64::max);
                        (tilt, within_5cm_from(&distances), distances[STEPS])
                    })
                })
                .collect();
            // A flight whose controller failed counts as neither held nor flown safely.
            let flips = flights
                .iter()
                .filter(|f| f.is_none_or(|(tilt, _, _)| tilt > FLIP_TILT))
                .count();
            let held = flights
                .iter()
                .filter(|f| f.is_some_and(|(_, within, _)| within.is_some_and(|t| t <= 4.0)))
                .count();
            let worst_final = flights
                .iter()
                .map(|f| f.map_or(f64::INFINITY, |(_, _, d)| d))
                .fold(0.0, f64::max);
            out.say(format!(
                "{name:<30} {flips:>8} {:>22} {worst_final:>16.3e}",
                format!("{held}/{random_starts}")
            ));
            random.insert(
                name.to_owned(),
                json!({
                    "flips": flips,
                    "within_5cm_by_4s": held,
                    "final_distance_max_m": worst_final,
                    "failed": flights.iter().filter(|f| f.is_none()).count(),
                }),
            );
        }
        report.insert(
            "random_starts".to_owned(),
            json!({
                "count": random_starts,
                "seed": seed,
                "flip_tilt_rad": FLIP_TILT,
                "methods": random,
            }),
        );
    }
    if animate {
        let shown: Vec<_> = runs
            .iter()
            .zip(0..)
            .map(|(r, c)| (&r.states[..], c))
            .collect();
        support::animate::quadrotor(&out.gif("animation"), &shown, 0.2, paper::DT)?;
        let names: Vec<&str> = runs.iter().map(|r| r.name).collect();
        out.say(format!(
            "animation: {} (top view and side view; {} in the plots' colours)",
            out.gif("animation").display(),
            names.join(", ")
        ));
    }
    out.json(&serde_json::Value::Object(report));
    out.say(format!("wrote {}", out.dir.display()));
    Ok(())
}
