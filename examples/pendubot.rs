//! The pendubot: swing-up and balance with first- and second-order needle variations over an
//! LQR default policy beside iLQR-MPC, and the swing-up's cost-per-compute front.
//!
//! `cargo run --release --example pendubot -- swing-up` (or `front`; add `--json`, `--out DIR`).

mod support;

use needle::models::Pendubot;

fn main() -> std::process::ExitCode {
    support::exit_with(run())
}

/// The scenario the command line asks for.
fn run() -> Result<(), Box<dyn std::error::Error>> {
    support::double_pendulum::main::<Pendubot>("Pendubot", "pendubot", |model| {
        (model.l1, 2.0 * model.lc2)
    })
}
