"""Edges of the command line: a run too short to have a sample, a reader that closes the
pipe early."""

import subprocess
import sys

MWIP = [sys.executable, "-m", "mwip"]


def test_a_run_shorter_than_one_sample_is_refused_in_one_line(tmp_path):
    out = subprocess.run([*MWIP, "simulate", "--case", "case0", "--controller", "dscndo",
                          "--duration", "1e-9"], capture_output=True, text=True, cwd=tmp_path,
                         timeout=300, check=False)  # fmt: skip
    assert out.returncode == 2
    assert out.stderr.count("\n") == 1 and "Traceback" not in out.stderr
    assert "Scenario.duration = 1e-09 s" in out.stderr and "sampling_period" in out.stderr
    assert list(tmp_path.iterdir()) == []


def test_a_closed_pipe_ends_quietly():
    # The reader is gone before mwip writes its first line (as `mwip cases | head -0`).
    proc = subprocess.Popen([*MWIP, "cases"], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.close()
    _, err = proc.communicate(timeout=300)
    assert proc.returncode in (0, 128 + 13)
    assert err == b""
