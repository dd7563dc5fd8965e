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
    let h = 1e-5;
    let mut worst = 0.0_f64;
    for k in 0..120 {
        let (mut plus, mut minus) = (u.clone(), u.clone());
        plus[k] += h;
        minus[k] -= h;
        let fd = (shooting.objective(0.0, &x0, &plus).unwrap()
            - shooting.objective(0.0, &x0, &minus).unwrap())
            / (2.0 * h);
        worst = worst.max((gradient[k] - fd).abs() / (1.0 + fd.abs()));
    }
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
