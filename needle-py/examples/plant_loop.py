"""What the MuJoCo and gymnasium examples share: the two receding-horizon loops that act on
a plant needle did not simulate (needle and iLQR-MPC at one iteration per sample), the
one-step prediction check of a model against the plant, the command line, the JSON and
a plot of the returns.

A plant here is anything that takes a control held for one control period and returns
the next state: the examples wrap a gymnasium or dm_control environment that way.
"""

import argparse
import json
import math
import pathlib
import struct
import time
import zlib

import numpy as np

import needle


class NeedleLoop:
    """needle in a receding-horizon loop on an outside plant: each control period, one
    `step` from the measured state, the stored controls of the first sample held (their
    mean if the period spans several cells), then `advance`."""

    name = "needle"

    def __init__(self, model, cost, control_period, **settings):
        settings.setdefault("sample_time", control_period)
        self.controller = needle.Controller(model, cost, **settings)
        self.control_period = control_period
        self.settings = settings

    def reset(self):
        """Forgets the stored actions (a new episode)."""
        self.controller.reset()

    def act(self, t, x):
        """The control to hold over the next control period."""
        self.controller.step(t, x)
        u = self.controller.controls[: self.controller.sample_cells].mean(axis=0)
        self.controller.advance()
        return u


class IlqrMpc:
    """iLQR-MPC: each control period, `iterations` iLQR iterations over the horizon from
    the measured state, warm-started from the previous solution shifted by one period;
    the first period's controls are held (their mean)."""

    def __init__(self, model, cost, control_period, horizon, dt, bounds, iterations=1):
        self.ilqr = needle.Ilqr(model, cost, horizon=horizon, dt=dt, bounds=bounds, max_iterations=iterations)
        self.cells = int(round(horizon / dt))
        self.shift = max(1, int(round(control_period / dt)))
        self.nu = len(model.inputs)
        self.name = f"ilqr_mpc_{iterations}"
        self.reset()

    def reset(self):
        """Starts from zero controls (a new episode)."""
        self.plan = np.zeros((self.cells, self.nu))

    def act(self, t, x):
        """The control to hold over the next control period."""
        self.plan = np.asarray(self.ilqr.solve(x, self.plan).controls)
        u = self.plan[: self.shift].mean(axis=0)
        self.plan = np.vstack([self.plan[self.shift :], np.repeat(self.plan[-1:], self.shift, axis=0)])
        return u


def predict(model, x, u, period, dt):
    """x after `period` seconds of the model under the held control u (RK4, step dt):
    what the controllers believe one control period does."""
    steps = max(1, int(round(period / dt)))
    h = period / steps
    x = np.asarray(x, dtype=float)
    u = np.asarray(u, dtype=float)
    for _ in range(steps):
        k1 = model.dynamics(x, u)
        k2 = model.dynamics(x + 0.5 * h * k1, u)
        k3 = model.dynamics(x + 0.5 * h * k2, u)
        k4 = model.dynamics(x + h * k3, u)
        x = x + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return x


def run_episodes(make_plant, loop, episodes, seed, model=None, period=None, dt=None, flip_sign=False):
    """Runs `episodes` episodes of `loop` on plants from `make_plant(seed)` (seeds
    seed, seed + 1, ...). A plant has `reset() -> x`, `step(u) -> (x, reward, done)`
    and `steps`. With `model`, every transition is also predicted by the model and the
    largest state error recorded. `flip_sign` negates every control (a broken
    controller, to show that the examples' floors catch one). The first episode's
    states are left in `run_episodes.first_trajectory` (rows t, x...)."""
    returns, step_us, errors = [], [], []
    trajectory = []
    for episode in range(episodes):
        plant = make_plant(seed + episode)
        loop.reset()
        x = plant.reset()
        total, t = 0.0, 0.0
        for _ in range(plant.steps):
            if episode == 0:
                trajectory.append((t, *x))
            start = time.perf_counter()
            u = loop.act(t, x)
            step_us.append(1e6 * (time.perf_counter() - start))
            if flip_sign:
                u = -u
            x_next, reward, done = plant.step(u)
            if model is not None and not done:
                miss = predict(model, x, np.clip(u, *plant.bounds), period, dt) - x_next
                for k in plant.angles:
                    miss[k] = wrapped(miss[k])
                errors.append(float(np.max(np.abs(miss))))
            total += reward
            t += plant.period
            x = x_next
            if done:
                break
        returns.append(total)
    run_episodes.first_trajectory = np.array(trajectory)
    return returns, step_us, errors


def summary(name, returns, step_us, errors=None, period=None):
    """The JSON row of one method (and the first episode's trajectory, for the plot)."""
    row = {
        "method": name,
        "episodes": len(returns),
        "mean_return": float(np.mean(returns)),
        "min_return": float(np.min(returns)),
        "max_return": float(np.max(returns)),
        "returns": [float(r) for r in returns],
        "step_us_median": float(np.median(step_us)),
        "step_us_max": float(np.max(step_us)),
    }
    if period is not None:
        row["step_share_of_period_median"] = row["step_us_median"] * 1e-6 / period
    if errors:
        row["prediction_error_median"] = float(np.median(errors))
        row["prediction_error_max"] = float(np.max(errors))
    row["_trajectory"] = run_episodes.first_trajectory
    return row


def arguments(doc, episodes, ilqr_iterations="1", frames=False):
    """The examples' command line (`frames`: also `--frames`, for a plant that renders)."""
    parser = argparse.ArgumentParser(description=doc.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=episodes, help=f"episodes per method (default {episodes})")
    parser.add_argument("--seed", type=int, default=0, help="the first episode's seed (default 0)")
    parser.add_argument("--json", type=pathlib.Path, help="write the results here")
    parser.add_argument("--plots", type=pathlib.Path, help="write the plots into this folder")
    parser.add_argument("--methods", default="needle,ilqr", help="needle, ilqr or both (default needle,ilqr)")
    parser.add_argument("--ilqr-iterations", default=ilqr_iterations,
                        help=f"iLQR iterations per sample of the iLQR-MPC peer, a comma-separated list (default {ilqr_iterations})")
    parser.add_argument("--flip-sign", action="store_true", help="negate every control (a broken controller)")
    if frames:
        parser.add_argument("--frames", type=pathlib.Path,
                            help="render needle's first episode at a few times into this PNG (needs a MuJoCo "
                                 "renderer: MUJOCO_GL=osmesa or egl)")
    return parser.parse_args()


def write_png(path, image):
    """Writes an (height, width, 3) uint8 image as an 8-bit RGB PNG (no filter, one
    zlib stream), with the standard library only."""
    image = np.ascontiguousarray(image, dtype=np.uint8)
    height, width, _ = image.shape
    rows = b"".join(b"\x00" + image[r].tobytes() for r in range(height))

    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    header = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    png = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", zlib.compress(rows, 9)) + chunk(b"IEND", b"")
    pathlib.Path(path).write_bytes(png)


def render_strip(make_plant, loop, seed, times, render):
    """One episode of `loop` on `make_plant(seed)`, `render(plant)` (an image) taken at
    each of `times` (s), side by side."""
    plant = make_plant(seed)
    loop.reset()
    x = plant.reset()
    wanted = {int(round(t / plant.period)) for t in times}
    images = []
    for k in range(plant.steps + 1):
        if k in wanted:
            images.append(render(plant))
        if k == plant.steps:
            break
        x, _, done = plant.step(loop.act(k * plant.period, x))
        if done:
            break
    return np.hstack(images)


def compare(title, plant, model, cost, needle_settings, ilqr_settings, args, prediction_dt, extra,
            plotted=(), default_policy=None):
    """needle and the iLQR-MPC peer on the same seeded episodes of `plant`, one after
    the other in this process; prints, writes the JSON and the plots (`report`)."""
    period = plant.period
    methods = args.methods.split(",")
    iterations = [int(n) for n in args.ilqr_iterations.split(",")]
    rows = []
    if "needle" in methods:
        policy = {} if default_policy is None else {"default_policy": default_policy}
        loop = NeedleLoop(model, cost, period, **needle_settings, **policy)
        returns, step_us, errors = run_episodes(plant, loop, args.episodes, args.seed, model, period,
                                                prediction_dt, flip_sign=args.flip_sign)
        rows.append(summary(f"needle_order_{needle_settings.get('order', 2)}", returns, step_us, errors, period))
    if "ilqr" in methods:
        for n in iterations:
            loop = IlqrMpc(model, cost, period, **{**ilqr_settings, "iterations": n})
            returns, step_us, _ = run_episodes(plant, loop, args.episodes, args.seed, flip_sign=args.flip_sign)
            rows.append(summary(loop.name, returns, step_us, period=period))
    extra = {
        "control_period_s": period,
        "needle_settings": {**needle_settings, **({"default_policy": "LQR"} if default_policy else {})},
        "ilqr_settings": {**ilqr_settings, "iterations": iterations},
        **extra,
    }
    return report(title, rows, args, extra, model.states, plotted)


def report(title, rows, args, extra, state_names=(), plotted=()):
    """Prints the rows, writes the JSON and the plots (the returns; the first episode's
    `plotted` states, by index into `state_names`)."""
    trajectories = {row["method"]: row.pop("_trajectory") for row in rows}
    for row in rows:
        print(
            f"{title} {row['method']:>12}: mean return {row['mean_return']:9.2f} "
            f"(min {row['min_return']:9.2f}) over {row['episodes']} episodes, "
            f"step {row['step_us_median']:7.0f} us median, {row['step_us_max']:7.0f} us max"
        )
    document = {"environment": title, **extra, "methods": rows}
    needle_rows = [row for row in rows if row["method"].startswith("needle")]
    if needle_rows:
        ours = needle_rows[0]
        document["against_peers"] = [
            {
                "peer": row["method"],
                "mean_return_difference": ours["mean_return"] - row["mean_return"],
                "needle_loses": ours["mean_return"] < row["mean_return"],
                "step_us_median_ratio": ours["step_us_median"] / row["step_us_median"],
            }
            for row in rows if row is not ours
        ]
    if rows:
        document.update({k: rows[0][k] for k in ("episodes", "mean_return", "min_return", "returns",
                                                 "step_us_median", "step_us_max")})
        if "prediction_error_median" in rows[0]:
            document["prediction_error_median"] = rows[0]["prediction_error_median"]
            document["prediction_error_max"] = rows[0]["prediction_error_max"]
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(document, indent=2) + "\n")
    if args.plots:
        args.plots.mkdir(parents=True, exist_ok=True)
        slug = title.lower().replace(" ", "_").replace("/", "_")
        write_returns_svg(args.plots / f"{slug}_returns.svg", title, rows, extra.get("reference"))
        if plotted:
            write_trajectory_svg(args.plots / f"{slug}_trajectory.svg", title, trajectories, state_names, plotted)
    return document


def write_returns_svg(path, title, rows, reference=None):
    """The return of each episode, one line per method (a plain SVG, no plotting library)."""
    width, height, left, right, top, bottom = 640, 380, 70, 20, 40, 70
    values = [r for row in rows for r in row["returns"]] + ([reference["value"]] if reference else [])
    low, high = min(values), max(values)
    if high - low < 1e-9:
        high = low + 1.0
    pad = 0.05 * (high - low)
    low, high = low - pad, high + pad
    count = max(len(row["returns"]) for row in rows)

    def sx(i):
        return left + (width - left - right) * (i / max(1, count - 1))

    def sy(v):
        return top + (height - top - bottom) * (1.0 - (v - low) / (high - low))

    colors = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd"]
    parts = [
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" font-family="sans-serif" font-size="12">',
        f'<rect width="{width}" height="{height}" fill="white"/>',
        f'<text x="{width / 2}" y="22" text-anchor="middle" font-size="15">{title}: return per episode</text>',
        f'<line x1="{left}" y1="{height - bottom}" x2="{width - right}" y2="{height - bottom}" stroke="black"/>',
        f'<line x1="{left}" y1="{top}" x2="{left}" y2="{height - bottom}" stroke="black"/>',
        f'<text x="{(left + width - right) / 2}" y="{height - bottom + 32}" text-anchor="middle">episode</text>',
    ]
    for k in range(5):
        v = low + (high - low) * k / 4
        parts.append(f'<text x="{left - 6}" y="{sy(v) + 4:.1f}" text-anchor="end">{v:.0f}</text>')
        parts.append(f'<line x1="{left}" y1="{sy(v):.1f}" x2="{width - right}" y2="{sy(v):.1f}" stroke="#ddd"/>')
    for k in range(min(count, 6)):
        i = round(k * (count - 1) / max(1, min(count, 6) - 1))
        parts.append(f'<text x="{sx(i):.1f}" y="{height - bottom + 16}" text-anchor="middle">{i}</text>')
    if reference:
        y = sy(reference["value"])
        parts.append(f'<line x1="{left}" y1="{y:.1f}" x2="{width - right}" y2="{y:.1f}" stroke="gray" stroke-dasharray="6 4"/>')
        parts.append(f'<text x="{width - right - 4}" y="{y - 5:.1f}" text-anchor="end" fill="gray">{reference["label"]}</text>')
    for n, row in enumerate(rows):
        color = colors[n % len(colors)]
        points = " ".join(f"{sx(i):.1f},{sy(v):.1f}" for i, v in enumerate(row["returns"]))
        parts.append(f'<polyline points="{points}" fill="none" stroke="{color}" stroke-width="1.5"/>')
        for i, v in enumerate(row["returns"]):
            parts.append(f'<circle cx="{sx(i):.1f}" cy="{sy(v):.1f}" r="2.5" fill="{color}"/>')
        label = f"{row['method']}: mean {row['mean_return']:.1f}"
        parts.append(f'<text x="{left + 190 * n}" y="{height - 10}" fill="{color}">{label}</text>')
    parts.append("</svg>")
    path.write_text("\n".join(parts) + "\n")


def write_trajectory_svg(path, title, trajectories, state_names, plotted):
    """The first episode's `plotted` states against time, one panel per state, one line
    per method."""
    width, panel, left, right, top, gap = 640, 150, 70, 20, 40, 30
    height = top + len(plotted) * (panel + gap) + 20
    colors = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd"]
    parts = [
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" font-family="sans-serif" font-size="12">',
        f'<rect width="{width}" height="{height}" fill="white"/>',
        f'<text x="{width / 2}" y="22" text-anchor="middle" font-size="15">{title}: the first episode</text>',
    ]
    t_end = max(float(tr[-1, 0]) for tr in trajectories.values() if len(tr))
    for p, k in enumerate(plotted):
        y0 = top + p * (panel + gap)
        values = np.concatenate([tr[:, 1 + k] for tr in trajectories.values() if len(tr)])
        low, high = float(values.min()), float(values.max())
        if high - low < 1e-9:
            high = low + 1.0

        def sx(t):
            return left + (width - left - right) * t / t_end

        def sy(v, y0=y0, low=low, high=high):
            return y0 + panel * (1.0 - (v - low) / (high - low))

        parts.append(f'<rect x="{left}" y="{y0}" width="{width - left - right}" height="{panel}" fill="none" stroke="#999"/>')
        parts.append(f'<text x="{left - 6}" y="{y0 + 10}" text-anchor="end">{high:.2f}</text>')
        parts.append(f'<text x="{left - 6}" y="{y0 + panel}" text-anchor="end">{low:.2f}</text>')
        parts.append(f'<text x="{left - 40}" y="{y0 + panel / 2}" text-anchor="middle" '
                     f'transform="rotate(-90 {left - 40} {y0 + panel / 2})">{state_names[k]}</text>')
        parts.append(f'<text x="{width - right}" y="{y0 + panel + 14}" text-anchor="end">{t_end:.1f} s</text>')
        for n, (name, tr) in enumerate(trajectories.items()):
            if not len(tr):
                continue
            stride = max(1, len(tr) // 600)
            points = " ".join(f"{sx(row[0]):.1f},{sy(row[1 + k]):.1f}" for row in tr[::stride])
            parts.append(f'<polyline points="{points}" fill="none" stroke="{colors[n % len(colors)]}" stroke-width="1.3"/>')
            if p == 0:
                parts.append(f'<text x="{left + 10 + 150 * n}" y="{top - 4}" fill="{colors[n % len(colors)]}">{name}</text>')
    parts.append("</svg>")
    path.write_text("\n".join(parts) + "\n")


def wrapped(angle):
    """An angle in (−π, π]."""
    return math.remainder(angle, 2.0 * math.pi)
