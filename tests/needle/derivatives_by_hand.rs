//! Every derivative method against derivatives derived by hand, at random states.

use needle::models::{CartPendulum, DiffDrive};
use needle::nalgebra::{SMatrix, SVector, Vector3, Vector4};
use needle::prelude::*;
use proptest::prelude::*;

/// Forward-mode AD is exact up to floating-point rounding of the same operations the
/// hand-written formulas perform, so the two agree to a few ulps of each entry's
/// magnitude; 1e-12 relative to (1 + |entry|) leaves room for that and nothing else.
const TOL: f64 = 1e-12;

fn assert_close<const R: usize, const C: usize>(
    what: &str,
    ad: &SMatrix<f64, R, C>,
    hand: &SMatrix<f64, R, C>,
) {
    let err = crate::support::mixed_error(ad, hand);
    assert!(err <= TOL, "{what}: AD {ad} vs hand {hand} (error {err:e})");
}

fn cart_pendulum() -> impl Strategy<Value = (CartPendulum, Vector4<f64>, Vector4<f64>, f64)> {
    (
        0.05..2.0f64,
        0.2..3.0f64,
        0.0..0.5f64,
        1.0..20.0f64,
        prop::array::uniform4(-4.0..4.0f64),
        prop::array::uniform4(-10.0..10.0f64),
        -20.0..20.0f64,
    )
        .prop_map(|(m, l, b, g, x, rho, u)| {
            (
                CartPendulum { m, l, b, g },
                Vector4::from(x),
                Vector4::from(rho),
                u,
            )
        })
}

fn diff_drive() -> impl Strategy<Value = (DiffDrive, Vector3<f64>, Vector3<f64>, [f64; 2])> {
    (
        0.01..50.0f64,
        0.1..300.0f64,
        prop::array::uniform3(-4.0..4.0f64),
        prop::array::uniform3(-10.0..10.0f64),
        prop::array::uniform2(-20.0..20.0f64),
    )
        .prop_map(|(r, w, x, rho, u)| (DiffDrive { r, w }, Vector3::from(x), Vector3::from(rho), u))
}

proptest! {
    #[test]
    fn cart_pendulum_matches_hand_derivatives((model, x, rho, u) in cart_pendulum()) {
        let CartPendulum { m, l, b, g } = model;
        let (th, om) = (x[0], x[1]);
        let (s, c) = th.sin_cos();
        let uu = SVector::<f64, 1>::new(u);

        // g = (ω, g sin θ / l − b ω / (m l²), v, 0), h = (0, cos θ / l, 0, 1).
        let dg = SMatrix::<f64, 4, 4>::from_row_slice(&[
            0.0, 1.0, 0.0, 0.0,
            g * c / l, -b / (m * l * l), 0.0, 0.0,
            0.0, 0.0, 0.0, 1.0,
            0.0, 0.0, 0.0, 0.0,
        ]);
        let mut dh = SMatrix::<f64, 4, 4>::zeros();
        dh[(1, 0)] = -s / l;
        assert_close("drift_jacobian", &model.drift_jacobian(&x), &dg);
        assert_close("field_jacobian", &model.field_jacobian(0, &x), &dh);
        assert_close("dynamics_jacobian", &model.dynamics_jacobian(&x, &uu), &(dg + dh * u));

        // Only ω̇ is nonlinear: ∂²/∂θ² (g sin θ / l + u cos θ / l) = −(g sin θ + u cos θ)/l.
        let mut hess = SMatrix::<f64, 4, 4>::zeros();
        hess[(0, 0)] = rho[1] * (-(g * s + u * c) / l);
        assert_close("weighted_hessian", &model.weighted_hessian(&rho, &x, &uu), &hess);

        // [g, h] = (Dh) g − (Dg) h.
        let bracket = Vector4::new(
            -c / l,
            -om * s / l + b * c / (m * l * l * l),
            -1.0,
            0.0,
        );
        assert_close("lie_bracket_drift", &model.lie_bracket_drift(0, &x), &bracket);
        assert_close("lie_bracket_fields", &model.lie_bracket_fields(0, 0, &x), &Vector4::zeros());
    }

    #[test]
    fn diff_drive_matches_hand_derivatives((model, x, rho, u) in diff_drive()) {
        let DiffDrive { r, w } = model;
        let (s, c) = x[2].sin_cos();
        let uu = SVector::<f64, 2>::from(u);
        // h₁ = (r cos θ, r sin θ, r/w), h₂ = (r cos θ, r sin θ, −r/w); g = 0.
        let dh = SMatrix::<f64, 3, 3>::from_row_slice(&[
            0.0, 0.0, -r * s,
            0.0, 0.0, r * c,
            0.0, 0.0, 0.0,
        ]);
        assert_close("drift_jacobian", &model.drift_jacobian(&x), &SMatrix::zeros());
        assert_close("field_jacobian 0", &model.field_jacobian(0, &x), &dh);
        assert_close("field_jacobian 1", &model.field_jacobian(1, &x), &dh);
        assert_close("dynamics_jacobian", &model.dynamics_jacobian(&x, &uu), &(dh * (u[0] + u[1])));
        let mut hess = SMatrix::<f64, 3, 3>::zeros();
        hess[(2, 2)] = (u[0] + u[1]) * (-rho[0] * r * c - rho[1] * r * s);
        assert_close("weighted_hessian", &model.weighted_hessian(&rho, &x, &uu), &hess);
        assert_close("lie_bracket_drift 0", &model.lie_bracket_drift(0, &x), &Vector3::zeros());
        assert_close("lie_bracket_drift 1", &model.lie_bracket_drift(1, &x), &Vector3::zeros());
        // [h₁, h₂] = (Dh₂) h₁ − (Dh₁) h₂ = Dh·(0, 0, 2r/w).
        let b12 = Vector3::new(-r * s * 2.0 * r / w, r * c * 2.0 * r / w, 0.0);
        assert_close("[h1, h2]", &model.lie_bracket_fields(0, 1, &x), &b12);
        assert_close("[h2, h1]", &model.lie_bracket_fields(1, 0, &x), &(-b12));
        assert_close("[h1, h1]", &model.lie_bracket_fields(0, 0, &x), &Vector3::zeros());
    }
}

#[test]
fn bundle_agrees_with_single_methods() {
    let model = CartPendulum::default();
    let x = Vector4::new(0.7, -1.2, 0.3, 2.0);
    let v = SVector::<f64, 1>::new(3.0);
    let p = model.point_derivatives(&x);
    assert_eq!(p.dynamics(&v), model.dynamics(&x, &v));
    assert_eq!(p.dynamics_jacobian(&v), model.dynamics_jacobian(&x, &v));
    // [f₁, h] = [g, h] + v·[h, h] = [g, h] for a single input.
    assert_eq!(
        p.lie_bracket_dynamics(&v, 0),
        model.lie_bracket_drift(0, &x)
    );
}

#[test]
fn structural_hessian_sparsity_of_the_cart_pendulum_is_theta_theta_only() {
    let pairs = CartPendulum::default().hessian_pairs(&needle::core::derivatives::probe_states());
    // Only sin θ and cos θ are nonlinear, and in θ alone.
    assert_eq!(pairs, vec![(0, 0)]);
    let pairs = DiffDrive::default().hessian_pairs(&needle::core::derivatives::probe_states());
    assert_eq!(pairs, vec![(2, 2)]);
}

/// The quadrotor's drift and thrust-field Jacobians against the ones derived by hand.
#[test]
fn quadrotor_jacobians_match_the_hand_derived_ones() {
    use needle::models::Quadrotor;
    let quad = Quadrotor {
        m: 0.7,
        g: 9.81,
        ix: 2.1e-3,
        iy: 2.9e-3,
        iz: 4.4e-3,
    };
    let (m, ix, iy, iz) = (quad.m, quad.ix, quad.iy, quad.iz);
    for k in 0..50 {
        let x = SVector::<f64, 12>::from_fn(|i, _| {
            0.9 * ((i as f64 + 1.0) * 1.618_034 + k as f64 * 0.414_213_6).sin()
        });
        let (phi, theta, psi) = (x[3], x[4], x[5]);
        let (p, q, r) = (x[9], x[10], x[11]);
        let (sf, cf, st, ct, ss, cs) = (
            phi.sin(),
            phi.cos(),
            theta.sin(),
            theta.cos(),
            psi.sin(),
            psi.cos(),
        );
        let turn = q * sf + r * cf;
        let dturn = q * cf - r * sf; // ∂turn/∂φ
        let mut a = SMatrix::<f64, 12, 12>::zeros();
        for i in 0..3 {
            a[(i, 6 + i)] = 1.0;
        }
        // φ̇ = p + turn·tan θ, θ̇ = q cos φ − r sin φ, ψ̇ = turn / cos θ.
        a[(3, 3)] = dturn * st / ct;
        a[(3, 4)] = turn / (ct * ct);
        a[(3, 9)] = 1.0;
        a[(3, 10)] = sf * st / ct;
        a[(3, 11)] = cf * st / ct;
        a[(4, 3)] = -q * sf - r * cf;
        a[(4, 10)] = cf;
        a[(4, 11)] = -sf;
        a[(5, 3)] = dturn / ct;
        a[(5, 4)] = turn * st / (ct * ct);
        a[(5, 10)] = sf / ct;
        a[(5, 11)] = cf / ct;
        // Gyroscopic terms.
        a[(9, 10)] = (iy - iz) * r / ix;
        a[(9, 11)] = (iy - iz) * q / ix;
        a[(10, 9)] = (iz - ix) * r / iy;
        a[(10, 11)] = (iz - ix) * p / iy;
        a[(11, 9)] = (ix - iy) * q / iz;
        a[(11, 10)] = (ix - iy) * p / iz;
        assert_close("quadrotor Dₓg", &quad.drift_jacobian(&x), &a);
        // h_T = R·e_z / m.
        let mut dh = SMatrix::<f64, 12, 12>::zeros();
        dh[(6, 3)] = (-cs * st * sf + ss * cf) / m;
        dh[(6, 4)] = cs * ct * cf / m;
        dh[(6, 5)] = (-ss * st * cf + cs * sf) / m;
        dh[(7, 3)] = (-ss * st * sf - cs * cf) / m;
        dh[(7, 4)] = ss * ct * cf / m;
        dh[(7, 5)] = (cs * st * cf + ss * sf) / m;
        dh[(8, 3)] = -ct * sf / m;
        dh[(8, 4)] = -st * cf / m;
        assert_close("quadrotor Dₓh_T", &quad.field_jacobian(0, &x), &dh);
        for i in 1..4 {
            assert_close(
                "quadrotor Dₓh_τ",
                &quad.field_jacobian(i, &x),
                &SMatrix::zeros(),
            );
        }
    }
}
