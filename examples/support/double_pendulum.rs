//! The swing-up scenario shared by the acrobot and pendubot examples: swing up from
//! hanging and hold upright, needle (both orders, over an LQR default policy) side by
//! side with the one-iteration iLQR-MPC, from hanging and from seeded random starts.

use super::front::{FrontConfig, FrontMethod, FrontOptimum, FrontSweep, FrontTask, closed_loop_of};
use super::{AcceptanceArg, Output, Series, line_plot, median};
use needle::balance;
use needle::core::cost::wrap_angle;
use needle::core::{Cost, RecedingHorizon};
use needle::nalgebra::{SMatrix, SVector, Vector4};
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
fn run_method<M>(
    model: &M,
    method: Method,
    needle: NeedleChoices,
    x0: Vector4<f64>,
    duration: f64,
) -> Result<Run, Error>
where
    M: ControlAffine<4, 1> + Clone + Send + Sync,
{
    let score = balance::cost(SMatrix::from_diagonal(&Vector4::new(20.0, 10.0, 1.0, 1.0)));
    Ok(match method {
        Method::Needle(order) => {
            let mut controller = balance::balancing_builder(model.clone(), order)?
                .acceptance(needle.acceptance)
                .application_time(needle.application_time)
                .lambda(needle.lambda)
                .actions_per_sample(needle.actions_per_sample)
                .build()?;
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

/// What a swing-up comparison runs.
#[derive(Clone, Copy)]
pub struct SwingUpSettings {
    /// Simulated time (s).
    pub duration: f64,
    /// Seed of the random starts.
    pub seed: u64,
    /// needle's settings.
    pub needle: NeedleChoices,
    /// The factors the default model's link masses were scaled by (recorded).
    pub mass_scale: [f64; 2],
}

/// Runs every method on `model` (the default model with its links' masses scaled by
/// `settings.mass_scale`), writes CSV and SVG, prints the table or JSON.
pub fn swing_up<M>(
    out: &Output,
    name: &str,
    model: M,
    settings: SwingUpSettings,
    animate: Option<(f64, f64)>,
) -> Result<(), Box<dyn std::error::Error>>
where
    M: ControlAffine<4, 1> + Clone + Send + Sync,
{
    let SwingUpSettings {
        duration,
        seed,
        needle,
        mass_scale,
    } = settings;
    let mut report = serde_json::Map::new();
    let mut animated = Vec::new();
    let mut distance_series = Vec::new();
    if mass_scale != [1.0, 1.0] {
        out.say(format!(
            "{name} with the links' masses and inertias scaled by {} and {}",
            mass_scale[0], mass_scale[1]
        ));
    }
    out.say(format!(
        "{name} swing-up and balance from hanging, |τ| ≤ 15, {duration} s: needle (T = {} s, λ₀ = {}, {} action(s) per sample) over an \
         LQR default policy behind a gate (V₀ = {}) with P₁ = its cost-to-go, acceptance {:?}, τ {:?}; iLQR-MPC (T = {} s, 1 iteration per sample) with P₁ = Q and with P₁ = P",
        balance::HORIZON,
        needle.lambda,
        needle.actions_per_sample,
        balance::LQR_GATE,
        needle.acceptance,
        needle.application_time,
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
        let run = run_method(
            &model,
            method,
            needle,
            Vector4::new(0.1, 0.0, 0.0, 0.0),
            duration,
        )?;
        let balanced = balance::balanced_from(&run.times, &run.states);
        // Each start's balancing time and closed-loop cost (infinite where the
        // controller failed).
        let random: Vec<(Option<f64>, f64)> = starts
            .par_iter()
            .map(
                |x0| match run_method(&model, method, needle, *x0, duration) {
                    Ok(r) => (balance::balanced_from(&r.times, &r.states), r.total_cost),
                    Err(_) => (None, f64::INFINITY),
                },
            )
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
    report.insert("mass_scale".to_owned(), json!(mass_scale));
    report.insert(
        "needle_acceptance".to_owned(),
        json!(format!("{:?}", needle.acceptance).to_lowercase()),
    );
    report.insert(
        "needle_application_time".to_owned(),
        json!(match needle.application_time {
            ApplicationTime::Fixed(_) => "now",
            ApplicationTime::MinimizeModel => "minimize",
        }),
    );
    report.insert("needle_lambda".to_owned(), json!(needle.lambda));
    report.insert(
        "needle_actions_per_sample".to_owned(),
        json!(needle.actions_per_sample),
    );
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

/// A double pendulum of the front: the acrobot or the pendubot, and the plant of a
/// robustness cell.
pub trait DoublePendulum: ControlAffine<4, 1> + Clone + Default + Send + Sync + 'static {
    /// The plant with the first link's mass (and inertia) scaled by `first` and the
    /// second's by `second`.
    fn with_link_masses_scaled(&self, first: f64, second: f64) -> Self;
    /// MPPI's exploration σ on the front (N·m): the best closed-loop cost of σ ∈ {2, 5,
    /// 10} × temperature ∈ {0.1, 1, 10} at K = 256 (temperature 1 for both models).
    const MPPI_EXPLORATION: f64;
}

/// `DoublePendulum` for a model with links (m1, i1) and (m2, i2) and its MPPI σ.
macro_rules! double_pendulum {
    ($model:ty, $sigma:expr) => {
        impl DoublePendulum for $model {
            const MPPI_EXPLORATION: f64 = $sigma;
            fn with_link_masses_scaled(&self, first: f64, second: f64) -> Self {
                Self {
                    m1: self.m1 * first,
                    i1: self.i1 * first,
                    m2: self.m2 * second,
                    i2: self.i2 * second,
                    ..self.clone()
                }
            }
        }
    };
}
// The acrobot's best J was 555.8, the pendubot's 376.5 (no setting balanced either).
double_pendulum!(needle::models::Acrobot, 5.0);
double_pendulum!(needle::models::Pendubot, 2.0);

/// The σ of the noise on the measured θ₁ in the front's noisy trials (rad): about the
/// step of a 12-bit encoder (2π/4096 = 0.0015). Measured from hanging with the
/// nominal plant: σ = 0.002 is held by needle over the LQR, not by one-iteration
/// iLQR-MPC, and from σ = 0.005 on neither holds the acrobot.
pub const FRONT_NOISE: f64 = 0.002;
/// How far from upright a noisy trial may be over its last [`HELD_FOR`] s and still
/// count as held (rad).
pub const NOISY_BAND: f64 = 0.3;
/// How long a noisy trial must hold within [`NOISY_BAND`] at its end (s).
pub const HELD_FOR: f64 = 5.0;
/// The λ₀ of the front's needle points by default.
pub const FRONT_LAMBDAS: &str = "1e-3,1e-2";
/// The front's MPPI temperature (see [`DoublePendulum::MPPI_EXPLORATION`]).
pub const FRONT_MPPI_TEMPERATURE: f64 = 1.0;
/// MPPI's samples on the double pendulums' fronts (K = 1024 would take half an hour
/// of noisy trials over 15 s with a 2 s horizon).
pub const FRONT_MPPI_SAMPLES: [usize; 2] = [64, 256];

/// The swing-up as a task of the front: the task's own cost (P₁ = Q), T = 2 s,
/// dt = tₛ = 0.01 s, |τ| ≤ 15, 15 s from hanging; needle with the swing-up's line
/// search (durations from 0.3 s) and over the LQR at upright as extra points; noise
/// on the measured θ₁, plants with the links' masses scaled.
///
/// # Errors
/// As [`FrontConfig::lqr_catch_or`].
pub fn front_task<M: DoublePendulum>(
    config: &FrontConfig,
    horizon: f64,
    needle_horizon: f64,
) -> Result<FrontTask<M, 4, 1>, Error> {
    let model = M::default();
    let lqr = balance::lqr(&model).ok();
    Ok(FrontTask {
        cost: balance::cost(SMatrix::from_diagonal(&Vector4::new(20.0, 10.0, 1.0, 1.0))),
        bounds: (
            SVector::from([-balance::TORQUE_LIMIT]),
            SVector::from([balance::TORQUE_LIMIT]),
        ),
        horizon,
        dt: balance::DT,
        duration: 15.0,
        x0: Vector4::new(0.1, 0.0, 0.0, 0.0),
        mppi_exploration: SVector::from([config.mppi_exploration[0]]),
        mppi_temperature: config.mppi_temperature,
        noisy_state: 0,
        noise: FRONT_NOISE,
        mismatched: |model: &M, first, second| model.with_link_masses_scaled(first, second),
        reached_from: |run| balance::balanced_from(&run.times, &run.states),
        succeeded: |run| {
            let held = (HELD_FOR / balance::DT).round() as usize;
            run.states.len() > held
                && run.states[run.states.len() - held..]
                    .iter()
                    .all(|x| balance::distance_from_upright(x) <= NOISY_BAND)
        },
        lqr,
        lqr_gate: Some(config.lqr_gate.unwrap_or(balance::LQR_GATE)),
        lqr_catch: config.lqr_catch_or(None)?,
        lqr_terminal_share: if config.task_terminal {
            0.0
        } else {
            config.lqr_terminal_share
        },
        needle_line_search: Some(LineSearch::Duration {
            initial: 0.3,
            halvings: 12,
            armijo: 1e-3,
        }),
        needle_horizon: Some(needle_horizon),
        model,
    })
}

/// The front of `M`'s swing-up (`config`'s points; the peers plan over `horizon`,
/// needle over `needle_horizon`).
pub fn front_sweep<M: DoublePendulum>(
    name: &'static str,
    config: FrontConfig,
    horizon: f64,
    needle_horizon: f64,
) -> Result<FrontSweep<M, 4, 1>, Box<dyn std::error::Error>> {
    if config.lambdas.is_empty() || config.actions.is_empty() {
        return Err("--lambdas, --actions: at least one value each".into());
    }
    if config.mppi_exploration.len() != 1 {
        return Err("a double pendulum has one input: one MPPI σ".into());
    }
    let title = format!(
        "{name} swing-up and balance (T = {horizon} s, needle T = {needle_horizon} s, tₛ = dt = 0.01 s, |τ| ≤ 15, 15 s): compute per sample against closed-loop cost"
    );
    Ok(FrontSweep {
        methods: FrontSweep::<M, 4, 1>::methods_of(&config, true),
        task: front_task::<M>(&config, horizon, needle_horizon)?,
        forward_us: forward_us::<M>,
        optimum: optimum::<M>,
        title,
        extra: json!({
            "task": format!("{} swing-up from θ = (0.1, 0) and balance", name.to_lowercase()),
            "horizon_s": horizon,
            "needle_horizon_s": needle_horizon,
            "mppi_exploration": config.mppi_exploration[0],
            "mppi_temperature": config.mppi_temperature,
            "noisy_band_rad": NOISY_BAND,
            "held_for_s": HELD_FOR,
        }),
        config,
    })
}

/// One RK4 simulation of a 2 s horizon of `M` (its derived dynamics, τ = 0.5 held),
/// timed (µs): the front's unit (no hand-written simulation exists for these models).
fn forward_us<M: DoublePendulum>() -> f64 {
    let model = M::default();
    let x0 = Vector4::new(0.1, 0.0, 0.0, 0.0);
    let u = SVector::from([0.5]);
    super::time_us(101, 500, || {
        let mut x = std::hint::black_box(x0);
        for _ in 0..200 {
            x = needle::core::derivatives::rk4_step(
                &model,
                &x,
                std::hint::black_box(&u),
                balance::DT,
            );
        }
        std::hint::black_box(x);
    })
}

/// The offline optimum of the 15 s task by iLQR, the best of four starts: from zero
/// controls on the unwrapped angle errors then on the wrapped functional, and from the
/// closed loops of iLQR-MPC (1 iteration) and of needle of both orders over the LQR: an
/// upper bound on the optimum, the others its checks. (No check on a finer grid: the
/// controls of a balancing trajectory replayed open loop on another grid fall off
/// upright, and iLQR from there finds another local minimum — 1306 against 237 for the
/// acrobot, measured.)
fn optimum<M: DoublePendulum>() -> Result<FrontOptimum, Error> {
    let start = Instant::now();
    let config = FrontConfig {
        lambdas: vec![1e-2],
        actions: vec![1],
        mppi_exploration: vec![M::MPPI_EXPLORATION],
        mppi_temperature: FRONT_MPPI_TEMPERATURE,
        mppi_samples: FRONT_MPPI_SAMPLES.to_vec(),
        methods: None,
        task_terminal: false,
        lqr_gate: None,
        lqr_catch: None,
        no_lqr_catch: false,
        lqr_terminal_share: 1.0,
    };
    let task = front_task::<M>(&config, balance::ILQR_HORIZON, balance::HORIZON)?;
    let settings = needle::core::baselines::IlqrSettings {
        max_iterations: 800,
        ..Default::default()
    };
    let ilqr = |cost: &QuadraticCost<4, 1>, dt: f64, start: Option<&[SVector<f64, 1>]>| {
        needle::core::baselines::Ilqr::new(
            task.model.clone(),
            cost.clone(),
            Horizon::new(task.duration, dt)?,
            Some(task.bounds),
        )?
        .with_settings(settings)?
        .solve(&task.x0, start)
    };
    let unwrapped = QuadraticCost::new(
        *task.cost.q(),
        *task.cost.r(),
        *task.cost.p1(),
        balance::upright(),
    )?;
    let smooth = ilqr(&unwrapped, task.dt, None)?;
    let from_zero = ilqr(&task.cost, task.dt, Some(&smooth.controls))?;
    let mpc = closed_loop_of(&task, FrontMethod::IlqrMpc { iterations: 1 })?;
    let from_mpc = ilqr(&task.cost, task.dt, Some(&mpc.controls))?;
    let over_lqr = |order| {
        closed_loop_of(
            &task,
            FrontMethod::Needle {
                order,
                lambda: 1e-2,
                actions: 1,
                over_lqr: true,
            },
        )
    };
    let (first_over_lqr, second_over_lqr) = (over_lqr(Order::First)?, over_lqr(Order::Second)?);
    let from_first = ilqr(&task.cost, task.dt, Some(&first_over_lqr.controls))?;
    let from_second = ilqr(&task.cost, task.dt, Some(&second_over_lqr.controls))?;
    let starts = [
        (
            "iLQR from zero controls on the unwrapped errors, then on the wrapped functional",
            smooth.iterations.len() + from_zero.iterations.len(),
            &from_zero,
        ),
        (
            "iLQR from the iLQR-MPC (1 iteration) closed loop",
            from_mpc.iterations.len(),
            &from_mpc,
        ),
        (
            "iLQR from the needle first-order closed loop over the LQR",
            from_first.iterations.len(),
            &from_first,
        ),
        (
            "iLQR from the needle second-order closed loop over the LQR",
            from_second.iterations.len(),
            &from_second,
        ),
    ];
    let best = starts
        .iter()
        .min_by(|a, b| a.2.total_cost.total_cmp(&b.2.total_cost))
        .expect("four starts");
    let mut checks: Vec<(String, f64)> = starts
        .iter()
        .filter(|s| !std::ptr::eq(s.2, best.2))
        .map(|s| (format!("{} ({} iterations)", s.0, s.1), s.2.total_cost))
        .collect();
    checks.push((
        "the iLQR-MPC (1 iteration) closed loop, a start".to_owned(),
        mpc.total_cost,
    ));
    checks.push((
        "the needle first-order closed loop over the LQR, a start".to_owned(),
        first_over_lqr.total_cost,
    ));
    checks.push((
        "the needle second-order closed loop over the LQR, a start".to_owned(),
        second_over_lqr.total_cost,
    ));
    Ok(FrontOptimum {
        total_cost: best.2.total_cost,
        method: best.0.to_owned(),
        iterations: best.1,
        seconds: start.elapsed().as_secs_f64(),
        checks,
    })
}

/// The command line of the acrobot and pendubot examples.
#[derive(clap::Parser)]
pub struct Cli {
    #[command(subcommand)]
    scenario: Scenario,
    #[command(flatten)]
    output: super::OutputArgs,
}

#[derive(clap::Subcommand)]
enum Scenario {
    /// From hanging to upright, both orders
    SwingUp {
        /// Simulated time (s)
        #[arg(long, default_value_t = 15.0)]
        duration: f64,
        /// Seed of the random starts near hanging
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Also write `animation.gif`, one panel per method (link 2 drawn 2·lc2 long)
        #[arg(long)]
        animate: bool,
        /// Which line-search candidates needle stores: any that lowers J
        /// (`decrease`), or only those also no higher than the previous step's
        /// prediction (`contractive`, iSAC's test)
        #[arg(long, value_enum, default_value_t = AcceptanceArg::Decrease)]
        acceptance: AcceptanceArg,
        /// Where needle applies its action: at the τ that minimizes the model over the
        /// horizon (`minimize`), or at the start of the horizon (`now`)
        #[arg(long, value_enum, default_value_t = ApplicationTimeArg::Minimize)]
        application_time: ApplicationTimeArg,
        /// needle's λ₀ (the balancing controller's by default)
        #[arg(long, default_value_t = balance::LAMBDA)]
        lambda: f64,
        /// Actions needle stores per sample (1: the paper's Algorithm 1)
        #[arg(long, default_value_t = 1)]
        actions: usize,
        /// The links' masses (and inertias) scaled by FIRST,SECOND: every method
        /// controls and is scored on this model (a held-out parameter set)
        #[arg(
            long,
            value_delimiter = ',',
            value_name = "FIRST,SECOND",
            default_value = "1,1"
        )]
        mass_scale: Vec<f64>,
    },
    /// The swing-up's cost-per-compute front: needle (over the open-loop default and over
    /// the LQR), iLQR-MPC 1/2/4, MPPI, PANOC on one horizon, plant and box
    Front {
        /// λ₀ values of the needle points
        #[arg(long, value_delimiter = ',', default_value = FRONT_LAMBDAS)]
        lambdas: Vec<f64>,
        /// The horizon the peers plan over (s)
        #[arg(long, default_value_t = balance::ILQR_HORIZON)]
        horizon: f64,
        /// The horizon the needle points plan over (s)
        #[arg(long, default_value_t = balance::HORIZON)]
        needle_horizon: f64,
        /// MPPI's exploration σ (N·m) [default: 5 for the acrobot, 2 for the pendubot]
        #[arg(long)]
        mppi_sigma: Option<f64>,
        /// MPPI's temperature λ
        #[arg(long, default_value_t = FRONT_MPPI_TEMPERATURE)]
        mppi_temperature: f64,
        #[command(flatten)]
        front: super::front::FrontArgs,
    },
    /// Assembles the JSON lines of `front --shard K/N` runs into what the unsharded run
    /// writes (the horizon must be given again if it was)
    Merge {
        #[command(flatten)]
        merge: super::shard::MergeArgs,
        /// The peers' horizon of the shards' runs (s)
        #[arg(long, default_value_t = balance::ILQR_HORIZON)]
        horizon: f64,
        /// The needle horizon of the shards' runs (s)
        #[arg(long, default_value_t = balance::HORIZON)]
        needle_horizon: f64,
    },
}

/// τ on the command line.
#[derive(Clone, Copy, clap::ValueEnum)]
enum ApplicationTimeArg {
    Minimize,
    Now,
}

/// The settings of the swing-up's needle rows that the command line chooses.
#[derive(Clone, Copy)]
pub struct NeedleChoices {
    /// Which candidates are stored.
    pub acceptance: Acceptance,
    /// Where τ lies.
    pub application_time: ApplicationTime,
    /// λ₀, the second-order action's regularization (the balancing builder's
    /// [`balance::LAMBDA`]).
    pub lambda: f64,
    /// Actions stored per sample (1: the paper's Algorithm 1).
    pub actions_per_sample: usize,
}

/// The main of the example of `M` (`name` as printed, `slug` its folder name), with
/// `links` the lengths its animation draws.
pub fn main<M: DoublePendulum>(
    name: &'static str,
    slug: &'static str,
    links: fn(&M) -> (f64, f64),
) -> Result<(), Box<dyn std::error::Error>> {
    use clap::{CommandFactory, FromArgMatches};
    let matches = Cli::command()
        .name(slug)
        .about(format!(
            "{name}: swing-up and balance with needle variations, and its front"
        ))
        .get_matches();
    let cli = Cli::from_arg_matches(&matches)?;
    match cli.scenario {
        Scenario::SwingUp {
            duration,
            seed,
            animate,
            acceptance,
            application_time,
            lambda,
            actions,
            mass_scale,
        } => {
            let [first, second] = mass_scale[..] else {
                return Err("--mass-scale takes two factors, FIRST,SECOND".into());
            };
            if !(first.is_finite() && second.is_finite() && first > 0.0 && second > 0.0) {
                return Err(format!(
                    "--mass-scale: factors must be finite and > 0, got {first},{second}"
                )
                .into());
            }
            if !(lambda.is_finite() && lambda > 0.0) {
                return Err(format!("--lambda: λ₀ must be finite and > 0, got {lambda}").into());
            }
            if actions == 0 {
                return Err("--actions: at least one action per sample".into());
            }
            let model = M::default().with_link_masses_scaled(first, second);
            let lengths = links(&model);
            swing_up(
                &Output::new(slug, "swing-up", &cli.output)?,
                name,
                model,
                SwingUpSettings {
                    duration,
                    seed,
                    needle: NeedleChoices {
                        acceptance: acceptance.into(),
                        application_time: match application_time {
                            ApplicationTimeArg::Minimize => ApplicationTime::MinimizeModel,
                            ApplicationTimeArg::Now => ApplicationTime::Fixed(0.0),
                        },
                        lambda,
                        actions_per_sample: actions,
                    },
                    mass_scale: [first, second],
                },
                animate.then_some(lengths),
            )
        }
        Scenario::Front {
            lambdas,
            horizon,
            needle_horizon,
            mppi_sigma,
            mppi_temperature,
            front,
        } => {
            let shard = front.shard.shard;
            let mut front = front;
            front
                .mppi_samples
                .get_or_insert_with(|| FRONT_MPPI_SAMPLES.to_vec());
            super::shard::run_sweep(
                &front_sweep::<M>(
                    name,
                    front.config(
                        lambdas,
                        vec![mppi_sigma.unwrap_or(M::MPPI_EXPLORATION)],
                        mppi_temperature,
                    ),
                    horizon,
                    needle_horizon,
                )?,
                &Output::new(slug, "front", &cli.output)?,
                shard,
            )
        }
        Scenario::Merge {
            merge,
            horizon,
            needle_horizon,
        } => {
            if merge.sweep != "front" {
                return Err(format!("merge: no sweep {:?} (sweeps: front)", merge.sweep).into());
            }
            let (config, results) = super::shard::read_shards("front", &merge.files)?;
            use super::shard::Sweep;
            front_sweep::<M>(name, config, horizon, needle_horizon)?
                .assemble(&Output::new(slug, "front", &cli.output)?, &results)
        }
    }
}
