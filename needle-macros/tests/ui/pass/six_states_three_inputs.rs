//! A new 6-state, 3-input model using every expression feature of the DSL, compiled
//! with every warning denied.
#![deny(warnings)]

use nalgebra::SVector;
use needle_core::prelude::*;
use needle_macros::*;

/// A made-up six-state system.
#[derive(ControlAffine, Clone, Debug)]
#[state(p, q, r, s, t, w)]
#[input(u1, u2, u3)]
#[define(k = a * 2.0, phase = atan2(q, p) + PI / 4.0, bump = exp(-powi(r, 2)))]
#[define(mix = k * phase - bump)]
#[drift(
    p = -(a * p) + sin(q) * cos(r) - tan(s / 10.0),
    q = asin(tanh(t)) + acos(tanh(w) / 2.0) - atan(p),
    r = sinh(s / 5.0) - cosh(t / 5.0) + ln(2.0 + sqrt(abs(w))),
    s = powf(abs(p) + 1.0, b) + powf(2.0, q / 4.0) + mix,
    t = 1 + 2.5 * (p - q) / (1.0 + r * r),
)]
#[field(u1: p = 1.0, q = k)]
#[field(u2: r = cos(p) * b, w = powi(q, 2))]
#[field(u3: s = 1.0 / (2.0 + sin(t)), t = -bump)]
pub struct SixStates {
    /// A rate.
    pub a: f64,
    /// An exponent.
    pub b: f64,
    /// A field that is no parameter: unused fields may have any type.
    pub label: &'static str,
}

pub fn main() {
    let model = SixStates {
        a: 0.5,
        b: 1.5,
        label: "six states",
    };
    assert!(!model.label.is_empty());
    let x = SVector::<f64, 6>::from([0.1, 0.2, 0.3, 0.4, 0.5, 0.6]);
    let bracket = model.lie_bracket_fields(0, 1, &x);
    assert!(bracket.iter().all(|v| v.is_finite()));
    let _ = model.lie_bracket_drift(2, &x);
}
