//! The swing-up scenario shared by the acrobot and pendubot examples.

use super::{Output, Series, line_plot};
use needle::core::ClosedLoop;
use needle::core::cost::wrap_angle;
use needle::paper;
use needle::prelude::*;
use serde_json::json;

/// Runs both orders on `model`, writes CSV and SVG, prints the table or JSON.
pub fn swing_up<M>(
    out: &Output,
    name: &str,
    model: M,
    duration: f64,
) -> Result<(), Box<dyn std::error::Error>>
where
    M: ControlAffine<4, 1> + Clone,
{
    let mut report = serde_json::Map::new();
    let mut distance_series = Vec::new();
    out.say(format!(
        "{name} swing-up from hanging to upright, T = 2 s, λ₀ = 0.01, |τ| ≤ 15, {duration} s (a task of ours, not the paper's)"
    ));
    out.say(format!(
        "{:<14} {:>22} {:>26} {:>12}",
        "order", "closest to upright", "time within 0.3 rad (s)", "total cost"
    ));
    for (label, order) in [
        ("first_order", Order::First),
        ("second_order", Order::Second),
    ] {
        let run: ClosedLoop<4, 1> =
            paper::double_pendulum_swing_up(model.clone(), order, duration)?;
        let distances: Vec<f64> = run
            .states
            .iter()
            .map(paper::distance_from_upright)
            .collect();
        let closest = distances.iter().cloned().fold(f64::INFINITY, f64::min);
        let within = distances.iter().filter(|d| **d < 0.3).count() as f64 * paper::DT;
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
            ],
            run.times
                .iter()
                .zip(&run.states)
                .enumerate()
                .map(|(k, (t, x))| {
                    let u = run.controls.get(k).map_or(f64::NAN, |u| u[0]);
                    vec![
                        *t,
                        wrap_angle(x[0]),
                        wrap_angle(x[1]),
                        x[2],
                        x[3],
                        u,
                        distances[k],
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
        out.say(format!(
            "{label:<14} {closest:>22.4} {within:>26.2} {:>12.1}",
            run.total_cost
        ));
        report.insert(
            label.to_owned(),
            json!({"closest_to_upright_rad": closest, "time_within_0_3_rad_s": within, "total_cost": run.total_cost}),
        );
    }
    line_plot(
        &out.svg("distance_from_upright"),
        &format!("{name}: max(|θ₁ − π|, |θ₂|) over time"),
        "t (s)",
        "distance from upright (rad)",
        &distance_series,
        false,
    )?;
    out.json(&serde_json::Value::Object(report));
    out.say(format!("wrote {}", out.dir.display()));
    Ok(())
}
