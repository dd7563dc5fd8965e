"""needle on gymnasium's InvertedDoublePendulum-v5: a cart with two links, balanced for
1000 steps of 0.05 s (solved at 9100; at most about 9360).

    python needle-py/examples/gym_inverted_double_pendulum.py --episodes 20 --json idp.json

The model is written from the environment's MJCF file (inverted_double_pendulum.xml):
a cart on a slide joint and two hinged capsule links of length 0.6 m and radius
0.045 m; masses and inertias from the capsules' geometry at MuJoCo's default density
1000 kg/m^3 (the cart a capsule of radius 0.1 m and half-length 0.1 m); damping 0.05 on
every joint; the motor's gear 500 on controls in [-1, 1]; MuJoCo's RK4 with a 0.01 s
step and a frame skip of 5. The equations of motion are the Lagrangian ones of that
chain, the 3 x 3 mass matrix inverted in closed form in the model's `define`s. The
script checks the masses and inertias against the ones MuJoCo compiled from the file.

needle inserts its actions into the closed loop of an LQR at upright (`default_policy`):
the discrete-time LQR of the plant as it is sampled (`sample_time`: each control held
for 0.05 s), since the continuous-time LQR's gains are too fast for that hold and fall.
iLQR-MPC plans from scratch each period, warm-started from its previous plan.
"""

import os

# One BLAS thread: numpy's idle BLAS workers spin on a small machine and steal the
# controller's core (the control loop itself makes no BLAS call worth a thread).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import math

import gymnasium as gym
import numpy as np

import needle
from plant_loop import arguments, compare

PERIOD = 0.05  # 5 MuJoCo steps of 0.01 s
BOUNDS = ([-1.0], [1.0])
DENSITY = 1000.0


def capsule(radius, half_length, density=DENSITY):
    """Mass and transverse inertia about the centre of a capsule (MuJoCo's formula)."""
    height = 2.0 * half_length
    cylinder = density * math.pi * radius**2 * height
    spheres = density * 4.0 / 3.0 * math.pi * radius**3
    inertia = cylinder * (3.0 * radius**2 + height**2) / 12.0 + spheres * (
        2.0 * radius**2 / 5.0 + height**2 / 4.0 + 3.0 * height * radius / 8.0
    )
    return cylinder + spheres, inertia


CART_MASS, _ = capsule(0.1, 0.1)
LINK_MASS, LINK_INERTIA = capsule(0.045, 0.3)

PARAMS = {
    "mc": CART_MASS, "m1": LINK_MASS, "m2": LINK_MASS, "I1": LINK_INERTIA, "I2": LINK_INERTIA,
    "L": 0.6, "lc": 0.3, "d": 0.05, "g": 9.81, "gear": 500.0,
}

# q = (x, th1, th2): th1 the first link from vertical, th2 the second relative to the
# first. M(q) q'' = r(q, q') + (gear u, 0, 0); M's inverse by cofactors.
DEFINE = {
    "s1": "sin(th1)", "c1": "cos(th1)", "s12": "sin(th1 + th2)", "c12": "cos(th1 + th2)",
    "s2": "sin(th2)", "c2": "cos(th2)", "k": "m1 * lc + m2 * L", "w12": "w1 + w2",
    "mxa": "k * c1", "mxb": "m2 * lc * c12",
    "maa": "m1 * lc * lc + I1 + m2 * L * L", "mab": "m2 * L * lc * c2", "mbb": "m2 * lc * lc + I2",
    "a11": "mc + m1 + m2", "a12": "mxa + mxb", "a13": "mxb",
    "a22": "maa + 2.0 * mab + mbb", "a23": "mab + mbb", "a33": "mbb",
    "rx": "k * s1 * w1 * w1 + m2 * lc * s12 * w12 * w12 - d * v",
    "ra": "m2 * L * lc * s2 * w12 * w12 + g * k * s1",
    "rb": "g * m2 * lc * s12 - m2 * L * lc * s2 * w1 * w1",
    "r1": "ra + rb - d * w1", "r2": "rb - d * w2",
    "c11": "a22 * a33 - a23 * a23", "c12_": "a13 * a23 - a12 * a33", "c13": "a12 * a23 - a13 * a22",
    "c22": "a11 * a33 - a13 * a13", "c23": "a12 * a13 - a11 * a23", "c33": "a11 * a22 - a12 * a12",
    "det": "a11 * c11 + a12 * c12_ + a13 * c13",
}

MODEL = needle.Model(
    states=["x", "th1", "th2", "v", "w1", "w2"],
    inputs=["a"],
    params=PARAMS,
    define=DEFINE,
    drift={
        "x": "v", "th1": "w1", "th2": "w2",
        "v": "(c11 * rx + c12_ * r1 + c13 * r2) / det",
        "w1": "(c12_ * rx + c22 * r1 + c23 * r2) / det",
        "w2": "(c13 * rx + c23 * r1 + c33 * r2) / det",
    },
    fields={"a": {"v": "gear * c11 / det", "w1": "gear * c12_ / det", "w2": "gear * c13 / det"}},
)

Q = np.diag([1.0, 10.0, 10.0, 0.1, 0.1, 0.1])
COST = needle.QuadraticCost(Q, [[0.01]], np.zeros((6, 6)), angles=["th1", "th2"])
GOAL = np.zeros(6)

NEEDLE = dict(order=2, horizon=0.5, dt=PERIOD, bounds=BOUNDS)
ILQR = dict(horizon=1.0, dt=PERIOD, bounds=BOUNDS, iterations=1)
# What the measured runs showed (docs/mujoco.md), carried into the JSON.
SHORTFALLS = 'iLQR-MPC-1 loses: from its zero warm start one iteration per sample needs several samples to converge and the pendulum falls in about 0.5 s; needle scores 15 below the bare sampled LQR (9359.9), whose closed loop it models continuously'
REFERENCE = {"value": 9100.0, "label": "solved: 9100"}


class Plant:
    """InvertedDoublePendulum-v5 as a plant: the state (x, th1, th2, v, w1, w2) read
    from the observation (x, sin, sin, cos, cos, velocities clipped to +-10, force)."""

    steps = 1000
    period = PERIOD
    bounds = BOUNDS
    angles = (1, 2)

    def __init__(self, seed):
        self.env = gym.make("InvertedDoublePendulum-v5")
        self.seed = seed

    @staticmethod
    def state(obs):
        return np.array([obs[0], math.atan2(obs[1], obs[3]), math.atan2(obs[2], obs[4]), *obs[5:8]])

    def reset(self):
        obs, _ = self.env.reset(seed=self.seed)
        return self.state(obs)

    def step(self, u):
        obs, reward, terminated, truncated, _ = self.env.step(np.asarray(u, dtype=float))
        return self.state(obs), float(reward), terminated or truncated


def check_inertias():
    """The masses and inertias above against the ones MuJoCo compiled from the MJCF."""
    compiled = gym.make("InvertedDoublePendulum-v5").unwrapped.model
    assert abs(compiled.body_mass[1] - CART_MASS) < 1e-9 * CART_MASS
    assert abs(compiled.body_mass[2] - LINK_MASS) < 1e-9 * LINK_MASS
    assert abs(compiled.body_inertia[2][1] - LINK_INERTIA) < 1e-9 * LINK_INERTIA


def main():
    args = arguments(__doc__, episodes=20, ilqr_iterations="1,3")
    check_inertias()
    lqr = needle.Lqr.at_equilibrium(MODEL, COST, GOAL, sample_time=PERIOD)
    compare("InvertedDoublePendulum-v5", Plant, MODEL, COST, NEEDLE, ILQR, args, prediction_dt=0.01,
            plotted=(0, 1, 2), default_policy=lqr, extra={
                "reference": REFERENCE,
                "shortfalls": SHORTFALLS,
                "goal": "mean return >= 9300",
            })

if __name__ == "__main__":
    main()
