//! The configurations of section IV of the paper, one function per experiment, shared
//! by the example binaries (which add plots, CSV and JSON) and by the tests that check
//! the paper's claims. Choices the paper leaves open follow `METHOD.md` and are named
//! constants or arguments here.
//!
//! The scenarios that are not in the paper have modules of their own:
//! [`balance`](crate::balance) (the double pendulums), [`energy`](crate::energy),
//! [`obstacle`](crate::obstacle), [`parking`](crate::parking),
//! [`quadrotor`](crate::quadrotor) and [`robustness`](crate::robustness).

use crate::core::baselines::{Ilqr, IlqrSettings, IlqrSolution};
use crate::core::cost::wrap_angle;
use crate::core::{
    ApplicationTime, ClosedLoop, Error, FixedHorizonRun, Horizon, LineSearch, NeedleController,
    NeedleControllerBuilder, Order, QuadraticCost, Window,
};
use crate::models::{CartPendulum, DiffDrive};
use crate::nalgebra::{SMatrix, SVector, Vector3, Vector4};
use std::f64::consts::PI;

/// The stopping criterion of Figs. 4–6: ‖∇‖ ≤ 1e-5.
pub const GRADIENT_TOLERANCE: f64 = 1e-5;

/// The integration step and sample time of every experiment (s).
pub const DT: f64 = 0.01;

/// The line search of the reproduced receding-horizon figures (the cart pendulum's
/// swing-up and the drive's run to a target): durations 0.1·½ʲ, j ≤ 12, c = 1e-3,
/// guided by the second-order model with trust 4. First order has no MIH, so it tries
/// every halving; the builder's default ([`LineSearch::SensitivityGuidedDuration`])
/// guides first order by an estimate and takes fewer candidates, with slightly
/// different closed loops.
pub const FIGURE_LINE_SEARCH: LineSearch = LineSearch::ModelGuidedDuration {
    initial: 0.1,
    halvings: 12,
    armijo: 1e-3,
    trust: 4.0,
};

/// The fixed-horizon iteration of the near-equilibrium experiments: τ held at 0, the
/// action stored on [0, λ₀] (the insertion the MIG/MIH describe), line search on the
/// magnitude (section III.B), stop at [`GRADIENT_TOLERANCE`].
fn near_equilibrium_controller<
    S: crate::core::ControlAffine<NX, NU>,
    const NX: usize,
    const NU: usize,
>(
    model: S,
    cost: QuadraticCost<NX, NU>,
    order: Order,
    horizon: f64,
    lambda: f64,
    application_time: ApplicationTime,
    bounds: Option<(SVector<f64, NU>, SVector<f64, NU>)>,
) -> Result<NeedleController<S, NX, NU>, Error> {
    let mut builder = NeedleController::builder(model, cost)
        .order(order)
        .horizon(horizon)
        .dt(DT)
        .lambda(lambda)
        .application_time(application_time)
        .window(Window::Forward)
        .line_search(LineSearch::Magnitude {
            halvings: 40,
            armijo: 1e-4,
        })
        .tolerance(GRADIENT_TOLERANCE);
    if let Some((lo, hi)) = bounds {
        builder = builder.bounds(lo, hi);
    }
    builder.build()
}

/// Fig. 4–5: the differential drive in millimetres from the origin to s_d = (10 mm, 0, 0),
/// Q = diag(10, 10, 10), P₁ = 0, R = 10⁻⁴·I, T = 2.5 s, λ₀ = 0.01 s, τ fixed at 0.
pub fn diff_drive_near_equilibrium_cost() -> QuadraticCost<3, 2> {
    QuadraticCost::new(
        SMatrix::<f64, 3, 3>::identity() * 10.0,
        SMatrix::<f64, 2, 2>::identity() * 1e-4,
        SMatrix::<f64, 3, 3>::zeros(),
        Vector3::new(10.0, 0.0, 0.0),
    )
    .expect("valid weights")
}

/// Fig. 4–5 for one order (at most `iterations` iterations).
pub fn diff_drive_near_equilibrium(
    order: Order,
    iterations: usize,
) -> Result<FixedHorizonRun<2>, Error> {
    near_equilibrium_controller(
        DiffDrive::paper_millimetres(),
        diff_drive_near_equilibrium_cost(),
        order,
        2.5,
        0.01,
        ApplicationTime::Fixed(0.0),
        None,
    )?
    .optimize(&Vector3::zeros(), iterations)
}

/// Fig. 4–5 for iLQR on the same horizon, cost and RK4 step.
pub fn diff_drive_near_equilibrium_ilqr(iterations: usize) -> Result<IlqrSolution<3, 2>, Error> {
    let settings = IlqrSettings {
        max_iterations: iterations,
        gradient_tolerance: GRADIENT_TOLERANCE,
        relative_tolerance: 0.0,
        ..IlqrSettings::default()
    };
    Ilqr::new(
        DiffDrive::paper_millimetres(),
        diff_drive_near_equilibrium_cost(),
        Horizon::new(2.5, DT)?,
        None,
    )?
    .with_settings(settings)?
    .solve(&Vector3::zeros(), None)
}

/// Fig. 6: one Monte Carlo trial from (x₀ mm, 0, 0) to the origin, Q = 0,
/// P₁ = diag(10, 10, 10), R = 10⁻⁴·I, T = 2.5 s, λ₀ = 0.01 s.
pub fn diff_drive_monte_carlo_trial(
    order: Order,
    x0_mm: f64,
    iterations: usize,
) -> Result<FixedHorizonRun<2>, Error> {
    let cost = QuadraticCost::new(
        SMatrix::<f64, 3, 3>::zeros(),
        SMatrix::<f64, 2, 2>::identity() * 1e-4,
        SMatrix::<f64, 3, 3>::identity() * 10.0,
        Vector3::zeros(),
    )?;
    near_equilibrium_controller(
        DiffDrive::paper_millimetres(),
        cost,
        order,
        2.5,
        0.01,
        ApplicationTime::Fixed(0.0),
        None,
    )?
    .optimize(&Vector3::new(x0_mm, 0.0, 0.0), iterations)
}

/// The iterations a fixed-horizon run needed to reach [`GRADIENT_TOLERANCE`] (its
/// length if it never did; `None` if it never did within the run).
pub fn iterations_to_tolerance(gradient_norms: impl IntoIterator<Item = f64>) -> Option<usize> {
    gradient_norms
        .into_iter()
        .position(|g| g <= GRADIENT_TOLERANCE)
}

/// Fig. 7: the cart pendulum near upright, s₀ = (π/36, 0, 0, 0), T = 0.5 s, R = 10⁻⁴,
/// Q = 0, P₁ = diag(10⁴, 10⁴, 0, 0), λ₀ = 0.01 s, |u| ≤ 20, τ free.
pub fn cart_pendulum_near_equilibrium(
    order: Order,
    iterations: usize,
) -> Result<FixedHorizonRun<1>, Error> {
    let cost = QuadraticCost::new(
        SMatrix::<f64, 4, 4>::zeros(),
        SMatrix::<f64, 1, 1>::new(1e-4),
        SMatrix::<f64, 4, 4>::from_diagonal(&Vector4::new(1e4, 1e4, 0.0, 0.0)),
        Vector4::zeros(),
    )?
    .with_angles(&[0])?;
    near_equilibrium_controller(
        CartPendulum::default(),
        cost,
        order,
        0.5,
        0.01,
        ApplicationTime::MinimizeModel,
        Some((SVector::from([-20.0]), SVector::from([20.0]))),
    )?
    .optimize(&Vector4::new(PI / 36.0, 0.0, 0.0, 0.0), iterations)
}

/// The cost of Figs. 8 and 10: Q = diag(20, 0, 5, 0), R = r, P₁ = diag(0.1, 0, 5, 0),
/// θ's error wrapped.
pub fn cart_pendulum_swing_up_cost(r: f64) -> QuadraticCost<4, 1> {
    QuadraticCost::new(
        SMatrix::<f64, 4, 4>::from_diagonal(&Vector4::new(20.0, 0.0, 5.0, 0.0)),
        SMatrix::<f64, 1, 1>::new(r),
        SMatrix::<f64, 4, 4>::from_diagonal(&Vector4::new(0.1, 0.0, 5.0, 0.0)),
        Vector4::zeros(),
    )
    .and_then(|c| c.with_angles(&[0]))
    .expect("valid weights")
}

/// The duration of the inversion experiment (s).
pub const INVERSION_DURATION: f64 = 10.0;

/// The builder of [`cart_pendulum_controller`], for changing a setting before building.
pub fn cart_pendulum_builder(
    order: Order,
    horizon: f64,
    r: f64,
    lambda: f64,
) -> NeedleControllerBuilder<CartPendulum, 4, 1> {
    NeedleController::builder(CartPendulum::default(), cart_pendulum_swing_up_cost(r))
        .order(order)
        .horizon(horizon)
        .dt(DT)
        .sample_time(DT)
        .lambda(lambda)
        .bounds(SVector::from([-20.0]), SVector::from([20.0]))
        .line_search(FIGURE_LINE_SEARCH)
}

/// A receding-horizon needle controller for the cart pendulum with the paper's bounds.
pub fn cart_pendulum_controller(
    order: Order,
    horizon: f64,
    r: f64,
    lambda: f64,
) -> Result<NeedleController<CartPendulum, 4, 1>, Error> {
    cart_pendulum_builder(order, horizon, r, lambda).build()
}

/// Figs. 8 and 10: receding horizon from θ = π, T = 1.2 s, R = 0.3, tₛ = 0.01 s, for 10 s.
pub fn cart_pendulum_inversion(order: Order, lambda: f64) -> Result<ClosedLoop<4, 1>, Error> {
    cart_pendulum_controller(order, 1.2, 0.3, lambda)?
        .run(Vector4::new(PI, 0.0, 0.0, 0.0), INVERSION_DURATION)
}

/// The band |θ| (wrapped) must stay in, from the time of inversion to the end (rad).
pub const INVERTED_BAND: f64 = 0.1;

/// The time from which |θ| (wrapped) stays within [`INVERTED_BAND`] to the end of the
/// run, or `None` if it is outside at the end.
pub fn time_to_invert(run: &ClosedLoop<4, 1>) -> Option<f64> {
    time_to_invert_within(run, INVERTED_BAND)
}

/// The time from which `settled` holds for every sample to the end of `run`, or `None`
/// if it does not hold at the end.
pub fn settled_from<const NX: usize, const NU: usize>(
    run: &ClosedLoop<NX, NU>,
    settled: impl Fn(&SVector<f64, NX>) -> bool,
) -> Option<f64> {
    match run.states.iter().rposition(|x| !settled(x)) {
        None => Some(0.0),
        Some(i) if i + 1 < run.states.len() => Some(run.times[i + 1]),
        Some(_) => None,
    }
}

/// The yardstick of Fig. 8: iLQR solved offline over the whole 10 s with the same
/// cost and bounds, from θ = π, started from zero or from `warm_start` (one control
/// per 0.01 s step, e.g. a closed loop's controls). From zero it can end in a poor
/// local minimum; warm-started from a closed loop that swings up it refines that
/// swing-up to a local optimum.
pub fn cart_pendulum_ilqr_offline(
    warm_start: Option<&[SVector<f64, 1>]>,
) -> Result<IlqrSolution<4, 1>, Error> {
    let settings = IlqrSettings {
        max_iterations: 500,
        ..IlqrSettings::default()
    };
    Ilqr::new(
        CartPendulum::default(),
        cart_pendulum_swing_up_cost(0.3),
        Horizon::new(INVERSION_DURATION, DT)?,
        Some((SVector::from([-20.0]), SVector::from([20.0]))),
    )?
    .with_settings(settings)?
    .solve(&Vector4::new(PI, 0.0, 0.0, 0.0), warm_start)
}

/// The offline optimum of the 10 s swing-up, found from zero controls: what the closed
/// loops of Figs. 8 and 10 are measured against.
#[derive(Clone, Debug)]
pub struct SwingUpOptimum {
    /// The solution under the swing-up functional (wrapped θ error, RK4 quadrature).
    pub solution: IlqrSolution<4, 1>,
    /// How it was found.
    pub method: &'static str,
    /// iLQR iterations over both stages.
    pub iterations: usize,
    /// Wall-clock time of the solve (s).
    pub seconds: f64,
}

/// The swing-up optimum from zero controls, without a warm start from any closed loop:
/// iLQR on the same cost with the θ error *not* wrapped (θ_d = 0 reached by the swing
/// the solver picks), then iLQR on the wrapped functional warm-started from it.
///
/// Why: at the hanging start θ = π the wrapped error jumps from π to −π, so its
/// gradient there is a one-sided choice and cold iLQR on the wrapped cost ends in a poor
/// local minimum (J ≈ 301); warm-started from a needle closed loop it refines that
/// swing-up to J ≈ 104.6. The unwrapped error is smooth at π and leads iLQR to a
/// swing-up of J = 89.74, 14.3 % below 104.65; along it |θ| ≤ π, so the wrapped
/// functional has the same value and the second stage confirms it (one iteration). A
/// finer grid (dt = 0.005) gives 89.73.
pub fn cart_pendulum_swing_up_optimum() -> Result<SwingUpOptimum, Error> {
    let start = std::time::Instant::now();
    let wrapped = cart_pendulum_swing_up_cost(0.3);
    let unwrapped =
        QuadraticCost::new(*wrapped.q(), *wrapped.r(), *wrapped.p1(), Vector4::zeros())?;
    let settings = IlqrSettings {
        max_iterations: 500,
        ..IlqrSettings::default()
    };
    let bounds = Some((SVector::from([-20.0]), SVector::from([20.0])));
    let horizon = Horizon::new(INVERSION_DURATION, DT)?;
    let x0 = Vector4::new(PI, 0.0, 0.0, 0.0);
    let smooth = Ilqr::new(CartPendulum::default(), unwrapped, horizon, bounds)?
        .with_settings(settings)?
        .solve(&x0, None)?;
    let solution = Ilqr::new(CartPendulum::default(), wrapped, horizon, bounds)?
        .with_settings(settings)?
        .solve(&x0, Some(&smooth.controls))?;
    Ok(SwingUpOptimum {
        iterations: smooth.iterations.len() + solution.iterations.len(),
        solution,
        method: "iLQR from zero controls on the unwrapped θ error, then on the wrapped functional",
        seconds: start.elapsed().as_secs_f64(),
    })
}

/// The time from which |θ| (wrapped) stays within `band` to the end, or `None`.
pub fn time_to_invert_within(run: &ClosedLoop<4, 1>, band: f64) -> Option<f64> {
    settled_from(run, |x| wrap_angle(x[0]).abs() <= band)
}

/// Fig. 9: one initial angle (rad), T = 1.4 s, R = 0.1, λ₀ = 0.01 s, run for
/// `duration`; returns the time from which every state (θ wrapped) stays within 0.01
/// to the end, or `None`.
pub fn cart_pendulum_sweep_trial(theta0: f64, duration: f64) -> Result<Option<f64>, Error> {
    let run = cart_pendulum_controller(Order::Second, 1.4, 0.1, 0.01)?
        .run(Vector4::new(theta0, 0.0, 0.0, 0.0), duration)?;
    Ok(settled_from(&run, |x| {
        wrap_angle(x[0]).abs() < 0.01 && x[1].abs() < 0.01 && x[2].abs() < 0.01 && x[3].abs() < 0.01
    }))
}

/// The cost of Figs. 11–12: the differential drive (mm) to (800 mm, 1100 mm, 0),
/// Q = diag(10, 10, 1000), P₁ = 0, R = 0.5·I, heading error wrapped.
pub fn diff_drive_to_target_cost() -> QuadraticCost<3, 2> {
    QuadraticCost::new(
        SMatrix::<f64, 3, 3>::from_diagonal(&Vector3::new(10.0, 10.0, 1000.0)),
        SMatrix::<f64, 2, 2>::identity() * 0.5,
        SMatrix::<f64, 3, 3>::zeros(),
        Vector3::new(800.0, 1100.0, 0.0),
    )
    .and_then(|c| c.with_angles(&[2]))
    .expect("valid weights")
}

/// The duration of the to-target experiment (s): the paper's snapshots end at 12.5 s.
pub const TO_TARGET_DURATION: f64 = 12.5;

/// Figs. 11–12 for one order: receding horizon from the origin, T = 0.5 s,
/// λ₀ = 0.1 s, tₛ = 0.01 s, for [`TO_TARGET_DURATION`]; `wheel_limit` bounds |u_r| and
/// |u_l| (rad/s; the paper gives none).
pub fn diff_drive_to_target(
    order: Order,
    wheel_limit: Option<f64>,
) -> Result<ClosedLoop<3, 2>, Error> {
    let mut builder =
        NeedleController::builder(DiffDrive::paper_millimetres(), diff_drive_to_target_cost())
            .order(order)
            .horizon(0.5)
            .dt(DT)
            .sample_time(DT)
            .lambda(0.1)
            .line_search(FIGURE_LINE_SEARCH);
    if let Some(w) = wheel_limit {
        builder = builder.bounds(SVector::from([-w, -w]), SVector::from([w, w]));
    }
    builder.build()?.run(Vector3::zeros(), TO_TARGET_DURATION)
}

/// Figs. 11–12 for iLQR, solved offline over the whole duration.
pub fn diff_drive_to_target_ilqr(wheel_limit: Option<f64>) -> Result<IlqrSolution<3, 2>, Error> {
    let bounds = wheel_limit.map(|w| (SVector::from([-w, -w]), SVector::from([w, w])));
    let settings = IlqrSettings {
        max_iterations: 300,
        ..IlqrSettings::default()
    };
    Ilqr::new(
        DiffDrive::paper_millimetres(),
        diff_drive_to_target_cost(),
        Horizon::new(TO_TARGET_DURATION, DT)?,
        bounds,
    )?
    .with_settings(settings)?
    .solve(&Vector3::zeros(), None)
}

/// Distance from the target (mm) of a differential-drive state.
pub fn position_error_mm(x: &Vector3<f64>) -> f64 {
    ((x[0] - 800.0).powi(2) + (x[1] - 1100.0).powi(2)).sqrt()
}

/// The initial x coordinates (mm) of Fig. 6's Monte Carlo trials: `trials` draws from
/// U(−100, 100) mm with the ones within 10 mm of the target redrawn, from a ChaCha8
/// stream seeded with `seed` (the same on every platform and thread count).
pub fn monte_carlo_initial_positions(trials: usize, seed: u64) -> Vec<f64> {
    use rand::{RngExt, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    (0..trials)
        .map(|_| {
            loop {
                let x: f64 = rng.random_range(-100.0..100.0);
                if x.abs() >= 10.0 {
                    break x;
                }
            }
        })
        .collect()
}

/// Fig. 6's trial for iLQR: same cost, horizon and RK4 step as
/// [`diff_drive_monte_carlo_trial`].
pub fn diff_drive_monte_carlo_ilqr(
    x0_mm: f64,
    iterations: usize,
) -> Result<IlqrSolution<3, 2>, Error> {
    let cost = QuadraticCost::new(
        SMatrix::<f64, 3, 3>::zeros(),
        SMatrix::<f64, 2, 2>::identity() * 1e-4,
        SMatrix::<f64, 3, 3>::identity() * 10.0,
        Vector3::zeros(),
    )?;
    let settings = IlqrSettings {
        max_iterations: iterations,
        gradient_tolerance: GRADIENT_TOLERANCE,
        relative_tolerance: 0.0,
        ..IlqrSettings::default()
    };
    Ilqr::new(
        DiffDrive::paper_millimetres(),
        cost,
        Horizon::new(2.5, DT)?,
        None,
    )?
    .with_settings(settings)?
    .solve(&Vector3::new(x0_mm, 0.0, 0.0), None)
}

// Names earlier releases exported from here; they live in the modules of their studies.
#[doc(hidden)]
pub use crate::balance::double_pendulum_swing_up;
#[doc(hidden)]
pub use crate::quadrotor::quadrotor_controller;
#[doc(hidden)]
pub use crate::robustness::{NeedleTuning, noisy_measurement};
