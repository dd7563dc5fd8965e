"""The MuJoCo and gymnasium examples run briefly (two episodes each) and reach a floor on
the return that a broken controller cannot: the same scripts with every control's sign
flipped (one episode) stay below it."""

import json
import os
import pathlib
import subprocess
import sys

import pytest

EXAMPLES = pathlib.Path(__file__).resolve().parents[1] / "examples"

pytest.importorskip("gymnasium")
pytest.importorskip("mujoco")
pytest.importorskip("dm_control")

# (script, floor on the lowest of two returns, methods run): every floor is far above
# what the same controller reaches with its controls negated (measured in the test).
CASES = [
    ("gym_pendulum.py", -400.0, "needle,ilqr"),
    ("gym_inverted_double_pendulum.py", 9000.0, "needle,ilqr"),
    ("dmc_cartpole_swingup.py", 600.0, "needle,ilqr"),
]


def run(script, tmp_path, *extra, episodes=2):
    out = tmp_path / (script + ".json")
    env = {**os.environ, "MUJOCO_GL": "disable"}
    subprocess.run([sys.executable, str(EXAMPLES / script), "--episodes", str(episodes), "--json", str(out), *extra],
                   check=True, timeout=600, env=env, cwd=EXAMPLES, capture_output=True)
    return json.loads(out.read_text())


@pytest.mark.parametrize("script, floor, methods", CASES)
def test_needle_reaches_the_floor_and_a_flipped_sign_does_not(script, floor, methods, tmp_path):
    result = run(script, tmp_path, "--methods", methods, "--ilqr-iterations", "1", "--plots", str(tmp_path))
    needle_row = result["methods"][0]
    assert needle_row["method"].startswith("needle")
    assert needle_row["min_return"] >= floor, needle_row
    for key in ("episodes", "mean_return", "min_return", "returns", "step_us_median", "step_us_max",
                "prediction_error_median"):
        assert key in result, key
    assert result["episodes"] == 2 and len(result["returns"]) == 2
    assert list(tmp_path.glob("*_returns.svg"))
    broken = run(script, tmp_path, "--methods", "needle", "--flip-sign", episodes=1)
    assert broken["mean_return"] < floor, broken["returns"]
