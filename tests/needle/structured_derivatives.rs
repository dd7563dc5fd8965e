//! The derivatives `#[derive(ControlAffine)]` emits from the structure of its
//! expressions (a Jacobian pass compressed by a column colouring, second derivatives
//! per pair from only the entries that can have them) are the dense num-dual ones, bit
//! for bit, for every bundled model and for a model that uses every DSL construct —
//! at generic states, on every pair (i ≤ j), including the pairs the structure rules out.

use needle::core::derivatives::{pair_second_derivatives_by_ad, point_derivatives_by_ad};
use needle::models::{Acrobot, CartPendulum, DiffDrive, KinematicCar, Pendubot, Quadrotor};
use needle::nalgebra::SVector;
use needle::prelude::*;

/// Every construct of the DSL: defines (one using another), parameters, trigonometric,
/// exponential and power functions, atan2, abs, wrap, π, division by a state.
#[derive(ControlAffine, Clone, Debug)]
#[state(p, q, r, s)]
#[input(u1, u2)]
#[define(k = a * 2.0, bump = exp(-powi(r, 2)))]
#[define(phase = atan2(q, p) + PI / 4.0, both = k * phase * s)]
#[drift(p = -(a * p) + sin(q) * cos(r), q = powf(abs(p) + 1.0, b) + both, r = -bump, s = wrap(q) / (2.0 + p * p))]
#[field(u1: p = 1.0, q = k, s = tanh(r) * q)]
#[field(u2: r = sqrt(1.0 + q * q) / (2.0 + tanh(p)), s = ln(3.0 + cosh(s)) + asin(0.5 * sin(s)) + atan(q) + tan(0.3 * r))]
struct Everything {
    a: f64,
    b: f64,
}

fn generic_states<const NX: usize>() -> Vec<SVector<f64, NX>> {
    (0..12)
        .map(|t| SVector::from_fn(|k, _| 1.3 * ((k as f64 + 1.0) * 0.731 + t as f64 * 1.913).sin()))
        .collect()
}

fn check<M: ControlAffine<NX, NU>, const NX: usize, const NU: usize>(model: &M, name: &str) {
    let all_pairs: Vec<(usize, usize)> =
        (0..NX).flat_map(|i| (i..NX).map(move |j| (i, j))).collect();
    for x in generic_states::<NX>() {
        assert_eq!(
            model.derivatives_at(&x),
            point_derivatives_by_ad(model, &x),
            "{name}: Jacobians at {x:?}"
        );
        let len = all_pairs.len() * (1 + NU) * NX;
        let (mut emitted, mut dense) = (vec![f64::NAN; len], vec![f64::NAN; len]);
        model.pair_second_derivatives_at(&x, &all_pairs, &mut emitted);
        pair_second_derivatives_by_ad(model, &x, &all_pairs, &mut dense);
        for (k, (e, d)) in emitted.iter().zip(&dense).enumerate() {
            let pair = all_pairs[k / ((1 + NU) * NX)];
            assert!(
                e == d,
                "{name}: second derivative {k} (pair {pair:?}) at {x:?}: emitted {e}, dense {d}"
            );
        }
    }
}

#[test]
fn the_structured_derivatives_are_the_dense_ones_bit_for_bit() {
    check(&CartPendulum::default(), "CartPendulum");
    check(&DiffDrive::default(), "DiffDrive");
    check(&KinematicCar, "KinematicCar");
    check(&Acrobot::default(), "Acrobot");
    check(&Pendubot::default(), "Pendubot");
    check(&Quadrotor::default(), "Quadrotor");
    check(&Everything { a: 0.7, b: 1.3 }, "Everything");
}
