"""Gymnasium's ``"module:id"`` convention: ``gym.make("mwip:mwip/Balance-v0")`` works in a
fresh interpreter whichever of mwip and Gymnasium is imported first, and ``import mwip``
does not import Gymnasium."""

import subprocess
import sys

import pytest

pytest.importorskip("gymnasium")

CASES = {
    "gymnasium first": "import gymnasium as gym\n",
    "mwip first": "import mwip\nimport gymnasium as gym\n",
}


def _python(code):
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=300, check=False)  # fmt: skip


@pytest.mark.parametrize("order", CASES)
@pytest.mark.parametrize(
    ("env_id", "cls"), [("mwip/Balance-v0", "BalanceEnv"), ("mwip/Drive-v0", "DriveEnv")]
)
def test_make_with_the_module_prefix(order, env_id, cls):
    code = CASES[order] + (
        f"env = gym.make('mwip:{env_id}')\n"
        "obs, info = env.reset(seed=3)\n"
        "print(type(env.unwrapped).__name__, obs.shape == env.observation_space.shape)\n"
    )
    done = _python(code)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == [cls, "True"]


def test_the_vector_entry_point_is_registered_too():
    code = (
        "import gymnasium as gym\n"
        "env = gym.make_vec('mwip:mwip/Balance-v0', num_envs=3,"
        " vectorization_mode='vector_entry_point')\n"
        "print(type(env).__name__, env.num_envs)\n"
    )
    done = _python(code)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["BalanceVectorEnv", "3"]


def test_import_mwip_does_not_import_gymnasium():
    done = _python("import sys, mwip\nprint('gymnasium' in sys.modules)")
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "False"
