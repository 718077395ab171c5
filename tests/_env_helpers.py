"""What the environment tests share: running a policy for an episode, replaying torques."""

from __future__ import annotations

import numpy as np


def run_policy(env, policy, *, seed=None, options=None, max_steps=None):
    """Run one episode; observations (incl. the first), actions, rewards, last info."""
    obs, info = env.reset(seed=seed, options=options)
    policy.reset()
    observations, actions, rewards = [obs], [], []
    while True:
        a = policy(obs)
        obs, reward, terminated, truncated, info = env.step(a)
        observations.append(obs)
        actions.append(a)
        rewards.append(reward)
        if terminated or truncated or (max_steps and len(actions) >= max_steps):
            return np.array(observations), np.array(actions), np.array(rewards), info


class Replay:
    """A Python controller that outputs given torques (N m), one per sample."""

    def __init__(self, torques):
        self.torques = np.asarray(torques)

    def reset(self, y0):
        return 0

    def step(self, memory, y):
        return self.torques[memory], memory + 1


def lockstep(vec, sync, *, seed: int, steps: int, spread: float, check=None):
    """Reset ``vec`` and ``sync`` (a SyncVectorEnv of the single envs) with ``seed``,
    step both with the same random torques, assert every output equal; returns the
    reset infos of both and the number of episode ends. ``check(step_output)`` is
    called on every step's output of ``vec``."""
    o1, i1 = vec.reset(seed=seed)
    o2, i2 = sync.reset(seed=seed)
    assert np.array_equal(o1, o2)
    rng = np.random.default_rng(1)
    ends = 0
    for _ in range(steps):  # random torques: robots fall and restart
        a = rng.uniform(-spread, spread, (vec.num_envs, 2))
        r1, r2 = vec.step(a), sync.step(a)
        for x, y in zip(r1[:4], r2[:4], strict=True):
            assert np.array_equal(x, y)
        if check is not None:
            check(r1)
        ends += int(r1[2].sum() + r1[3].sum())
    return (i1, i2), ends
