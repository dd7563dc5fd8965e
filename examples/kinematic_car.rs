//! The kinematic car parallel-parks: from a pure sideways offset the first-order action
//! is zero (hᵀρ = 0) and the car never moves; the second-order action, through the
//! coupling the Lie bracket [h_v, h_ω] brings, drives it sideways.
//!
//! `cargo run --release --example kinematic_car -- parking` (add `--json`, `--out DIR`).

mod support;

use clap::{Parser, Subcommand};
use needle::parking;
use needle::prelude::*;
use serde_json::json;
use support::{Output, Series, line_plot, path_plot};

#[derive(Parser)]
#[command(about = "Kinematic car: parallel parking with needle variations")]
struct Cli {
    #[command(subcommand)]
    scenario: Scenario,
    #[command(flatten)]
    output: support::OutputArgs,
}

#[derive(Subcommand)]
enum Scenario {
    /// From (0, 0.5 m, 0) to the origin, both orders
    Parking {
        /// Simulated time (s)
        #[arg(long, default_value_t = 10.0)]
        duration: f64,
    },
}

fn main() -> std::process::ExitCode {
    support::exit_with(run())
}

/// The scenario the command line asks for.
fn run() -> Result<(), Box<dyn std::error::Error>> {
    let cli = Cli::parse();
    let Scenario::Parking { duration } = cli.scenario;
    let out = Output::new("kinematic_car", "parking", &cli.output)?;
    let mut report = serde_json::Map::new();
    let mut paths = Vec::new();
    let mut poses = Vec::new();
    let mut offsets = Vec::new();
    out.say(
        "kinematic car parallel parking from (0, 0.5 m, 0), T = 1 s, λ₀ = 0.1, |v| ≤ 1, |ω| ≤ 2",
    );
    out.say(format!(
        "{:<14} {:>16} {:>18} {:>12}",
        "order", "final |y| (m)", "final |(x, y)| (m)", "total cost"
    ));
    for (m, (label, order)) in [
        ("first_order", Order::First),
        ("second_order", Order::Second),
    ]
    .into_iter()
    .enumerate()
    {
        let run = parking::kinematic_car_parking(order, duration)?;
        out.csv(
            &format!("trajectory_{label}"),
            &["t", "x", "y", "theta", "v", "omega"],
            run.times
                .iter()
                .zip(&run.states)
                .enumerate()
                .map(|(k, (t, x))| {
                    let u = run.controls.get(k).map_or([f64::NAN; 2], |u| [u[0], u[1]]);
                    vec![*t, x[0], x[1], x[2], u[0], u[1]]
                }),
        )?;
        let last = run.states.last().expect("states");
        let distance = (last[0] * last[0] + last[1] * last[1]).sqrt();
        out.say(format!(
            "{label:<14} {:>16.4} {distance:>18.4} {:>12.3}",
            last[1].abs(),
            run.total_cost
        ));
        report.insert(label.to_owned(), json!({"final_state": [last[0], last[1], last[2]], "final_distance_m": distance, "total_cost": run.total_cost}));
        paths.push(Series::new(
            label.replace('_', " "),
            run.states.iter().map(|x| (x[0], x[1])).collect(),
        ));
        for k in (0..run.states.len()).step_by(50) {
            poses.push((m, run.states[k][0], run.states[k][1], run.states[k][2]));
        }
        offsets.push(Series::new(
            label.replace('_', " "),
            run.times
                .iter()
                .zip(&run.states)
                .map(|(t, x)| (*t, x[1]))
                .collect(),
        ));
    }
    path_plot(
        &out.svg("paths"),
        "Parallel parking: paths, poses every 0.5 s",
        "m",
        &paths,
        &poses,
        Some((0.0, 0.0)),
        None,
    )?;
    line_plot(
        &out.svg("sideways_offset"),
        "Sideways offset y over time",
        "t (s)",
        "y (m)",
        &offsets,
        false,
    )?;
    out.json(&serde_json::Value::Object(report));
    out.say(format!("wrote {}", out.dir.display()));
    Ok(())
}
