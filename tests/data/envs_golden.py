"""Regenerate tests/data/envs_balance_golden.npz: episodes of Balance-v0 (single and
vector env) under random actions, with falls, resets, randomised robots and slopes.

The stored file was written by the env of commit 7033cbe (before the DC-motor option
and Drive-v0); tests/envs/test_envs.py checks that today's env reproduces it bit for bit when
the motor model and its randomisation are off. Regenerate only when a change is meant
to move these numbers, and say so in the commit:
    .venv/bin/python tests/data/envs_golden.py
"""

from pathlib import Path

import numpy as np

from mwip.envs import BalanceEnv, BalanceVectorEnv

HERE = Path(__file__).parent
STEPS = 300


def record() -> dict[str, np.ndarray]:
    rng = np.random.default_rng(2024)
    env = BalanceEnv(randomize=True, slope_range_deg=5.0)
    obs, _ = env.reset(seed=11)
    single = {"obs": [obs], "reward": [], "state": [env.state]}
    for _ in range(STEPS):
        obs, reward, terminated, truncated, _ = env.step(rng.uniform(-0.5, 0.5, 2))
        single["obs"].append(obs)
        single["reward"].append(reward)
        single["state"].append(env.state)
        if terminated or truncated:
            obs, _ = env.reset()
            single["obs"].append(obs)
    vec = BalanceVectorEnv(3, randomize=True, slope_range_deg=5.0, lanes=False)
    obs, _ = vec.reset(seed=5)
    vector = {"obs": [obs], "reward": [], "state": [vec.states]}
    for _ in range(STEPS):
        obs, reward, terminated, truncated, _ = vec.step(rng.uniform(-0.5, 0.5, (3, 2)))
        vector["obs"].append(obs)
        vector["reward"].append(reward)
        vector["state"].append(vec.states)
    out = {f"single_{k}": np.array(v) for k, v in single.items()}
    out |= {f"vector_{k}": np.array(v) for k, v in vector.items()}
    return out


if __name__ == "__main__":
    np.savez_compressed(HERE / "envs_balance_golden.npz", **record())
