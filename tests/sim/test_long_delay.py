"""Actuation delays longer than a sampling period (up to MAX_DELAY_PERIODS of them).

The independent check: the loop with a delay of m Ts + r is the loop with delay r run by
a controller that itself holds a queue of its last m (clipped) outputs, bit for bit. The
other paths (the Python loop, a numba controller, the batch kernel, the environments,
windows and sampling jitter, the motors) give the compiled loop's numbers.
"""

from __future__ import annotations

import numpy as np
import pytest
from tests._loop_helpers import PyWrap, linear_step

import mwip
from mwip.control import DSCNDO, LQR, StateFeedback
from mwip.control.motor_drive import VoltageDrive
from mwip.control.numba_controller import NumbaController
from mwip.errors import ParameterError
from mwip.plant.sensors import IMUParams
from mwip.sim import batch, inputs
from mwip.sim.inputs import batch_runs
from mwip.sim.protocol import asbuilt_protocol, paper_protocol
from mwip.sim.scenario import MAX_DELAY_PERIODS, Scenario, SensorModel, delay_split
from mwip.sim.slots import METRIC_COLUMNS, O_DURATION, O_PEAK_TILT, O_RMS_TORQUE, STATUS_NAMES

CASE = mwip.get_case("case0")
TS = 0.005
#: Case 0 with the paper's pushes over 2 s.
SCENARIO = paper_protocol().scenario(CASE).replace(duration=2.0)


class Queue:
    """A controller that holds its inner controller's outputs for ``m`` samples.

    Sample k outputs the inner torque of sample k - m (zero before the first), clipped to
    the limit as the loop clips; the inner controller is told its own clipped torque, as
    in a loop that delays it. Written without the loop's code: the independent model of
    a delay of m whole periods.
    """

    def __init__(self, inner, m, limit):
        self.inner = inner
        self.m = m
        self.limit = limit
        self.sampling_period = inner.sampling_period

    def reset(self, y0):
        return self.inner.reset(y0), (np.zeros(2),) * self.m, None

    def step(self, memory, y):
        inner_memory, sent, _ = memory
        u, inner_memory = self.inner.step(inner_memory, y)
        u = np.clip(np.asarray(u, dtype=np.float64), -self.limit, self.limit)
        queue = (*sent, u)
        return queue[0], (inner_memory, queue[1:], u)

    def applied(self, memory, u_applied):
        inner_memory, sent, u = memory
        applied = getattr(self.inner, "applied", None)
        if applied is not None:
            inner_memory = applied(inner_memory, u)
        return inner_memory, sent, u


def _queued(controller, scenario, m, rest):
    """The run with delay m Ts + rest, and the queued controller's with delay rest."""
    delayed = mwip.simulate(controller, scenario.replace(actuation_delay=m * TS + rest))
    queue = Queue(controller, m, scenario.torque_limit)
    queued = mwip.simulate(queue, scenario.replace(actuation_delay=rest))
    return delayed, queued


@pytest.mark.parametrize(("m", "rest"), [(1, 0.0), (3, 0.0), (2, 0.002), (4, 0.005)])
def test_a_long_delay_is_a_queue_of_commands_bit_for_bit(m, rest):
    delayed, queued = _queued(LQR.paper(), SCENARIO, m, rest)
    assert delayed.status == queued.status
    np.testing.assert_array_equal(delayed.state, queued.state)
    np.testing.assert_array_equal(delayed.measurement, queued.measurement)
    # The queue outputs the delayed run's commands m samples later, zeros before.
    np.testing.assert_array_equal(queued.torque[m:], delayed.torque[:-m])
    assert not np.any(queued.torque[:m])


def test_the_queue_holds_for_dscndo_told_its_own_torque_and_the_imu():
    """DSCNDO's observer is told the torque it commanded; the IMU's accelerometer sees
    the torque acting at the sampling instant (the delayed one)."""
    scenario = SCENARIO.replace(imu=IMUParams(), duration=1.5)
    delayed, queued = _queued(DSCNDO(CASE.nominal), scenario, 2, 0.003)
    assert delayed.status == queued.status == "completed"
    np.testing.assert_array_equal(delayed.state, queued.state)
    np.testing.assert_array_equal(delayed.aux["accel_x"], queued.aux["accel_x"])


def test_a_controller_that_survives_one_period_falls_at_the_longest_delay():
    """The delay acts: the longest one the loop carries topples the paper's LQR."""
    one = mwip.simulate(LQR.paper(), SCENARIO.replace(actuation_delay=TS))
    longest = mwip.simulate(LQR.paper(), SCENARIO.replace(actuation_delay=MAX_DELAY_PERIODS * TS))
    assert one.status == "completed" and longest.status == "fell"


def _asbuilt():
    return asbuilt_protocol().scenario(CASE).replace(duration=1.5)


@pytest.mark.parametrize("motors", [False, True])
def test_every_loop_gives_the_same_run_with_a_long_delay(motors):
    """Compiled, numba and Python controllers; torque source or the robot as built
    (motors, IMU, Kalman tilt), where the delay holds the duties."""
    K = LQR.paper().K
    scenario = (_asbuilt() if motors else SCENARIO).replace(actuation_delay=0.013)
    nominal = scenario.motor

    def drive(c):
        return VoltageDrive(c, nominal) if motors else c

    compiled = mwip.simulate(drive(StateFeedback(K)), scenario)
    numba = mwip.simulate(drive(NumbaController(linear_step, K.ravel(), memory_size=1)),
                          scenario)  # fmt: skip
    python = mwip.simulate(drive(PyWrap(StateFeedback(K))), scenario)
    for other in (numba, python):
        assert other.status == compiled.status
        np.testing.assert_array_equal(other.state, compiled.state)
        np.testing.assert_array_equal(other.measurement, compiled.measurement)
    if motors:
        np.testing.assert_array_equal(python.aux["duty_r"], compiled.aux["duty_r"])
        # Held duties, not torques: the run differs from the same delay on the
        # torque source and from the undelayed robot.
        undelayed = mwip.simulate(drive(StateFeedback(K)), scenario.replace(actuation_delay=0.0))
        assert np.max(np.abs(undelayed.state[:, 1] - compiled.state[:, 1])) > 1e-4
    # The batch kernel runs the same loop: its metrics are exact.
    shared, runs = batch_runs([scenario], motor_nominal=nominal)
    out = np.empty((1, len(METRIC_COLUMNS)))
    batch.run_batch(runs, shared, StateFeedback(K).config, out)
    assert STATUS_NAMES[int(out[0, 0])] == compiled.status
    assert out[0, O_PEAK_TILT] == np.max(np.abs(compiled.state[:, 1]))
    assert out[0, O_DURATION] == compiled.time[-1]
    assert out[0, O_RMS_TORQUE] == mwip.run_metrics(compiled).rms_torque


@pytest.mark.parametrize("jitter", [0.0, 2e-4])
def test_windows_carry_the_pending_commands(monkeypatch, jitter):
    """A run cut into windows of 7 samples is the whole run: the ring of pending commands
    and, with sampling jitter, the instants of the samples before the window."""
    sc = SCENARIO.replace(actuation_delay=0.012, sensors=SensorModel(sampling_jitter=jitter))
    whole = mwip.simulate(LQR.paper(), sc)
    monkeypatch.setattr(inputs, "WINDOW_STEPS", 7)
    cut = mwip.simulate(LQR.paper(), sc)
    np.testing.assert_array_equal(whole.state, cut.state)
    np.testing.assert_array_equal(whole.time, cut.time)


def test_with_jitter_the_switch_is_at_the_earlier_instant_plus_the_delay():
    """Delay m Ts + r with jitter: the torque of sample k switches at t_k + delay, which
    lies in period k + m. Set every offset to zero but one: moving t_k moves the switch."""
    sc = SCENARIO.replace(actuation_delay=0.012, sensors=SensorModel(sampling_jitter=2e-4))
    m, rest = delay_split(sc.n_delay_substeps, sc.n_substeps)
    assert (m, rest) == (2, 2)
    offsets = np.zeros(sc.n_steps + 1)
    offsets[10] = 1e-4
    L = inputs.loop_inputs(sc, jitter=offsets)
    cuts = np.cumsum(L.pieces, axis=1)
    t0 = np.arange(sc.n_steps) * TS + offsets[:-1]
    t_switch = (
        t0
        + np.take_along_axis(
            np.concatenate([np.zeros((sc.n_steps, 1)), cuts], axis=1), L.switch[:, None], axis=1
        )[:, 0]
    )
    expected = (np.arange(sc.n_steps) - m) * TS + offsets[np.maximum(np.arange(sc.n_steps) - m,
                                                                     0)] + 0.012  # fmt: skip
    np.testing.assert_allclose(t_switch, expected, rtol=0, atol=1e-12)
    assert abs(t_switch[12] - (10 * TS + 1e-4 + 0.012)) < 1e-12


def test_the_environment_steps_a_long_delay_as_simulate():
    pytest.importorskip("gymnasium", reason="needs gymnasium: pip install 'mwip[rl]'")
    from mwip.envs import BalanceEnv

    # A power-of-two torque limit: exact in the environment's action scale.
    protocol = asbuilt_protocol().replace(actuation_delay=0.017, torque_limit=2.0)
    env = BalanceEnv(protocol=protocol)
    obs, _ = env.reset(seed=4)
    controller = protocol.motor_drive(LQR.paper())
    run = mwip.simulate(controller, env.scenario.replace(duration=1.5))
    observations = [obs]
    for u in run.torque:
        obs, _, terminated, _, _ = env.step(u / env.torque_limit)
        observations.append(obs)
    np.testing.assert_array_equal(np.array(observations)[:-1, :5], run.measurement)
    np.testing.assert_array_equal(env.state, run.state[-1])


@pytest.mark.parametrize(
    ("changes", "match"),
    [
        (dict(actuation_delay=0.1005), r"actuation_delay = 0.1005: must be a multiple of "
                                       r"substep = 0.001 s in \[0, 20 x sampling_period = 0.1 s\]"),
        (dict(actuation_delay=0.0125), r"actuation_delay = 0.0125: must be a multiple"),
        (dict(actuation_delay=0.010, sensors=SensorModel(sampling_jitter=1e-4)),
         r"actuation_delay = 0.01: with sampling jitter .* past 1 x sampling_period, 0.005 s"),
        (dict(actuation_delay=0.011, sensors=SensorModel(sampling_jitter=4e-4)),
         r"past 2 x sampling_period, 0.001 s, must be in"),
    ],
)  # fmt: skip
def test_a_delay_beyond_the_ring_or_across_a_jittered_instant_is_refused(changes, match):
    with pytest.raises(ParameterError, match=match) as info:
        Scenario(**changes)
    assert "\n" not in str(info.value)


def test_the_longest_delay_and_a_jitter_clear_of_the_instants_are_accepted():
    assert Scenario(actuation_delay=0.1).n_delay_substeps == 100
    assert Scenario(actuation_delay=0.012, sensors=SensorModel(sampling_jitter=2e-4))


@pytest.mark.parametrize(
    ("n_delay", "split"),
    [(0, (0, 0)), (3, (0, 3)), (5, (0, 5)), (6, (1, 1)), (10, (1, 5)), (100, (19, 5))],
)
def test_the_split_of_a_delay_into_periods_and_rest(n_delay, split):
    assert delay_split(n_delay, 5) == split
