"""Every exception path, and pickling."""

import math
import pickle

import numpy as np
import pytest

import needle

PENDULUM = """
#[state(theta, omega)]
#[input(u)]
#[drift(theta = omega, omega = -g * sine(theta))]
#[field(u: omega = 1.0)]
"""


def test_a_bad_expression_is_a_model_error_at_its_place():
    with pytest.raises(needle.ModelError) as info:
        needle.Model.parse(PENDULUM, {"g": 9.81})
    e = info.value
    assert (e.line, e.column, e.text) == (4, 37, "sine")
    assert "unknown function `sine`" in str(e)
    assert isinstance(e, needle.NeedleError)


def test_a_bad_part_names_its_part():
    with pytest.raises(needle.ModelError) as info:
        needle.Model(states=["x"], inputs=["u"], drift={"x": "x +* 2"}, fields={"u": {"x": "1"}})
    assert info.value.location == "drift of x"
    with pytest.raises(needle.ModelError) as info:
        needle.Model(states=["x"], inputs=["u"], drift={"x": "u * x"}, fields={"u": {"x": "1"}})
    assert "control-affine" in str(info.value)
    with pytest.raises(needle.ModelError):
        needle.Model(states=["x"], inputs=["u"], drift={"x": "-k * x"}, fields={"u": {"x": "1"}})
    with pytest.raises(needle.ModelError):
        needle.Cost(states=["x"], inputs=["u"], running="x * u", control_weight={"u": 1.0})


def test_wrong_shapes_are_value_errors():
    model = needle.models.cart_pendulum()
    with pytest.raises(ValueError):
        model.dynamics([0.0, 1.0], [0.0])
    with pytest.raises(ValueError):
        needle.QuadraticCost(np.eye(4), np.eye(1), np.eye(3))
    ctrl = needle.Controller(model, needle.QuadraticCost(np.eye(4), np.eye(1), np.eye(4)))
    with pytest.raises(ValueError):
        ctrl.step(0.0, [0.0, 0.0])
    with pytest.raises(ValueError):
        needle.Controller(model, needle.QuadraticCost(np.eye(4), np.eye(1), np.eye(4)), bounds=([1.0, 2.0], [3.0, 4.0]))


def test_solver_errors_are_needle_errors():
    model = needle.models.cart_pendulum()
    with pytest.raises(needle.NeedleError) as info:
        needle.Controller(model, needle.QuadraticCost(-np.eye(4), np.eye(1), np.eye(4)))
    assert info.value.kind == "InvalidWeight"
    cost = needle.QuadraticCost(np.eye(4), np.eye(1), np.eye(4))
    with pytest.raises(needle.NeedleError):
        needle.Controller(model, cost, horizon=-1.0)
    with pytest.raises(needle.NeedleError):
        needle.Controller(model, cost).run([0.0] * 4, duration=0.015)
    with pytest.raises(needle.NeedleError):
        needle.Controller(model, cost).step(0.0, [math.nan, 0, 0, 0])


def test_names_are_resolved_against_the_model():
    model = needle.models.cart_pendulum()
    with pytest.raises(needle.NeedleError) as info:
        needle.Controller(model, needle.QuadraticCost(np.eye(4), np.eye(1), np.eye(4), angles=["phi"]))
    assert "phi" in str(info.value) and "theta" in str(info.value)
    other = needle.Cost(states=["a", "b", "c", "d"], inputs=["f"], running="a * a", control_weight={"f": 1.0})
    with pytest.raises(needle.NeedleError) as info:
        needle.Controller(model, other)
    assert info.value.kind == "NamesMismatch"
    small = needle.Cost(states=["x"], inputs=["u"], running="x * x", control_weight={"u": 1.0})
    with pytest.raises(needle.NeedleError):
        needle.Controller(model, small)


def test_unsupported_dimensions_and_settings():
    names = [f"x{i}" for i in range(13)]
    big = needle.Model(states=names, inputs=["u"], fields={"u": {"x0": "1.0"}})
    cost = needle.QuadraticCost(np.eye(13), np.eye(1), np.eye(13))
    with pytest.raises(ValueError, match="1 to 12 states"):
        needle.Controller(big, cost)
    with pytest.raises(TypeError, match="unexpected keyword"):
        needle.Controller(needle.models.cart_pendulum(), needle.QuadraticCost(np.eye(4), np.eye(1), np.eye(4)), horizn=1.0)
    with pytest.raises(ValueError):
        needle.models.cart_pendulum(mass=2.0)


def test_models_costs_and_controllers_pickle():
    text = needle.Model.parse(PENDULUM.replace("sine", "sin"), {"g": 9.81})
    parts = needle.Model(states=["x"], inputs=["u"], params={"k": 2.0}, drift={"x": "-k * x"}, fields={"u": {"x": "1"}})
    bundled = needle.models.pendubot(g=9.0)
    for model in (text, parts, bundled):
        back = pickle.loads(pickle.dumps(model))
        x = np.linspace(0.1, 0.9, len(model.states))
        u = np.ones(len(model.inputs))
        np.testing.assert_array_equal(back.dynamics(x, u), model.dynamics(x, u))
        assert back.params == model.params and back.is_bundled == model.is_bundled
    cost = needle.Cost(states=["x"], inputs=["u"], running="k * x * x", params={"k": 3.0}, control_weight={"u": 0.5})
    quad = needle.QuadraticCost(np.eye(4), [[0.3]], np.eye(4), target=[0, 0, 1, 0], angles=["theta"])
    ctrl = needle.Controller(needle.models.cart_pendulum(), quad, order=1, horizon=1.0, dt=0.01, bounds=([-5.0], [5.0]))
    back = pickle.loads(pickle.dumps(ctrl))
    x = [0.4, 0.0, 0.0, 0.0]
    assert back.step(0.0, x).mig == ctrl.step(0.0, x).mig
    c2 = pickle.loads(pickle.dumps(needle.Controller(parts, cost)))
    assert c2.step(0.0, [1.0]).accepted
    err = pickle.loads(pickle.dumps(needle.ModelError("m", 1, 2, "t", "loc")))
    assert (err.line, err.column, err.text, err.location) == (1, 2, "t", "loc")
