//! Bundled models for needle, all written with `#[derive(ControlAffine)]`.
#![deny(missing_docs)]

use needle_macros::ControlAffine;

/// Cart pendulum, eq. (12) of the paper.
#[derive(ControlAffine, Clone, Debug)]
#[state(theta, omega, x, v)]
#[input(a)]
#[drift(theta = omega, omega = g * sin(theta) / l - b * omega / (m * l * l), x = v)]
#[field(a: omega = cos(theta) / l, v = 1.0)]
pub struct CartPendulum {
    /// Pendulum mass m (kg).
    pub m: f64,
    /// Pendulum length l (m).
    pub l: f64,
    /// Friction coefficient b.
    pub b: f64,
    /// Gravity g (m/s²).
    pub g: f64,
}

/// Differential drive, eq. (11): no drift, two input fields.
#[derive(ControlAffine, Clone, Debug)]
#[state(x, y, theta)]
#[input(u_r, u_l)]
#[field(u_r: x = r * cos(theta), y = r * sin(theta), theta = r / w)]
#[field(u_l: x = r * cos(theta), y = r * sin(theta), theta = -r / w)]
pub struct DiffDrive {
    /// Wheel radius r.
    pub r: f64,
    /// Distance between the wheels w (the paper's L).
    pub w: f64,
}
