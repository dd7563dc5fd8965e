//! The peers of the front: MPPI and the single-shooting objective PANOC runs on,
//! checked against hand-derived truth (a Riccati recursion, a hand-summed objective,
//! central differences).

use needle::core::RecedingHorizon;
use needle::core::baselines::{Mppi, MppiSettings, SingleShooting};
use needle::models::CartPendulum;
use needle::nalgebra::{SMatrix, SVector, Vector4};
use needle::prelude::*;

/// ẋ = u: RK4 is exact, x_{k+1} = x_k + dt·u_k.
#[derive(Clone)]
struct Integrator;

impl ControlAffine<1, 1> for Integrator {
    const STATE_NAMES: [&'static str; 1] = ["x"];
    const INPUT_NAMES: [&'static str; 1] = ["u"];
    fn drift<S: Scalar>(&self, _x: &SVector<S, 1>) -> SVector<S, 1> {
        SVector::from([S::from(0.0)])
    }
    fn fields<S: Scalar>(&self, _x: &SVector<S, 1>) -> SMatrix<S, 1, 1> {
        SMatrix::from_element(S::from(1.0))
    }
}

const Q: f64 = 1.0;
const R: f64 = 0.1;
const P: f64 = 2.0;
const DT: f64 = 0.05;
const STEPS: usize = 20;

fn integrator_cost() -> QuadraticCost<1, 1> {
    QuadraticCost::new(
        SMatrix::from_element(Q),
        SMatrix::from_element(R),
        SMatrix::from_element(P),
        SVector::zeros(),
    )
    .unwrap()
}

/// Σ dt(½q x_k² + ½r u_k²) + ½p x_N², summed by hand.
fn integrator_objective_by_hand(x0: f64, u: &[f64]) -> f64 {
    let mut x = x0;
    let mut j = 0.0;
    for &uk in u {
        j += DT * (0.5 * Q * x * x + 0.5 * R * uk * uk);
        x += DT * uk;
    }
    j + 0.5 * P * x * x
}

/// The discrete LQ optimum of the integrator by the Riccati recursion, derived by
/// hand: V_N = p; K_k = V_{k+1}·dt / (r·dt + V_{k+1}·dt²); V_k = q·dt + V_{k+1} −
/// K_k·V_{k+1}·dt; u_k = −K_k x_k.
fn integrator_optimum(x0: f64) -> Vec<f64> {
    let mut v = P;
    let mut gains = [0.0; STEPS];
    for k in (0..STEPS).rev() {
        let gain = v * DT / (R * DT + v * DT * DT);
        gains[k] = gain;
        v = Q * DT + v - gain * v * DT;
    }
    let mut x = x0;
    gains
        .iter()
        .map(|g| {
            let u = -g * x;
            x += DT * u;
            u
        })
        .collect()
}

/// The worst relative error of `gradient` against central differences of step `h` of
/// the objective at every `stride`-th control from `x0` at t = 0.
fn worst_against_central_differences<M, const NX: usize, const NU: usize>(
    shooting: &mut SingleShooting<M, NX, NU>,
    x0: &SVector<f64, NX>,
    u: &[f64],
    gradient: &[f64],
    h: f64,
    stride: usize,
) -> f64
where
    M: ControlAffine<NX, NU>,
{
    let mut worst = 0.0_f64;
    for k in (0..u.len()).step_by(stride) {
        let (mut plus, mut minus) = (u.to_vec(), u.to_vec());
        plus[k] += h;
        minus[k] -= h;
        let fd = (shooting.objective(0.0, x0, &plus).unwrap()
            - shooting.objective(0.0, x0, &minus).unwrap())
            / (2.0 * h);
        worst = worst.max((gradient[k] - fd).abs() / (1.0 + fd.abs()));
    }
    worst
}

#[test]
fn the_single_shooting_objective_is_the_hand_summed_one_and_its_gradient_the_central_difference() {
    let horizon = Horizon::new(STEPS as f64 * DT, DT).unwrap();
    let mut shooting = SingleShooting::new(Integrator, integrator_cost(), horizon).unwrap();
    let u: Vec<f64> = (0..STEPS).map(|k| (k as f64 * 0.7).sin()).collect();
    let x0 = SVector::from([0.8]);
    let j = shooting.objective(0.0, &x0, &u).unwrap();
    let by_hand = integrator_objective_by_hand(0.8, &u);
    assert!((j - by_hand).abs() <= 1e-13 * by_hand, "{j} vs {by_hand}");
    // At the Riccati optimum the gradient vanishes.
    let optimum = integrator_optimum(0.8);
    let mut gradient = vec![0.0; STEPS];
    shooting
        .objective_and_gradient(0.0, &x0, &optimum, &mut gradient)
        .unwrap();
    let worst = gradient.iter().fold(0.0_f64, |m, g| m.max(g.abs()));
    assert!(worst < 1e-12, "gradient at the LQ optimum: {worst:e}");

    // The cart pendulum: every partial derivative against a central difference.
    let model = CartPendulum::default();
    let cost = needle::paper::cart_pendulum_swing_up_cost(0.3);
    let horizon = Horizon::new(1.2, 0.01).unwrap();
    let mut shooting = SingleShooting::new(model, cost, horizon).unwrap();
    let u: Vec<f64> = (0..120).map(|k| 8.0 * (k as f64 * 0.13).sin()).collect();
    let x0 = Vector4::new(2.5, 0.3, -0.2, 0.1);
    let mut gradient = vec![0.0; 120];
    shooting
        .objective_and_gradient(0.0, &x0, &u, &mut gradient)
        .unwrap();
    let worst = worst_against_central_differences(&mut shooting, &x0, &u, &gradient, 1e-5, 1);
    assert!(worst < 1e-7, "adjoint vs central difference: {worst:e}");
    // Wrong lengths and non-finite inputs are typed errors.
    assert!(matches!(
        shooting.objective(0.0, &x0, &u[..10]),
        Err(Error::InvalidArgument { .. })
    ));
    let mut bad = u.clone();
    bad[3] = f64::NAN;
    assert!(matches!(
        shooting.objective(0.0, &x0, &bad),
        Err(Error::NonFinite { .. })
    ));
}

/// The discrete adjoint with ∂F/∂x, ∂F/∂u formed by num-dual through the whole RK4
/// step (`Derivatives::rk4_step_jacobians`): an independent route to the gradient.
fn gradient_by_dual_jacobians<M: ControlAffine<NX, NU>, const NX: usize, const NU: usize>(
    model: &M,
    cost: &QuadraticCost<NX, NU>,
    horizon: Horizon,
    x0: SVector<f64, NX>,
    u: &[f64],
) -> Vec<f64> {
    use needle::core::Cost;
    use needle::core::derivatives::{Derivatives, rk4_step};
    let (dt, n) = (horizon.dt(), horizon.steps());
    let control = |k: usize| SVector::<f64, NU>::from_column_slice(&u[k * NU..(k + 1) * NU]);
    let mut states = vec![x0];
    for k in 0..n {
        states.push(rk4_step(model, &states[k], &control(k), dt));
    }
    let mut lambda = cost.terminal_cost_gradient(n as f64 * dt, &states[n]);
    let mut gradient = vec![0.0; n * NU];
    for k in (0..n).rev() {
        let (_, a, b) = model.rk4_step_jacobians(&states[k], &control(k), dt);
        let g = cost.control_weight() * (control(k) - cost.control_reference(k as f64 * dt)) * dt
            + b.tr_mul(&lambda);
        gradient[k * NU..(k + 1) * NU].copy_from_slice(g.as_slice());
        lambda = cost.state_cost_gradient(k as f64 * dt, &states[k]) * dt + a.tr_mul(&lambda);
    }
    gradient
}

#[test]
fn the_single_shooting_gradient_of_the_quadrotor_matches_num_dual_and_central_differences() {
    let model = needle::models::Quadrotor::default();
    let cost = needle::quadrotor::quadrotor_cost(&model, None);
    let horizon = Horizon::new(0.5, 0.01).unwrap();
    let mut shooting = SingleShooting::new(model.clone(), cost.clone(), horizon).unwrap();
    let n = horizon.steps();
    // Thrust around hover, torques that tumble it a little, from a tilted, moving start.
    let u: Vec<f64> = (0..n * 4)
        .map(|i| match i % 4 {
            0 => model.hover_thrust() * (1.0 + 0.3 * (i as f64 * 0.05).sin()),
            c => 0.02 * (i as f64 * 0.11 + c as f64).cos(),
        })
        .collect();
    let x0 = SVector::<f64, 12>::from_fn(|i, _| 0.1 * (i as f64 + 1.0).sin());
    let mut gradient = vec![0.0; n * 4];
    let j = shooting
        .objective_and_gradient(0.0, &x0, &u, &mut gradient)
        .unwrap();
    let by_dual = gradient_by_dual_jacobians(&model, &cost, horizon, x0, &u);
    let worst_dual = gradient
        .iter()
        .zip(&by_dual)
        .map(|(a, b)| (a - b).abs() / (1.0 + b.abs()))
        .fold(0.0_f64, f64::max);
    assert!(
        worst_dual < 1e-12,
        "reverse-mode stages vs num-dual Jacobians: {worst_dual:e}"
    );
    let worst_fd = worst_against_central_differences(&mut shooting, &x0, &u, &gradient, 1e-6, 7);
    eprintln!(
        "quadrotor single-shooting gradient: {worst_dual:.1e} from num-dual, {worst_fd:.1e} from central differences"
    );
    assert!(
        worst_fd < 1e-6,
        "adjoint vs central difference: {worst_fd:e}"
    );
    // The gradient right after the objective at the same point reuses its rollout and
    // gives the same numbers; at another start it does not reuse it.
    assert_eq!(shooting.objective(0.0, &x0, &u).unwrap(), j);
    let mut again = vec![0.0; n * 4];
    assert_eq!(
        shooting
            .objective_and_gradient(0.0, &x0, &u, &mut again)
            .unwrap(),
        j
    );
    assert_eq!(again, gradient);
    shooting.objective(0.0, &(x0 * 0.5), &u).unwrap();
    shooting
        .objective_and_gradient(0.0, &x0, &u, &mut again)
        .unwrap();
    assert_eq!(again, gradient);
    shooting.objective(0.0, &x0, &u).unwrap();
    shooting
        .objective_and_gradient(0.1, &x0, &u, &mut again)
        .unwrap();
    let fresh = SingleShooting::new(model, cost, horizon)
        .unwrap()
        .objective_and_gradient(0.1, &x0, &u, &mut gradient)
        .unwrap();
    assert_eq!(again, gradient);
    assert!(fresh.is_finite());
}

fn integrator_mppi(seed: u64) -> Mppi<Integrator, 1, 1> {
    let settings = MppiSettings {
        samples: 256,
        exploration: SVector::from([0.3]),
        temperature: 1e-3,
        seed,
        sample_time: DT,
    };
    let horizon = Horizon::new(STEPS as f64 * DT, DT).unwrap();
    let bounds = Some((SVector::from([-3.0]), SVector::from([3.0])));
    Mppi::new(Integrator, integrator_cost(), horizon, bounds, settings).unwrap()
}

#[test]
fn mppi_iterated_at_one_state_approaches_the_riccati_optimum_from_above() {
    let optimum = integrator_optimum(1.0);
    let j_star = integrator_objective_by_hand(1.0, &optimum);
    let mut mppi = integrator_mppi(7);
    let x0 = SVector::from([1.0]);
    let j_start = integrator_objective_by_hand(1.0, &[0.0; STEPS]);
    for _ in 0..300 {
        mppi.plan(0.0, &x0).unwrap();
    }
    let u: Vec<f64> = mppi.planned_controls().iter().map(|u| u[0]).collect();
    let j = integrator_objective_by_hand(1.0, &u);
    // Never below the optimum, and most of the way there from zero controls.
    assert!(j >= j_star - 1e-12, "{j} below the optimum {j_star}");
    assert!(
        (j - j_star) < 0.02 * (j_start - j_star),
        "J = {j}, optimum {j_star}, start {j_start}"
    );
    assert!(
        (u[0] - optimum[0]).abs() < 0.1 * optimum[0].abs(),
        "u₀ = {}, optimum {}",
        u[0],
        optimum[0]
    );
}

#[test]
fn mppi_is_reproducible_for_a_seed_stays_in_the_box_and_rejects_bad_settings() {
    let x0 = SVector::from([2.0]);
    let run = |seed| {
        let mut mppi = integrator_mppi(seed);
        for _ in 0..20 {
            mppi.plan(0.0, &x0).unwrap();
        }
        mppi.planned_controls().to_vec()
    };
    assert_eq!(run(3), run(3));
    assert_ne!(run(3), run(4));
    assert!(run(3).iter().all(|u| u[0].abs() <= 3.0));
    let horizon = Horizon::new(1.0, 0.05).unwrap();
    for settings in [
        MppiSettings {
            samples: 0,
            ..MppiSettings::default()
        },
        MppiSettings {
            temperature: 0.0,
            ..MppiSettings::default()
        },
        MppiSettings {
            exploration: SVector::from([f64::NAN]),
            ..MppiSettings::default()
        },
        MppiSettings {
            sample_time: 0.07,
            ..MppiSettings::default()
        },
    ] {
        assert!(matches!(
            Mppi::new(Integrator, integrator_cost(), horizon, None, settings),
            Err(Error::InvalidArgument { .. })
        ));
    }
    let mut mppi = integrator_mppi(0);
    assert!(matches!(
        mppi.plan(0.0, &SVector::from([f64::NAN])),
        Err(Error::NonFinite { .. })
    ));
}

/// Bad input to the receding-horizon pieces is a typed error: an iLQR-MPC sample time
/// that is not a whole multiple of dt within the horizon, MPPI bounds with min > max,
/// a closed loop of a duration that is not a whole number of samples or from a
/// non-finite state, a single-shooting gradient of the wrong length.
#[test]
fn bad_input_to_the_receding_horizon_pieces_is_a_typed_error() {
    use needle::core::baselines::Ilqr;
    use needle::core::run_receding_horizon;
    let horizon = Horizon::new(1.0, 0.05).unwrap();
    let mut ilqr = Ilqr::new(Integrator, integrator_cost(), horizon, None).unwrap();
    for sample_time in [0.07, 0.0, -0.05, f64::NAN, 2.0] {
        assert!(
            matches!(
                ilqr.receding(sample_time),
                Err(Error::InvalidArgument { .. })
            ),
            "{sample_time}"
        );
    }
    let bounds = Some((SVector::from([1.0]), SVector::from([-1.0])));
    assert!(matches!(
        Mppi::new(
            Integrator,
            integrator_cost(),
            horizon,
            bounds,
            MppiSettings {
                sample_time: 0.05,
                ..MppiSettings::default()
            }
        ),
        Err(Error::InvalidBounds { index: 0, .. })
    ));
    let mut mpc = ilqr.receding(0.05).unwrap();
    for duration in [0.07, 0.0, -1.0, f64::INFINITY] {
        let run = run_receding_horizon(
            &mut mpc,
            &Integrator,
            SVector::from([1.0]),
            duration,
            |_, x| *x,
            0,
            |_, _| {},
        );
        assert!(
            matches!(run, Err(Error::InvalidArgument { .. })),
            "{duration}"
        );
    }
    let run = run_receding_horizon(
        &mut mpc,
        &Integrator,
        SVector::from([f64::NAN]),
        1.0,
        |_, x| *x,
        0,
        |_, _| {},
    );
    assert!(matches!(run, Err(Error::NonFinite { .. })));
    // A measurement that turns non-finite is the controller's typed error, not a panic.
    let run = run_receding_horizon(
        &mut mpc,
        &Integrator,
        SVector::from([1.0]),
        1.0,
        |t, x| {
            if t > 0.3 {
                SVector::from([f64::NAN])
            } else {
                *x
            }
        },
        0,
        |_, _| {},
    );
    assert!(matches!(run, Err(Error::NonFinite { .. })), "{run:?}");
    let mut shooting = SingleShooting::new(Integrator, integrator_cost(), horizon).unwrap();
    let mut short = vec![0.0; 3];
    assert!(matches!(
        shooting.objective_and_gradient(0.0, &SVector::from([1.0]), &[0.0; 20], &mut short),
        Err(Error::InvalidArgument { .. })
    ));
}
