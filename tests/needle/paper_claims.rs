//! The paper's section IV claims, as measured by needle (see docs/reproduction.md).
//! Each assertion states its margin; where the paper's number does not reproduce with
//! its parameters the test asserts what is true and says so.

use needle::nalgebra::SVector;
use needle::paper;
use needle::parking;
use needle::prelude::*;
use rayon::prelude::*;

fn iterations(norms: impl IntoIterator<Item = f64>) -> Option<usize> {
    paper::iterations_to_tolerance(norms)
}

/// Figs. 4–5.
#[test]
fn diff_drive_near_equilibrium_second_order_converges_in_few_iterations() {
    let second = paper::diff_drive_near_equilibrium(Order::Second, 40).unwrap();
    let first = paper::diff_drive_near_equilibrium(Order::First, 40).unwrap();
    let ilqr = paper::diff_drive_near_equilibrium_ilqr(40).unwrap();
    let n2 = iterations(second.iterations.iter().map(|r| r.gradient_norm))
        .expect("second order converges");
    let n1 = iterations(first.iterations.iter().map(|r| r.gradient_norm));
    let n3 = iterations(ilqr.iterations.iter().map(|r| r.gradient_norm)).expect("iLQR converges");
    println!("iterations to ‖∇‖ ≤ 1e-5: second {n2}, first {n1:?}, iLQR {n3}");
    // The paper: at most 6 (measured 3).
    assert!(n2 <= 6, "{n2}");
    // Fewer than first order, which does not get there within 40 (its line search
    // stalls near 6e-2 after 12 iterations).
    assert!(n1.is_none_or(|n1| n2 < n1));
    // Not reproduced: the paper has iLQR slower; our Gauss–Newton iLQR on this almost
    // linear problem converges in 2 (docs/reproduction.md). Asserted as observed.
    assert!(n3 <= n2, "iLQR {n3} vs second order {n2}");
    // Rate: the error of the action at τ = 0 shrinks by ≥ 100× per iteration (measured
    // 2e-3, a constant ratio: fast linear, not ratios falling to zero).
    let u_star = second.iterations.last().unwrap().action;
    let errors: Vec<f64> = second
        .iterations
        .iter()
        .map(|r| (r.action - u_star).norm())
        .collect();
    for w in errors.windows(2).filter(|w| w[1] > 1e-9 * u_star.norm()) {
        assert!(w[1] / w[0] < 0.01, "{errors:?}");
    }
}

/// Fig. 6.
#[test]
fn diff_drive_monte_carlo_all_trials_converge_within_five_iterations() {
    let starts = paper::monte_carlo_initial_positions(100, 2018);
    let worst = starts
        .par_iter()
        .map(|&x0| {
            let run = paper::diff_drive_monte_carlo_trial(Order::Second, x0, 20).unwrap();
            iterations(run.iterations.iter().map(|r| r.gradient_norm))
        })
        .collect::<Vec<_>>();
    assert!(worst.iter().all(|n| n.is_some_and(|n| n <= 5)), "{worst:?}");
}

/// Figs. 8 and 10.
#[test]
fn cart_pendulum_both_orders_invert_within_ten_seconds() {
    let first = paper::cart_pendulum_inversion(Order::First, 1e-3).unwrap();
    let second = paper::cart_pendulum_inversion(Order::Second, 1e-3).unwrap();
    let t1 = paper::time_to_invert(&first).expect("first order inverts");
    let t2 = paper::time_to_invert(&second).expect("second order inverts");
    println!(
        "time to invert: first {t1} s, second {t2} s, ratio {}",
        t2 / t1
    );
    assert!(t1 < 10.0 && t2 < 10.0);
    // The paper: about half. Measured 0.92 at λ₀ = 1e-3 (0.90 at the best λ₀ = 1e-2):
    // second order is faster and cheaper, but not twice as fast.
    assert!(t2 <= t1 && t2 / t1 > 0.6, "ratio {}", t2 / t1);
    assert!(second.total_cost < first.total_cost);
}

/// Fig. 9 (361 closed loops of 12 s: run in release).
#[test]
fn cart_pendulum_every_initial_angle_converges_within_twelve_seconds() {
    let times: Vec<Option<f64>> = (0..=360)
        .into_par_iter()
        .map(|deg| paper::cart_pendulum_sweep_trial(f64::from(deg).to_radians(), 12.0).unwrap())
        .collect();
    let failed: Vec<usize> = times
        .iter()
        .enumerate()
        .filter(|(_, t)| t.is_none())
        .map(|(d, _)| d)
        .collect();
    assert!(
        failed.is_empty(),
        "angles that did not converge: {failed:?}"
    );
    let slowest = times.iter().flatten().cloned().fold(0.0, f64::max);
    println!("slowest convergence {slowest} s");
}

/// Figs. 11–12, without a wheel-speed limit (the paper gives none).
#[test]
fn diff_drive_first_order_does_not_turn_and_second_order_reaches_the_target() {
    let first = paper::diff_drive_to_target(Order::First, None).unwrap();
    let second = paper::diff_drive_to_target(Order::Second, None).unwrap();
    let (x1, x2) = (first.states.last().unwrap(), second.states.last().unwrap());
    // First order drives along x and never turns: y stays below 1 mm of 1100.
    assert!(
        first.states.iter().all(|x| x[1].abs() < 1.0),
        "first order y {}",
        x1[1]
    );
    // Second order ends within 50 mm of the target (measured 13 mm).
    assert!(
        paper::position_error_mm(x2) < 50.0,
        "{}",
        paper::position_error_mm(x2)
    );
}

/// The kinematic car: first order has no descent direction from a sideways offset.
#[test]
fn kinematic_car_second_order_parks_where_first_order_stalls() {
    let first = parking::kinematic_car_parking(Order::First, 10.0).unwrap();
    let second = parking::kinematic_car_parking(Order::Second, 10.0).unwrap();
    let start = SVector::<f64, 3>::new(0.0, 0.5, 0.0);
    assert!(
        first.states.iter().all(|x| (x - start).norm() < 1e-9),
        "first order moved"
    );
    let end = second.states.last().unwrap();
    assert!(end.norm() < 0.05, "second order ends at {end}");
}
