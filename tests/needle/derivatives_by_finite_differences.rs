//! Every bundled model: Jacobians and weighted Hessians against central finite
//! differences of the f64 dynamics, Lie brackets against their definition evaluated
//! with finite-difference Jacobians, at random states.

use crate::support::{fd_hessian, fd_jacobian, field_fn, mixed_error};
use needle::models::{Acrobot, CartPendulum, DiffDrive, KinematicCar, Pendubot};
use needle::nalgebra::SVector;
use needle::prelude::*;
use proptest::prelude::*;

/// Central differences with h = 1e-6 have truncation error ~h²·|f‴| ≈ 1e-12 and
/// round-off ~ε·|f|/h ≈ 1e-10 for entries of order 1–100; 1e-6 (mixed relative /
/// absolute) is four orders above that and far below any real mistake (a wrong sign or
/// factor is an O(1) error).
const JACOBIAN_TOL: f64 = 1e-6;
const JACOBIAN_STEP: f64 = 1e-6;
/// Second differences with h = 1e-4: truncation ~h²·|φ''''| ≈ 1e-7 and round-off
/// ~ε·|φ|/h² ≈ 1e-7·|φ|, with |φ| = |ρ·f| ≤ ~1e3 here; 1e-4 leaves a margin of ten.
const HESSIAN_TOL: f64 = 1e-4;
const HESSIAN_STEP: f64 = 1e-4;

fn check_model<M, const NX: usize, const NU: usize>(
    model: &M,
    x: SVector<f64, NX>,
    rho: SVector<f64, NX>,
    u: SVector<f64, NU>,
) -> Result<(), TestCaseError>
where
    M: ControlAffine<NX, NU>,
{
    let f = |y: &SVector<f64, NX>| model.dynamics(y, &u);
    let err = mixed_error(
        &model.dynamics_jacobian(&x, &u),
        &fd_jacobian(f, &x, JACOBIAN_STEP),
    );
    prop_assert!(err < JACOBIAN_TOL, "dynamics_jacobian error {err:e}");

    let drift = |y: &SVector<f64, NX>| model.drift(y);
    let fd_dg = fd_jacobian(drift, &x, JACOBIAN_STEP);
    let err = mixed_error(&model.drift_jacobian(&x), &fd_dg);
    prop_assert!(err < JACOBIAN_TOL, "drift_jacobian error {err:e}");

    let phi = |y: &SVector<f64, NX>| rho.dot(&model.dynamics(y, &u));
    let err = mixed_error(
        &model.weighted_hessian(&rho, &x, &u),
        &fd_hessian(phi, &x, HESSIAN_STEP),
    );
    prop_assert!(err < HESSIAN_TOL, "weighted_hessian error {err:e}");
    let err = mixed_error(
        &model.weighted_hessian_by_pairs(&rho, &x, &u),
        &fd_hessian(phi, &x, HESSIAN_STEP),
    );
    prop_assert!(err < HESSIAN_TOL, "weighted_hessian_by_pairs error {err:e}");
    // The structural sparsity found at the probe states loses nothing at this state.
    let pairs = model.hessian_pairs(&needle::core::derivatives::probe_states());
    let sparse = model.weighted_hessian_on_pairs(&rho, &x, &u, &pairs);
    prop_assert_eq!(sparse, model.weighted_hessian_by_pairs(&rho, &x, &u));

    let g = model.drift(&x);
    for i in 0..NU {
        let fd_dhi = fd_jacobian(field_fn(model, i), &x, JACOBIAN_STEP);
        let err = mixed_error(&model.field_jacobian(i, &x), &fd_dhi);
        prop_assert!(err < JACOBIAN_TOL, "field_jacobian {i} error {err:e}");
        let hi = model.fields(&x).column(i).into_owned();
        // [X, Y] = (DₓY)·X − (DₓX)·Y
        let expected = fd_dhi * g - fd_dg * hi;
        let err = mixed_error(&model.lie_bracket_drift(i, &x), &expected);
        prop_assert!(err < JACOBIAN_TOL, "[g, h{i}] error {err:e}");
        for j in 0..NU {
            let fd_dhj = fd_jacobian(field_fn(model, j), &x, JACOBIAN_STEP);
            let hj = model.fields(&x).column(j).into_owned();
            let expected = fd_dhj * hi - fd_dhi * hj;
            let err = mixed_error(&model.lie_bracket_fields(i, j, &x), &expected);
            prop_assert!(err < JACOBIAN_TOL, "[h{i}, h{j}] error {err:e}");
        }
    }
    Ok(())
}

fn vector<const N: usize>(range: f64) -> impl Strategy<Value = SVector<f64, N>> {
    prop::collection::vec(-range..range, N).prop_map(|v| SVector::from_column_slice(&v))
}

proptest! {
    #[test]
    fn cart_pendulum(x in vector::<4>(4.0), rho in vector::<4>(10.0), u in vector::<1>(20.0)) {
        check_model(&CartPendulum::default(), x, rho, u)?;
    }

    #[test]
    fn diff_drive(x in vector::<3>(4.0), rho in vector::<3>(10.0), u in vector::<2>(20.0)) {
        check_model(&DiffDrive::default(), x, rho, u)?;
        check_model(&DiffDrive::paper_millimetres(), x, rho, u / 100.0)?;
    }

    #[test]
    fn kinematic_car(x in vector::<3>(4.0), rho in vector::<3>(10.0), u in vector::<2>(5.0)) {
        check_model(&KinematicCar, x, rho, u)?;
    }

    #[test]
    fn acrobot(x in vector::<4>(3.0), rho in vector::<4>(5.0), u in vector::<1>(5.0)) {
        check_model(&Acrobot::default(), x, rho, u)?;
    }

    #[test]
    fn pendubot(x in vector::<4>(3.0), rho in vector::<4>(5.0), u in vector::<1>(5.0)) {
        check_model(&Pendubot::default(), x, rho, u)?;
    }
}
