//! The derive macro on models that exercise every feature of the DSL.

use needle::nalgebra::{SVector, Vector4};
use needle::prelude::*;
use std::f64::consts::PI;

/// The compile-pass model of the trybuild suite (six states, three inputs, every
/// expression feature), compiled here too so its values can be checked.
#[path = "../../needle-macros/tests/ui/pass/six_states_three_inputs.rs"]
mod six_states;

use six_states::SixStates as EveryFeature;

/// States named like the generated code's own parameters and locals: the expansion
/// must be hygienic.
#[derive(ControlAffine, Clone, Debug, Default)]
#[state(x, u, t, d)]
#[input(needle_state)]
#[drift(x = u, u = t * d, t = -x, d = self_)]
#[field(needle_state: x = 1.0, d = 2.0)]
pub struct Hygiene {
    pub self_: f64,
}

#[test]
fn the_compile_pass_program_runs() {
    six_states::main();
}

#[test]
fn every_feature_evaluates_the_expressions_as_written() {
    let model = EveryFeature {
        a: 0.7,
        b: 1.5,
        label: "unused parameters may have any type",
    };
    assert!(!model.label.is_empty());
    let (p, q, r, s, t, w) = (0.3, -0.4, 0.5, 0.2, 0.1, -0.6);
    let x = SVector::<f64, 6>::from([p, q, r, s, t, w]);
    let (a, b) = (0.7, 1.5);
    let k = a * 2.0;
    let phase = f64::atan2(q, p) + PI / 4.0;
    let bump = (-(r * r)).exp();
    let mix = k * phase - bump;
    let g = model.drift(&x);
    let expected = [
        -(a * p) + q.sin() * r.cos() - (s / 10.0).tan(),
        t.tanh().asin() + (w.tanh() / 2.0).acos() - p.atan(),
        (s / 5.0).sinh() - (t / 5.0).cosh() + (2.0 + w.abs().sqrt()).ln(),
        (p.abs() + 1.0).powf(b) + 2f64.powf(q / 4.0) + mix,
        1.0 + 2.5 * (p - q) / (1.0 + r * r),
        0.0,
    ];
    for (k, e) in expected.iter().enumerate() {
        assert!((g[k] - e).abs() < 1e-14, "drift[{k}] = {} ≠ {e}", g[k]);
    }
    let h = model.fields(&x);
    assert_eq!(h[(0, 0)], 1.0);
    assert_eq!(h[(1, 0)], k);
    assert!((h[(2, 1)] - p.cos() * b).abs() < 1e-15);
    assert!((h[(5, 1)] - q * q).abs() < 1e-15);
    assert!((h[(3, 2)] - 1.0 / (2.0 + t.sin())).abs() < 1e-15);
    assert!((h[(4, 2)] + bump).abs() < 1e-15);
    assert_eq!(h.column(0).iter().filter(|v| **v != 0.0).count(), 2);
    assert_eq!(EveryFeature::STATE_NAMES, ["p", "q", "r", "s", "t", "w"]);
    assert_eq!(EveryFeature::INPUT_NAMES, ["u1", "u2", "u3"]);
    // Derivatives of a state-dependent exponent go through exp(q/4 · ln 2).
    let dg = model.drift_jacobian(&x);
    let expected_dq = 2f64.powf(q / 4.0) * 2f64.ln() / 4.0 + k * p / (p * p + q * q);
    assert!((dg[(3, 1)] - expected_dq).abs() < 1e-12);
}

#[test]
fn hygienic_expansion() {
    let model = Hygiene { self_: 3.0 };
    let x = Vector4::new(1.0, 2.0, 3.0, 4.0);
    let f = model.dynamics(&x, &SVector::from([0.5]));
    assert_eq!(f, Vector4::new(2.0 + 0.5, 12.0, -1.0, 3.0 + 1.0));
    assert_eq!(Hygiene::state_index("d"), Some(3));
    assert_eq!(Hygiene::input_index("needle_state"), Some(0));
}
