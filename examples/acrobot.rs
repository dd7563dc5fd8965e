//! The acrobot: a receding-horizon swing-up with first- and second-order needle variations.
//!
//! `cargo run --release --example acrobot -- swing-up` (add `--json`, `--out DIR`).

mod support;

use clap::{Parser, Subcommand};
use needle::models::Acrobot;
use support::Output;

#[derive(Parser)]
#[command(about = "Acrobot: swing-up with needle variations")]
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
        /// Also write `animation.gif`, one panel per method (link 2 drawn 2·lc2 long)
        #[arg(long)]
        animate: bool,
    },
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let cli = Cli::parse();
    match cli.scenario {
        Scenario::SwingUp {
            duration,
            seed,
            animate,
        } => {
            let model = Acrobot::default();
            let links = (model.l1, 2.0 * model.lc2);
            support::double_pendulum::swing_up(
                &Output::new("acrobot", "swing-up", &cli.output)?,
                "Acrobot",
                model,
                duration,
                seed,
                animate.then_some(links),
            )
        }
    }
}
