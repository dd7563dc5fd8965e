//! `#[derive(Cost)]`: the generated ℓ, m and R against the same expressions written by
//! hand, and their num-dual derivatives against hand-derived ones.

use needle::nalgebra::{SMatrix, SVector};
use needle::prelude::*;

/// The example: a planar body around a Gaussian bump, swung up by 1 − cos θ.
#[derive(Cost)]
#[state(px, py, th, vx, vy, om)]
#[input(thrust, torque)]
#[define(d2 = powi(px - cx, 2) + powi(py - cy, 2))]
#[running(0.5 * (px * px + py * py) + w * exp(-d2 / (2.0 * s * s)) + k * (1.0 - cos(th)))]
#[terminal(2.0 * (px * px + py * py) + 0.5 * (vx * vx + vy * vy))]
#[control_weight(thrust = 0.2, torque = 0.1)]
pub struct AroundObstacle {
    pub cx: f64,
    pub cy: f64,
    pub s: f64,
    pub w: f64,
    pub k: f64,
}

fn obstacle() -> AroundObstacle {
    AroundObstacle {
        cx: 0.4,
        cy: -0.3,
        s: 0.25,
        w: 3.0,
        k: 2.0,
    }
}

#[test]
fn a_derived_cost_evaluates_its_expressions() {
    let c = obstacle();
    let x = SVector::<f64, 6>::from([0.7, 0.2, 2.5, -0.4, 0.9, 0.3]);
    let d2 = (0.7f64 - 0.4).powi(2) + (0.2f64 + 0.3).powi(2);
    let by_hand =
        0.5 * (0.49 + 0.04) + 3.0 * (-d2 / (2.0 * 0.0625)).exp() + 2.0 * (1.0 - 2.5f64.cos());
    assert!((c.state_cost_at(0.0, &x) - by_hand).abs() < 1e-14);
    let m = 2.0 * (0.49 + 0.04) + 0.5 * (0.16 + 0.81);
    assert!((c.terminal_cost_at(0.0, &x) - m).abs() < 1e-14);
    assert_eq!(
        c.control_weight(),
        SMatrix::<f64, 2, 2>::from_diagonal(&SVector::from([0.2, 0.1]))
    );
    assert!(c.is_time_invariant());
    assert_eq!(
        AroundObstacle::STATE_NAMES,
        Some(["px", "py", "th", "vx", "vy", "om"])
    );
    assert_eq!(AroundObstacle::INPUT_NAMES, Some(["thrust", "torque"]));
}

#[test]
fn a_derived_cost_has_the_hand_derived_gradient_and_hessian() {
    let c = obstacle();
    let x = SVector::<f64, 6>::from([0.7, 0.2, 2.5, -0.4, 0.9, 0.3]);
    let (g, h) = c.state_cost_gradient_hessian(0.0, &x);
    // ℓ = ½(px² + py²) + w·e^{−d²/(2s²)} + k(1 − cos θ), d² = (px − cx)² + (py − cy)².
    let (dx, dy): (f64, f64) = (0.7 - 0.4, 0.2 + 0.3);
    let s2: f64 = 0.0625;
    let bump = 3.0 * (-(dx * dx + dy * dy) / (2.0 * s2)).exp();
    let mut g_hand = SVector::<f64, 6>::zeros();
    g_hand[0] = 0.7 - bump * dx / s2;
    g_hand[1] = 0.2 - bump * dy / s2;
    g_hand[2] = 2.0 * 2.5f64.sin();
    let mut h_hand = SMatrix::<f64, 6, 6>::zeros();
    h_hand[(0, 0)] = 1.0 + bump * (dx * dx / (s2 * s2) - 1.0 / s2);
    h_hand[(1, 1)] = 1.0 + bump * (dy * dy / (s2 * s2) - 1.0 / s2);
    h_hand[(0, 1)] = bump * dx * dy / (s2 * s2);
    h_hand[(1, 0)] = h_hand[(0, 1)];
    h_hand[(2, 2)] = 2.0 * 2.5f64.cos();
    assert!((g - g_hand).abs().max() < 1e-13, "{g} vs {g_hand}");
    assert!((h - h_hand).abs().max() < 1e-12, "{h} vs {h_hand}");
    assert!((c.state_cost_gradient(0.0, &x) - g_hand).abs().max() < 1e-13);
    // m = 2(px² + py²) + ½(vx² + vy²).
    let (gm, hm) = c.terminal_cost_gradient_hessian(0.0, &x);
    let gm_hand = SVector::<f64, 6>::from([2.8, 0.8, 0.0, -0.4, 0.9, 0.0]);
    let hm_hand =
        SMatrix::<f64, 6, 6>::from_diagonal(&SVector::from([4.0, 4.0, 0.0, 1.0, 1.0, 0.0]));
    assert!((gm - gm_hand).abs().max() < 1e-14);
    assert_eq!(hm, hm_hand);
}

/// `wrap(e)`: the value wraps, the derivative is that of e.
#[derive(Cost)]
#[state(theta, omega)]
#[input(u)]
#[running(5.0 * powi(wrap(theta - PI), 2) + 0.1 * omega * omega)]
#[control_weight(u = 1)]
pub struct WrappedUpright;

#[test]
fn wrap_in_a_cost_wraps_the_value_and_keeps_the_derivative() {
    use std::f64::consts::PI;
    let c = WrappedUpright;
    // θ = −π + 0.1 is 0.1 from upright at π the short way round.
    let x = SVector::from([-PI + 0.1, 0.0]);
    assert!((c.state_cost_at(0.0, &x) - 5.0 * 0.01).abs() < 1e-12);
    let (g, h) = c.state_cost_gradient_hessian(0.0, &x);
    assert!((g[0] - 10.0 * 0.1).abs() < 1e-12, "{g}");
    assert_eq!((h[(0, 0)], h[(1, 1)]), (10.0, 0.2));
    // No terminal attribute: m = 0.
    assert_eq!(c.terminal_cost_at(0.0, &x), 0.0);
}

/// Every construct whose second derivatives the derive's structural analysis must see:
/// products of different states, a quotient, a nonlinear call of two states, powers,
/// a define, wrap, abs and a constant factor.
#[derive(Cost)]
#[state(a, b, c, d)]
#[input(u)]
#[define(r2 = a * a + powi(b - k, 2))]
#[running(a * b + c / (1.0 + d * d) + atan2(b, c) + powf(abs(d) + 1.0, 1.5) + k * sqrt(r2 + 1.0) + wrap(c) * 3.0)]
#[terminal(exp(a - d) + powi(c, 3) + 2.0 * b)]
#[control_weight(u = 1)]
pub struct Everything {
    pub k: f64,
}

/// Each coupling through one construct only, so that a pair the analysis misses shows.
#[derive(Cost)]
#[state(a, b, c, d)]
#[input(u)]
#[running(a * b + c / d)]
#[terminal(powi(a - c, 2) + atan2(b, d))]
#[control_weight(u = 1)]
pub struct Couplings;

/// Only the required methods of a cost: its Hessians by the dense num-dual default.
struct Dense<'a, C>(&'a C);

impl<C: Cost<4, 1>> Cost<4, 1> for Dense<'_, C> {
    fn state_cost<S: Scalar>(&self, t: f64, x: &SVector<S, 4>) -> S {
        self.0.state_cost(t, x)
    }
    fn terminal_cost<S: Scalar>(&self, t: f64, x: &SVector<S, 4>) -> S {
        self.0.terminal_cost(t, x)
    }
    fn control_weight(&self) -> SMatrix<f64, 1, 1> {
        self.0.control_weight()
    }
}

/// The derived Hessians, evaluated on the pairs the macro found, equal the dense
/// num-dual Hessians at 200 states: no nonzero second derivative is missed.
#[test]
fn derived_cost_hessians_on_their_structural_pairs_equal_the_dense_ones() {
    let cost = Everything { k: 0.7 };
    let dense = Dense(&cost);
    for p in 0..200 {
        let x = SVector::<f64, 4>::from_fn(|i, _| {
            1.9 * ((i as f64 + 1.0) * 1.618_034 + p as f64 * 0.414_213_6).sin() + 0.05
        });
        let (g, h) = cost.state_cost_gradient_hessian(0.0, &x);
        let (gd, hd) = dense.state_cost_gradient_hessian(0.0, &x);
        assert!((g - gd).abs().max() < 1e-12 * (1.0 + gd.abs().max()), "{x}");
        assert!(
            (h - hd).abs().max() < 1e-12 * (1.0 + hd.abs().max()),
            "{x}: {h} vs {hd}"
        );
        let (gm, hm) = cost.terminal_cost_gradient_hessian(0.0, &x);
        let (gmd, hmd) = dense.terminal_cost_gradient_hessian(0.0, &x);
        assert!((gm - gmd).abs().max() < 1e-12 * (1.0 + gmd.abs().max()));
        assert!((hm - hmd).abs().max() < 1e-12 * (1.0 + hmd.abs().max()));
    }
    let couplings = Couplings;
    let dense = Dense(&couplings);
    let x = SVector::<f64, 4>::from([0.3, -1.2, 0.8, 1.7]);
    let (_, h) = couplings.state_cost_gradient_hessian(0.0, &x);
    let (_, hd) = dense.state_cost_gradient_hessian(0.0, &x);
    assert!((h - hd).abs().max() < 1e-12, "{h} vs {hd}");
    assert_eq!(h[(0, 1)], 1.0); // ∂²(ab)/∂a∂b
    let (_, hm) = couplings.terminal_cost_gradient_hessian(0.0, &x);
    let (_, hmd) = dense.terminal_cost_gradient_hessian(0.0, &x);
    assert!((hm - hmd).abs().max() < 1e-12, "{hm} vs {hmd}");
    // And the same for the example, with its cross term in the bump.
    let obstacle = obstacle();
    let x = SVector::<f64, 6>::from([0.5, -0.1, 1.0, 0.2, 0.3, -0.4]);
    let (_, h) = obstacle.state_cost_gradient_hessian(0.0, &x);
    assert!(h[(0, 1)] != 0.0 && h[(0, 1)] == h[(1, 0)]);
}
