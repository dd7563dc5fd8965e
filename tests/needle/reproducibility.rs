//! Same inputs and seeds give bit-identical outputs, across runs and across thread
//! counts (the parallel sweeps included).

use needle::paper;
use needle::prelude::*;
use rayon::prelude::*;

fn sweep_on(threads: usize) -> Vec<Option<u64>> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| {
        (0..360)
            .step_by(30)
            .collect::<Vec<_>>()
            .par_iter()
            .map(|deg: &usize| {
                paper::cart_pendulum_sweep_trial((*deg as f64).to_radians(), 6.0)
                    .unwrap()
                    .map(f64::to_bits)
            })
            .collect()
    })
}

fn monte_carlo_on(threads: usize) -> Vec<Vec<u64>> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    let starts = paper::monte_carlo_initial_positions(20, 2018);
    pool.install(|| {
        starts
            .par_iter()
            .map(|&x0| {
                paper::diff_drive_monte_carlo_trial(Order::Second, x0, 5)
                    .unwrap()
                    .iterations
                    .iter()
                    .map(|r| r.gradient_norm.to_bits())
                    .collect()
            })
            .collect()
    })
}

#[test]
fn parallel_sweeps_are_bit_identical_across_thread_counts() {
    let one = sweep_on(1);
    assert_eq!(one, sweep_on(2));
    assert_eq!(one, sweep_on(2), "and across runs");
    assert!(one.iter().all(Option::is_some));
    assert_eq!(monte_carlo_on(1), monte_carlo_on(2));
}

#[test]
fn seeds_fix_the_monte_carlo_starts() {
    assert_eq!(
        paper::monte_carlo_initial_positions(100, 2018),
        paper::monte_carlo_initial_positions(100, 2018)
    );
    assert_ne!(
        paper::monte_carlo_initial_positions(100, 2018),
        paper::monte_carlo_initial_positions(100, 2019)
    );
    assert!(
        paper::monte_carlo_initial_positions(100, 2018)
            .iter()
            .all(|x| x.abs() >= 10.0 && x.abs() < 100.0)
    );
}

#[test]
fn closed_loops_are_bit_identical_across_runs() {
    let a = paper::cart_pendulum_inversion(Order::Second, 1e-3).unwrap();
    let b = paper::cart_pendulum_inversion(Order::Second, 1e-3).unwrap();
    assert_eq!(a, b);
}
