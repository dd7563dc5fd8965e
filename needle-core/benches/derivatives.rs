//! The per-point derivative bundle (g, h, Dₓg, Dₓhᵢ, and for the cart pendulum the
//! weighted Hessian Σρᵢ D²ₓfⁱ) through num-dual, against the same quantities written by
//! hand. Run with `cargo bench -p needle-core --bench derivatives`.

use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::{SMatrix, SVector, Vector4};
use needle_core::{Derivatives, PointDerivatives};
use needle_models::{Acrobot, CartPendulum};
use std::hint::black_box;

/// The cart-pendulum bundle written by hand.
fn cart_pendulum_by_hand(
    p: &CartPendulum,
    x: &Vector4<f64>,
    rho: &Vector4<f64>,
    v: f64,
) -> (PointDerivatives<4, 1>, SMatrix<f64, 4, 4>) {
    let (s, c) = x[0].sin_cos();
    let damping = p.b / (p.m * p.l * p.l);
    let drift = Vector4::new(x[1], p.g * s / p.l - damping * x[1], x[3], 0.0);
    let fields = SMatrix::<f64, 4, 1>::new(0.0, c / p.l, 0.0, 1.0);
    let mut dg = SMatrix::<f64, 4, 4>::zeros();
    dg[(0, 1)] = 1.0;
    dg[(1, 0)] = p.g * c / p.l;
    dg[(1, 1)] = -damping;
    dg[(2, 3)] = 1.0;
    let mut dh = SMatrix::<f64, 4, 4>::zeros();
    dh[(1, 0)] = -s / p.l;
    let mut hess = SMatrix::<f64, 4, 4>::zeros();
    hess[(0, 0)] = -rho[1] * (p.g * s + v * c) / p.l;
    (
        PointDerivatives {
            drift,
            fields,
            drift_jacobian: dg,
            field_jacobians: [dh],
        },
        hess,
    )
}

/// The acrobot's g, h, Dₓg, Dₓh written by hand, with ∂M⁻¹/∂θ₂ = −M⁻¹(∂M/∂θ₂)M⁻¹.
fn acrobot_by_hand(p: &Acrobot, x: &Vector4<f64>) -> PointDerivatives<4, 1> {
    let (t1, t2, w1, w2) = (x[0], x[1], x[2], x[3]);
    let (s1, c1) = t1.sin_cos();
    let (s2, c2) = t2.sin_cos();
    let (s12, c12) = (t1 + t2).sin_cos();
    let k = p.m2 * p.l1 * p.lc2;
    let m = nalgebra::Matrix2::new(
        p.i1 + p.i2 + p.m2 * p.l1 * p.l1 + 2.0 * k * c2,
        p.i2 + k * c2,
        p.i2 + k * c2,
        p.i2,
    );
    let det = m[(0, 0)] * m[(1, 1)] - m[(0, 1)] * m[(0, 1)];
    let minv = nalgebra::Matrix2::new(m[(1, 1)], -m[(0, 1)], -m[(1, 0)], m[(0, 0)]) / det;
    let dm2 = nalgebra::Matrix2::new(-2.0 * k * s2, -k * s2, -k * s2, 0.0);
    let dminv2 = -minv * dm2 * minv;
    let gm1 = (p.m1 * p.lc1 + p.m2 * p.l1) * p.g;
    let gm2 = p.m2 * p.lc2 * p.g;
    let bias = nalgebra::Vector2::new(
        -gm1 * s1 - gm2 * s12 + k * s2 * (2.0 * w1 * w2 + w2 * w2),
        -gm2 * s12 - k * s2 * w1 * w1,
    );
    let db = [
        nalgebra::Vector2::new(-gm1 * c1 - gm2 * c12, -gm2 * c12),
        nalgebra::Vector2::new(
            -gm2 * c12 + k * c2 * (2.0 * w1 * w2 + w2 * w2),
            -gm2 * c12 - k * c2 * w1 * w1,
        ),
        nalgebra::Vector2::new(k * s2 * 2.0 * w2, -2.0 * k * s2 * w1),
        nalgebra::Vector2::new(k * s2 * (2.0 * w1 + 2.0 * w2), 0.0),
    ];
    let acc = minv * bias;
    let drift = Vector4::new(w1, w2, acc[0], acc[1]);
    let mut dg = SMatrix::<f64, 4, 4>::zeros();
    dg[(0, 2)] = 1.0;
    dg[(1, 3)] = 1.0;
    for (j, dbj) in db.iter().enumerate() {
        let mut col = minv * dbj;
        if j == 1 {
            col += dminv2 * bias;
        }
        dg[(2, j)] = col[0];
        dg[(3, j)] = col[1];
    }
    let b = nalgebra::Vector2::new(0.0, 1.0);
    let hb = minv * b;
    let dhb = dminv2 * b;
    let mut dh = SMatrix::<f64, 4, 4>::zeros();
    dh[(2, 1)] = dhb[0];
    dh[(3, 1)] = dhb[1];
    PointDerivatives {
        drift,
        fields: SMatrix::<f64, 4, 1>::new(0.0, 0.0, hb[0], hb[1]),
        drift_jacobian: dg,
        field_jacobians: [dh],
    }
}

fn bench(c: &mut Criterion) {
    let x = Vector4::new(0.7, -0.4, 1.1, -0.8);
    let rho = Vector4::new(0.3, -1.2, 0.8, 0.5);
    let v = SVector::<f64, 1>::new(2.0);

    let cart = CartPendulum::default();
    let (hand, hand_hess) = cart_pendulum_by_hand(&cart, &x, &rho, v[0]);
    let ad = cart.point_derivatives(&x);
    assert!((ad.drift_jacobian - hand.drift_jacobian).abs().max() < 1e-12);
    assert!(
        (cart.weighted_hessian(&rho, &x, &v) - hand_hess)
            .abs()
            .max()
            < 1e-12
    );
    assert!(
        (cart.weighted_hessian_by_pairs(&rho, &x, &v) - hand_hess)
            .abs()
            .max()
            < 1e-12
    );
    let mut group = c.benchmark_group("cart_pendulum_bundle");
    group.bench_function("num_dual", |b| {
        b.iter(|| {
            let x = black_box(&x);
            (
                cart.point_derivatives(x),
                cart.weighted_hessian(black_box(&rho), x, black_box(&v)),
            )
        })
    });
    group.bench_function("num_dual_hessian_by_pairs", |b| {
        b.iter(|| {
            let x = black_box(&x);
            (
                cart.point_derivatives(x),
                cart.weighted_hessian_by_pairs(black_box(&rho), x, black_box(&v)),
            )
        })
    });
    group.bench_function("num_dual_jacobians_only", |b| {
        b.iter(|| cart.point_derivatives(black_box(&x)))
    });
    group.bench_function("by_hand", |b| {
        b.iter(|| cart_pendulum_by_hand(&cart, black_box(&x), black_box(&rho), black_box(v[0])))
    });
    group.finish();

    let acrobot = Acrobot::default();
    let hand = acrobot_by_hand(&acrobot, &x);
    let ad = acrobot.point_derivatives(&x);
    assert!((ad.drift_jacobian - hand.drift_jacobian).abs().max() < 1e-10);
    assert!(
        (ad.field_jacobians[0] - hand.field_jacobians[0])
            .abs()
            .max()
            < 1e-10
    );
    let mut group = c.benchmark_group("acrobot_bundle");
    group.bench_function("num_dual", |b| {
        b.iter(|| acrobot.point_derivatives(black_box(&x)))
    });
    group.bench_function("by_hand", |b| {
        b.iter(|| acrobot_by_hand(&acrobot, black_box(&x)))
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
