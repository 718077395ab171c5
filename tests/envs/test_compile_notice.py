"""An environment says so, once, when its first reset or step compiles mwip's kernels.

A cold numba cache (a fresh install, an edited package) makes the first reset and step
compile for tens of seconds; a compilation is numba's ``numba:compile`` event for an
mwip kernel (:func:`mwip._numba_cache.on_first_compile`). Here a small kernel compiles
for real, and the environments' cold cache is mocked by firing that event's callback,
since compiling them for real takes a minute (the cold-cache notice of a fresh process
is tested in ``tests/test_numba_cache.py``).
"""

from __future__ import annotations

import contextlib
import warnings

import numpy as np
import pytest

pytest.importorskip(
    "gymnasium", reason="needs gymnasium: pip install 'mwip[rl]' (or pip install gymnasium)"
)

from numba import njit  # noqa: E402

from mwip.envs import BalanceEnv, BalanceVectorEnv  # noqa: E402
from mwip.envs import _kernel as kn  # noqa: E402


def _probe_kernel():
    """A kernel of mwip's, never compiled in this process."""

    def probe(x):
        return 2.0 * x

    probe.__module__ = "mwip.envs.probe"
    return njit(probe)


@contextlib.contextmanager
def _notices():
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        said: list[str] = []
        yield said
    said += [str(w.message) for w in caught if kn.COMPILING in str(w.message)]


@pytest.fixture
def fresh_process(monkeypatch):
    """Nothing told and no kernel called yet, as in a new process."""
    monkeypatch.setattr(kn, "_told", [])
    monkeypatch.setattr(kn, "_called", set())


def test_a_kernel_compiling_is_told_once_per_process(fresh_process):
    first, second = _probe_kernel(), _probe_kernel()
    with _notices() as said:
        with kn.compile_watch(first):
            assert first(1.5) == 3.0
    assert len(said) == 1
    with _notices() as said:
        with kn.compile_watch(first):  # already compiled: nothing to say
            assert first(2.5) == 5.0
        with kn.compile_watch(second):  # compiles, but the process was told already
            assert second(1.0) == 2.0
    assert said == []


def test_a_loaded_kernel_says_nothing(fresh_process):
    with _notices():  # on a cold cache, they compile here (and say so)
        env = BalanceVectorEnv(2)
        env.reset(seed=0)
        env.step(np.zeros((2, 2)))  # the kernels are in memory or the cache now
    env.close()
    kn._called.clear()
    kn._told.clear()
    with _notices() as said:
        env = BalanceVectorEnv(2)
        env.reset(seed=1)
        env.step(np.zeros((2, 2)))
    assert said == []
    env.close()


@pytest.mark.parametrize(
    ("make", "step_kernel"),
    [(lambda: BalanceVectorEnv(3), kn.batch_step_lanes), (BalanceEnv, kn.env_step)],
    ids=["vector", "single"],
)
def test_an_env_on_a_cold_cache_tells_once(fresh_process, monkeypatch, make, step_kernel):
    # The cold cache, mocked: every first call of a kernel compiles (the callback of
    # on_first_compile fires, as numba's compile event would fire it).
    @contextlib.contextmanager
    def cold(callback):
        callback()
        yield

    monkeypatch.setattr(kn, "on_first_compile", cold)
    env = make()
    with _notices() as said:
        env.reset(seed=0)
        env.step(env.action_space.sample() * 0.0)
        env.reset(seed=1)
        env.step(env.action_space.sample() * 0.0)
    assert len(said) == 1
    assert "compiling the environment's reset and step once" in said[0]
    assert kn._called == {kn.start_episode, step_kernel}  # both went through the watch
    env.close()
