//! A planar rigid body pushed by NU thrusters (NU = 1, 2, 4, 8), written with the DSL
//! (the text generated for each NU): states x, y, θ, vₓ, v_y, ω; thruster k pushes
//! along the body angle θ + aₖ with a lever arm rₖ, so every field depends on θ. One
//! model, only the number of inputs grows: the benchmark of the box minimization's
//! growth in NU.
#![allow(dead_code)]

use needle::prelude::*;

/// The body with 1 thruster(s).
#[derive(ControlAffine, Clone, Debug, Default)]
#[state(x, y, theta, vx, vy, om)]
#[input(u0)]
#[drift(x = vx, y = vy, theta = om, vx = -c * vx, vy = -c * vy, om = -c * om)]
#[field(u0: vx = cos(theta + 0.300000), vy = sin(theta + 0.300000), om = 0.200000)]
pub struct Thrusters1 {
    pub c: f64,
}

/// The body with 2 thruster(s).
#[derive(ControlAffine, Clone, Debug, Default)]
#[state(x, y, theta, vx, vy, om)]
#[input(u0, u1)]
#[drift(x = vx, y = vy, theta = om, vx = -c * vx, vy = -c * vy, om = -c * om)]
#[field(u0: vx = cos(theta + 0.300000), vy = sin(theta + 0.300000), om = 0.200000)]
#[field(u1: vx = cos(theta + 3.441593), vy = sin(theta + 3.441593), om = -0.220000)]
pub struct Thrusters2 {
    pub c: f64,
}

/// The body with 4 thruster(s).
#[derive(ControlAffine, Clone, Debug, Default)]
#[state(x, y, theta, vx, vy, om)]
#[input(u0, u1, u2, u3)]
#[drift(x = vx, y = vy, theta = om, vx = -c * vx, vy = -c * vy, om = -c * om)]
#[field(u0: vx = cos(theta + 0.300000), vy = sin(theta + 0.300000), om = 0.200000)]
#[field(u1: vx = cos(theta + 1.870796), vy = sin(theta + 1.870796), om = -0.220000)]
#[field(u2: vx = cos(theta + 3.441593), vy = sin(theta + 3.441593), om = 0.240000)]
#[field(u3: vx = cos(theta + 5.012389), vy = sin(theta + 5.012389), om = -0.260000)]
pub struct Thrusters4 {
    pub c: f64,
}

/// The body with 8 thruster(s).
#[derive(ControlAffine, Clone, Debug, Default)]
#[state(x, y, theta, vx, vy, om)]
#[input(u0, u1, u2, u3, u4, u5, u6, u7)]
#[drift(x = vx, y = vy, theta = om, vx = -c * vx, vy = -c * vy, om = -c * om)]
#[field(u0: vx = cos(theta + 0.300000), vy = sin(theta + 0.300000), om = 0.200000)]
#[field(u1: vx = cos(theta + 1.085398), vy = sin(theta + 1.085398), om = -0.220000)]
#[field(u2: vx = cos(theta + 1.870796), vy = sin(theta + 1.870796), om = 0.240000)]
#[field(u3: vx = cos(theta + 2.656194), vy = sin(theta + 2.656194), om = -0.260000)]
#[field(u4: vx = cos(theta + 3.441593), vy = sin(theta + 3.441593), om = 0.280000)]
#[field(u5: vx = cos(theta + 4.226991), vy = sin(theta + 4.226991), om = -0.300000)]
#[field(u6: vx = cos(theta + 5.012389), vy = sin(theta + 5.012389), om = 0.320000)]
#[field(u7: vx = cos(theta + 5.797787), vy = sin(theta + 5.797787), om = -0.340000)]
pub struct Thrusters8 {
    pub c: f64,
}
