"""Resets: a reset after any number of episodes is a fresh env's, and the vector env's
next-step autoreset inside the compiled step is single envs reset by hand."""

from __future__ import annotations

import numpy as np
import pytest

gym = pytest.importorskip(
    "gymnasium", reason="needs gymnasium: pip install 'mwip[rl]' (or pip install gymnasium)"
)

import mwip  # noqa: E402
from mwip.envs import BalanceEnv, BalanceVectorEnv, DriveEnv, DriveVectorEnv  # noqa: E402
from mwip.sim.protocol import asbuilt_protocol  # noqa: E402

SHORT = {"protocol": mwip.paper_protocol().replace(duration=0.1)}  # 20 steps: truncations
AS_BUILT = {"protocol": asbuilt_protocol()}  # DC motors, IMU and estimators
CONFIGS = {
    "balance": (BalanceEnv, {}),
    "balance-short": (BalanceEnv, SHORT),
    "balance-asbuilt": (BalanceEnv, AS_BUILT),
    "balance-randomized": (BalanceEnv, {"randomize": True, "slope_range_deg": 5.0}),
    "drive": (DriveEnv, {}),
}
VECTORS = {
    "balance": (BalanceVectorEnv, BalanceEnv, {}),
    "balance-short": (BalanceVectorEnv, BalanceEnv, SHORT),
    "balance-asbuilt": (BalanceVectorEnv, BalanceEnv, AS_BUILT),
    "drive": (DriveVectorEnv, DriveEnv, {}),  # the command is drawn in Python
}


def trajectory(env, seed, rng, steps):
    """Reset with ``seed`` and take ``steps`` random steps (no reset): what it returned."""
    obs, info = env.reset(seed=seed)
    out = [obs, info]
    for _ in range(steps):
        obs, reward, terminated, truncated, info = env.step(rng.uniform(-1.0, 1.0, 2))
        out += [obs, reward, terminated, truncated, info]
        if terminated or truncated:
            break
    return out, env.unwrapped.scenario


def same(a, b):
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        if isinstance(x, np.ndarray):
            assert np.array_equal(x, y)
        else:
            assert x == y


@pytest.mark.parametrize("name", CONFIGS)
def test_a_reset_after_episodes_is_a_fresh_envs_reset(name):
    """Episodes of all kinds first (options that change the robot, falls, a truncation),
    then reset(seed=7): the observations, rewards, flags and infos of a fresh env."""
    cls, kw = CONFIGS[name]
    used = cls(**kw)
    rng = np.random.default_rng(0)
    used.reset(seed=3)
    options = [None, {"slope": 0.05}, {"run": 4}, None, {"noise_seed": 2**70}, None,
               {"sensors": mwip.SensorModel.ideal()}, None]  # fmt: skip
    ends = 0
    for opt in options:
        used.reset(options=opt)
        for _ in range(2000):
            *_, terminated, truncated, _ = used.step(rng.uniform(-1.0, 1.0, 2))
            if terminated or truncated:
                ends += 1
                break
    assert ends == len(options)
    fresh = cls(**kw)
    a, scenario_a = trajectory(used, 7, np.random.default_rng(1), 300)
    b, scenario_b = trajectory(fresh, 7, np.random.default_rng(1), 300)
    same(a, b)
    assert scenario_a == scenario_b
    for k in range(3):  # and the episodes seeded by that reset
        same(trajectory(used, None, np.random.default_rng(k), 300)[0],
             trajectory(fresh, None, np.random.default_rng(k), 300)[0])  # fmt: skip


def by_hand(envs, seed, actions, options):
    """Gymnasium's next-step autoreset over single envs, written out (AutoresetMode.NEXT_STEP).

    The step after a robot's episode ended resets it: its action is ignored, it returns
    the reset's observation and info, reward 0, terminated = truncated = False.
    """
    n = len(envs)
    first = [env.reset(seed=seed + i, options=options) for i, env in enumerate(envs)]
    out = [(np.array([o for o, _ in first]), [i for _, i in first])]
    ended = np.zeros(n, dtype=bool)
    for a in actions:
        obs, rew = np.zeros((n, envs[0].observation_space.shape[0])), np.zeros(n)
        term, trunc, infos = np.zeros(n, dtype=bool), np.zeros(n, dtype=bool), []
        for i, env in enumerate(envs):
            if ended[i]:
                obs[i], info = env.reset()
            else:
                obs[i], rew[i], term[i], trunc[i], info = env.step(a[i])
            infos.append(info)
        ended = term | trunc
        out.append((obs, rew, term, trunc, infos))
    return out


def infos_of(vector_infos, n):
    """The vector env's infos as one dict per robot."""
    per = [{} for _ in range(n)]
    for key, value in vector_infos.items():
        if not key.startswith("_"):
            for i in np.flatnonzero(vector_infos["_" + key]):
                per[i][key] = value[i].item() if hasattr(value[i], "item") else value[i]
    return per


@pytest.mark.parametrize("name", VECTORS)
def test_vector_autoreset_is_single_envs_reset_at_the_next_step(name):
    vec_cls, cls, kw = VECTORS[name]
    n, steps = 4, 400
    vec = vec_cls(n, lanes=False, **kw)  # the scalar step: the single envs bit for bit
    if name != "drive":
        assert vec.unwrapped._episodes.seed_only  # reset inside the compiled step
    assert vec.metadata["autoreset_mode"] == gym.vector.AutoresetMode.NEXT_STEP
    actions = np.random.default_rng(4).uniform(-1.0, 1.0, (steps, n, 2))
    envs = [cls(**kw) for _ in range(n)]
    # The first episodes on a slope: the robots restarted later are the envs' own again.
    first = {"slope": 0.05}
    reference = by_hand(envs, 11, actions, first)
    obs, info = vec.reset(seed=11, options=first)
    assert np.array_equal(obs, reference[0][0])
    assert infos_of(info, n) == reference[0][1]
    restarts = np.zeros(n, dtype=int)
    for a, (r_obs, r_rew, r_term, r_trunc, r_infos) in zip(actions, reference[1:], strict=True):
        obs, rew, term, trunc, info = vec.step(a)
        assert np.array_equal(obs, r_obs)
        assert np.array_equal(rew, r_rew)
        assert np.array_equal(term, r_term) and np.array_equal(trunc, r_trunc)
        assert infos_of(info, n) == r_infos
        restarts += np.array(["noise_seed" in i for i in r_infos])
    assert restarts.min() >= 3  # several resets of every robot
    assert vec.scenarios == tuple(env.scenario for env in envs)
    assert np.array_equal(vec.states, np.array([env.state for env in envs]))
