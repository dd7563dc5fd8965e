//! The box-constrained minimization of the quadratic model: projected Newton and the
//! local method against the exact enumeration of every face, on random models.

use needle::nalgebra::{SMatrix, SVector};
use needle::prelude::*;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A random model: K = AᵀA + shift·I (convex for shift > 0, possibly indefinite for
/// shift < 0), g and v uniform, bounds of random width around v (some infinite).
fn random_model<const NU: usize>(
    rng: &mut ChaCha8Rng,
    shift: f64,
) -> (QuadraticModel<NU>, SVector<f64, NU>, SVector<f64, NU>) {
    let a = SMatrix::<f64, NU, NU>::from_fn(|_, _| rng.random_range(-2.0..2.0));
    let hessian = a.transpose() * a + SMatrix::identity() * shift;
    let gradient = SVector::from_fn(|_, _| rng.random_range(-5.0..5.0));
    let v = SVector::from_fn(|_, _| rng.random_range(-1.0..1.0));
    let lo = SVector::from_fn(|i, _| {
        if rng.random_range(0.0..1.0) < 0.05 && shift > 0.0 {
            f64::NEG_INFINITY
        } else {
            v[i] - rng.random_range(0.0..2.0)
        }
    });
    let hi = SVector::from_fn(|i, _| v[i] + rng.random_range(0.0..2.0) + 1e-3 * i as f64);
    (
        QuadraticModel {
            v,
            gradient,
            hessian,
        },
        lo,
        hi,
    )
}

fn relative(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs().max(1.0)
}

/// Convex models: projected Newton settles and returns the enumeration's (unique)
/// minimizer, for NU = 1…4, 2,000 models each.
fn convex_cases<const NU: usize>(seed: u64) -> (f64, f64) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (mut worst_u, mut worst_value): (f64, f64) = (0.0, 0.0);
    for _ in 0..2000 {
        let shift = rng.random_range(0.05..3.0);
        let (model, lo, hi) = random_model::<NU>(&mut rng, shift);
        let exact = model.minimize_in_box_by_enumeration(&lo, &hi);
        let newton = model
            .minimize_convex_in_box(&lo, &hi)
            .expect("projected Newton settles on a convex model");
        assert_eq!(
            model.minimize_in_box(&lo, &hi),
            if NU <= 2 { exact } else { newton }
        );
        worst_u = worst_u.max((newton - exact).abs().max() / (1.0 + exact.abs().max()));
        worst_value = worst_value.max(relative(model.value(&newton), model.value(&exact)));
    }
    (worst_u, worst_value)
}

#[test]
fn projected_newton_returns_the_enumerations_minimizer_on_random_convex_models() {
    let results = [
        convex_cases::<1>(1),
        convex_cases::<2>(2),
        convex_cases::<3>(3),
        convex_cases::<4>(4),
    ];
    for (nu, (u, value)) in results.iter().enumerate() {
        println!(
            "NU = {}: worst |Δu| {u:.1e}, worst relative Δvalue {value:.1e}",
            nu + 1
        );
        assert!(
            *u < 1e-12 && *value < 1e-12,
            "NU = {}: {u:e}, {value:e}",
            nu + 1
        );
    }
}

/// Indefinite models: `minimize_in_box` has the enumeration's minimum for NU ≤ 4; the
/// local method is never better than the exact minimum and never worse than its
/// starts, and how often it finds the global minimum is printed.
fn indefinite_cases<const NU: usize>(seed: u64) -> (usize, usize) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (mut cases, mut global) = (0, 0);
    for _ in 0..2000 {
        let shift = rng.random_range(-4.0..-0.05);
        let (model, lo, hi) = random_model::<NU>(&mut rng, shift);
        let exact = model.minimize_in_box_by_enumeration(&lo, &hi);
        // (A model with a negative shift may still be convex: then projected Newton.)
        let chosen = model.minimize_in_box(&lo, &hi);
        assert!(relative(model.value(&chosen), model.value(&exact)) < 1e-12);
        let local = model.local_minimum_in_box(&lo, &hi);
        assert!(
            local
                .iter()
                .zip(lo.iter().zip(hi.iter()))
                .all(|(u, (l, h))| u >= l && u <= h)
        );
        let (vl, ve) = (model.value(&local), model.value(&exact));
        assert!(
            vl >= ve - 1e-9 * ve.abs().max(1.0),
            "local {vl} below the exact {ve}"
        );
        let clipped = model.v.sup(&lo).inf(&hi);
        assert!(vl <= model.value(&clipped) + 1e-12);
        cases += 1;
        if relative(vl, ve) < 1e-12 {
            global += 1;
        }
    }
    (cases, global)
}

#[test]
fn the_enumeration_is_used_for_small_indefinite_models_and_the_local_method_is_sound() {
    for (nu, (cases, global)) in [
        indefinite_cases::<1>(11),
        indefinite_cases::<2>(12),
        indefinite_cases::<3>(13),
        indefinite_cases::<4>(14),
    ]
    .iter()
    .enumerate()
    {
        println!(
            "NU = {}: the local method found the global minimum in {global} of {cases} indefinite models",
            nu + 1
        );
    }
}

/// The enumeration against an independent search: on random indefinite and convex
/// models its value is never above the best point of a grid over the box (41 points per
/// input, the corners included) and its point lies in the box. A face solved with the
/// wrong factor, or skipped, would lose to the grid.
fn enumeration_beats_the_grid<const NU: usize>(seed: u64, models: usize) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let points = 41usize;
    for case in 0..models {
        let shift = if case % 2 == 0 {
            rng.random_range(-4.0..-0.05)
        } else {
            0.3
        };
        let (model, lo, hi) = random_model::<NU>(&mut rng, shift);
        let (lo, hi) = (lo.map(|l| l.max(-10.0)), hi);
        let exact = model.minimize_in_box_by_enumeration(&lo, &hi);
        assert!((0..NU).all(|i| exact[i] >= lo[i] && exact[i] <= hi[i]));
        let mut best = f64::INFINITY;
        for index in 0..points.pow(NU as u32) {
            let mut code = index;
            let u = SVector::<f64, NU>::from_fn(|i, _| {
                let step = code % points;
                code /= points;
                lo[i] + (hi[i] - lo[i]) * step as f64 / (points - 1) as f64
            });
            best = best.min(model.value(&u));
        }
        let value = model.value(&exact);
        assert!(
            value <= best + 1e-12 * best.abs().max(1.0),
            "NU = {NU}, model {case}: enumeration {value}, grid {best}"
        );
    }
}

#[test]
fn the_enumeration_is_never_beaten_by_a_grid_over_the_box() {
    enumeration_beats_the_grid::<1>(21, 400);
    enumeration_beats_the_grid::<2>(22, 400);
    enumeration_beats_the_grid::<3>(23, 100);
}

/// The lower bound that lets the controller skip a node: never above the exact
/// minimum over the box (the enumeration's value), convex or not, for NU = 1…4 and
/// models of every scale; equal to it for a single bilinear or square term (a corner
/// minimum) and, up to its margin, where the unconstrained
/// minimizer of a convex model lies inside the box; and `exceeds_in_box` is exactly
/// "the bound is above the level".
fn lower_bound_cases<const NU: usize>(seed: u64) -> usize {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut tight = 0;
    for case in 0..2000 {
        let shift = if case % 3 == 0 {
            rng.random_range(-4.0..-0.05)
        } else {
            rng.random_range(0.05..3.0)
        };
        let (mut model, lo, hi) = random_model::<NU>(&mut rng, shift);
        let scale = [1.0, 1e-150, 1e150, 1e-3][case % 4];
        model.gradient *= scale;
        model.hessian *= scale;
        // An asymmetric K (the same quadratic form): the bound must still hold.
        let asymmetric = case % 5 == 0 && NU > 1;
        if asymmetric {
            model.hessian[(0, 1)] += 0.25 * scale;
            model.hessian[(1, 0)] -= 0.25 * scale;
        }
        // A bilinear model kδᵢδⱼ (or a square kδᵢ², g = 0): its minimum is at a corner
        // of the box, and the bound is exact.
        let bilinear = case % 7 == 0;
        let (lo, hi) = if bilinear {
            let (i, j) = (case % NU, (case / 7) % NU);
            model.gradient = SVector::zeros();
            model.hessian = SMatrix::zeros();
            model.hessian[(i, j)] = rng.random_range(-3.0..3.0);
            model.hessian[(j, i)] = model.hessian[(i, j)];
            (lo.map(|l| l.max(-3.0)), hi)
        } else {
            (lo, hi)
        };
        let minimum = model.value(&model.minimize_in_box_by_enumeration(&lo, &hi));
        let bound = model.lower_bound_in_box(&lo, &hi);
        // The bound's margin (1e-9 of the minimum and 1e-12 of the largest magnitude a
        // term of the model reaches in the box), with room.
        let reach = (lo - model.v).abs().sup(&(hi - model.v).abs());
        let magnitude =
            model.gradient.abs().dot(&reach) + 0.5 * reach.dot(&(model.hessian.abs() * reach));
        let margin = 2e-9 * minimum.abs() + 1e-11 * magnitude;
        if bilinear {
            assert!(
                minimum - bound <= margin,
                "NU = {NU}, model {case}: bilinear bound {bound:e}, minimum {minimum:e}"
            );
        }
        assert!(
            bound <= minimum,
            "NU = {NU}, model {case}: bound {bound:e} above the minimum {minimum:e}"
        );
        if lo.iter().any(|l| !l.is_finite()) {
            assert_eq!(bound, f64::NEG_INFINITY);
        }
        if let Some(inside) = model.minimizer() {
            let interior = (0..NU).all(|i| inside[i] > lo[i] && inside[i] < hi[i]);
            if interior && shift > 0.0 && !asymmetric {
                assert!(
                    minimum - bound <= margin,
                    "NU = {NU}, model {case}: bound {bound:e}, minimum {minimum:e}"
                );
                tight += 1;
            }
        }
        for level in [
            minimum,
            bound,
            0.5 * (bound + minimum),
            minimum - 1e-3 * minimum.abs(),
        ] {
            assert_eq!(model.exceeds_in_box(&lo, &hi, level), bound > level);
        }
    }
    tight
}

#[test]
fn the_lower_bound_in_the_box_never_exceeds_the_minimum() {
    let tight = [
        lower_bound_cases::<1>(31),
        lower_bound_cases::<2>(32),
        lower_bound_cases::<3>(33),
        lower_bound_cases::<4>(34),
    ];
    // Every NU met convex models whose bound is their minimum.
    assert!(tight.iter().all(|&t| t > 50), "{tight:?}");
    // A model or a box that is not finite has no bound (and no panic): −∞, never
    // "exceeds".
    let mut rng = ChaCha8Rng::seed_from_u64(35);
    let (model, lo, hi) = random_model::<3>(&mut rng, 1.0);
    let mut broken = model;
    broken.gradient[1] = f64::NAN;
    let nan_box = lo.map(|_| f64::NAN);
    for (m, l, h) in [
        (&broken, &lo, &hi),
        (&model, &nan_box, &hi),
        (&model, &lo, &nan_box),
    ] {
        assert_eq!(m.lower_bound_in_box(l, h), f64::NEG_INFINITY);
        assert!(!m.exceeds_in_box(l, h, f64::NEG_INFINITY));
    }
}
