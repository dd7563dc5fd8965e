//! Chains of n coupled pendulums, NX = 2n states, written with the DSL (the text of
//! each attribute list was generated for n = 1, 2, 4, 8, 16): θ̈ᵢ = −(g/l)·sin θᵢ
//! + k·(θᵢ₋₁ − 2θᵢ + θᵢ₊₁) − b·θ̇ᵢ (free ends), a torque input on the first.
#![allow(dead_code)]

use needle::prelude::*;

/// A chain of 1 coupled pendulum(s): NX = 2.
#[derive(ControlAffine, Clone, Debug)]
#[state(th0, w0)]
#[input(tau)]
#[drift(
    th0 = w0,
    w0 = -g_over_l * sin(th0) - b * w0,
)]
#[field(tau: w0 = 1.0)]
pub struct Chain2 {
    pub g_over_l: f64,
    pub k: f64,
    pub b: f64,
}

impl Default for Chain2 {
    fn default() -> Self {
        Chain2 {
            g_over_l: 9.81,
            k: 2.0,
            b: 0.1,
        }
    }
}

/// A chain of 2 coupled pendulum(s): NX = 4.
#[derive(ControlAffine, Clone, Debug)]
#[state(th0, th1, w0, w1)]
#[input(tau)]
#[drift(
    th0 = w0,
    th1 = w1,
    w0 = -g_over_l * sin(th0) + k * (th1 - th0) - b * w0,
    w1 = -g_over_l * sin(th1) + k * (th0 - th1) - b * w1,
)]
#[field(tau: w0 = 1.0)]
pub struct Chain4 {
    pub g_over_l: f64,
    pub k: f64,
    pub b: f64,
}

impl Default for Chain4 {
    fn default() -> Self {
        Chain4 {
            g_over_l: 9.81,
            k: 2.0,
            b: 0.1,
        }
    }
}

/// A chain of 4 coupled pendulum(s): NX = 8.
#[derive(ControlAffine, Clone, Debug)]
#[state(th0, th1, th2, th3, w0, w1, w2, w3)]
#[input(tau)]
#[drift(
    th0 = w0,
    th1 = w1,
    th2 = w2,
    th3 = w3,
    w0 = -g_over_l * sin(th0) + k * (th1 - th0) - b * w0,
    w1 = -g_over_l * sin(th1) + k * (th0 - th1) + k * (th2 - th1) - b * w1,
    w2 = -g_over_l * sin(th2) + k * (th1 - th2) + k * (th3 - th2) - b * w2,
    w3 = -g_over_l * sin(th3) + k * (th2 - th3) - b * w3,
)]
#[field(tau: w0 = 1.0)]
pub struct Chain8 {
    pub g_over_l: f64,
    pub k: f64,
    pub b: f64,
}

impl Default for Chain8 {
    fn default() -> Self {
        Chain8 {
            g_over_l: 9.81,
            k: 2.0,
            b: 0.1,
        }
    }
}

/// A chain of 8 coupled pendulum(s): NX = 16.
#[derive(ControlAffine, Clone, Debug)]
#[state(th0, th1, th2, th3, th4, th5, th6, th7, w0, w1, w2, w3, w4, w5, w6, w7)]
#[input(tau)]
#[drift(
    th0 = w0,
    th1 = w1,
    th2 = w2,
    th3 = w3,
    th4 = w4,
    th5 = w5,
    th6 = w6,
    th7 = w7,
    w0 = -g_over_l * sin(th0) + k * (th1 - th0) - b * w0,
    w1 = -g_over_l * sin(th1) + k * (th0 - th1) + k * (th2 - th1) - b * w1,
    w2 = -g_over_l * sin(th2) + k * (th1 - th2) + k * (th3 - th2) - b * w2,
    w3 = -g_over_l * sin(th3) + k * (th2 - th3) + k * (th4 - th3) - b * w3,
    w4 = -g_over_l * sin(th4) + k * (th3 - th4) + k * (th5 - th4) - b * w4,
    w5 = -g_over_l * sin(th5) + k * (th4 - th5) + k * (th6 - th5) - b * w5,
    w6 = -g_over_l * sin(th6) + k * (th5 - th6) + k * (th7 - th6) - b * w6,
    w7 = -g_over_l * sin(th7) + k * (th6 - th7) - b * w7,
)]
#[field(tau: w0 = 1.0)]
pub struct Chain16 {
    pub g_over_l: f64,
    pub k: f64,
    pub b: f64,
}

impl Default for Chain16 {
    fn default() -> Self {
        Chain16 {
            g_over_l: 9.81,
            k: 2.0,
            b: 0.1,
        }
    }
}

/// A chain of 16 coupled pendulum(s): NX = 32.
#[derive(ControlAffine, Clone, Debug)]
#[state(
    th0, th1, th2, th3, th4, th5, th6, th7, th8, th9, th10, th11, th12, th13, th14, th15, w0, w1,
    w2, w3, w4, w5, w6, w7, w8, w9, w10, w11, w12, w13, w14, w15
)]
#[input(tau)]
#[drift(
    th0 = w0,
    th1 = w1,
    th2 = w2,
    th3 = w3,
    th4 = w4,
    th5 = w5,
    th6 = w6,
    th7 = w7,
    th8 = w8,
    th9 = w9,
    th10 = w10,
    th11 = w11,
    th12 = w12,
    th13 = w13,
    th14 = w14,
    th15 = w15,
    w0 = -g_over_l * sin(th0) + k * (th1 - th0) - b * w0,
    w1 = -g_over_l * sin(th1) + k * (th0 - th1) + k * (th2 - th1) - b * w1,
    w2 = -g_over_l * sin(th2) + k * (th1 - th2) + k * (th3 - th2) - b * w2,
    w3 = -g_over_l * sin(th3) + k * (th2 - th3) + k * (th4 - th3) - b * w3,
    w4 = -g_over_l * sin(th4) + k * (th3 - th4) + k * (th5 - th4) - b * w4,
    w5 = -g_over_l * sin(th5) + k * (th4 - th5) + k * (th6 - th5) - b * w5,
    w6 = -g_over_l * sin(th6) + k * (th5 - th6) + k * (th7 - th6) - b * w6,
    w7 = -g_over_l * sin(th7) + k * (th6 - th7) + k * (th8 - th7) - b * w7,
    w8 = -g_over_l * sin(th8) + k * (th7 - th8) + k * (th9 - th8) - b * w8,
    w9 = -g_over_l * sin(th9) + k * (th8 - th9) + k * (th10 - th9) - b * w9,
    w10 = -g_over_l * sin(th10) + k * (th9 - th10) + k * (th11 - th10) - b * w10,
    w11 = -g_over_l * sin(th11) + k * (th10 - th11) + k * (th12 - th11) - b * w11,
    w12 = -g_over_l * sin(th12) + k * (th11 - th12) + k * (th13 - th12) - b * w12,
    w13 = -g_over_l * sin(th13) + k * (th12 - th13) + k * (th14 - th13) - b * w13,
    w14 = -g_over_l * sin(th14) + k * (th13 - th14) + k * (th15 - th14) - b * w14,
    w15 = -g_over_l * sin(th15) + k * (th14 - th15) - b * w15,
)]
#[field(tau: w0 = 1.0)]
pub struct Chain32 {
    pub g_over_l: f64,
    pub k: f64,
    pub b: f64,
}

impl Default for Chain32 {
    fn default() -> Self {
        Chain32 {
            g_over_l: 9.81,
            k: 2.0,
            b: 0.1,
        }
    }
}
