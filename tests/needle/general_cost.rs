//! Non-quadratic costs (Prop. 2 of the paper): MIG and MIH against finite differences
//! of the simulated switched cost J(λ), with ℓ, m and the control reference evaluated
//! by this file's own RK4, independently of needle's integrators; the generic path
//! against the closed forms of `QuadraticCost`; iLQR's gradient with a general cost
//! against finite differences of its objective; and the errors a bad cost gets.

use needle::core::baselines::{Ilqr, IlqrSettings};
use needle::models::{Acrobot, CartPendulum, DiffDrive, KinematicCar};
use needle::nalgebra::{SMatrix, SVector};
use needle::prelude::*;

use crate::support::richardson;

const DT: f64 = 1e-3;
const T: f64 = 1.0;
/// Pieces of the nominal control last 50 steps, so [τ, τ + 32 ms] stays in one piece.
const PIECE: usize = 50;

/// Energy swing-up of the cart pendulum: ∇²ℓ = w·cos θ is negative near hanging.
#[derive(Cost, Clone)]
#[state(theta, omega, x, v)]
#[input(a)]
#[running(w * (1.0 - cos(theta)) + 0.5 * c * x * x + 0.05 * omega * omega)]
#[terminal(2.0 * (1.0 - cos(theta)) + 0.5 * x * x)]
#[control_weight(a = 0.3)]
pub struct SwingEnergy {
    pub w: f64,
    pub c: f64,
}

/// The differential drive (SI) to a goal past a Gaussian bump.
#[derive(Cost, Clone)]
#[state(x, y, theta)]
#[input(u_r, u_l)]
#[define(d2 = powi(x - bx, 2) + powi(y - by, 2))]
#[running(0.5 * (powi(x - gx, 2) + powi(y - gy, 2)) + w * exp(-d2 / (2.0 * s * s)))]
#[terminal(5.0 * (powi(x - gx, 2) + powi(y - gy, 2)))]
#[control_weight(u_r = 0.01, u_l = 0.02)]
pub struct AroundBump {
    pub gx: f64,
    pub gy: f64,
    pub bx: f64,
    pub by: f64,
    pub s: f64,
    pub w: f64,
}

/// A robust (pseudo-Huber) upright cost for the acrobot, written by hand, with a
/// constant control reference.
#[derive(Clone)]
struct PseudoHuberUpright {
    delta: f64,
    u_ref: f64,
}

impl Cost<4, 1> for PseudoHuberUpright {
    fn state_cost<S: Scalar>(&self, _t: f64, x: &SVector<S, 4>) -> S {
        // δ²(√(1 + c²/δ²) − 1) of the chord c between an angle and its target,
        // c² = 2(1 − cos e): smooth and 2π-periodic, unlike a wrapped error (whose
        // gradient jumps where the error crosses ±π).
        let huber = |chord_squared: S| {
            ((chord_squared / (self.delta * self.delta) + 1.0).sqrt() - 1.0)
                * (self.delta * self.delta)
        };
        let upright = (x[0].cos() + 1.0) * 2.0;
        let straight = (S::from(1.0) - x[1].cos()) * 2.0;
        huber(upright) * 3.0 + huber(straight) * 2.0 + x[2] * x[2] * 0.1 + x[3] * x[3] * 0.1
    }
    fn terminal_cost<S: Scalar>(&self, _t: f64, x: &SVector<S, 4>) -> S {
        (x[0].cos() + 1.0) + x[1] * x[1] * 0.5
    }
    fn control_weight(&self) -> SMatrix<f64, 1, 1> {
        SMatrix::from_element(0.2)
    }
    fn control_reference(&self, _t: f64) -> SVector<f64, 1> {
        SVector::from([self.u_ref])
    }
    fn is_time_invariant(&self) -> bool {
        true
    }
}

/// The kinematic car to the origin with a soft heading cost and a time-varying
/// control reference (a feed-forward): MIH then has the −u̇_refᵀR(u − v) term.
#[derive(Clone)]
struct FeedForwardCar;

impl FeedForwardCar {
    fn reference(t: f64) -> SVector<f64, 2> {
        SVector::from([0.4 * (2.0 * t).sin(), 0.3 * (3.0 * t).cos()])
    }
}

impl Cost<3, 2> for FeedForwardCar {
    fn state_cost<S: Scalar>(&self, _t: f64, x: &SVector<S, 3>) -> S {
        (x[0] * x[0] + x[1] * x[1] * 4.0) * 0.5 + (S::from(1.0) - x[2].cos()) * 0.7
    }
    fn terminal_cost<S: Scalar>(&self, _t: f64, x: &SVector<S, 3>) -> S {
        (x[0] * x[0] + x[1] * x[1]) * 2.0
    }
    fn control_weight(&self) -> SMatrix<f64, 2, 2> {
        SMatrix::<f64, 2, 2>::new(0.3, 0.05, 0.05, 0.2)
    }
    fn control_reference(&self, t: f64) -> SVector<f64, 2> {
        Self::reference(t)
    }
}

/// A cost with ∇²ℓ dropped from what the solvers see: the Ω equation then misses it.
#[derive(Clone)]
struct WithoutStateHessian<C>(C);

impl<C: Cost<NX, NU>, const NX: usize, const NU: usize> Cost<NX, NU> for WithoutStateHessian<C> {
    fn state_cost<S: Scalar>(&self, t: f64, x: &SVector<S, NX>) -> S {
        self.0.state_cost(t, x)
    }
    fn terminal_cost<S: Scalar>(&self, t: f64, x: &SVector<S, NX>) -> S {
        self.0.terminal_cost(t, x)
    }
    fn control_weight(&self) -> SMatrix<f64, NU, NU> {
        self.0.control_weight()
    }
    fn control_reference(&self, t: f64) -> SVector<f64, NU> {
        self.0.control_reference(t)
    }
    fn is_time_invariant(&self) -> bool {
        self.0.is_time_invariant()
    }
    fn state_cost_gradient_hessian(
        &self,
        t: f64,
        x: &SVector<f64, NX>,
    ) -> (SVector<f64, NX>, SMatrix<f64, NX, NX>) {
        (self.0.state_cost_gradient(t, x), SMatrix::zeros())
    }
}

/// Only the required methods of a cost, so that every derivative comes from num-dual.
struct ThroughAd<C>(C);

impl<C: Cost<NX, NU>, const NX: usize, const NU: usize> Cost<NX, NU> for ThroughAd<C> {
    fn state_cost<S: Scalar>(&self, t: f64, x: &SVector<S, NX>) -> S {
        self.0.state_cost(t, x)
    }
    fn terminal_cost<S: Scalar>(&self, t: f64, x: &SVector<S, NX>) -> S {
        self.0.terminal_cost(t, x)
    }
    fn control_weight(&self) -> SMatrix<f64, NU, NU> {
        self.0.control_weight()
    }
    fn control_reference(&self, t: f64) -> SVector<f64, NU> {
        self.0.control_reference(t)
    }
    fn is_time_invariant(&self) -> bool {
        self.0.is_time_invariant()
    }
}

/// J of the switched system (v outside [τ, τ + λ], u inside) by RK4 at step ≤ DT with
/// the steps split at the switching times; ℓ by the RK4 quadrature, the control cost
/// ½(u − u_ref(t))ᵀR(u − u_ref(t)) by Simpson's rule on every step.
#[allow(clippy::too_many_arguments)]
fn switched_cost<M, C, const NX: usize, const NU: usize>(
    model: &M,
    cost: &C,
    x0: &SVector<f64, NX>,
    nominal: &[SVector<f64, NU>],
    tau: f64,
    lambda: f64,
    u: &SVector<f64, NU>,
) -> f64
where
    M: ControlAffine<NX, NU>,
    C: Cost<NX, NU>,
{
    let control = |t: f64| {
        if lambda > 0.0 && t >= tau - 1e-12 && t < tau + lambda - 1e-12 {
            *u
        } else {
            nominal[((t / DT + 1e-9).floor() as usize).min(nominal.len() - 1)]
        }
    };
    let mut breaks: Vec<f64> = (0..=nominal.len()).map(|k| k as f64 * DT).collect();
    if lambda > 0.0 {
        breaks.push(tau);
        breaks.push(tau + lambda);
    }
    breaks.sort_by(f64::total_cmp);
    breaks.dedup_by(|a, b| (*a - *b).abs() < 1e-13);
    let l = |t: f64, x: &SVector<f64, NX>| cost.state_cost::<f64>(t, x);
    let r = cost.control_weight();
    let effort = |t: f64, uu: &SVector<f64, NU>| {
        let d = uu - cost.control_reference(t);
        0.5 * d.dot(&(r * d))
    };
    let (mut x, mut j) = (*x0, 0.0);
    for w in breaks.windows(2) {
        let h = w[1] - w[0];
        let t = w[0];
        let uu = control(t + 0.5 * h);
        let f = |y: &SVector<f64, NX>| model.dynamics(y, &uu);
        let k1 = f(&x);
        let x2 = x + k1 * (h / 2.0);
        let k2 = f(&x2);
        let x3 = x + k2 * (h / 2.0);
        let k3 = f(&x3);
        let x4 = x + k3 * h;
        let k4 = f(&x4);
        j += (l(t, &x) + 2.0 * l(t + h / 2.0, &x2) + 2.0 * l(t + h / 2.0, &x3) + l(t + h, &x4)) * h
            / 6.0
            + (effort(t, &uu) + 4.0 * effort(t + h / 2.0, &uu) + effort(t + h, &uu)) * h / 6.0;
        x += (k1 + (k2 + k3) * 2.0 + k4) * (h / 6.0);
    }
    j + cost.terminal_cost::<f64>(breaks[breaks.len() - 1], &x)
}

/// The worst relative MIG and MIH errors of one model and cost over τ ∈ {0, 0.25,
/// 0.5}, two actions and two nominal controls (zero and piecewise constant).
fn worst_errors<M, C, const NX: usize, const NU: usize>(
    model: &M,
    cost: &C,
    x0: SVector<f64, NX>,
    us: &[SVector<f64, NU>],
    nominal_level: SVector<f64, NU>,
) -> (f64, f64)
where
    M: ControlAffine<NX, NU>,
    C: Cost<NX, NU>,
{
    let horizon = Horizon::new(T, DT).unwrap();
    let (mut worst_mig, mut worst_mih) = (0.0f64, 0.0f64);
    for level in [0.0, 1.0] {
        let samples: Vec<SVector<f64, NU>> = (0..horizon.steps())
            .map(|k| nominal_level * (level * (0.7 * (k / PIECE) as f64).sin()))
            .collect();
        let nominal = Nominal::from_samples(&horizon, samples.clone()).unwrap();
        let rollout = Rollout::new(model, cost, &horizon, x0, &nominal).unwrap();
        let j0 = switched_cost(model, cost, &x0, &samples, 0.0, 0.0, &us[0]);
        assert!(
            (j0 - rollout.cost()).abs() < 1e-7 * j0.abs().max(1.0),
            "J0 {j0} vs {}",
            rollout.cost()
        );
        for tau in [0.0, 0.25, 0.5] {
            let insertion = rollout.insertion_at(tau).unwrap();
            for u in us {
                let hs: Vec<f64> = (0..6).map(|i| 1.6e-2 / f64::powi(2.0, i)).collect();
                let jl = |l: f64| switched_cost(model, cost, &x0, &samples, tau, l, u);
                let d1: Vec<f64> = hs.iter().map(|&h| (jl(h) - j0) / h).collect();
                let d2: Vec<f64> = hs
                    .iter()
                    .map(|&h| (jl(2.0 * h) - 2.0 * jl(h) + j0) / (h * h))
                    .collect();
                let (fd_mig, fd_mih) = (richardson(d1), richardson(d2));
                let (mig, mih) = (insertion.mig(u), insertion.mih(u));
                let scale = fd_mig.abs().max(fd_mih.abs()).max(1e-12);
                worst_mig = worst_mig.max((mig - fd_mig).abs() / fd_mig.abs().max(1e-3 * scale));
                worst_mih = worst_mih.max((mih - fd_mih).abs() / fd_mih.abs().max(1e-3 * scale));
            }
        }
    }
    (worst_mig, worst_mih)
}

fn swing_energy() -> SwingEnergy {
    SwingEnergy { w: 6.0, c: 1.0 }
}

fn around_bump() -> AroundBump {
    AroundBump {
        gx: 1.0,
        gy: 0.6,
        bx: 0.35,
        by: 0.1,
        s: 0.2,
        w: 4.0,
    }
}

/// The cases of the MIG/MIH test, each run through `check(name, model, cost, …)`.
macro_rules! for_each_case {
    ($check:ident) => {{
        vec![
            $check(
                "CartPendulum, energy",
                &CartPendulum::default(),
                swing_energy(),
                SVector::from([2.5, 0.3, 0.1, 0.0]),
                &[SVector::from([2.0]), SVector::from([-5.0])],
                SVector::from([3.0]),
            ),
            $check(
                "DiffDrive (SI), Gaussian bump",
                &DiffDrive::default(),
                around_bump(),
                SVector::from([0.1, -0.05, 0.4]),
                &[SVector::from([3.0, 1.0]), SVector::from([-2.0, 4.0])],
                SVector::from([2.0, -1.0]),
            ),
            $check(
                "Acrobot, pseudo-Huber, u_ref = 0.5",
                &Acrobot::default(),
                PseudoHuberUpright {
                    delta: 0.3,
                    u_ref: 0.5,
                },
                SVector::from([0.3, -0.2, 0.1, 0.2]),
                &[SVector::from([1.0]), SVector::from([-2.0])],
                SVector::from([0.5]),
            ),
            $check(
                "KinematicCar, time-varying u_ref",
                &KinematicCar,
                FeedForwardCar,
                SVector::from([0.2, 0.5, 0.3]),
                &[SVector::from([1.0, 0.5]), SVector::from([-0.5, -1.0])],
                SVector::from([0.5, 0.3]),
            ),
        ]
    }};
}

/// MIG and MIH of four non-quadratic costs (two derived, two written by hand; one with
/// a constant and one with a time-varying control reference) on four models, against
/// finite differences of the simulated J(λ). Tolerances as in `mode_insertion.rs`.
#[test]
fn mig_and_mih_of_general_costs_match_finite_differences_of_the_simulated_cost() {
    fn check<M, C, const NX: usize, const NU: usize>(
        name: &str,
        model: &M,
        cost: C,
        x0: SVector<f64, NX>,
        us: &[SVector<f64, NU>],
        level: SVector<f64, NU>,
    ) -> (String, f64, f64)
    where
        M: ControlAffine<NX, NU>,
        C: Cost<NX, NU>,
    {
        let (mig, mih) = worst_errors(model, &cost, x0, us, level);
        (name.to_owned(), mig, mih)
    }
    let rows = for_each_case!(check);
    println!("| model, cost | worst MIG rel. error | worst MIH rel. error |");
    println!("|---|---|---|");
    for (name, mig, mih) in &rows {
        println!("| {name} | {mig:.1e} | {mih:.1e} |");
    }
    for (name, mig, mih) in &rows {
        assert!(
            *mig < 1e-6 && *mih < 1e-5,
            "{name}: MIG {mig:e}, MIH {mih:e}"
        );
    }
}

/// The same cases with ∇²ℓ dropped from the Ω equation: the MIH then misses the
/// finite differences by far more than the tolerance above (the test can fail).
#[test]
fn without_the_state_hessian_in_the_omega_equation_the_mih_is_wrong() {
    fn check<M, C, const NX: usize, const NU: usize>(
        name: &str,
        model: &M,
        cost: C,
        x0: SVector<f64, NX>,
        us: &[SVector<f64, NU>],
        level: SVector<f64, NU>,
    ) -> (String, f64, f64)
    where
        M: ControlAffine<NX, NU>,
        C: Cost<NX, NU> + Clone,
    {
        let (mig, mih) = worst_errors(model, &WithoutStateHessian(cost), x0, us, level);
        (name.to_owned(), mig, mih)
    }
    let rows = for_each_case!(check);
    for (name, mig, mih) in &rows {
        println!("without ∇²ℓ: {name}: MIG {mig:.1e}, MIH {mih:.1e}");
        assert!(*mig < 1e-6, "{name}: MIG does not use Ω, {mig:e}");
        assert!(
            *mih > 1e-3,
            "{name}: MIH {mih:e} should be wrong without ∇²ℓ"
        );
    }
}

/// A `QuadraticCost` and the same cost through num-dual (only its generic ℓ and m)
/// give the same rollout and mode insertion to 1e-12.
#[test]
fn a_quadratic_cost_through_the_generic_path_matches_its_closed_forms() {
    let closed = needle::paper::cart_pendulum_swing_up_cost(0.3)
        .with_control_reference(SVector::from([0.7]))
        .unwrap();
    let generic = ThroughAd(closed.clone());
    let model = CartPendulum::default();
    let horizon = Horizon::new(1.2, 0.01).unwrap();
    let samples: Vec<_> = (0..120)
        .map(|k| SVector::from([4.0 * (0.05 * k as f64).sin()]))
        .collect();
    let nominal = Nominal::from_samples(&horizon, samples).unwrap();
    let x0 = SVector::from([3.0, 0.4, 0.2, -0.1]);
    let a = Rollout::new(&model, &closed, &horizon, x0, &nominal).unwrap();
    let b = Rollout::new(&model, &generic, &horizon, x0, &nominal).unwrap();
    let relative = |p: f64, q: f64| (p - q).abs() / q.abs().max(1.0);
    assert!(relative(a.cost(), b.cost()) < 1e-12);
    let mut worst: f64 = 0.0;
    for tau in [0.0, 0.3, 0.615, 1.1] {
        let (ia, ib) = (a.insertion_at(tau).unwrap(), b.insertion_at(tau).unwrap());
        for u in [SVector::from([-8.0]), SVector::from([2.5])] {
            worst = worst.max(relative(ia.mig(&u), ib.mig(&u)));
            worst = worst.max(relative(ia.mih(&u), ib.mih(&u)));
        }
        let (sa, sb) = (
            ia.second_order_action(1e-3).unwrap(),
            ib.second_order_action(1e-3).unwrap(),
        );
        worst = worst.max(relative(sa[0], sb[0]));
        worst = worst.max(relative(
            ia.first_order_action()[0],
            ib.first_order_action()[0],
        ));
    }
    println!("QuadraticCost closed forms vs num-dual: worst relative difference {worst:e}");
    assert!(worst < 1e-12, "{worst:e}");
}

/// The Hessian a `QuadraticCost` lends the adjoint pass in place
/// (`constant_state_cost_hessian`) is num-dual's Hessian of its ℓ, bit for bit, and the
/// one it returns with its gradient, whose gradient alone is that gradient — at states whose angle errors
/// wrap and at times of a moving reference (the quadrotor's circle), and for a cost
/// with an off-diagonal Q.
#[test]
fn the_constant_state_hessian_of_a_quadratic_cost_is_its_hessian_everywhere() {
    fn check<C: Cost<NX, NU> + Clone, const NX: usize, const NU: usize>(cost: &C) {
        let q = *cost
            .constant_state_cost_hessian()
            .expect("a quadratic ℓ has one");
        for j in 0..9 {
            let t = 0.37 * j as f64;
            let x = SVector::<f64, NX>::from_fn(|k, _| {
                4.0 * ((k as f64 + 1.0) * 0.913 + j as f64 * 1.37).sin()
            });
            let (_, by_ad) = ThroughAd(cost.clone()).state_cost_gradient_hessian(t, &x);
            assert_eq!(q, by_ad, "t = {t}, x = {x:?}");
            let (gradient, hessian) = cost.state_cost_gradient_hessian(t, &x);
            assert_eq!(hessian, q);
            assert_eq!(cost.state_cost_gradient(t, &x), gradient);
        }
        assert!(
            ThroughAd(cost.clone())
                .constant_state_cost_hessian()
                .is_none()
        );
    }
    let quadrotor = needle::models::Quadrotor::default();
    check(&needle::quadrotor::quadrotor_cost(
        &quadrotor,
        Some(needle::quadrotor::quadrotor_circle),
    ));
    check(&needle::paper::cart_pendulum_swing_up_cost(0.3));
    let coupled = QuadraticCost::new(
        needle::nalgebra::Matrix2::new(3.0, 0.5, 0.5, 1.0),
        SMatrix::from_element(0.2),
        needle::nalgebra::Matrix2::identity(),
        SVector::zeros(),
    )
    .unwrap()
    .with_angles(&[1])
    .unwrap();
    check::<_, 2, 1>(&coupled);
}

/// iLQR's adjoint gradient of its discretized objective, with a general cost and a
/// control reference, against central differences of that objective computed here.
#[test]
fn ilqr_gradient_with_a_general_cost_matches_finite_differences_of_its_objective() {
    let model = Acrobot::default();
    let cost = PseudoHuberUpright {
        delta: 0.3,
        u_ref: 0.5,
    };
    let (dt, n) = (0.01, 80);
    let horizon = Horizon::new(n as f64 * dt, dt).unwrap();
    let settings = IlqrSettings {
        max_iterations: 0,
        ..IlqrSettings::default()
    };
    let mut ilqr = Ilqr::new(model.clone(), cost.clone(), horizon, None)
        .unwrap()
        .with_settings(settings)
        .unwrap();
    let x0 = SVector::from([2.6, 0.3, -0.2, 0.1]);
    let controls: Vec<_> = (0..n)
        .map(|k| SVector::from([1.5 * (0.13 * k as f64).cos()]))
        .collect();
    ilqr.solve(&x0, Some(&controls)).unwrap();
    let gradient = ilqr.control_gradient();
    // Σ dt·(ℓ(t_k, x_k) + ½R(u_k − u_ref)²) + m(x_N), x by one RK4 step per dt.
    let objective = |us: &[SVector<f64, 1>]| {
        let mut x = x0;
        let mut j = 0.0;
        for (k, u) in us.iter().enumerate() {
            let d = u[0] - 0.5;
            j += dt * (cost.state_cost::<f64>(k as f64 * dt, &x) + 0.5 * 0.2 * d * d);
            let f = |y: &SVector<f64, 4>| model.dynamics(y, u);
            let k1 = f(&x);
            let k2 = f(&(x + k1 * (dt / 2.0)));
            let k3 = f(&(x + k2 * (dt / 2.0)));
            let k4 = f(&(x + k3 * dt));
            x += (k1 + (k2 + k3) * 2.0 + k4) * (dt / 6.0);
        }
        j + cost.terminal_cost::<f64>(n as f64 * dt, &x)
    };
    let h = 1e-6;
    let mut worst: f64 = 0.0;
    for k in [0, 7, 33, 60, 79] {
        let mut plus = controls.clone();
        let mut minus = controls.clone();
        plus[k][0] += h;
        minus[k][0] -= h;
        let fd = (objective(&plus) - objective(&minus)) / (2.0 * h);
        worst = worst.max((gradient[k][0] - fd).abs() / fd.abs().max(1e-6));
    }
    println!("iLQR gradient vs finite differences, general cost: worst relative {worst:e}");
    assert!(worst < 1e-6, "{worst:e}");
}

/// A cost that names its states and inputs is refused, with both lists, by a model
/// whose names differ.
#[test]
fn a_derived_cost_with_other_names_than_the_model_is_refused() {
    #[derive(Cost)]
    #[state(theta, omega, x, velocity)]
    #[input(a)]
    #[running(theta * theta)]
    #[control_weight(a = 1)]
    struct Misnamed;
    let horizon = Horizon::new(0.5, 0.01).unwrap();
    let expected = Error::NamesMismatch {
        what: "state",
        model: "theta, omega, x, v".into(),
        cost: "theta, omega, x, velocity".into(),
    };
    let model = CartPendulum::default();
    let rollout = Rollout::new(
        &model,
        &Misnamed,
        &horizon,
        SVector::zeros(),
        &Nominal::zero(&horizon),
    );
    assert_eq!(rollout.err(), Some(expected.clone()));
    let built = NeedleController::builder(CartPendulum::default(), Misnamed).build();
    assert_eq!(built.err(), Some(expected.clone()));
    assert!(expected.to_string().contains("theta, omega, x, velocity"));

    #[derive(Cost)]
    #[state(theta, omega, x, v)]
    #[input(force)]
    #[running(theta * theta)]
    #[control_weight(force = 1)]
    struct OtherInput;
    let built = Ilqr::new(CartPendulum::default(), OtherInput, horizon, None);
    assert_eq!(
        built.err(),
        Some(Error::NamesMismatch {
            what: "input",
            model: "a".into(),
            cost: "force".into(),
        })
    );
}

/// A hand-written cost whose R is not symmetric positive semidefinite, or whose ℓ or
/// m is not finite where it is evaluated, gets a typed error, never a panic.
#[test]
fn a_cost_with_a_bad_weight_or_a_non_finite_value_gets_a_typed_error() {
    struct Bad {
        r: f64,
        poison_at: f64,
    }
    impl Cost<4, 1> for Bad {
        fn state_cost<S: Scalar>(&self, _t: f64, x: &SVector<S, 4>) -> S {
            // ln of a negative number is NaN once θ passes `poison_at`.
            (S::from(self.poison_at) - x[0]).ln() + x[2] * x[2]
        }
        fn terminal_cost<S: Scalar>(&self, _t: f64, x: &SVector<S, 4>) -> S {
            x[0] * x[0]
        }
        fn control_weight(&self) -> SMatrix<f64, 1, 1> {
            SMatrix::from_element(self.r)
        }
    }
    let model = CartPendulum::default();
    for r in [-1.0, f64::NAN, f64::INFINITY] {
        let cost = Bad { r, poison_at: 10.0 };
        let err = NeedleController::builder(model.clone(), cost).build().err();
        assert!(
            matches!(err, Some(Error::InvalidWeight { which: "R", .. })),
            "R = {r}: {err:?}"
        );
    }
    // ℓ is NaN where θ > 0.5: the run starts at θ = 1.
    let mut controller = NeedleController::builder(
        model.clone(),
        Bad {
            r: 0.1,
            poison_at: 0.5,
        },
    )
    .horizon(0.5)
    .build()
    .unwrap();
    let err = controller.step(0.0, &SVector::from([1.0, 0.0, 0.0, 0.0]));
    assert!(
        matches!(
            err,
            Err(Error::Diverged {
                what: "running cost",
                ..
            })
        ),
        "{err:?}"
    );
    let mut ilqr = Ilqr::new(
        model,
        Bad {
            r: 0.1,
            poison_at: 0.5,
        },
        Horizon::new(0.5, 0.01).unwrap(),
        None,
    )
    .unwrap();
    let solved = ilqr.solve(&SVector::from([1.0, 0.0, 0.0, 0.0]), None);
    assert!(solved.is_err(), "{solved:?}");
}
