//! Runs 3000 control steps for profilers: `cargo build --release -p needle-tools`, then
//! `valgrind --tool=callgrind target/release/profile_step [options]`.
//!
//! By default the steps are those of the cart-pendulum swing-up (second order, or first
//! with `--first`). With `--bench-state` they are 3000 repetitions of the step that
//! `cargo bench --bench control_step` times: the controller warmed up over 1 s of the
//! swing-up, cloned, and stepped at the state reached. `--no-reuse` turns off the reuse
//! of the predicted rollout (`reuse_rollout(false)`), as the benchmark's cold step does.
//! `--text` steps the same model read from its derive text at run time
//! (`needle::runtime`), for the tape's instruction count against the derived model's.
//! `--quadrotor` steps the bundled quadrotor instead (the benchmark's: 1 s into the
//! hover from (1, 1, −0.5) m with yaw 0.5 rad), with `--bench-state` as above.
//! `--policy` steps the benchmark's controllers over an LQR default policy instead: for
//! the quadrotor `needle::quadrotor::hovering_builder`, for the cart pendulum the LQR at
//! upright with its cost-to-go as P₁ (`--lqr-terminal` runs that cost over the
//! open-loop default, the `policy_overhead` benchmark's twin; `--gate V₀` puts the
//! cart's LQR behind the gate of level V₀, as the front's points over it).
//! `--negligible R` sets the builder's `negligible_decrease(R)`; `--now` applies the
//! actions at the start of the horizon (`needle::quadrotor::HOVER_APPLICATION_TIME`,
//! which the hover's controller over the LQR uses: `--quadrotor --now` is the open-loop
//! twin of `--quadrotor --policy` in the `policy_overhead` benchmark).
//! `--one-candidate` gives the line search one candidate of 0.05 s and no negligible
//! test (the `policy_overhead` benchmark's `_one_candidate` pairs, so that `--policy`
//! and its open-loop twin do the same work).
//! `--alike` (with `--quadrotor --policy --bench-state`) warms the policy's controller
//! as the `policy_overhead` benchmark does: stepped along the states of its open-loop
//! twin's closed loop, so that both step from the same state.
//! `--steps N` runs N steps instead of 3000.
use needle::core::policy::Lqr;
use needle::core::{ControlAffine, NeedleControllerBuilder};
use needle::models::{CartPendulum, Quadrotor};
use needle::nalgebra::{SVector, Vector4};
use needle::paper;
use needle::prelude::*;
use needle::runtime::RuntimeModel;

const STEPS: usize = 3000;

fn main() -> Result<(), needle::Error> {
    let args: Vec<String> = std::env::args().collect();
    let order = if args.iter().any(|a| a == "--first") {
        Order::First
    } else {
        Order::Second
    };
    let text = args.iter().any(|a| a == "--text");
    if args.iter().any(|a| a == "--quadrotor") {
        let q = Quadrotor::default();
        let bounds = needle::quadrotor::quadrotor_bounds(&q);
        let cost = needle::quadrotor::quadrotor_cost(&q, None);
        let mut x0 = SVector::<f64, 12>::zeros();
        (x0[0], x0[1], x0[2], x0[5]) = (1.0, 1.0, -0.5, 0.5);
        if args.iter().any(|a| a == "--policy") {
            let builder = needle::quadrotor::hovering_builder(order)?;
            if args.iter().any(|a| a == "--alike") {
                let twin = needle::quadrotor::quadrotor_builder(q, bounds, order, cost)
                    .application_time(needle::quadrotor::HOVER_APPLICATION_TIME);
                let warm_up = configured(twin, &args).build()?.run(x0, 1.0)?;
                return profile(builder, x0, Some(&warm_up), &args);
            }
            return profile(builder, x0, None, &args);
        }
        if !text {
            let builder = needle::quadrotor::quadrotor_builder(q, bounds, order, cost);
            return profile(builder, x0, None, &args);
        }
        let model: RuntimeModel<12, 4> = bundled_text("Quadrotor", &q.text_parameters())?;
        let builder = needle::quadrotor::quadrotor_builder(model, bounds, order, cost);
        return profile(builder, x0, None, &args);
    }
    let x0 = Vector4::new(std::f64::consts::PI, 0.0, 0.0, 0.0);
    let policy = args.iter().any(|a| a == "--policy");
    if policy || args.iter().any(|a| a == "--lqr-terminal") {
        let cart = CartPendulum::default();
        let swing_up = paper::cart_pendulum_swing_up_cost(0.3);
        let lqr = Lqr::at_equilibrium(&cart, &swing_up, SVector::zeros(), SVector::zeros())?;
        let cost = QuadraticCost::new(
            *swing_up.q(),
            *swing_up.r(),
            *lqr.cost_to_go(),
            SVector::zeros(),
        )?
        .with_angles(&[0])?;
        let builder = NeedleController::builder(cart, cost)
            .order(order)
            .horizon(1.2)
            .dt(paper::DT)
            .lambda(1e-3)
            .bounds(SVector::from([-20.0]), SVector::from([20.0]));
        let gate = match args.iter().position(|a| a == "--gate") {
            Some(i) => Some(
                args.get(i + 1)
                    .and_then(|v| v.parse::<f64>().ok())
                    .ok_or_else(|| needle::Error::InvalidArgument {
                        what: "--gate",
                        reason: "takes a level V₀ (a number)".to_owned(),
                    })?,
            ),
            None => None,
        };
        if let (true, Some(level)) = (policy, gate) {
            return profile(builder.default_policy(lqr.gated(level)?), x0, None, &args);
        }
        if policy {
            return profile(builder.default_policy(lqr), x0, None, &args);
        }
        return profile(builder, x0, None, &args);
    }
    if text {
        let model: RuntimeModel<4, 1> =
            bundled_text("CartPendulum", &CartPendulum::default().text_parameters())?;
        let builder = NeedleController::builder(model, paper::cart_pendulum_swing_up_cost(0.3))
            .order(order)
            .horizon(1.2)
            .dt(paper::DT)
            .sample_time(paper::DT)
            .lambda(1e-3)
            .bounds(SVector::from([-20.0]), SVector::from([20.0]));
        return profile(builder, x0, None, &args);
    }
    profile(
        paper::cart_pendulum_builder(order, 1.2, 0.3, 1e-3),
        x0,
        None,
        &args,
    )
}

/// The bundled model `name` read at run time from its derive text, with `parameters`.
fn bundled_text<const NX: usize, const NU: usize>(
    name: &str,
    parameters: &[(&str, f64)],
) -> Result<RuntimeModel<NX, NU>, needle::Error> {
    let text = needle::models::derive_text(name).expect("a bundled model");
    RuntimeModel::parse(text, parameters).map_err(|e| needle::Error::InvalidArgument {
        what: "model text",
        reason: e.to_string(),
    })
}

/// The steps the arguments ask for, with the controller `builder` builds;
/// `--bench-state`'s warm-up stepped along the states of `warm_up` (a closed loop of 1 s
/// from `x0`) if given, else along the controller's own closed loop.
fn profile<M, C, P, const NX: usize, const NU: usize>(
    builder: NeedleControllerBuilder<M, NX, NU, C, P>,
    x0: SVector<f64, NX>,
    warm_up: Option<&needle::core::ClosedLoop<NX, NU>>,
    args: &[String],
) -> Result<(), needle::Error>
where
    M: ControlAffine<NX, NU> + Clone,
    C: Cost<NX, NU> + Clone,
    P: DefaultPolicy<NX, NU> + Clone,
{
    let steps = args
        .iter()
        .position(|a| a == "--steps")
        .and_then(|i| args.get(i + 1)?.parse().ok())
        .unwrap_or(STEPS);
    let mut controller = configured(builder, args).build()?;
    if args.iter().any(|a| a == "--bench-state") {
        let x = match warm_up {
            Some(run) => {
                for (k, x) in run.states[..run.states.len() - 1].iter().enumerate() {
                    controller.step(run.times[k], x)?;
                    controller.advance();
                }
                *run.states.last().expect("a run has states")
            }
            None => *controller
                .run(x0, 1.0)?
                .states
                .last()
                .expect("a run has states"),
        };
        let mut trials = 0;
        let mut seconds = 0.0;
        for _ in 0..steps {
            let mut step = controller.clone();
            let start = std::time::Instant::now();
            trials += step.step(1.0, std::hint::black_box(&x))?.line_search_trials;
            seconds += start.elapsed().as_secs_f64();
        }
        println!(
            "{steps} repetitions of the benchmarked step, {:.2} line-search trials each, {:.1} µs a step (the clone untimed)",
            f64::from(trials) / steps as f64,
            seconds * 1e6 / steps as f64
        );
        return Ok(());
    }
    let run = controller.run(x0, steps as f64 * paper::DT)?;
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

/// `builder` with the settings the arguments ask for: `--no-reuse`, `--negligible R`,
/// `--one-candidate`, `--now`.
fn configured<M, C, P, const NX: usize, const NU: usize>(
    builder: NeedleControllerBuilder<M, NX, NU, C, P>,
    args: &[String],
) -> NeedleControllerBuilder<M, NX, NU, C, P>
where
    M: ControlAffine<NX, NU>,
    C: Cost<NX, NU>,
    P: DefaultPolicy<NX, NU>,
{
    let reuse = !args.iter().any(|a| a == "--no-reuse");
    let negligible = args
        .iter()
        .position(|a| a == "--negligible")
        .and_then(|i| args.get(i + 1)?.parse().ok());
    let builder = match negligible {
        Some(ratio) => builder.negligible_decrease(ratio),
        None => builder,
    };
    let builder = if args.iter().any(|a| a == "--one-candidate") {
        builder
            .line_search(LineSearch::Duration {
                initial: 0.05,
                halvings: 0,
                armijo: 0.0,
            })
            .negligible_decrease(0.0)
    } else {
        builder
    };
    let builder = if args.iter().any(|a| a == "--now") {
        builder.application_time(needle::quadrotor::HOVER_APPLICATION_TIME)
    } else {
        builder
    };
    builder.reuse_rollout(reuse)
}
