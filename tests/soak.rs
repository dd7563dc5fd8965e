//! Long runs: the cart pendulum swung up and held upright against a plant with ±10 %
//! parameter error and Gaussian measurement noise, with no non-finite value, no growth
//! of memory (peak resident size) and the pendulum never falling after the swing-up.
//!
//! CI runs `soak_short` (3·10³ steps). The full soak, 10⁵ control steps (1000 s):
//! `cargo test --release --test soak -- --ignored`.

use needle::core::cost::wrap_angle;
use needle::core::derivatives::rk4_step;
use needle::models::CartPendulum;
use needle::nalgebra::{SVector, Vector4};
use needle::paper;
use needle::prelude::*;
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};

/// Peak resident set size of this process (kB), from /proc.
fn peak_rss_kb() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

struct Soak {
    peak_after_warm_up: Option<u64>,
    peak_at_end: Option<u64>,
    worst_theta_after_swing_up: f64,
}

fn soak(steps: usize, warm_up: usize) -> Soak {
    let nominal = CartPendulum::default();
    let plant = CartPendulum {
        m: nominal.m * 1.1,
        l: nominal.l * 0.9,
        b: nominal.b * 1.1,
        g: nominal.g,
    };
    let mut controller = paper::cart_pendulum_controller(Order::Second, 1.2, 0.3, 1e-3).unwrap();
    let noise = Normal::new(0.0, 0.01).unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let cells = controller.sample_cells();
    let dt = controller.horizon().dt();
    let swing_up = 1000; // 10 s
    let mut x = Vector4::new(std::f64::consts::PI, 0.0, 0.0, 0.0);
    let mut worst: f64 = 0.0;
    let mut peak_after_warm_up = None;
    for i in 0..steps {
        let t = i as f64 * 0.01;
        let measured = x.map(|v| v + noise.sample(&mut rng));
        controller.step(t, &measured).expect("a control step");
        for u in &controller.controls()[..cells] {
            assert!(
                u.iter().all(|v| v.is_finite()),
                "non-finite control at t = {t}"
            );
            x = rk4_step(&plant, &x, &SVector::<f64, 1>::from([u[0]]), dt);
        }
        assert!(
            x.iter().all(|v| v.is_finite()),
            "non-finite plant state at t = {t}"
        );
        controller.advance();
        if i >= swing_up {
            worst = worst.max(wrap_angle(x[0]).abs());
        }
        if i + 1 == warm_up {
            peak_after_warm_up = peak_rss_kb();
        }
    }
    Soak {
        peak_after_warm_up,
        peak_at_end: peak_rss_kb(),
        worst_theta_after_swing_up: worst,
    }
}

fn check(result: &Soak) {
    println!(
        "peak RSS after warm-up {:?} kB, at the end {:?} kB; worst |θ| after the swing-up {:.4} rad",
        result.peak_after_warm_up, result.peak_at_end, result.worst_theta_after_swing_up
    );
    assert!(result.worst_theta_after_swing_up < 0.3, "the pendulum fell");
    if let (Some(a), Some(b)) = (result.peak_after_warm_up, result.peak_at_end) {
        assert!(
            (b as f64 - a as f64).abs() <= 0.01 * a as f64,
            "memory grew from {a} to {b} kB"
        );
    }
}

#[test]
fn soak_short() {
    check(&soak(3_000, 1_000));
}

#[test]
#[ignore = "1000 s of control, about 12 s in release: cargo test --release --test soak -- --ignored"]
fn soak_100k_steps() {
    check(&soak(100_000, 1_000));
}
