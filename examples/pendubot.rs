//! The pendubot: a receding-horizon swing-up with first- and second-order needle variations.
//!
//! `cargo run --release --example pendubot -- swing-up` (add `--json`, `--out DIR`).

mod support;

use clap::{Parser, Subcommand};
use needle::models::Pendubot;
use support::Output;

#[derive(Parser)]
#[command(about = "Pendubot: swing-up with needle variations")]
struct Cli {
    #[command(subcommand)]
    scenario: Scenario,
    #[command(flatten)]
    output: support::OutputArgs,
}

#[derive(Subcommand)]
enum Scenario {
    /// From hanging to upright, both orders
    SwingUp {
        /// Simulated time (s)
        #[arg(long, default_value_t = 15.0)]
        duration: f64,
        /// Seed of the random starts near hanging
        #[arg(long, default_value_t = 1)]
        seed: u64,
    },
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let cli = Cli::parse();
    match cli.scenario {
        Scenario::SwingUp { duration, seed } => support::double_pendulum::swing_up(
            &Output::new("pendubot", "swing-up", &cli.output)?,
            "Pendubot",
            Pendubot::default(),
            duration,
            seed,
        ),
    }
}
