//! The bundled models against physics, independently of any derivative: with no input
//! the double pendulums conserve energy, the cart pendulum without friction conserves
//! its pendulum energy in the cart frame when the cart does not accelerate.

use needle::models::{Acrobot, CartPendulum, Pendubot};
use needle::nalgebra::{SVector, Vector4};
use needle::prelude::*;

fn rk4<M: ControlAffine<4, 1>>(m: &M, x: Vector4<f64>, dt: f64) -> Vector4<f64> {
    let u = SVector::<f64, 1>::zeros();
    let k1 = m.dynamics(&x, &u);
    let k2 = m.dynamics(&(x + k1 * (dt / 2.0)), &u);
    let k3 = m.dynamics(&(x + k2 * (dt / 2.0)), &u);
    let k4 = m.dynamics(&(x + k3 * dt), &u);
    x + (k1 + (k2 + k3) * 2.0 + k4) * (dt / 6.0)
}

/// E = ½q̇ᵀM(q)q̇ + V(q), V = −m₁g·lc₁·cos θ₁ − m₂g·(l₁cos θ₁ + lc₂cos(θ₁ + θ₂)), for
/// the parameters of either double pendulum.
#[allow(clippy::too_many_arguments)]
fn double_pendulum_energy(
    (m1, m2, l1, lc1, lc2, i1, i2, g): (f64, f64, f64, f64, f64, f64, f64, f64),
    x: &Vector4<f64>,
) -> f64 {
    let (t1, t2, w1, w2) = (x[0], x[1], x[2], x[3]);
    let c2 = t2.cos();
    let m11 = i1 + i2 + m2 * l1 * l1 + 2.0 * m2 * l1 * lc2 * c2;
    let m12 = i2 + m2 * l1 * lc2 * c2;
    let kinetic = 0.5 * (m11 * w1 * w1 + 2.0 * m12 * w1 * w2 + i2 * w2 * w2);
    let potential = -m1 * g * lc1 * t1.cos() - m2 * g * (l1 * t1.cos() + lc2 * (t1 + t2).cos());
    kinetic + potential
}

#[test]
fn double_pendulums_conserve_energy_without_input() {
    let a = Acrobot::default();
    let p = Pendubot::default();
    let params = (a.m1, a.m2, a.l1, a.lc1, a.lc2, a.i1, a.i2, a.g);
    assert_eq!(params, (p.m1, p.m2, p.l1, p.lc1, p.lc2, p.i1, p.i2, p.g));
    for x0 in [
        Vector4::new(1.0, -0.5, 0.3, 2.0),
        Vector4::new(3.0, 1.5, -1.0, 0.5),
    ] {
        let e0 = double_pendulum_energy(params, &x0);
        let (mut xa, mut xp) = (x0, x0);
        for _ in 0..2000 {
            xa = rk4(&a, xa, 1e-3);
            xp = rk4(&p, xp, 1e-3);
        }
        // RK4 at dt = 1e-3 over 2 s drifts ~1e-10 relative; a wrong term in M⁻¹ or the
        // Coriolis vector changes E at O(1).
        for x in [xa, xp] {
            let drift = (double_pendulum_energy(params, &x) - e0).abs() / e0.abs().max(1.0);
            assert!(drift < 1e-8, "energy drift {drift:e} from {x0}");
        }
        // No input: acrobot and pendubot are the same passive double pendulum.
        assert!((xa - xp).norm() < 1e-12);
    }
}

#[test]
fn frictionless_cart_pendulum_conserves_pendulum_energy_at_zero_acceleration() {
    let model = CartPendulum {
        b: 0.0,
        ..CartPendulum::default()
    };
    let energy =
        |x: &Vector4<f64>| 0.5 * model.l * model.l * x[1] * x[1] + model.g * model.l * x[0].cos();
    let mut x = Vector4::new(0.4, 1.0, 0.0, 0.7);
    let e0 = energy(&x);
    for _ in 0..2000 {
        x = rk4(&model, x, 1e-3);
    }
    assert!((energy(&x) - e0).abs() < 1e-8 * e0.abs());
    assert!((x[2] - 1.4).abs() < 1e-9, "the cart coasts at v = 0.7");
}
