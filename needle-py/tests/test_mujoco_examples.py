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


def test_the_frames_png_is_the_image_by_the_png_format(tmp_path):
    """`write_png` (the `--frames` writer) read back by the PNG format's own rules: the
    signature, IHDR's size and colour type, each chunk's CRC, and the unfiltered rows of
    the zlib stream equal to the image."""
    import struct
    import zlib

    import numpy as np

    sys.path.insert(0, str(EXAMPLES))
    try:
        from plant_loop import write_png
    finally:
        sys.path.remove(str(EXAMPLES))
    image = np.random.default_rng(3).integers(0, 256, size=(7, 5, 3), dtype=np.uint8)
    path = tmp_path / "frames.png"
    write_png(path, image)
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    chunks, at = {}, 8
    while at < len(data):
        (length,) = struct.unpack(">I", data[at:at + 4])
        kind, body = data[at + 4:at + 8], data[at + 8:at + 8 + length]
        (crc,) = struct.unpack(">I", data[at + 8 + length:at + 12 + length])
        assert crc == zlib.crc32(kind + body), kind
        chunks[kind] = body
        at += 12 + length
    width, height, depth, colour, _, _, _ = struct.unpack(">IIBBBBB", chunks[b"IHDR"])
    assert (width, height, depth, colour) == (5, 7, 8, 2)
    raw = zlib.decompress(chunks[b"IDAT"])
    rows = [raw[r * (1 + 3 * width):(r + 1) * (1 + 3 * width)] for r in range(height)]
    assert all(row[0] == 0 for row in rows)
    decoded = np.frombuffer(b"".join(row[1:] for row in rows), dtype=np.uint8).reshape(height, width, 3)
    np.testing.assert_array_equal(decoded, image)
    assert b"IEND" in chunks


def test_frames_without_a_renderer_is_a_one_line_error(tmp_path):
    """`--frames` under MUJOCO_GL=disable: a message naming the setting, no traceback."""
    env = {**os.environ, "MUJOCO_GL": "disable"}
    done = subprocess.run([sys.executable, str(EXAMPLES / "dmc_cartpole_swingup.py"), "--episodes", "1",
                           "--methods", "needle", "--frames", str(tmp_path / "frames.png")],
                          timeout=600, env=env, cwd=EXAMPLES, capture_output=True, text=True)
    assert done.returncode != 0
    assert "--frames: MuJoCo cannot render with MUJOCO_GL='disable'" in done.stderr
    assert "Traceback" not in done.stderr
    assert not (tmp_path / "frames.png").exists()
