"""needle on dm_control's cartpole/swingup: swing the pole up from hanging and hold it,
1000 steps of 0.01 s, the rail's limits at +-1.8 m, force = 10 x action.

    python needle-py/examples/dmc_cartpole_swingup.py --episodes 10 --json cartpole.json

The model is written from the suite's cartpole.xml: a 1 kg cart on a slide joint
(damping 5e-4) and a 0.1 kg capsule pole of length 1 m and radius 0.045 m on a hinge
(damping 2e-6), its inertia from the capsule's shape at that mass; gear 10 on controls
in [-1, 1]; MuJoCo's RK4 with the 0.01 s step, one step per control. The cost is one
minus the task's smooth reward (upright x centered x small velocity), with the reward's
control factor as the quadratic control weight.
"""

import os

# One BLAS thread: numpy's idle BLAS workers spin on a small machine and steal the
# controller's core (the control loop itself makes no BLAS call worth a thread).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
# Headless: no window, no OpenGL context.
os.environ.setdefault("MUJOCO_GL", "disable")

import math

import numpy as np
from dm_control import suite

import needle
from plant_loop import NeedleLoop, arguments, compare, render_strip, write_png

PERIOD = 0.01
BOUNDS = ([-1.0], [1.0])


def capsule_inertia(mass, radius, half_length):
    """The transverse inertia about the centre of a capsule of a given mass (MuJoCo's
    formula, the density chosen to give that mass)."""
    height = 2.0 * half_length
    cylinder = math.pi * radius**2 * height
    spheres = 4.0 / 3.0 * math.pi * radius**3
    per_density = cylinder * (3.0 * radius**2 + height**2) / 12.0 + spheres * (
        2.0 * radius**2 / 5.0 + height**2 / 4.0 + 3.0 * height * radius / 8.0
    )
    return mass * per_density / (cylinder + spheres)


POLE_INERTIA = capsule_inertia(0.1, 0.045, 0.5)

MODEL = needle.Model(
    states=["x", "theta", "v", "omega"],
    inputs=["a"],
    params={"mc": 1.0, "mp": 0.1, "lc": 0.5, "I": POLE_INERTIA, "dx": 5e-4, "dth": 2e-6, "g": 9.81,
            "gear": 10.0},
    define={
        "s": "sin(theta)", "c": "cos(theta)",
        "a11": "mc + mp", "a12": "mp * lc * c", "a22": "mp * lc * lc + I",
        "det": "a11 * a22 - a12 * a12",
        "rx": "mp * lc * s * omega * omega - dx * v", "rt": "mp * g * lc * s - dth * omega",
    },
    drift={"x": "v", "theta": "omega", "v": "(a22 * rx - a12 * rt) / det", "omega": "(a11 * rt - a12 * rx) / det"},
    fields={"a": {"v": "gear * a22 / det", "omega": "-(gear * a12) / det"}},
)

# 1 - upright * centered * small_velocity, each factor as the suite computes it
# (tolerance with a Gaussian sigmoid: 0.1 at the margin).
COST = needle.Cost(
    states=["x", "theta", "v", "omega"],
    inputs=["a"],
    params={"ln10": math.log(10.0)},
    define={
        "upright": "(1.0 + cos(theta)) / 2.0",
        "centered": "(1.0 + exp(-(ln10 * x * x / 4.0))) / 2.0",
        "slow": "(1.0 + exp(-(ln10 * omega * omega / 25.0))) / 2.0",
    },
    running="1.0 - upright * centered * slow",
    control_weight={"a": 0.4},  # small_control = (4 + 1 - a^2) / 5: 1/2 R a^2 with R = 0.4
)

NEEDLE = dict(order=2, horizon=1.5, dt=PERIOD, bounds=BOUNDS, lam=0.01,
              line_search={"kind": "model_guided_duration", "initial": 0.6})
ILQR = dict(horizon=1.5, dt=PERIOD, bounds=BOUNDS, iterations=1)
# What the measured runs showed (docs/mujoco.md), carried into the JSON.
SHORTFALLS = "needle's step is the closest to its budget of the three environments: 7.4-8.6 % of the 10 ms period in three runs on a shared 2-core machine (0.63-0.71x the iLQR-MPC-1 step in the same runs), up to 14 % when the host is busy: 150 cells, about five line-search trials per step, and the text model's simulations interpret its tape (about 2.2-2.5x a compiled model's step)"
REFERENCE = {"value": 850.0, "label": "goal: 850"}


class Plant:
    """cartpole/swingup as a plant: the state (x, theta, v, omega) from the observation
    (position: x, cos theta, sin theta; velocity: v, omega)."""

    steps = 1000
    period = PERIOD
    bounds = BOUNDS
    angles = (1,)

    def __init__(self, seed):
        self.env = suite.load("cartpole", "swingup", task_kwargs={"random": seed})

    @staticmethod
    def state(observation):
        x, c, s = observation["position"]
        v, omega = observation["velocity"]
        return np.array([x, math.atan2(s, c), v, omega])

    def reset(self):
        return self.state(self.env.reset().observation)

    def step(self, u):
        step = self.env.step(np.asarray(u, dtype=float))
        return self.state(step.observation), float(step.reward), step.last()


# The times of the rendered strip (`--frames`): hanging, swinging, caught, held.
FRAME_TIMES = (0.0, 1.0, 2.0, 3.0, 6.0)


def main():
    args = arguments(__doc__, episodes=10, frames=True)
    compare("dm_control cartpole swingup", Plant, MODEL, COST, NEEDLE, ILQR, args, prediction_dt=PERIOD,
            plotted=(0, 1), extra={
                "reference": REFERENCE,
                "shortfalls": SHORTFALLS,
                "goal": "mean return >= 850 and >= the iLQR-MPC peer's",
            })
    if args.frames:
        loop = NeedleLoop(MODEL, COST, PERIOD, **NEEDLE)
        try:
            strip = render_strip(Plant, loop, args.seed, FRAME_TIMES,
                                 lambda plant: plant.env.physics.render(240, 320, camera_id=0))
        except Exception as e:  # MuJoCo without a renderer raises its own kinds
            raise SystemExit(f"--frames: MuJoCo cannot render with MUJOCO_GL={os.environ.get('MUJOCO_GL')!r} "
                             f"(set MUJOCO_GL=osmesa or egl): {e}") from e
        write_png(args.frames, strip)
        print(f"frames at t = {', '.join(f'{t:g}' for t in FRAME_TIMES)} s: {args.frames}")

if __name__ == "__main__":
    main()
