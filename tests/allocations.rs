//! A control step allocates nothing: a counting global allocator, 1000 receding-horizon
//! steps of the cart pendulum after warm-up, zero allocations. Only the allocations of
//! the thread that steps are counted (the test harness's own threads allocate now and
//! then: one run in a dozen saw 4 foreign allocations when all threads were counted).

use needle::models::CartPendulum;
use needle::nalgebra::{SMatrix, SVector, Vector4};
use needle::prelude::*;
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicUsize, Ordering};

struct Counting;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

thread_local! {
    /// Whether this thread's allocations are counted.
    static COUNTED: Cell<bool> = const { Cell::new(false) };
}

fn count() {
    if COUNTED.try_with(Cell::get).unwrap_or(false) {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
    }
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// How the state moves on between steps.
#[derive(Clone, Copy, Debug)]
enum Plant {
    /// An Euler step of the model: never the state the controller predicted, so every
    /// step simulates its rollout in full.
    Euler,
    /// The RK4 step the controller's own rollout takes, then `advance`: the state it
    /// predicted, so each step reuses that rollout (`reuse_rollout`, as in `run`; the
    /// tests in `tests/needle/rollout_reuse.rs` count the evaluations this saves).
    Predicted,
}

#[test]
fn a_control_step_does_not_allocate() {
    let cost = needle::paper::cart_pendulum_swing_up_cost(0.3);
    for (order, plant) in [
        (Order::First, Plant::Euler),
        (Order::Second, Plant::Euler),
        (Order::Second, Plant::Predicted),
    ] {
        let mut controller = NeedleController::builder(CartPendulum::default(), cost.clone())
            .order(order)
            .bounds(SVector::from([-20.0]), SVector::from([20.0]))
            .build()
            .unwrap();
        let mut x = Vector4::new(std::f64::consts::PI, 0.0, 0.0, 0.0);
        // Warm-up, then count: each step is followed by the state moving on, so the
        // steps are the real receding-horizon sequence (stepped here by hand).
        let mut step = |controller: &mut NeedleController<CartPendulum, 4, 1>, i: usize| {
            let report = controller.step(i as f64 * 0.01, &x).unwrap();
            let u = controller.controls()[0];
            match plant {
                Plant::Euler => x += controller.model().dynamics(&x, &u) * 0.01,
                Plant::Predicted => {
                    x = needle::core::derivatives::rk4_step(controller.model(), &x, &u, 0.01);
                    controller.advance();
                }
            }
            report.accepted
        };
        for i in 0..10 {
            step(&mut controller, i);
        }
        COUNTED.set(true);
        let before = ALLOCATIONS.load(Ordering::Relaxed);
        let mut accepted = 0;
        for i in 10..1010 {
            accepted += usize::from(step(&mut controller, i));
        }
        let allocations = ALLOCATIONS.load(Ordering::Relaxed) - before;
        COUNTED.set(false);
        assert_eq!(
            allocations, 0,
            "{order:?}, {plant:?}: {allocations} allocations in 1000 steps"
        );
        assert!(
            accepted > 100,
            "{order:?}, {plant:?}: the steps did real work ({accepted} accepted)"
        );
    }
}

/// The quadrotor's step (12 states, 4 inputs: projected Newton in the box minimization)
/// allocates nothing either, first and second order.
#[test]
fn a_quadrotor_step_does_not_allocate() {
    use needle::models::Quadrotor;
    for order in [Order::First, Order::Second] {
        let model = Quadrotor::default();
        let mut controller = needle::quadrotor::quadrotor_controller(
            order,
            needle::quadrotor::quadrotor_cost(&model, None),
        )
        .unwrap();
        let mut x = SVector::<f64, 12>::zeros();
        x[0] = 1.0;
        x[1] = 1.0;
        x[2] = -0.5;
        x[5] = 0.5;
        let mut accepted = 0;
        let mut before = 0;
        for i in 0..210 {
            if i == 10 {
                before = ALLOCATIONS.load(Ordering::Relaxed);
                COUNTED.set(true);
            }
            let report = controller.step(i as f64 * 0.01, &x).unwrap();
            accepted += usize::from(report.accepted && i >= 10);
            let u = controller.controls()[0];
            x = needle::core::derivatives::rk4_step(&model, &x, &u, 0.01);
            controller.advance();
        }
        COUNTED.set(false);
        let allocations = ALLOCATIONS.load(Ordering::Relaxed) - before;
        assert_eq!(
            allocations, 0,
            "{order:?}: {allocations} allocations in 200 steps"
        );
        assert!(
            accepted > 20,
            "{order:?}: the steps did real work ({accepted} accepted)"
        );
    }
}

/// MPPI's planning step and the single-shooting objective and gradient allocate
/// nothing after construction (the cart pendulum swing-up, K = 64).
#[test]
fn an_mppi_plan_and_a_single_shooting_gradient_do_not_allocate() {
    use needle::core::RecedingHorizon;
    use needle::core::baselines::{Mppi, MppiSettings, SingleShooting};
    let cost = needle::paper::cart_pendulum_swing_up_cost(0.3);
    let horizon = needle::core::Horizon::new(1.2, 0.01).unwrap();
    let bounds = Some((SVector::from([-20.0]), SVector::from([20.0])));
    let settings = MppiSettings {
        samples: 64,
        exploration: SVector::from([5.0]),
        ..MppiSettings::default()
    };
    let mut mppi = Mppi::new(
        CartPendulum::default(),
        cost.clone(),
        horizon,
        bounds,
        settings,
    )
    .unwrap();
    let mut shooting = SingleShooting::new(CartPendulum::default(), cost, horizon).unwrap();
    let controls = vec![0.5; shooting.variables()];
    let mut gradient = vec![0.0; shooting.variables()];
    let mut x = Vector4::new(std::f64::consts::PI, 0.0, 0.0, 0.0);
    mppi.plan(0.0, &x).unwrap();
    mppi.recede();
    COUNTED.set(true);
    let before = ALLOCATIONS.load(Ordering::Relaxed);
    for i in 1..51 {
        mppi.plan(i as f64 * 0.01, &x).unwrap();
        let u = mppi.planned_controls()[0];
        x = needle::core::derivatives::rk4_step(&CartPendulum::default(), &x, &u, 0.01);
        mppi.recede();
        shooting
            .objective_and_gradient(0.0, &x, &controls, &mut gradient)
            .unwrap();
    }
    let allocations = ALLOCATIONS.load(Ordering::Relaxed) - before;
    COUNTED.set(false);
    assert_eq!(
        allocations, 0,
        "{allocations} allocations in 50 plans and gradients"
    );
    assert!(gradient.iter().any(|g| *g != 0.0));
}

/// With a feedback default policy the step allocates nothing either: the pendubot
/// swing-up with an LQR at upright (affine) and the cart pendulum with a nonlinear,
/// time-varying law (its Hessian by num-dual), both orders.
#[test]
fn a_step_with_a_default_policy_does_not_allocate() {
    use needle::core::policy::{Catch, DefaultPolicy, Lqr};
    use needle::models::Pendubot;

    struct Swing;
    impl DefaultPolicy<4, 1> for Swing {
        fn control<S: Scalar>(&self, t: f64, x: &SVector<S, 4>) -> SVector<S, 1> {
            SVector::from([x[0].sin() * (-2.0 * (1.0 + 0.1 * t.sin())) - x[1] * x[3] * 0.1])
        }
    }

    fn count_steps<C>(
        mut controller: C,
        model: &impl ControlAffine<4, 1>,
        x0: Vector4<f64>,
    ) -> (usize, usize)
    where
        C: FnMut(f64, &Vector4<f64>) -> (bool, SVector<f64, 1>),
    {
        let mut x = x0;
        let (mut accepted, mut before) = (0, 0);
        for i in 0..210 {
            if i == 10 {
                before = ALLOCATIONS.load(Ordering::Relaxed);
                COUNTED.set(true);
            }
            let (was_accepted, u) = controller(i as f64 * 0.01, &x);
            accepted += usize::from(was_accepted && i >= 10);
            x = needle::core::derivatives::rk4_step(model, &x, &u, 0.01);
        }
        COUNTED.set(false);
        (ALLOCATIONS.load(Ordering::Relaxed) - before, accepted)
    }

    let weights = SMatrix::<f64, 4, 4>::from_diagonal(&Vector4::new(20.0, 10.0, 1.0, 1.0));
    let upright = Vector4::new(std::f64::consts::PI, 0.0, 0.0, 0.0);
    let cost = QuadraticCost::new(weights, SMatrix::<f64, 1, 1>::new(0.1), weights, upright)
        .unwrap()
        .with_angles(&[0, 1])
        .unwrap();
    let lqr = Lqr::at_equilibrium(&Pendubot::default(), &cost, upright, SVector::zeros()).unwrap();
    for order in [Order::First, Order::Second] {
        let mut pendubot = NeedleController::builder(Pendubot::default(), cost.clone())
            .order(order)
            .horizon(1.0)
            .bounds(SVector::from([-15.0]), SVector::from([15.0]))
            .default_policy(lqr.clone())
            .build()
            .unwrap();
        let (allocations, accepted) = count_steps(
            |t, x| {
                let report = pendubot.step(t, x).unwrap();
                let u = pendubot.controls()[0];
                pendubot.advance();
                (report.accepted, u)
            },
            &Pendubot::default(),
            Vector4::new(0.1, 0.0, 0.0, 0.0),
        );
        assert_eq!(
            allocations, 0,
            "pendubot, {order:?}: {allocations} allocations in 200 steps"
        );
        assert!(
            accepted > 20,
            "pendubot, {order:?}: the steps did real work ({accepted})"
        );

        let mut cart = NeedleController::builder(
            CartPendulum::default(),
            needle::paper::cart_pendulum_swing_up_cost(0.3),
        )
        .order(order)
        .bounds(SVector::from([-20.0]), SVector::from([20.0]))
        .default_policy(Swing)
        .build()
        .unwrap();
        let (allocations, accepted) = count_steps(
            |t, x| {
                let report = cart.step(t, x).unwrap();
                let u = cart.controls()[0];
                cart.advance();
                (report.accepted, u)
            },
            &CartPendulum::default(),
            Vector4::new(std::f64::consts::PI, 0.0, 0.0, 0.0),
        );
        assert_eq!(
            allocations, 0,
            "cart, {order:?}: {allocations} allocations in 200 steps"
        );
        assert!(
            accepted > 20,
            "cart, {order:?}: the steps did real work ({accepted})"
        );
    }
    /// The pendubot's controller that holds upright over `policy` (second order, T = 1 s).
    fn holding_over<P: DefaultPolicy<4, 1>>(
        cost: QuadraticCost<4, 1>,
        policy: P,
    ) -> NeedleController<Pendubot, 4, 1, QuadraticCost<4, 1>, P> {
        NeedleController::builder(Pendubot::default(), cost)
            .horizon(1.0)
            .bounds(SVector::from([-15.0]), SVector::from([15.0]))
            .default_policy(policy)
            .build()
            .unwrap()
    }
    /// One step from `x`, its report and the plant's control, and the horizon advanced.
    fn step_and_advance<P: DefaultPolicy<4, 1>>(
        controller: &mut NeedleController<Pendubot, 4, 1, QuadraticCost<4, 1>, P>,
        t: f64,
        x: &Vector4<f64>,
    ) -> (StepReport<1>, SVector<f64, 1>) {
        let report = controller.step(t, x).unwrap();
        let u = controller.controls()[0];
        controller.advance();
        (report, u)
    }
    let near_upright = upright + Vector4::new(0.05, -0.05, 0.0, 0.0);
    // Holding upright over the LQR with its cost-to-go as P₁, second-order steps skip Ω
    // (they report the first-order action): that path allocates nothing either.
    let holding_cost = cost
        .clone()
        .with_terminal_weight(*lqr.cost_to_go())
        .unwrap();
    let mut holding = holding_over(holding_cost, lqr.clone());
    let mut skipped = 0;
    let (allocations, _) = count_steps(
        |t, x| {
            let (report, u) = step_and_advance(&mut holding, t, x);
            skipped += usize::from(report.kind == ActionKind::FirstOrder);
            (report.accepted, u)
        },
        &Pendubot::default(),
        near_upright,
    );
    assert_eq!(
        allocations, 0,
        "pendubot holding: {allocations} allocations in 200 steps"
    );
    assert!(skipped > 100, "pendubot holding: {skipped} steps skipped Ω");

    // A latched gate engages and releases between steps (one measurement far off, at
    // the 100th step, releases it): neither allocates.
    let catch = Catch::new(10.0, 50.0, 1e3).unwrap();
    let latched = lqr.clone().gated(1.0).unwrap().with_catch(catch);
    let mut holding = holding_over(cost, latched);
    let (mut switches, mut caught, mut steps) = (0, false, 0);
    let far = upright + Vector4::new(1.5, 1.0, 2.0, 0.0);
    let (allocations, _) = count_steps(
        |t, x| {
            steps += 1;
            let measured = if steps == 100 { far } else { *x };
            let (report, u) = step_and_advance(&mut holding, t, &measured);
            if holding.policy().is_caught() != caught {
                caught = !caught;
                switches += usize::from(steps > 10);
            }
            (report.accepted, u)
        },
        &Pendubot::default(),
        near_upright,
    );
    assert_eq!(
        allocations, 0,
        "pendubot, latched gate: {allocations} allocations in 200 steps"
    );
    assert!(
        switches >= 2 && caught,
        "the latch switched {switches} times"
    );
}

/// A model and a cost read from text at run time step without allocating either: the
/// tapes evaluate on the stack.
#[test]
fn a_step_on_a_model_and_cost_read_from_text_does_not_allocate() {
    use needle::runtime::{RuntimeCost, RuntimeModel};
    let text = needle::models::derive_text("CartPendulum").unwrap();
    let model: RuntimeModel<4, 1> =
        RuntimeModel::parse(text, &[("m", 0.2), ("l", 1.0), ("b", 0.01), ("g", 9.81)]).unwrap();
    let cost: RuntimeCost<4, 1> = RuntimeCost::parse(
        "#[state(theta, omega, x, v)] #[input(a)]
         #[running(20.0 * (1.0 - cos(theta)) + 2.5 * x * x)]
         #[terminal(x * x)]
         #[control_weight(a = 0.3)]",
        &[],
    )
    .unwrap();
    for order in [Order::First, Order::Second] {
        let mut controller = NeedleController::builder(model.clone(), cost.clone())
            .order(order)
            .bounds(SVector::from([-20.0]), SVector::from([20.0]))
            .build()
            .unwrap();
        // Off the hanging equilibrium, where ℓ's gradient vanishes and a first-order
        // step has nothing to insert.
        let mut x = Vector4::new(3.0, 0.0, 0.0, 0.0);
        let mut accepted = 0;
        let mut before = 0;
        for i in 0..510 {
            if i == 10 {
                before = ALLOCATIONS.load(Ordering::Relaxed);
                COUNTED.set(true);
            }
            let report = controller.step(i as f64 * 0.01, &x).unwrap();
            accepted += usize::from(report.accepted && i >= 10);
            let u = controller.controls()[0];
            x = needle::core::derivatives::rk4_step(controller.model(), &x, &u, 0.01);
            controller.advance();
        }
        COUNTED.set(false);
        let allocations = ALLOCATIONS.load(Ordering::Relaxed) - before;
        assert_eq!(
            allocations, 0,
            "{order:?}: {allocations} allocations in 500 steps"
        );
        assert!(
            accepted > 50,
            "{order:?}: the steps did real work ({accepted} accepted)"
        );
    }
}

/// The quadrotor read from its own text (12 states, 4 inputs, the coloured Jacobian and
/// the per-pair tapes) steps without allocating either.
#[test]
fn a_step_on_the_quadrotor_read_from_text_does_not_allocate() {
    use needle::models::Quadrotor;
    use needle::runtime::RuntimeModel;
    let q = Quadrotor::default();
    let text = needle::models::derive_text("Quadrotor").unwrap();
    let parameters = q.text_parameters();
    let model: RuntimeModel<12, 4> = RuntimeModel::parse(text, &parameters).unwrap();
    for order in [Order::First, Order::Second] {
        let cost = needle::quadrotor::quadrotor_cost(&q, None);
        let bounds = needle::quadrotor::quadrotor_bounds(&q);
        let mut controller =
            needle::quadrotor::quadrotor_builder(model.clone(), bounds, order, cost)
                .build()
                .unwrap();
        let mut x = SVector::<f64, 12>::zeros();
        x[0] = 1.0;
        x[2] = -0.5;
        x[5] = 0.5;
        let (mut accepted, mut before) = (0, 0);
        for i in 0..110 {
            if i == 10 {
                before = ALLOCATIONS.load(Ordering::Relaxed);
                COUNTED.set(true);
            }
            let report = controller.step(i as f64 * 0.01, &x).unwrap();
            accepted += usize::from(report.accepted && i >= 10);
            let u = controller.controls()[0];
            x = needle::core::derivatives::rk4_step(controller.model(), &x, &u, 0.01);
            controller.advance();
        }
        COUNTED.set(false);
        let allocations = ALLOCATIONS.load(Ordering::Relaxed) - before;
        assert_eq!(
            allocations, 0,
            "{order:?}: {allocations} allocations in 100 steps"
        );
        assert!(
            accepted > 10,
            "{order:?}: the steps did real work ({accepted} accepted)"
        );
    }
}

/// A cost read from text of more states than the Python package's table (13, every
/// Hessian pair coupled: 91 pairs) takes its gradient and Hessian without allocating.
#[test]
fn a_dense_cost_of_13_states_read_from_text_evaluates_without_allocating() {
    use needle::runtime::RuntimeCost;
    let names: Vec<String> = (0..13).map(|k| format!("x{k}")).collect();
    let sum = names.join(" + ");
    let text = format!(
        "#[state({})] #[input(a)] #[running(exp(-({sum}) * ({sum}) / 10.0))] \
         #[terminal(({sum}) * ({sum}))] #[control_weight(a = 1.0)]",
        names.join(", ")
    );
    let cost: RuntimeCost<13, 1> = RuntimeCost::parse(&text, &[]).unwrap();
    let x = SVector::<f64, 13>::from_fn(|k, _| 0.1 * k as f64 - 0.4);
    let (_, warm) = cost.state_cost_gradient_hessian(0.0, &x);
    COUNTED.set(true);
    let before = ALLOCATIONS.load(Ordering::Relaxed);
    let mut hessians = [warm; 2];
    for _ in 0..10 {
        hessians = [
            cost.state_cost_gradient_hessian(0.0, &x).1,
            cost.terminal_cost_gradient_hessian(1.0, &x).1,
        ];
    }
    let allocations = ALLOCATIONS.load(Ordering::Relaxed) - before;
    COUNTED.set(false);
    assert_eq!(
        allocations, 0,
        "{allocations} allocations in 20 evaluations"
    );
    // The terminal cost (Σx)² has the Hessian 2 in every entry: all 91 pairs were there.
    assert!(
        hessians[1].iter().all(|h| (h - 2.0).abs() < 1e-12),
        "{}",
        hessians[1]
    );
}
