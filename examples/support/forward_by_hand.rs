//! One forward RK4 simulation of a horizon of the cart pendulum and of the
//! differential drive, written out by hand in f64 with the bundled models' default
//! parameters: the unit of compute in which the front and the benchmarks measure a
//! control step. (Shared by the examples and `benches/control_step.rs`.)
#![allow(dead_code)]

use nalgebra::{SVector, Vector3, Vector4};

/// RK4 of ẋ = f(x, u) from `x0` under the controls `u`, one per step of `dt`.
#[inline(always)]
fn rk4_by_hand<const N: usize, U: Copy>(
    f: impl Fn(&SVector<f64, N>, U) -> SVector<f64, N>,
    x0: SVector<f64, N>,
    u: &[U],
    dt: f64,
) -> SVector<f64, N> {
    let mut x = x0;
    for &a in u {
        let k1 = f(&x, a);
        let k2 = f(&(x + k1 * (dt / 2.0)), a);
        let k3 = f(&(x + k2 * (dt / 2.0)), a);
        let k4 = f(&(x + k3 * dt), a);
        x += (k1 + (k2 + k3) * 2.0 + k4) * (dt / 6.0);
    }
    x
}

/// One forward RK4 simulation of the cart pendulum (m = 0.2, l = 1, b = 0.01,
/// g = 9.81) from `x0` under the controls `u`, one per step of `dt`, by hand.
#[inline(always)]
pub fn cart_forward_by_hand(x0: Vector4<f64>, u: &[f64], dt: f64) -> Vector4<f64> {
    let (m, l, b, g) = (0.2, 1.0, 0.01, 9.81);
    let f = |x: &Vector4<f64>, a: f64| {
        let (s, c) = x[0].sin_cos();
        Vector4::new(
            x[1],
            g * s / l - b * x[1] / (m * l * l) + c / l * a,
            x[3],
            a,
        )
    };
    rk4_by_hand(f, x0, u, dt)
}

/// [`cart_forward_by_hand`] compiled for AVX2, as the needle step and the iLQR
/// iterations are on a processor that has it: the unit measured on the same
/// instruction set as what it is the unit of.
///
/// # Safety
/// The processor must support AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
pub unsafe fn cart_forward_by_hand_avx2(x0: Vector4<f64>, u: &[f64], dt: f64) -> Vector4<f64> {
    cart_forward_by_hand(x0, u, dt)
}

/// One forward RK4 simulation of the differential drive in millimetres (r = 36,
/// w = 258) from `x0` under the wheel speeds `u` (u_r, u_l per step of `dt`), by hand.
#[inline(always)]
pub fn diff_drive_forward_by_hand(x0: Vector3<f64>, u: &[[f64; 2]], dt: f64) -> Vector3<f64> {
    let (r, w) = (36.0, 258.0);
    let f = |x: &Vector3<f64>, [ur, ul]: [f64; 2]| {
        let (s, c) = x[2].sin_cos();
        let v = r * (ur + ul);
        Vector3::new(v * c, v * s, r / w * (ur - ul))
    };
    rk4_by_hand(f, x0, u, dt)
}

/// [`diff_drive_forward_by_hand`] compiled for AVX2.
///
/// # Safety
/// The processor must support AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
pub unsafe fn diff_drive_forward_by_hand_avx2(
    x0: Vector3<f64>,
    u: &[[f64; 2]],
    dt: f64,
) -> Vector3<f64> {
    diff_drive_forward_by_hand(x0, u, dt)
}
