"""A parameter sweep over a process pool: models, costs and controllers pickle by their
text and parameters, so that multiprocessing (or Dask, or Ray) can ship them.

    python needle-py/examples/sweep.py --lengths 8
"""

import argparse
import math
from concurrent.futures import ProcessPoolExecutor

import numpy as np

import needle


def swing_up(length):
    """The cart pendulum with pole length `length` swung up from hanging for 6 s."""
    model = needle.models.cart_pendulum(l=length)
    cost = needle.QuadraticCost(np.diag([20.0, 0.0, 5.0, 0.0]), [[0.3]], np.zeros((4, 4)), angles=["theta"])
    ctrl = needle.Controller(model, cost, horizon=1.2, dt=0.01, sample_time=0.01, bounds=([-20.0], [20.0]))
    run = ctrl.run([math.pi, 0.0, 0.0, 0.0], duration=6.0)
    return length, run.total_cost


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--lengths", type=int, default=8, help="how many pole lengths in [0.5, 1.5]")
    args = parser.parse_args()
    with ProcessPoolExecutor(max_workers=2) as pool:
        for length, cost in pool.map(swing_up, np.linspace(0.5, 1.5, args.lengths)):
            print(f"l = {length:.3f} m: closed-loop cost {cost:.2f}")


if __name__ == "__main__":
    main()
