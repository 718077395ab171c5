"""The examples run and say what they claim."""

import re
import subprocess
import sys
from pathlib import Path

EXAMPLES = Path(__file__).parents[1] / "examples"


def run(name, *args):
    out = subprocess.run(
        [sys.executable, str(EXAMPLES / name), *args],
        capture_output=True, text=True, timeout=300, check=False,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    return out.stdout


def test_quickstart_observer_tracks_the_lumped_disturbance(tmp_path):
    out = run("quickstart.py", str(tmp_path / "q.png"))
    assert "dscndo: completed 10 s" in out
    true = [float(v) for v in re.search(r"true:\s+(.*) N m", out).group(1).split()]
    est = [float(v) for v in re.search(r"estimated:\s+(.*) N m", out).group(1).split()]
    for t, e in zip(true, est, strict=True):
        assert abs(t - e) <= 0.05 * max(abs(t), 1e-4)
    assert (tmp_path / "q.png").stat().st_size > 10_000


def test_custom_python_controller_runs_in_the_loop():
    out = run("custom_controller.py")
    assert "lqr+filter: completed" in out


def test_numba_controller_example_runs_in_the_loop_and_the_study():
    out = run("numba_controller.py")
    assert "my-numba: completed 10 s" in out and "| my-numba | 20 |" in out
