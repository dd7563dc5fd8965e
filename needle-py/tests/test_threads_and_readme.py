"""The GIL is released in long calls, Ctrl-C interrupts them, the sweep example and the
README's Python example run as written."""

import _thread
import pathlib
import re
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

import needle

ROOT = pathlib.Path(__file__).resolve().parents[2]


def long_controller():
    return needle.Controller(needle.models.cart_pendulum(),
                             needle.QuadraticCost(np.diag([20.0, 0, 5, 0]), [[0.3]], np.zeros((4, 4)), angles=[0]),
                             horizon=1.2, dt=0.01, sample_time=0.01, bounds=([-20.0], [20.0]))


def test_a_run_releases_the_gil():
    ticks = []
    done = threading.Event()

    def count():
        while not done.is_set():
            ticks.append(time.perf_counter())
            time.sleep(0.001)

    t = threading.Thread(target=count)
    t.start()
    start = time.perf_counter()
    long_controller().run([3.1, 0, 0, 0], duration=40.0)
    end = time.perf_counter()
    done.set()
    t.join()
    during = [x for x in ticks if start < x < end]
    assert end - start > 0.05 and len(during) >= 0.3 * (end - start) / 0.0011


def test_ctrl_c_interrupts_a_run_within_a_tenth_of_a_second():
    # Python's own Ctrl-C handler, even where the process started with SIGINT ignored
    # (a job started in the background by a non-interactive shell): without a handler
    # interrupt_main does nothing.
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        timer = threading.Timer(0.2, _thread.interrupt_main)
        start = time.perf_counter()
        timer.start()
        with pytest.raises(KeyboardInterrupt):
            long_controller().run([3.1, 0, 0, 0], duration=600.0)
        assert time.perf_counter() - start < 0.2 + 0.1
    finally:
        signal.signal(signal.SIGINT, previous)


def test_the_sweep_example_runs_over_a_process_pool():
    out = subprocess.run([sys.executable, str(ROOT / "needle-py" / "examples" / "sweep.py"), "--lengths", "3"],
                         capture_output=True, text=True, timeout=300, check=True)
    assert out.stdout.count("l =") == 3


def test_the_readme_python_example_runs_as_written():
    readme = (ROOT / "README.md").read_text()
    section = readme[readme.index("## From Python"):]
    code = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    namespace = {}
    exec(compile(code, "README.md", "exec"), namespace)
