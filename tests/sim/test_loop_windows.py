"""The compiled loop runs in windows: the same run whatever the window size, decimated
records, the memory check, interrupts between windows and honest completion messages."""

import math

import numpy as np
import pytest

import mwip
from mwip.control import DSCNDO, LQR
from mwip.errors import ControllerError, ResourceError
from mwip.sim import inputs
from mwip.sim.inputs import loop_inputs
from mwip.sim.loop import simulate
from mwip.sim.scenario import Scenario

CASE = mwip.CASES["case2"]
SCENARIO = mwip.paper_protocol().scenario(CASE, seed=3)


class PyLQR:
    """The paper's LQR written in Python (exercises the Python loop)."""

    def __init__(self):
        self.inner = LQR.paper()

    def reset(self, y0):
        return self.inner.reset(y0)

    def step(self, memory, y):
        return self.inner.step(memory, y)


def _arrays(r):
    return [r.time, r.state, r.measurement, r.torque, *r.signals.values()]


@pytest.mark.parametrize("make", [lambda: DSCNDO(CASE.nominal), PyLQR], ids=["compiled", "py"])
@pytest.mark.parametrize("window", [1, 7, 333])
def test_window_size_does_not_change_the_run(monkeypatch, make, window):
    scenario = SCENARIO.replace(duration=2.0)
    whole = simulate(make(), scenario)
    monkeypatch.setattr(inputs, "WINDOW_STEPS", window)
    cut = simulate(make(), scenario)
    assert cut.status == whole.status and cut.message == whole.message
    for a, b in zip(_arrays(whole), _arrays(cut), strict=True):
        np.testing.assert_array_equal(a, b)


def test_noise_drawn_per_window_equals_the_whole_draw():
    stream = inputs.NoiseStream(SCENARIO)
    parts = np.concatenate([stream.take(n) for n in (1, 500, 3, 1496)])
    np.testing.assert_array_equal(parts, loop_inputs(SCENARIO).noise)


def test_record_every_keeps_every_kth_sample_and_the_end(monkeypatch):
    monkeypatch.setattr(inputs, "WINDOW_STEPS", 300)
    full = simulate(DSCNDO(CASE.nominal), SCENARIO)
    thin = simulate(DSCNDO(CASE.nominal), SCENARIO, record_every=7)
    n = full.torque.shape[0]
    keep = np.arange(0, n, 7)
    np.testing.assert_array_equal(thin.time, np.append(full.time[keep], full.time[-1]))
    np.testing.assert_array_equal(thin.state[:-1], full.state[keep])
    np.testing.assert_array_equal(thin.state[-1], full.state[-1])
    np.testing.assert_array_equal(thin.torque, full.torque[keep])
    for name in full.signals:
        np.testing.assert_array_equal(thin.signals[name], full.signals[name][keep])
    assert thin.message == full.message


def test_record_every_of_a_fall_keeps_the_falling_sample():
    scenario = SCENARIO.replace(initial_state=(0, 0.5, 0, 0, 0, 0))
    full = simulate(LQR.paper(), scenario, torque_limit=0.1)
    thin = simulate(LQR.paper(), scenario, torque_limit=0.1, record_every=10)
    assert full.fell and thin.fell
    np.testing.assert_array_equal(thin.state[-1], full.state[-1])
    assert thin.time[-1] == full.time[-1]


def test_a_run_that_would_not_fit_in_memory_is_refused_before_it_starts(monkeypatch):
    monkeypatch.setenv("MWIP_MAX_MEMORY", str(50 * 2**20))
    long = SCENARIO.replace(duration=2e4)
    need = inputs.memory_estimate(long)
    assert need > 50 * 2**20
    with pytest.raises(ResourceError, match=r"record_every >= \d+") as info:
        simulate(DSCNDO(CASE.nominal), long)
    k_ = int(str(info.value).rsplit(">= ", 1)[1])
    assert inputs.memory_estimate(long, k_) <= 50 * 2**20


def test_interrupt_between_windows_stops_the_run(monkeypatch):
    monkeypatch.setattr(inputs, "WINDOW_STEPS", 100)
    calls = []

    def push(t):
        calls.append(t.size)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return np.zeros((t.size, 3))

    with pytest.raises(KeyboardInterrupt):
        simulate(DSCNDO(CASE.nominal), SCENARIO.replace(disturbance=push))
    assert len(calls) == 3  # the third window never ran


def test_message_states_the_simulated_time():
    r = simulate(DSCNDO(CASE.nominal), SCENARIO, duration=0.0126)
    assert r.time[-1] == pytest.approx(0.015)
    assert "completed 0.015 s" in r.message and "0.0126" in r.message
    assert simulate(DSCNDO(CASE.nominal), SCENARIO, duration=0.02).message == "completed 0.02 s"


class Returns:
    def __init__(self, out):
        self.out = out

    def reset(self, y0):
        return None

    def step(self, memory, y):
        return self.out


@pytest.mark.parametrize(
    ("out", "match"),
    [
        ((np.array([math.inf, 0.0]), None), "non-finite"),
        ((["1", "2"], None), "must be 2 real numbers"),
        ((np.zeros(3), None), "must be 2 real numbers"),
        ((0.0, 0.0, None), "got 3 values"),
        (None, "got NoneType"),
    ],
    ids=["inf", "strings", "three", "3-tuple", "none"],
)
def test_bad_controller_output_is_a_clear_error(out, match):
    with pytest.raises(ControllerError, match=match):
        simulate(Returns(out), Scenario(duration=0.02))
