"""needle on gymnasium's Pendulum-v1: swing-up and balance from random starts, |u| <= 2.

    python needle-py/examples/gym_pendulum.py --episodes 100 --json pendulum.json

The model is written from the environment's published equations (gymnasium's
pendulum.py): theta'' = 3 g / (2 l) sin(theta) + 3 / (m l^2) u with g = 10, m = l = 1,
theta = 0 upright, advanced by semi-implicit Euler with dt = 0.05 s (first the rate,
then the angle with the new rate) and the rate clipped to |omega| <= 8. needle integrates
a continuous model, so the example writes the *modified equation* of that Euler step
(what it integrates exactly to first order in dt): theta' = omega + dt/2 * a,
omega' = a - dt/2 * (d a / d theta) * omega, with a = 3 g / (2 l) sin(theta) + 3 u/(m l^2).
Its one-step prediction error is in the JSON; the plain ODE's is 17 times larger
(median over random controls).
The cost is the environment's own: wrap(theta)^2 + 0.1 omega^2 + 0.001 u^2 per step.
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

PERIOD = 0.05  # the environment's dt
BOUNDS = ([-2.0], [2.0])

MODEL = needle.Model(
    states=["theta", "omega"],
    inputs=["u"],
    params={"g": 10.0, "m": 1.0, "l": 1.0, "h": PERIOD},
    define={"a0": "3.0 * g / (2.0 * l) * sin(theta)", "b": "3.0 / (m * l * l)"},
    drift={
        "theta": "omega + 0.5 * h * a0",
        "omega": "a0 - 0.5 * h * 3.0 * g / (2.0 * l) * cos(theta) * omega",
    },
    fields={"u": {"theta": "0.5 * h * b", "omega": "b"}},
)

COST = needle.Cost(
    states=["theta", "omega"],
    inputs=["u"],
    running="powi(wrap(theta), 2) + 0.1 * omega * omega",
    control_weight={"u": 0.002},  # 0.001 u^2 = 1/2 R u^2
)

# The needle settings, chosen by the sweep in docs/mujoco.md: a 0.8 s horizon of one
# cell per control period.
NEEDLE = dict(order=2, horizon=0.8, dt=PERIOD, bounds=BOUNDS)
ILQR = dict(horizon=1.0, dt=PERIOD, bounds=BOUNDS, iterations=1)

# rl-baselines3-zoo's best published agent on Pendulum-v1 (TD3, 750 episodes).
# What the measured runs showed (docs/mujoco.md), carried into the JSON.
SHORTFALLS = 'needle trails iLQR-MPC-1 by about 4 % of the return: in 3 of 100 seeded starts (17, 32, 55) its one action per sample pumps once more before catching the pendulum (about -250 against -120); within 5 of each other on 78 starts'
REFERENCE = {"value": -151.9, "label": "TD3 (rl-zoo): -151.9"}


class Plant:
    """Pendulum-v1 as a plant: the state is (theta, omega) read from the observation
    (cos theta, sin theta, omega)."""

    steps = 200
    period = PERIOD
    bounds = BOUNDS
    angles = (0,)

    def __init__(self, seed):
        self.env = gym.make("Pendulum-v1")
        self.seed = seed

    @staticmethod
    def state(obs):
        return np.array([math.atan2(obs[1], obs[0]), obs[2]], dtype=float)

    def reset(self):
        obs, _ = self.env.reset(seed=self.seed)
        return self.state(obs)

    def step(self, u):
        obs, reward, terminated, truncated, _ = self.env.step(np.asarray(u, dtype=np.float32))
        return self.state(obs), float(reward), terminated or truncated


def main():
    args = arguments(__doc__, episodes=100)
    compare("Pendulum-v1", Plant, MODEL, COST, NEEDLE, ILQR, args, prediction_dt=PERIOD, plotted=(0, 1), extra={
        "reference": REFERENCE,
        "shortfalls": SHORTFALLS,
        "goal": "mean return above TD3's -151.9",
    })

if __name__ == "__main__":
    main()
