//! One receding-horizon control step (rollout, adjoints, actions at every grid time,
//! application-time search, line search) against the unit of work, one forward RK4
//! simulation of the same horizon with hand-written f64 dynamics; and the 10 s
//! closed-loop cart-pendulum inversion end to end.
//!
//! Every single-step benchmark times the full step, the nominal rollout simulated
//! (`reuse_rollout(false)`): a cloned warmed-up controller stepped at the state its
//! warm-up reached would otherwise reuse the rollout it predicted. The step that does
//! reuse it is timed on its own (`control_step_Second_reusing_rollout`), and the closed
//! loops run with the builder's default (reuse on) and, for comparison, without.
//!
//! `cargo bench --bench control_step`

mod chains;
#[path = "../examples/support/forward_by_hand.rs"]
mod forward_by_hand;
mod front;
#[path = "../examples/support/panoc.rs"]
#[allow(dead_code)]
mod panoc;
#[path = "../examples/support/quadrotor_by_hand.rs"]
mod quadrotor_by_hand;
mod thrusters;

use criterion::{BatchSize, BenchmarkId, Criterion, criterion_group, criterion_main};
use forward_by_hand::cart_forward_by_hand;
#[cfg(target_arch = "x86_64")]
use forward_by_hand::cart_forward_by_hand_avx2;
use needle::core::baselines::{Ilqr, IlqrSettings};
use needle::core::{NeedleControllerBuilder, PointDerivatives};
use needle::models::{CartPendulum, DiffDrive};
use needle::nalgebra::{SMatrix, SVector, Vector3, Vector4};
use needle::prelude::*;
use std::hint::black_box;

fn cart_cost() -> QuadraticCost<4, 1> {
    needle::paper::cart_pendulum_swing_up_cost(0.3)
}

/// The benchmarked cart-pendulum configuration: the swing-up cost, T = 1.2 s (unless
/// changed), dt = 0.01, λ₀ = 1e-3, |u| ≤ 20.
fn cart_builder<S: ControlAffine<4, 1>>(model: S) -> NeedleControllerBuilder<S, 4, 1> {
    NeedleController::builder(model, cart_cost())
        .horizon(1.2)
        .dt(0.01)
        .lambda(1e-3)
        .bounds(SVector::from([-20.0]), SVector::from([20.0]))
}

fn cart_controller(order: Order, reuse_rollout: bool) -> NeedleController<CartPendulum, 4, 1> {
    cart_builder(CartPendulum::default())
        .order(order)
        .reuse_rollout(reuse_rollout)
        .build()
        .unwrap()
}

/// The cart pendulum with hand-written derivatives (benchmark only): the same dynamics
/// as `needle::models::CartPendulum`, and `derivatives_at` / `weighted_hessian_at`
/// written out, so the control step runs without num-dual.
#[derive(Clone)]
struct CartPendulumByHand(CartPendulum);

impl ControlAffine<4, 1> for CartPendulumByHand {
    const STATE_NAMES: [&'static str; 4] = CartPendulum::STATE_NAMES;
    const INPUT_NAMES: [&'static str; 1] = CartPendulum::INPUT_NAMES;
    fn drift<S: Scalar>(&self, x: &SVector<S, 4>) -> SVector<S, 4> {
        self.0.drift(x)
    }
    fn fields<S: Scalar>(&self, x: &SVector<S, 4>) -> SMatrix<S, 4, 1> {
        self.0.fields(x)
    }
    fn derivatives_at(&self, x: &SVector<f64, 4>) -> PointDerivatives<4, 1> {
        let CartPendulum { m, l, b, g } = self.0;
        let (s, c) = x[0].sin_cos();
        let damping = b / (m * l * l);
        let mut dg = SMatrix::<f64, 4, 4>::zeros();
        dg[(0, 1)] = 1.0;
        dg[(1, 0)] = g * c / l;
        dg[(1, 1)] = -damping;
        dg[(2, 3)] = 1.0;
        let mut dh = SMatrix::<f64, 4, 4>::zeros();
        dh[(1, 0)] = -s / l;
        PointDerivatives {
            drift: Vector4::new(x[1], g * s / l - damping * x[1], x[3], 0.0),
            fields: SMatrix::<f64, 4, 1>::new(0.0, c / l, 0.0, 1.0),
            drift_jacobian: dg,
            field_jacobians: [dh],
        }
    }
    fn pair_second_derivatives_at(
        &self,
        x: &SVector<f64, 4>,
        pairs: &[(usize, usize)],
        out: &mut [f64],
    ) {
        let (s, c) = x[0].sin_cos();
        out.fill(0.0);
        for (p, &pair) in pairs.iter().enumerate() {
            if pair == (0, 0) {
                // ∂²/∂θ² of g₁ = g·sin θ/l and of h₁ = cos θ/l.
                out[p * 8 + 1] = -self.0.g * s / self.0.l;
                out[p * 8 + 4 + 1] = -c / self.0.l;
            }
        }
    }
}

/// One control step of a clone of `controller` from `x` at time `t`, as benchmark `name`.
fn bench_step<S, C, P, const NX: usize, const NU: usize>(
    group: &mut criterion::BenchmarkGroup<'_, criterion::measurement::WallTime>,
    name: impl Into<String>,
    controller: &NeedleController<S, NX, NU, C, P>,
    t: f64,
    x: &SVector<f64, NX>,
) where
    S: ControlAffine<NX, NU> + Clone,
    C: Cost<NX, NU> + Clone,
    P: DefaultPolicy<NX, NU> + Clone,
{
    group.bench_function(name.into(), |b| {
        b.iter_batched_ref(
            || controller.clone(),
            |c| c.step(t, black_box(x)).unwrap(),
            BatchSize::SmallInput,
        )
    });
}

fn warmed<S: ControlAffine<NX, NU> + Clone, const NX: usize, const NU: usize>(
    mut controller: NeedleController<S, NX, NU>,
    x0: SVector<f64, NX>,
    seconds: f64,
) -> (NeedleController<S, NX, NU>, SVector<f64, NX>) {
    let run = controller.run(x0, seconds).unwrap();
    let x = *run.states.last().unwrap();
    (controller, x)
}

fn second_order_cart<S: ControlAffine<4, 1>>(model: S) -> NeedleController<S, 4, 1> {
    cart_builder(model)
        .order(Order::Second)
        .reuse_rollout(false)
        .build()
        .unwrap()
}

fn ad_overhead(c: &mut Criterion) {
    let x0 = Vector4::new(std::f64::consts::PI, 0.0, 0.0, 0.0);
    let (ad, x) = warmed(second_order_cart(CartPendulum::default()), x0, 1.0);
    let (by_hand, x_hand) = warmed(
        second_order_cart(CartPendulumByHand(CartPendulum::default())),
        x0,
        1.0,
    );
    assert_eq!(x, x_hand, "the twin must follow the same trajectory");
    let mut group = c.benchmark_group("ad_overhead_cart_pendulum_step_Second");
    bench_step(&mut group, "num_dual", &ad, 1.0, &x);
    bench_step(&mut group, "hand_written_twin", &by_hand, 1.0, &x);
    group.finish();
}

/// The quadratic swing-up cost through the generic interface only (ℓ and m over any
/// scalar): every derivative from num-dual, as for a cost a user writes.
#[derive(Clone)]
struct QuadraticThroughAd(QuadraticCost<4, 1>);

impl Cost<4, 1> for QuadraticThroughAd {
    fn state_cost<S: Scalar>(&self, t: f64, x: &SVector<S, 4>) -> S {
        self.0.state_cost(t, x)
    }
    fn terminal_cost<S: Scalar>(&self, t: f64, x: &SVector<S, 4>) -> S {
        self.0.terminal_cost(t, x)
    }
    fn control_weight(&self) -> SMatrix<f64, 1, 1> {
        *self.0.r()
    }
    fn is_time_invariant(&self) -> bool {
        true
    }
}

/// The swing-up cost of Figs. 8 and 10 written with the derive macro: ½·20·wrap(θ)² +
/// ½·5·x², m = ½·0.1·wrap(θ)² + ½·5·x², R = 0.3 — the same functional as
/// `cart_cost()`, its derivatives by num-dual on the structural Hessian pairs.
#[derive(Cost, Clone)]
#[state(theta, omega, x, v)]
#[input(a)]
#[running(10.0 * powi(wrap(theta), 2) + 2.5 * x * x)]
#[terminal(0.05 * powi(wrap(theta), 2) + 2.5 * x * x)]
#[control_weight(a = 0.3)]
struct DerivedSwingUp;

/// One second-order step of the cart pendulum with the swing-up cost in closed form
/// (`QuadraticCost`), the same cost through num-dual (dense Hessians) and derived
/// (Hessians on the structural pairs), and the energy-shaped derived cost
/// of `cart_pendulum -- energy`, each warmed 1 s into its swing-up and stepped from the
/// closed-form run's state.
fn generic_cost(c: &mut Criterion) {
    fn build<C: Cost<4, 1>>(cost: C) -> NeedleController<CartPendulum, 4, 1, C> {
        NeedleController::builder(CartPendulum::default(), cost)
            .horizon(1.2)
            .dt(0.01)
            .lambda(1e-3)
            .bounds(SVector::from([-20.0]), SVector::from([20.0]))
            .reuse_rollout(false)
            .build()
            .unwrap()
    }
    let x0 = Vector4::new(std::f64::consts::PI, 0.0, 0.0, 0.0);
    let (closed, x) = warmed(second_order_cart(CartPendulum::default()), x0, 1.0);
    let mut through_ad = build(QuadraticThroughAd(cart_cost()));
    through_ad.run(x0, 1.0).unwrap();
    let mut derived = build(DerivedSwingUp);
    derived.run(x0, 1.0).unwrap();
    let mut energy = build(needle::energy::CartPendulumEnergy::default());
    energy
        .run(
            Vector4::new(needle::energy::ENERGY_THETA0, 0.0, 0.0, 0.0),
            1.0,
        )
        .unwrap();
    let mut group = c.benchmark_group("cost_cart_pendulum_step_Second");
    bench_step(&mut group, "quadratic_closed_form", &closed, 1.0, &x);
    bench_step(
        &mut group,
        "quadratic_through_num_dual",
        &through_ad,
        1.0,
        &x,
    );
    bench_step(&mut group, "quadratic_derived", &derived, 1.0, &x);
    bench_step(&mut group, "energy_derived", &energy, 1.0, &x);
    group.finish();
}

fn ilqr(c: &mut Criterion) {
    let x0 = Vector4::new(std::f64::consts::PI, 0.0, 0.0, 0.0);
    let (_, x) = warmed(cart_controller(Order::Second, true), x0, 1.0);
    let bounds = Some((SVector::from([-20.0]), SVector::from([20.0])));
    let mut warm = Ilqr::new(
        CartPendulum::default(),
        cart_cost(),
        needle::core::Horizon::new(1.2, 0.01).unwrap(),
        bounds,
    )
    .unwrap()
    .with_settings(IlqrSettings {
        max_iterations: 5,
        ..IlqrSettings::default()
    })
    .unwrap();
    warm.solve(&x, None).unwrap();
    let mut group = c.benchmark_group("cart_pendulum_T1.2_dt0.01");
    for iterations in [1usize, 2] {
        let name = if iterations == 1 {
            "ilqr_iteration".to_owned()
        } else {
            format!("ilqr_mpc_step_{iterations}_iterations")
        };
        group.bench_function(name, |b| {
            b.iter_batched_ref(
                || (warm.clone(), Vec::with_capacity(8)),
                |(solver, log)| {
                    solver
                        .mpc_step(1.0, black_box(&x), iterations, log)
                        .unwrap()
                },
                BatchSize::SmallInput,
            )
        });
    }
    group.finish();
}

fn scaling_in_steps(c: &mut Criterion) {
    let x0 = Vector4::new(std::f64::consts::PI, 0.0, 0.0, 0.0);
    // As configured (the line search simulates 1 to 3 candidates, depending on the
    // state reached), and with exactly one candidate from τ = 0: the work of one step
    // without the line search's variation.
    for one_candidate in [false, true] {
        let name = if one_candidate {
            "scaling_steps_cart_pendulum_Second_one_candidate"
        } else {
            "scaling_steps_cart_pendulum_Second"
        };
        let mut group = c.benchmark_group(name);
        for steps in [60usize, 120, 240, 480, 960] {
            let mut builder = cart_builder(CartPendulum::default())
                .horizon(steps as f64 * 0.01)
                .reuse_rollout(false);
            if one_candidate {
                builder = builder
                    .application_time(ApplicationTime::Fixed(0.0))
                    .line_search(LineSearch::Duration {
                        initial: 0.1,
                        halvings: 0,
                        armijo: 1e-3,
                    });
            }
            let (warm, x) = warmed(builder.build().unwrap(), x0, 1.0);
            group.bench_with_input(BenchmarkId::from_parameter(steps), &steps, |b, _| {
                b.iter_batched_ref(
                    || warm.clone(),
                    |c| c.step(1.0, black_box(&x)).unwrap(),
                    BatchSize::SmallInput,
                )
            });
        }
        group.finish();
    }
}

fn chain_step<S: ControlAffine<NX, 1> + Clone, const NX: usize>(
    group: &mut criterion::BenchmarkGroup<'_, criterion::measurement::WallTime>,
    model: S,
) {
    let cost = QuadraticCost::new(
        SMatrix::<f64, NX, NX>::identity(),
        SMatrix::<f64, 1, 1>::new(0.1),
        SMatrix::<f64, NX, NX>::identity(),
        SVector::zeros(),
    )
    .unwrap();
    let controller = NeedleController::builder(model, cost)
        .horizon(1.2)
        .dt(0.01)
        .lambda(1e-3)
        .bounds(SVector::from([-20.0]), SVector::from([20.0]))
        .reuse_rollout(false)
        .build()
        .unwrap();
    let x0 = SVector::<f64, NX>::from_fn(|k, _| if k < NX / 2 { 0.5 } else { 0.0 });
    let (warm, x) = warmed(controller, x0, 0.2);
    group.bench_with_input(BenchmarkId::from_parameter(NX), &NX, |b, _| {
        b.iter_batched_ref(
            || warm.clone(),
            |c| c.step(1.0, black_box(&x)).unwrap(),
            BatchSize::SmallInput,
        )
    });
}

fn scaling_in_states(c: &mut Criterion) {
    let mut group = c.benchmark_group("scaling_states_chain_Second_T1.2");
    chain_step(&mut group, chains::Chain2::default());
    chain_step(&mut group, chains::Chain4::default());
    chain_step(&mut group, chains::Chain8::default());
    chain_step(&mut group, chains::Chain16::default());
    chain_step(&mut group, chains::Chain32::default());
    group.finish();
}

fn bench(c: &mut Criterion) {
    let x0 = Vector4::new(std::f64::consts::PI, 0.0, 0.0, 0.0);
    let mut group = c.benchmark_group("cart_pendulum_T1.2_dt0.01");
    let controls = vec![0.5; 120];
    group.bench_function("forward_rk4_by_hand", |b| {
        b.iter(|| cart_forward_by_hand(black_box(x0), black_box(&controls), 0.01))
    });
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        group.bench_function("forward_rk4_by_hand_avx2", |b| {
            // SAFETY: AVX2 was detected just above.
            b.iter(|| unsafe {
                cart_forward_by_hand_avx2(black_box(x0), black_box(&controls), 0.01)
            })
        });
    }
    let steps = [
        ("control_step_First", Order::First, false),
        ("control_step_Second", Order::Second, false),
        ("control_step_Second_reusing_rollout", Order::Second, true),
    ];
    for (name, order, reuse) in steps {
        // Warm up 1 s of the swing-up so the default control is realistic.
        let (warm, x) = warmed(cart_controller(order, reuse), x0, 1.0);
        bench_step(&mut group, name, &warm, 1.0, &x);
    }
    for (name, reuse) in [
        ("closed_loop_10s_Second", true),
        ("closed_loop_10s_Second_without_reuse", false),
    ] {
        group.bench_function(name, |b| {
            b.iter(|| {
                cart_controller(Order::Second, reuse)
                    .run(black_box(x0), 10.0)
                    .unwrap()
            })
        });
    }
    group.finish();

    let mut group = c.benchmark_group("diff_drive_T0.5_dt0.01");
    let cost = QuadraticCost::new(
        SMatrix::<f64, 3, 3>::from_diagonal(&Vector3::new(10.0, 10.0, 1000.0)),
        SMatrix::<f64, 2, 2>::identity() * 0.5,
        SMatrix::<f64, 3, 3>::zeros(),
        Vector3::new(800.0, 1100.0, 0.0),
    )
    .unwrap()
    .with_angles(&[2])
    .unwrap();
    for order in [Order::First, Order::Second] {
        let mut warmed = NeedleController::builder(DiffDrive::paper_millimetres(), cost.clone())
            .order(order)
            .horizon(0.5)
            .dt(0.01)
            .lambda(0.1)
            .build()
            .unwrap();
        let run = warmed.run(Vector3::zeros(), 1.0).unwrap();
        let x = *run.states.last().unwrap();
        bench_step(
            &mut group,
            format!("control_step_{order:?}"),
            &warmed,
            1.0,
            &x,
        );
    }
    group.finish();
}

/// The 10 s swing-up under the line-search choices: the plain halving search and the
/// model-guided one at several trust factors (4 is the default).
fn line_search_choices(c: &mut Criterion) {
    let x0 = Vector4::new(std::f64::consts::PI, 0.0, 0.0, 0.0);
    let mut group = c.benchmark_group("closed_loop_10s_Second_line_search");
    let plain = LineSearch::Duration {
        initial: 0.1,
        halvings: 12,
        armijo: 1e-3,
    };
    let guided = |trust: f64| LineSearch::ModelGuidedDuration {
        initial: 0.1,
        halvings: 12,
        armijo: 1e-3,
        trust,
    };
    let choices = [
        ("duration".to_owned(), plain),
        ("guided_trust_1".to_owned(), guided(1.0)),
        ("guided_trust_2".to_owned(), guided(2.0)),
        ("guided_trust_4".to_owned(), guided(4.0)),
        ("guided_trust_8".to_owned(), guided(8.0)),
    ];
    for (name, line_search) in choices {
        let controller = cart_builder(CartPendulum::default())
            .line_search(line_search)
            .build()
            .unwrap();
        group.bench_function(name, |b| {
            b.iter_batched_ref(
                || controller.clone(),
                |c| c.run(black_box(x0), 10.0).unwrap(),
                BatchSize::SmallInput,
            )
        });
    }
    group.finish();
}

/// The quadrotor (12 states, 4 inputs), T = 1 s, dt = 0.01: one hand-written forward
/// RK4 simulation of the horizon (the unit) and one control step of each order, warmed
/// 1 s into the hover from (1, 1, −0.5) m with yaw 0.5 rad.
fn quadrotor(c: &mut Criterion) {
    use needle::models::Quadrotor;
    let model = Quadrotor::default();
    let mut group = c.benchmark_group("quadrotor_T1_dt0.01");
    let x0 = [
        0.1, -0.2, 0.3, 0.05, -0.04, 0.3, 0.1, 0.0, -0.1, 0.2, -0.1, 0.05,
    ];
    let u = [model.hover_thrust(), 0.001, -0.001, 0.0005];
    group.bench_function("forward_rk4_by_hand", |b| {
        b.iter(|| quadrotor_by_hand::forward_by_hand(&model, black_box(&x0), &u))
    });
    let mut start = SVector::<f64, 12>::zeros();
    start[0] = 1.0;
    start[1] = 1.0;
    start[2] = -0.5;
    start[5] = 0.5;
    for order in [Order::First, Order::Second] {
        let controller = needle::quadrotor::quadrotor_controller(
            order,
            needle::quadrotor::quadrotor_cost(&model, None),
        )
        .unwrap();
        let (warm, x) = warmed(controller, start, 1.0);
        bench_step(
            &mut group,
            format!("control_step_{order:?}"),
            &warm,
            1.0,
            &x,
        );
    }
    group.finish();
}

/// A step over an LQR default policy beside the same step over the open-loop default,
/// from the same state: the open-loop controller's closed loop for 1 s from the
/// benchmark's start, the policy's controller stepped along the same measured states
/// (so each holds its own stored actions), neither reusing its predicted rollout (the
/// open-loop one would, at its own state, and the policy's would not). Quadrotor: [`needle::quadrotor::
/// hovering_controller`] against [`needle::quadrotor::quadrotor_controller`] with the
/// hover's application time, from the hover start; cart pendulum: the benchmarked cart configuration with and without the
/// LQR at upright (P₁ = its cost-to-go for both), 1 s into the swing-up. How many
/// durations each step simulates is printed once (it differs between the two).
fn policy_overhead(c: &mut Criterion) {
    use needle::core::policy::Lqr;
    use needle::models::Quadrotor;
    fn warmed_alike<S, C, P, const NX: usize, const NU: usize>(
        mut open: NeedleController<S, NX, NU, C>,
        mut policy: NeedleController<S, NX, NU, C, P>,
        x0: SVector<f64, NX>,
        seconds: f64,
    ) -> (
        NeedleController<S, NX, NU, C>,
        NeedleController<S, NX, NU, C, P>,
        SVector<f64, NX>,
    )
    where
        S: ControlAffine<NX, NU> + Clone,
        C: Cost<NX, NU> + Clone,
        P: DefaultPolicy<NX, NU> + Clone,
    {
        let run = open.run(x0, seconds).unwrap();
        for (k, x) in run.states[..run.states.len() - 1].iter().enumerate() {
            policy.step(run.times[k], x).unwrap();
            policy.advance();
        }
        (open, policy, *run.states.last().unwrap())
    }
    fn trials<S, C, P, const NX: usize, const NU: usize>(
        c: &NeedleController<S, NX, NU, C, P>,
        t: f64,
        x: &SVector<f64, NX>,
    ) -> u32
    where
        S: ControlAffine<NX, NU> + Clone,
        C: Cost<NX, NU> + Clone,
        P: DefaultPolicy<NX, NU> + Clone,
    {
        c.clone().step(t, x).unwrap().line_search_trials
    }
    /// Both controllers warmed alike from `x0` for 1 s, their candidates printed, and
    /// one step of each benchmarked from the same state: as built, and again with the
    /// same work — one line-search candidate of the same duration each, no negligible
    /// test — so that the pair differs by the policy alone (the rollouts' μ, the
    /// closed-loop adjoint terms), not by how many durations each line search tries.
    fn side_by_side<S, C, P, const NX: usize, const NU: usize>(
        group: &mut criterion::BenchmarkGroup<'_, criterion::measurement::WallTime>,
        model: &str,
        order: Order,
        open: NeedleControllerBuilder<S, NX, NU, C>,
        policy: NeedleControllerBuilder<S, NX, NU, C, P>,
        x0: SVector<f64, NX>,
    ) where
        S: ControlAffine<NX, NU> + Clone,
        C: Cost<NX, NU> + Clone,
        P: DefaultPolicy<NX, NU> + Clone,
    {
        let one_candidate = LineSearch::Duration {
            initial: 0.05,
            halvings: 0,
            armijo: 0.0,
        };
        let pairs = [
            ("", open.clone().build(), policy.clone().build()),
            (
                "_one_candidate",
                open.line_search(one_candidate)
                    .negligible_decrease(0.0)
                    .build(),
                policy
                    .line_search(one_candidate)
                    .negligible_decrease(0.0)
                    .build(),
            ),
        ];
        for (suffix, open, policy) in pairs {
            let (open, policy, x) = warmed_alike(open.unwrap(), policy.unwrap(), x0, 1.0);
            eprintln!(
                "{model} {order:?}{suffix}: durations simulated, open-loop default {}, LQR default {}",
                trials(&open, 1.0, &x),
                trials(&policy, 1.0, &x)
            );
            bench_step(
                group,
                format!("{order:?}_open_loop_default{suffix}"),
                &open,
                1.0,
                &x,
            );
            bench_step(
                group,
                format!("{order:?}_lqr_default{suffix}"),
                &policy,
                1.0,
                &x,
            );
        }
    }
    let mut group = c.benchmark_group("policy_overhead_quadrotor_T1_dt0.01");
    let model = Quadrotor::default();
    let mut start = SVector::<f64, 12>::zeros();
    start[0] = 1.0;
    start[1] = 1.0;
    start[2] = -0.5;
    start[5] = 0.5;
    for order in [Order::First, Order::Second] {
        let open = needle::quadrotor::quadrotor_builder(
            model.clone(),
            needle::quadrotor::quadrotor_bounds(&model),
            order,
            needle::quadrotor::quadrotor_cost(&model, None),
        )
        .application_time(needle::quadrotor::HOVER_APPLICATION_TIME)
        .reuse_rollout(false);
        let policy = needle::quadrotor::hovering_builder(order)
            .unwrap()
            .reuse_rollout(false);
        side_by_side(&mut group, "quadrotor", order, open, policy, start);
    }
    group.finish();
    let mut group = c.benchmark_group("policy_overhead_cart_pendulum_T1.2_dt0.01");
    let cart = CartPendulum::default();
    let lqr = Lqr::at_equilibrium(&cart, &cart_cost(), SVector::zeros(), SVector::zeros()).unwrap();
    let swing_up = cart_cost();
    let cost = QuadraticCost::new(
        *swing_up.q(),
        *swing_up.r(),
        *lqr.cost_to_go(),
        SVector::zeros(),
    )
    .unwrap()
    .with_angles(&[0])
    .unwrap();
    let x0 = Vector4::new(std::f64::consts::PI, 0.0, 0.0, 0.0);
    for order in [Order::First, Order::Second] {
        let builder = || {
            NeedleController::builder(cart.clone(), cost.clone())
                .order(order)
                .horizon(1.2)
                .dt(0.01)
                .lambda(1e-3)
                .bounds(SVector::from([-20.0]), SVector::from([20.0]))
                .reuse_rollout(false)
        };
        let policy = builder().default_policy(lqr.clone());
        side_by_side(&mut group, "cart pendulum", order, builder(), policy, x0);
    }
    group.finish();
}

/// The same models read from text at run time against the derived ones, side by side:
/// one control step of the cart pendulum (1 s into the swing-up) and of the quadrotor
/// (1 s into the hover), both orders.
fn runtime_models(c: &mut Criterion) {
    use needle::models::Quadrotor;
    use needle::runtime::RuntimeModel;
    let cart_text = needle::models::derive_text("CartPendulum").unwrap();
    let p = CartPendulum::default();
    let cart: RuntimeModel<4, 1> = RuntimeModel::parse(cart_text, &p.text_parameters()).unwrap();
    let mut group = c.benchmark_group("runtime_model_cart_pendulum_T1.2_dt0.01");
    let x0 = Vector4::new(std::f64::consts::PI, 0.0, 0.0, 0.0);
    for order in [Order::First, Order::Second] {
        let (derived, x) = warmed(
            cart_builder(CartPendulum::default())
                .order(order)
                .build()
                .unwrap(),
            x0,
            1.0,
        );
        let (text, x_text) = warmed(
            cart_builder(cart.clone()).order(order).build().unwrap(),
            x0,
            1.0,
        );
        assert!((x - x_text).amax() < 1e-9, "the same closed loop");
        bench_step(&mut group, format!("derived_{order:?}"), &derived, 1.0, &x);
        bench_step(
            &mut group,
            format!("runtime_{order:?}"),
            &text,
            1.0,
            &x_text,
        );
    }
    group.finish();
    let q = Quadrotor::default();
    let quad_text = needle::models::derive_text("Quadrotor").unwrap();
    let parameters = q.text_parameters();
    let quad: RuntimeModel<12, 4> = RuntimeModel::parse(quad_text, &parameters).unwrap();
    let mut group = c.benchmark_group("runtime_model_quadrotor_T1_dt0.01");
    let mut start = SVector::<f64, 12>::zeros();
    start[0] = 1.0;
    start[1] = 1.0;
    start[2] = -0.5;
    start[5] = 0.5;
    let bounds = needle::quadrotor::quadrotor_bounds(&q);
    for order in [Order::First, Order::Second] {
        let cost = || needle::quadrotor::quadrotor_cost(&q, None);
        let (derived, x) = warmed(
            needle::quadrotor::quadrotor_builder(q.clone(), bounds, order, cost())
                .build()
                .unwrap(),
            start,
            1.0,
        );
        let (text, x_text) = warmed(
            needle::quadrotor::quadrotor_builder(quad.clone(), bounds, order, cost())
                .build()
                .unwrap(),
            start,
            1.0,
        );
        assert!((x - x_text).amax() < 1e-9, "the same closed loop");
        bench_step(&mut group, format!("derived_{order:?}"), &derived, 1.0, &x);
        bench_step(
            &mut group,
            format!("runtime_{order:?}"),
            &text,
            1.0,
            &x_text,
        );
    }
    group.finish();
}

/// One second-order step of [`thrusters`]' body with NU = 1, 2, 4, 8 inputs (T = 1 s,
/// dt = 0.01, |u| ≤ 1, quadratic cost to the origin), warmed 0.5 s from (1, −0.5, 0.3):
/// the growth of the step in the number of inputs.
fn scaling_in_inputs(c: &mut Criterion) {
    fn step<M: ControlAffine<6, NU> + Clone, const NU: usize>(
        group: &mut criterion::BenchmarkGroup<'_, criterion::measurement::WallTime>,
        model: M,
    ) {
        let cost = QuadraticCost::new(
            SMatrix::<f64, 6, 6>::identity(),
            SMatrix::<f64, NU, NU>::identity() * 0.1,
            SMatrix::<f64, 6, 6>::identity(),
            SVector::zeros(),
        )
        .unwrap();
        let controller = NeedleController::builder(model, cost)
            .horizon(1.0)
            .dt(0.01)
            .bounds(SVector::repeat(-1.0), SVector::repeat(1.0))
            .reuse_rollout(false)
            .build()
            .unwrap();
        let x0 = SVector::from([1.0, -0.5, 0.3, 0.0, 0.0, 0.0]);
        let (warm, x) = warmed(controller, x0, 0.5);
        group.bench_with_input(BenchmarkId::from_parameter(NU), &NU, |b, _| {
            b.iter_batched_ref(
                || warm.clone(),
                |c| c.step(0.5, black_box(&x)).unwrap(),
                BatchSize::SmallInput,
            )
        });
    }
    let mut group = c.benchmark_group("scaling_inputs_thrusters_Second_T1");
    step(&mut group, thrusters::Thrusters1 { c: 0.2 });
    step(&mut group, thrusters::Thrusters2 { c: 0.2 });
    step(&mut group, thrusters::Thrusters4 { c: 0.2 });
    step(&mut group, thrusters::Thrusters8 { c: 0.2 });
    group.finish();
}

criterion_group!(
    benches,
    bench,
    runtime_models,
    front::peers,
    quadrotor,
    policy_overhead,
    scaling_in_inputs,
    line_search_choices,
    ad_overhead,
    generic_cost,
    ilqr,
    scaling_in_steps,
    scaling_in_states
);
criterion_main!(benches);
