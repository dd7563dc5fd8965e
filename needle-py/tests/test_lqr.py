"""needle.Lqr: the hand-solved Riccati solution of the double integrator, the Riccati
residual of a bundled model with A and B from finite differences of its dynamics, typed
errors, pickling, and a controller that holds an unstable equilibrium over it."""

import pickle

import numpy as np
import pytest

import needle

DOUBLE_INTEGRATOR = needle.Model(states=["p", "v"], inputs=["f"], drift={"p": "v"}, fields={"f": {"v": "1.0"}})


@pytest.mark.parametrize("q1, q2, r", [(1.0, 1.0, 1.0), (4.0, 0.5, 0.1), (100.0, 3.0, 2.0)])
def test_the_double_integrator_has_the_hand_solved_gain(q1, q2, r):
    # p'' = f, Q = diag(q1, q2), R = r: P12 = sqrt(q1 r), P22 = sqrt(r (q2 + 2 P12)),
    # P11 = P12 P22 / r, K = (P12, P22) / r.
    cost = needle.QuadraticCost(np.diag([q1, q2]), [[r]], np.zeros((2, 2)))
    lqr = needle.Lqr.at_equilibrium(DOUBLE_INTEGRATOR, cost, [0.0, 0.0])
    p12 = np.sqrt(q1 * r)
    p22 = np.sqrt(r * (q2 + 2.0 * p12))
    np.testing.assert_allclose(lqr.gain, [[p12 / r, p22 / r]], rtol=1e-12)
    np.testing.assert_allclose(lqr.cost_to_go, [[p12 * p22 / r, p12], [p12, p22]], rtol=1e-12)


def jacobians(model, x, u, h=1e-6):
    a = np.column_stack([(model.dynamics(x + h * e, u) - model.dynamics(x - h * e, u)) / (2 * h)
                         for e in np.eye(len(x))])
    b = np.column_stack([(model.dynamics(x, u + h * e) - model.dynamics(x, u - h * e)) / (2 * h)
                         for e in np.eye(len(u))])
    return a, b


def test_the_cart_pendulum_lqr_solves_the_riccati_equation_of_its_finite_difference_linearization():
    model = needle.models.cart_pendulum()
    q, r = np.diag([20.0, 1.0, 5.0, 1.0]), np.array([[0.3]])
    cost = needle.QuadraticCost(q, r, np.zeros((4, 4)), angles=["theta"])
    lqr = needle.Lqr(model, cost, np.zeros(4))
    a, b = jacobians(model, np.zeros(4), np.zeros(1))
    p = lqr.cost_to_go
    residual = a.T @ p + p @ a - p @ b @ np.linalg.solve(r, b.T) @ p + q
    assert np.abs(residual).max() < 1e-5 * np.abs(q).max()
    assert np.linalg.eigvals(a - b @ lqr.gain).real.max() < 0
    assert lqr.angles == [0]
    x = np.array([2 * np.pi + 0.1, 0.0, 0.0, 0.0])  # the angle error wraps to 0.1
    np.testing.assert_allclose(lqr.control(x), -lqr.gain[:, 0] * 0.1, rtol=1e-12)


def test_bad_goals_and_gains_are_typed_errors():
    model = needle.models.cart_pendulum()
    cost = needle.QuadraticCost(np.eye(4), [[0.3]], np.zeros((4, 4)), angles=["theta"])
    with pytest.raises(needle.NeedleError) as e:
        needle.Lqr(model, cost, [0.5, 0.0, 0.0, 0.0])  # leaning: not an equilibrium
    assert e.value.kind == "NotEquilibrium"
    with pytest.raises(needle.NeedleError) as e:
        needle.Lqr(model, cost, [float("nan"), 0.0, 0.0, 0.0])
    assert e.value.kind == "NonFinite"
    with pytest.raises(needle.NeedleError) as e:
        needle.Lqr(model, needle.QuadraticCost(np.eye(4), [[0.0]], np.zeros((4, 4))), np.zeros(4))
    assert e.value.kind == "InvalidWeight"
    with pytest.raises(ValueError):
        needle.Lqr(model, cost, np.zeros(3))
    with pytest.raises(needle.NeedleError):
        needle.Lqr.from_gain([[np.inf, 0.0]], [0.0, 0.0])
    with pytest.raises(ValueError):
        needle.Lqr.from_gain([[1.0, 0.0]], [0.0, 0.0], angles=[2])
    two_states = needle.Lqr.from_gain([[1.0, 1.0]], [0.0, 0.0])
    with pytest.raises(ValueError, match="2 states"):
        needle.Controller(model, cost, default_policy=two_states)
    with pytest.raises(TypeError):
        needle.Controller(model, cost, default_policy="lqr")


def test_an_lqr_and_a_controller_over_it_pickle():
    model = needle.models.cart_pendulum()
    cost = needle.QuadraticCost(np.diag([20.0, 1.0, 5.0, 1.0]), [[0.3]], np.zeros((4, 4)), angles=["theta"])
    lqr = needle.Lqr(model, cost, np.zeros(4))
    again = pickle.loads(pickle.dumps(lqr))
    np.testing.assert_array_equal(again.gain, lqr.gain)
    assert again.angles == lqr.angles
    ctrl = needle.Controller(model, cost, horizon=0.5, dt=0.01, bounds=([-20.0], [20.0]), default_policy=lqr)
    copy = pickle.loads(pickle.dumps(ctrl))
    x0 = [0.3, 0.0, 0.0, 0.0]
    np.testing.assert_array_equal(copy.run(x0, 1.0).states, ctrl.run(x0, 1.0).states)


def test_the_plant_receives_the_lqr_where_no_action_is_stored_and_the_loop_holds_upright():
    # The pendubot: the zero default cannot hold it upright (static gains only); over
    # the LQR, with its cost-to-go as the terminal weight, the closed loop does, from a
    # 0.1 rad offset.
    model = needle.models.pendubot()
    upright = np.array([np.pi, 0.0, 0.0, 0.0])  # theta1 from hanging
    q = np.diag([10.0, 10.0, 1.0, 1.0])
    cost = needle.QuadraticCost(q, [[1.0]], np.zeros((4, 4)), target=upright, angles=[0, 1])
    lqr = needle.Lqr(model, cost, upright)
    cost = needle.QuadraticCost(q, [[1.0]], lqr.cost_to_go, target=upright, angles=[0, 1])
    ctrl = needle.Controller(model, cost, horizon=0.5, dt=0.01, bounds=([-15.0], [15.0]), default_policy=lqr)
    x0 = upright + [0.1, -0.1, 0.0, 0.0]
    report = ctrl.step(0.0, x0)
    if not report.accepted:
        np.testing.assert_allclose(ctrl.controls[0], np.clip(lqr.control(x0), -15, 15), rtol=1e-12)
    run = ctrl.run(x0, 5.0)
    assert np.abs(run.states[-1] - upright).max() < 1e-3
    open_loop = needle.Controller(model, cost, horizon=0.5, dt=0.01, bounds=([-15.0], [15.0])).run(x0, 5.0)
    miss = np.abs(np.remainder(open_loop.states[-1][:2] - upright[:2] + np.pi, 2 * np.pi) - np.pi).max()
    assert miss > 10 * np.abs(run.states[-1] - upright).max()


def pendubot_swing_up_lqr():
    """The pendubot, upright, the swing-up's Q = diag(20, 10, 1, 1) (R = 0.1, both angles
    wrapped) and the LQR at upright for them."""
    model = needle.models.pendubot()
    upright = np.array([np.pi, 0.0, 0.0, 0.0])
    q = np.diag([20.0, 10.0, 1.0, 1.0])
    running = needle.QuadraticCost(q, [[0.1]], np.zeros((4, 4)), target=upright, angles=[0, 1])
    return model, upright, q, needle.Lqr(model, running, upright)


def test_skipping_omega_on_negligible_steps_leaves_the_closed_loop_as_it_was():
    # The pendubot held upright over the LQR (second order, tau at the start of the
    # horizon): the steps that skip Omega report the first-order action, the plant
    # sees exactly what it sees when every step integrates Omega.
    model, upright, q, lqr = pendubot_swing_up_lqr()
    cost = needle.QuadraticCost(q, [[0.1]], lqr.cost_to_go, target=upright, angles=[0, 1])
    settings = dict(order=2, horizon=1.0, dt=0.01, bounds=([-15.0], [15.0]), application_time=0.0,
                    default_policy=lqr)
    x0 = upright + [0.25, -0.2, 0.5, 0.0]
    skipping = needle.Controller(model, cost, **settings).run(x0, 3.0)
    always = needle.Controller(model, cost, skip_omega_when_negligible=False, **settings).run(x0, 3.0)
    np.testing.assert_array_equal(skipping.states, always.states)
    np.testing.assert_array_equal(skipping.controls, always.controls)
    skipped = [r for r in skipping.reports if r.kind == "first_order"]
    assert skipped and all(r.mih == 0.0 and not r.accepted for r in skipped)
    assert all(r.kind == "second_order" for r in always.reports)


def test_a_gated_lqr_is_the_lqr_behind_the_written_out_gate_and_swings_the_pendubot_up():
    model, upright, q, lqr = pendubot_swing_up_lqr()
    gated = lqr.gated(1.0)
    assert lqr.gate is None and gated.gate == 1.0
    np.testing.assert_array_equal(gated.gain, lqr.gain)
    p, k = lqr.cost_to_go, lqr.gain
    for x in (upright + [0.01, -0.02, 0.0, 0.05], upright + [0.2, 0.1, -0.3, 0.2], np.zeros(4)):
        e = x - upright
        e[:2] = np.remainder(e[:2] + np.pi, 2 * np.pi) - np.pi
        w = np.exp(-((0.5 * e @ p @ e) / 1.0) ** 2)
        np.testing.assert_allclose(gated.control(x), -w * (k @ e), rtol=1e-12, atol=1e-300)
    # Hanging, V is far past the level: the gated law is off, the LQR is not.
    assert abs(gated.control(np.zeros(4))[0]) < 1e-12 < abs(lqr.control(np.zeros(4))[0])
    again = pickle.loads(pickle.dumps(gated))
    assert again.gate == 1.0
    np.testing.assert_array_equal(again.control(upright + 0.1), gated.control(upright + 0.1))
    for level in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(needle.NeedleError) as e:
            lqr.gated(level)
        assert e.value.kind == "InvalidArgument"
    # The swing-up from hanging behind the gate swings up and holds upright.
    run = pendubot_swing_up_over(gated).run([0.1, 0.0, 0.0, 0.0], 15.0)
    assert upright_miss(run.states[-1], upright) < 0.05


def pendubot_swing_up_over(policy):
    """A controller of the pendubot's swing-up from hanging over `policy` (needle second
    order, T = 1.2 s, the LQR's cost-to-go as P1)."""
    model, upright, q, lqr = pendubot_swing_up_lqr()
    cost = needle.QuadraticCost(q, [[0.1]], lqr.cost_to_go, target=upright, angles=[0, 1])
    settings = dict(order=2, horizon=1.2, dt=0.01, lam=0.01, bounds=([-15.0], [15.0]),
                    line_search={"kind": "duration", "initial": 0.3, "halvings": 12, "armijo": 1e-3})
    return needle.Controller(model, cost, default_policy=policy, **settings)


def upright_miss(x, upright):
    """The larger of the two wrapped angle errors from upright."""
    error = np.remainder(x[:2] - upright[:2] + np.pi, 2 * np.pi) - np.pi
    return np.abs(error).max()


def test_a_latched_gate_keeps_its_catch_and_a_reset_lets_go():
    model, upright, q, lqr = pendubot_swing_up_lqr()
    latched = lqr.gated(1.0).with_catch(10.0, 50.0)
    assert latched.catch == (10.0, 50.0, float("inf")) and latched.gate == 1.0
    assert lqr.gated(1.0).catch is None
    again = pickle.loads(pickle.dumps(latched))
    assert again.catch == latched.catch and "caught at V <= 10" in repr(again)
    # The law itself is the built gate's until a controller's step engages the latch.
    x = upright + [0.2, 0.1, -0.3, 0.2]
    np.testing.assert_array_equal(latched.control(x), lqr.gated(1.0).control(x))
    for bad in [(0.0, 1.0), (1.0, 0.0), (float("nan"), 1.0), (2.0, 1.0, 1.0), (1.0, 1.0, float("nan"))]:
        with pytest.raises(needle.NeedleError) as e:
            lqr.gated(1.0).with_catch(*bad)
        assert e.value.kind == "InvalidArgument", bad
    with pytest.raises(needle.NeedleError) as e:
        lqr.with_catch(10.0, 50.0)
    assert e.value.kind == "InvalidArgument"
    # Over the latched gate the swing-up holds upright, and its closed loop is not the
    # plain gate's (the latch engaged); after reset() the same run is the same loop.
    controller = pendubot_swing_up_over(latched)
    first = controller.run([0.1, 0.0, 0.0, 0.0], 15.0)
    assert upright_miss(first.states[-1], upright) < 0.05
    controller.reset()
    second = controller.run([0.1, 0.0, 0.0, 0.0], 15.0)
    np.testing.assert_array_equal(first.states, second.states)
    plain = pendubot_swing_up_over(lqr.gated(1.0)).run([0.1, 0.0, 0.0, 0.0], 15.0)
    assert not np.array_equal(plain.states, first.states)
