"""The environments' compiled step reads no array out of its bounds.

numba does not check indices unless ``NUMBA_BOUNDSCHECK=1``: a read past an array's end
returns whatever lies there. A fresh process with bounds checking on (and its own, empty
cache, so the kernels are compiled with the checks) steps both environments through
random actions and resets.
"""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

_SCRIPT = """
import gymnasium as gym
import mwip  # noqa: F401
for name in ("mwip/Balance-v0", "mwip/Drive-v0"):
    env = gym.make("mwip:" + name)
    env.reset(seed=0)
    env.action_space.seed(0)
    for _ in range(60):
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        if terminated or truncated:
            env.reset()
print("in bounds")
"""


@pytest.mark.slow
def test_env_steps_stay_in_bounds(tmp_path):
    pytest.importorskip("gymnasium")
    env = dict(os.environ, NUMBA_BOUNDSCHECK="1", NUMBA_CACHE_DIR=str(tmp_path / "cache"))
    out = subprocess.run([sys.executable, "-c", _SCRIPT], env=env, capture_output=True,
                         text=True, timeout=1800)  # fmt: skip
    assert out.returncode == 0, out.stderr[-2000:]
    assert "in bounds" in out.stdout
