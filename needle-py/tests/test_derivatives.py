"""A model and a cost written only in Python, checked against finite differences of a
J(λ) simulated here, independently of needle: a needle action of duration λ from τ, the
trajectory integrated with a fine RK4, the cost by the trapezoid rule."""

import math

import numpy as np

import needle

G, L, B = 9.81, 0.8, 0.05


def f(x, u):
    th, om = x
    return np.array([om, G / L * math.sin(th) - B * om + math.cos(th) * u / L])


def ell(x):
    return 4.0 * (1.0 - math.cos(x[0])) + 0.5 * x[1] ** 2


def terminal(x):
    return 2.0 * (1.0 - math.cos(x[0])) + 0.5 * x[1] ** 2


R = 0.2


def J(x0, horizon, tau, lam, v, substeps=2000):
    """∫ ℓ + ½Ru² dt + m(x(T)) with u = v on [τ, τ + λ] and 0 elsewhere (the insertion
    the mode insertion terms are the derivatives of)."""
    lo, hi = tau, tau + lam
    edges = sorted({0.0, max(0.0, lo), min(horizon, hi), horizon})
    x = np.array(x0, float)
    total = 0.0
    for a, b in zip(edges[:-1], edges[1:]):
        if b <= a:
            continue
        u = v if (a >= lo - 1e-15 and b <= hi + 1e-15 and lam > 0) else 0.0
        n = max(1, int(round(substeps * (b - a) / horizon)))
        h = (b - a) / n
        for _ in range(n):
            l0 = ell(x) + 0.5 * R * u * u
            k1 = f(x, u)
            k2 = f(x + h / 2 * k1, u)
            k3 = f(x + h / 2 * k2, u)
            k4 = f(x + h * k3, u)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            total += h / 2 * (l0 + ell(x) + 0.5 * R * u * u)
    return total + terminal(x)


def test_mig_and_mih_of_a_python_model_match_the_simulated_cost():
    model = needle.Model(
        states=["theta", "omega"], inputs=["u"], params={"g": G, "l": L, "b": B},
        drift={"theta": "omega", "omega": "g / l * sin(theta) - b * omega"},
        fields={"u": {"omega": "cos(theta) / l"}},
    )
    cost = needle.Cost(
        states=["theta", "omega"], inputs=["u"],
        running="4.0 * (1.0 - cos(theta)) + 0.5 * omega * omega",
        terminal="2.0 * (1.0 - cos(theta)) + 0.5 * omega * omega",
        control_weight={"u": R},
    )
    horizon, dt = 1.0, 0.001
    ctrl = needle.Controller(model, cost, order=2, horizon=horizon, dt=dt, sample_time=dt,
                             application_time=0.3, bounds=([-5.0], [5.0]))
    x0 = [2.5, 0.4]
    report = ctrl.step(0.0, x0)
    v, tau = report.action[0], report.tau
    assert abs(tau - 0.3) < 1e-12
    j0 = J(x0, horizon, tau, 0.0, v)
    # J(λ) = J₀ + MIG·λ + ½·MIH·λ² + O(λ³): two one-sided differences give both.
    h = 2e-3
    d1 = (J(x0, horizon, tau, h, v) - j0) / h
    d2 = (J(x0, horizon, tau, 2 * h, v) - j0) / (2 * h)
    mig = 2 * d1 - d2
    mih = 2 * (d2 - d1) / h
    assert abs(report.mig - mig) <= 2e-3 * abs(mig), (report.mig, mig)
    assert abs(report.mih - mih) <= 5e-2 * abs(mih), (report.mih, mih)
    # A sign error in the field or the cost would be caught: the action descends.
    assert report.mig < 0
