//! The configurations of section IV of the paper, one function per experiment, shared
//! by the example binaries (which add plots, CSV and JSON) and by the tests that check
//! the paper's claims. Choices the paper leaves open follow `METHOD.md` and are named
//! constants or arguments here.

use crate::core::baselines::{Ilqr, IlqrSettings, IlqrSolution};
use crate::core::cost::wrap_angle;
use crate::core::{
    ApplicationTime, ClosedLoop, Error, FixedHorizonRun, Horizon, LineSearch, NeedleController,
    NeedleControllerBuilder, Order, QuadraticCost, Window,
};
use crate::models::{CartPendulum, DiffDrive, KinematicCar};
use crate::nalgebra::{SMatrix, SVector, Vector3, Vector4};
use std::f64::consts::PI;

/// The stopping criterion of Figs. 4–6: ‖∇‖ ≤ 1e-5.
pub const GRADIENT_TOLERANCE: f64 = 1e-5;

/// The integration step and sample time of every experiment (s).
pub const DT: f64 = 0.01;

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
            .lambda(0.1);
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

/// Parallel parking with the kinematic car: from (0, 0.5 m, 0) to the origin, a pure
/// sideways offset, Q = P₁ = diag(1, 10, 0.1), R = 0.1·I, T = 1 s, λ₀ = 0.1 s,
/// |v| ≤ 1 m/s, |ω| ≤ 2 rad/s.
///
/// At rest hᵀρ = 0, so the first-order action is zero and the first-order controller
/// never moves. The second-order model couples the inputs through S_vω = ρᵀ(D h_v)h_ω
/// = ρ_y (the Lie bracket [h_v, h_ω] points sideways); with the y error weighted more
/// than x and θ that coupling makes the model indefinite, and its minimum over the
/// bounds box is a turning drive that moves the car sideways.
pub fn kinematic_car_parking(order: Order, duration: f64) -> Result<ClosedLoop<3, 2>, Error> {
    let cost = QuadraticCost::new(
        SMatrix::<f64, 3, 3>::from_diagonal(&Vector3::new(1.0, 10.0, 0.1)),
        SMatrix::<f64, 2, 2>::identity() * 0.1,
        SMatrix::<f64, 3, 3>::from_diagonal(&Vector3::new(1.0, 10.0, 0.1)),
        Vector3::zeros(),
    )?
    .with_angles(&[2])?;
    NeedleController::builder(KinematicCar, cost)
        .order(order)
        .horizon(1.0)
        .dt(DT)
        .sample_time(DT)
        .lambda(0.1)
        .bounds(SVector::from([-1.0, -2.0]), SVector::from([1.0, 2.0]))
        .build()?
        .run(Vector3::new(0.0, 0.5, 0.0), duration)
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

/// A swing-up task for the double pendulums (not in the paper): from θ = (0.1, 0)
/// (hanging) to upright θ = (π, 0), Q = P₁ = diag(20, 10, 1, 1) on wrapped angles,
/// R = 0.1, |τ| ≤ 15 N·m, T = 2 s, λ₀ = 0.01 s, line search from 0.3 s.
pub fn double_pendulum_swing_up<M>(
    model: M,
    order: Order,
    duration: f64,
) -> Result<ClosedLoop<4, 1>, Error>
where
    M: crate::core::ControlAffine<4, 1> + Clone,
{
    let weights = SMatrix::<f64, 4, 4>::from_diagonal(&Vector4::new(20.0, 10.0, 1.0, 1.0));
    let cost = QuadraticCost::new(
        weights,
        SMatrix::<f64, 1, 1>::new(0.1),
        weights,
        Vector4::new(PI, 0.0, 0.0, 0.0),
    )?
    .with_angles(&[0, 1])?;
    NeedleController::builder(model, cost)
        .order(order)
        .horizon(2.0)
        .dt(DT)
        .sample_time(DT)
        .lambda(0.01)
        .bounds(SVector::from([-15.0]), SVector::from([15.0]))
        .line_search(LineSearch::Duration {
            initial: 0.3,
            halvings: 12,
            armijo: 1e-3,
        })
        .build()?
        .run(Vector4::new(0.1, 0.0, 0.0, 0.0), duration)
}

/// Distance of a double pendulum from upright: max(|θ₁ − π|, |θ₂|), wrapped.
pub fn distance_from_upright(x: &Vector4<f64>) -> f64 {
    wrap_angle(x[0] - PI).abs().max(wrap_angle(x[1]).abs())
}

/// The methods compared in the robustness study.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Method {
    /// First-order needle variations.
    First,
    /// Second-order needle variations.
    Second,
    /// iLQR as MPC, [`ILQR_MPC_ITERATIONS`] iterations per sample.
    IlqrMpc,
}

/// iLQR iterations per sample in the robustness study.
pub const ILQR_MPC_ITERATIONS: usize = 2;

/// One cell of the robustness grid: the plant's pendulum mass and length as multiples
/// of the model's, the σ of Gaussian noise on the measured θ (rad), and the actuator
/// delay in samples.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RobustnessCase {
    /// Plant mass / model mass.
    pub mass_scale: f64,
    /// Plant length / model length.
    pub length_scale: f64,
    /// σ of the noise added to the measured θ (rad).
    pub noise: f64,
    /// Samples between computing a control and the plant receiving it.
    pub delay: usize,
}

/// The band |θ| must stay in, from the time of inversion to the end, for a swing-up to
/// count as a success in the robustness study (rad; wider than [`INVERTED_BAND`] so that
/// measurement noise alone does not fail a balanced pendulum).
pub const ROBUST_BAND: f64 = 0.3;

/// The time from which |θ| (wrapped) stays within `band` to the end, or `None`.
pub fn time_to_invert_within(run: &ClosedLoop<4, 1>, band: f64) -> Option<f64> {
    settled_from(run, |x| wrap_angle(x[0]).abs() <= band)
}

/// One robustness trial: the Fig. 8 swing-up (10 s from θ = π, model with the paper's
/// parameters) against a mismatched plant, with noise seeded by `seed`. Returns the
/// time to invert within [`ROBUST_BAND`], or `None` if the swing-up failed (including a
/// diverging plant).
pub fn cart_pendulum_robustness_trial(
    method: Method,
    case: RobustnessCase,
    seed: u64,
) -> Result<Option<f64>, Error> {
    cart_pendulum_robustness_trial_tuned(method, case, seed, NeedleTuning::default())
}

/// The settings of the needle controllers that the robustness study and the front vary:
/// the default is the paper's configuration, one action per sample at
/// λ₀ = 1e-3.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NeedleTuning {
    /// λ₀ (s).
    pub lambda: f64,
    /// Actions per sample ([`NeedleControllerBuilder::actions_per_sample`]).
    pub actions_per_sample: usize,
}

impl Default for NeedleTuning {
    fn default() -> Self {
        NeedleTuning {
            lambda: 1e-3,
            actions_per_sample: 1,
        }
    }
}

/// [`cart_pendulum_robustness_trial`] with the needle controllers tuned by `tuning`
/// (iLQR-MPC ignores it).
pub fn cart_pendulum_robustness_trial_tuned(
    method: Method,
    case: RobustnessCase,
    seed: u64,
    tuning: NeedleTuning,
) -> Result<Option<f64>, Error> {
    let nominal = CartPendulum::default();
    let plant = CartPendulum {
        m: nominal.m * case.mass_scale,
        l: nominal.l * case.length_scale,
        ..nominal.clone()
    };
    let measure = noisy_measurement(case.noise, 0, seed)?;
    let x0 = Vector4::new(PI, 0.0, 0.0, 0.0);
    let run = match method {
        Method::First | Method::Second => {
            let order = if method == Method::First {
                Order::First
            } else {
                Order::Second
            };
            let mut controller =
                NeedleController::builder(nominal, cart_pendulum_swing_up_cost(0.3))
                    .order(order)
                    .horizon(1.2)
                    .dt(DT)
                    .sample_time(DT)
                    .lambda(tuning.lambda)
                    .actions_per_sample(tuning.actions_per_sample)
                    .bounds(SVector::from([-20.0]), SVector::from([20.0]))
                    .on_failure(crate::core::FailurePolicy::KeepDefaultControl)
                    .build()?;
            controller.run_measured(&plant, x0, INVERSION_DURATION, measure, case.delay, &mut ())
        }
        Method::IlqrMpc => Ilqr::new(
            nominal,
            cart_pendulum_swing_up_cost(0.3),
            Horizon::new(1.2, DT)?,
            Some((SVector::from([-20.0]), SVector::from([20.0]))),
        )?
        .run_mpc_measured(
            &plant,
            x0,
            INVERSION_DURATION,
            DT,
            ILQR_MPC_ITERATIONS,
            measure,
            case.delay,
        ),
    };
    match run {
        Ok(run) => Ok(time_to_invert_within(&run, ROBUST_BAND)),
        Err(Error::Diverged { .. }) => Ok(None),
        Err(e) => Err(e),
    }
}

/// The measurement of the robustness study: the state with Gaussian noise of σ `noise`
/// added to coordinate `index`, one draw per measurement from a ChaCha8 stream seeded
/// by `seed`.
///
/// # Errors
/// [`Error::InvalidArgument`] for a σ that is negative or not finite.
pub fn noisy_measurement<const NX: usize>(
    noise: f64,
    index: usize,
    seed: u64,
) -> Result<impl FnMut(f64, &SVector<f64, NX>) -> SVector<f64, NX>, Error> {
    use rand::SeedableRng;
    use rand_distr::Distribution;
    let normal = rand_distr::Normal::new(0.0, noise).map_err(|e| Error::InvalidArgument {
        what: "noise",
        reason: e.to_string(),
    })?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    Ok(move |_: f64, x: &SVector<f64, NX>| {
        let mut m = *x;
        m[index] += normal.sample(&mut rng);
        m
    })
}

/// The energy-shaped swing-up cost (not in the paper): ℓ = w(1 − cos θ) + ½·c·x²
/// instead of the wrapped quadratic ½·20·θ² + ½·5·x² (with w = 20 the two agree to
/// second order at upright), m = 0.1(1 − cos θ) + ½·5·x², R = 0.3. No angle wrapping
/// is needed: 1 − cos θ is smooth and 2π-periodic.
#[derive(crate::Cost, Clone, Debug, PartialEq)]
#[state(theta, omega, x, v)]
#[input(a)]
#[running(w * (1.0 - cos(theta)) + 0.5 * c * x * x)]
#[terminal(0.1 * (1.0 - cos(theta)) + 2.5 * x * x)]
#[control_weight(a = 0.3)]
pub struct CartPendulumEnergy {
    /// Weight of 1 − cos θ.
    pub w: f64,
    /// Weight of the cart position.
    pub c: f64,
}

impl Default for CartPendulumEnergy {
    fn default() -> Self {
        CartPendulumEnergy { w: 20.0, c: 5.0 }
    }
}

/// The swing-up of Figs. 8 and 10 under [`CartPendulumEnergy`]: the same model,
/// horizon (1.2 s), λ₀, bounds and 10 s from θ = π. At rest at exactly θ = π the
/// pendulum sits on a critical point of 1 − cos θ (∇ℓ = 0, so ρ = 0 and both actions
/// vanish): see [`ENERGY_THETA0`] for the start the example uses.
pub fn cart_pendulum_energy_swing_up(order: Order, lambda: f64) -> Result<ClosedLoop<4, 1>, Error> {
    cart_pendulum_energy_swing_up_from(order, lambda, PI)
}

/// The initial angle of the energy swing-up example (rad): 0.05 rad from hanging, since
/// exactly at θ = π the energy cost gives no direction to move in.
pub const ENERGY_THETA0: f64 = PI - 0.05;

/// [`cart_pendulum_energy_swing_up`] from θ₀.
pub fn cart_pendulum_energy_swing_up_from(
    order: Order,
    lambda: f64,
    theta0: f64,
) -> Result<ClosedLoop<4, 1>, Error> {
    NeedleController::builder(CartPendulum::default(), CartPendulumEnergy::default())
        .order(order)
        .horizon(1.2)
        .dt(DT)
        .sample_time(DT)
        .lambda(lambda)
        .bounds(SVector::from([-20.0]), SVector::from([20.0]))
        .build()?
        .run(Vector4::new(theta0, 0.0, 0.0, 0.0), INVERSION_DURATION)
}

/// The differential drive (SI units) to a goal behind a round obstacle (not in the
/// paper): ℓ = ½‖p − g‖² + w·exp(−‖p − c‖²/(2s²)), a Gaussian bump over the obstacle
/// centred at c, m = ½·p‖p − g‖², R = 0.01·I.
#[derive(crate::Cost, Clone, Debug, PartialEq)]
#[state(x, y, theta)]
#[input(u_r, u_l)]
#[define(d2 = powi(x - cx, 2) + powi(y - cy, 2))]
#[running(0.5 * (powi(x - gx, 2) + powi(y - gy, 2)) + w * exp(-d2 / (2.0 * s * s)))]
#[terminal(0.5 * p * (powi(x - gx, 2) + powi(y - gy, 2)))]
#[control_weight(u_r = 0.01, u_l = 0.01)]
pub struct AroundObstacle {
    /// Terminal weight.
    pub p: f64,
    /// Goal x (m).
    pub gx: f64,
    /// Goal y (m).
    pub gy: f64,
    /// Obstacle centre x (m).
    pub cx: f64,
    /// Obstacle centre y (m).
    pub cy: f64,
    /// Width of the bump (m).
    pub s: f64,
    /// Height of the bump.
    pub w: f64,
}

/// The obstacle of [`diff_drive_obstacle`]: centre (m) and radius (m).
pub const OBSTACLE: (f64, f64, f64) = (1.0, 0.05, 0.25);

/// The wheel-speed limit of [`diff_drive_obstacle`] (rad/s).
pub const OBSTACLE_WHEEL_LIMIT: f64 = 20.0;

/// The duration of [`diff_drive_obstacle`] (s).
pub const OBSTACLE_DURATION: f64 = 12.0;

impl Default for AroundObstacle {
    /// The goal (2 m, 0.2 m) past the obstacle [`OBSTACLE`], bump width its radius,
    /// height 100, terminal weight 5.
    fn default() -> Self {
        AroundObstacle {
            p: 5.0,
            gx: 2.0,
            gy: 0.2,
            cx: OBSTACLE.0,
            cy: OBSTACLE.1,
            s: OBSTACLE.2,
            w: 100.0,
        }
    }
}

/// The differential drive (SI) from the origin, heading at the obstacle, to the goal
/// of [`AroundObstacle`]: receding horizon T = 1 s, λ₀ = 0.1 s, tₛ = 0.01 s,
/// |u| ≤ [`OBSTACLE_WHEEL_LIMIT`], for [`OBSTACLE_DURATION`].
pub fn diff_drive_obstacle(order: Order) -> Result<ClosedLoop<3, 2>, Error> {
    diff_drive_obstacle_with(order, AroundObstacle::default())
}

/// [`diff_drive_obstacle`] with another cost.
pub fn diff_drive_obstacle_with(
    order: Order,
    cost: AroundObstacle,
) -> Result<ClosedLoop<3, 2>, Error> {
    let w = OBSTACLE_WHEEL_LIMIT;
    NeedleController::builder(DiffDrive::default(), cost)
        .order(order)
        .horizon(1.0)
        .dt(DT)
        .sample_time(DT)
        .lambda(0.1)
        .bounds(SVector::from([-w, -w]), SVector::from([w, w]))
        .build()?
        .run(Vector3::zeros(), OBSTACLE_DURATION)
}

/// [`diff_drive_obstacle`] for iLQR, solved offline over the whole duration from zero
/// controls, with the same cost and bounds.
pub fn diff_drive_obstacle_ilqr() -> Result<IlqrSolution<3, 2>, Error> {
    let w = OBSTACLE_WHEEL_LIMIT;
    let settings = IlqrSettings {
        max_iterations: 300,
        ..IlqrSettings::default()
    };
    Ilqr::new(
        DiffDrive::default(),
        AroundObstacle::default(),
        Horizon::new(OBSTACLE_DURATION, DT)?,
        Some((SVector::from([-w, -w]), SVector::from([w, w]))),
    )?
    .with_settings(settings)?
    .solve(&Vector3::zeros(), None)
}

/// The smallest distance (m) from the obstacle's edge along a path (negative: inside).
pub fn obstacle_clearance(states: &[Vector3<f64>]) -> f64 {
    let (cx, cy, radius) = OBSTACLE;
    states
        .iter()
        .map(|x| ((x[0] - cx).powi(2) + (x[1] - cy).powi(2)).sqrt() - radius)
        .fold(f64::INFINITY, f64::min)
}

/// The quadrotor's input bounds: thrust in [0, 2·m·g], each torque within ±0.1 N·m.
pub fn quadrotor_bounds(model: &crate::models::Quadrotor) -> (SVector<f64, 4>, SVector<f64, 4>) {
    let t = 0.1;
    (
        SVector::from([0.0, -t, -t, -t]),
        SVector::from([2.0 * model.hover_thrust(), t, t, t]),
    )
}

/// The quadrotor's tracking cost (not in the paper): Q = P₁ = diag(10·I₃ position,
/// 1, 1, 2 roll-pitch-yaw (wrapped), 1·I₃ velocity, 0.1·I₃ body rates), R = diag(0.5,
/// 1, 1, 1), the effort measured from hover thrust (the cost's control
/// reference), the state reference `reference` (constant or time-varying).
pub fn quadrotor_cost(
    model: &crate::models::Quadrotor,
    reference: Option<fn(f64) -> SVector<f64, 12>>,
) -> QuadraticCost<12, 4> {
    let q = SMatrix::<f64, 12, 12>::from_diagonal(&SVector::from([
        10.0, 10.0, 10.0, 1.0, 1.0, 2.0, 1.0, 1.0, 1.0, 0.1, 0.1, 0.1,
    ]));
    let r = SMatrix::<f64, 4, 4>::from_diagonal(&SVector::from([0.5, 1.0, 1.0, 1.0]));
    let cost = QuadraticCost::new(q, r, q, SVector::zeros())
        .and_then(|c| c.with_angles(&[3, 4, 5]))
        .and_then(|c| {
            c.with_control_reference(SVector::from([model.hover_thrust(), 0.0, 0.0, 0.0]))
        })
        .expect("valid weights");
    match reference {
        Some(f) => cost.with_reference(f),
        None => cost,
    }
}

/// The quadrotor controller of the `quadrotor` example: T = 1 s, dt = tₛ = 0.01 s,
/// λ₀ = 1e-3, [`quadrotor_bounds`], and the line search
/// [`LineSearch::SensitivityGuidedDuration`] (0.1 s, 12 halvings, c = 1e-3, trust 4):
/// for first order it tries 2.6 durations per step in the 8 s hover instead of 5.9,
/// with the same closed loop; second order is as under the default.
pub fn quadrotor_controller(
    order: Order,
    cost: QuadraticCost<12, 4>,
) -> Result<NeedleController<crate::models::Quadrotor, 12, 4>, Error> {
    let model = crate::models::Quadrotor::default();
    let (lo, hi) = quadrotor_bounds(&model);
    quadrotor_builder(model, (lo, hi), order, cost).build()
}

/// The settings of [`quadrotor_controller`] for any 12-state, 4-input `model` (a
/// quadrotor read from text at run time, say) with its input `bounds`.
pub fn quadrotor_builder<M: crate::core::ControlAffine<12, 4>>(
    model: M,
    bounds: (SVector<f64, 4>, SVector<f64, 4>),
    order: Order,
    cost: QuadraticCost<12, 4>,
) -> NeedleControllerBuilder<M, 12, 4> {
    NeedleController::builder(model, cost)
        .order(order)
        .horizon(1.0)
        .dt(DT)
        .sample_time(DT)
        .lambda(1e-3)
        .bounds(bounds.0, bounds.1)
        .line_search(LineSearch::SensitivityGuidedDuration {
            initial: 0.1,
            halvings: 12,
            armijo: 1e-3,
            trust: 4.0,
        })
}

/// The horizontal circle of the `quadrotor -- track` scenario: radius 1 m at height 0,
/// 1 rad/s, with its velocity, level and yaw 0.
pub fn quadrotor_circle(t: f64) -> SVector<f64, 12> {
    let mut x = SVector::<f64, 12>::zeros();
    x[0] = t.cos();
    x[1] = t.sin();
    x[6] = -t.sin();
    x[7] = t.cos();
    x
}
