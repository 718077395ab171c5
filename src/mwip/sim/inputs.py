"""What the compiled loop reads about a run: :class:`LoopInputs`, window by window.

:func:`loop_inputs` turns a :class:`~mwip.sim.scenario.Scenario` into the loop's flat
inputs: the packed plant, the external torques at the RK4 stage times, the sensor noise,
the IMU's normals and the sampling jitter (each drawn from its own seeded stream, so a
run cut into windows draws exactly the numbers of the whole run), the command, and the
actuator and sensing configuration arrays (slots of :mod:`mwip.sim.slots`).
:func:`windows` cuts a run into windows of at most :data:`WINDOW_STEPS` samples so the
memory stays bounded however long the run; :func:`memory_estimate` and
:func:`memory_limit` say what a run needs and may take. :class:`BatchRuns` is what
differs between the runs of a batch (:mod:`mwip.sim.batch`).
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from mwip.control._kernels import N_SIGNALS_ALL
from mwip.errors import ParameterError, ResourceError
from mwip.plant.motor import MotorParams
from mwip.plant.sensors import IMU_LAYOUT
from mwip.sim.scenario import (
    JITTER_CLIP,
    SPEED_ESTIMATORS,
    TILT_ESTIMATORS,
    Scenario,
    delay_split,
    sample_disturbance,
)
from mwip.sim.slots import (
    A_MODE,
    A_NOM,
    A_SIZE,
    A_TRUE,
    MAX_DELAY_PERIODS,
    X_SIZE,
    Z_COMP_A,
    Z_KB0,
    Z_KQA,
    Z_KQB,
    Z_KR,
    Z_LP_A,
    Z_MODE,
    Z_OBS_Q,
    Z_OBS_V0,
    Z_SIZE,
    Z_SPEED,
    Z_TILT,
)

__all__ = [
    "LoopInputs",
    "loop_inputs",
    "BatchRuns",
    "batch_runs",
    "windows",
    "WINDOW_STEPS",
    "memory_estimate",
    "memory_limit",
    "check_memory",
    "disturbance_table",
    "command_table",
    "act_config",
    "sense_config",
    "NoiseStream",
    "IMUNoiseStream",
    "IMU_SPAWN_KEY",
    "JitterStream",
]


class LoopInputs(NamedTuple):
    """Everything the compiled loop reads about a run, built by :func:`loop_inputs`.

    One object feeds :func:`mwip.simulate`, the batch kernel (:mod:`mwip.sim.batch`),
    the environments (:mod:`mwip.envs`) and the benchmarks. A run may be cut into
    windows of consecutive samples (``first_step .. first_step + n_steps - 1``); ``D``
    and ``noise`` cover that window.
    """

    P: np.ndarray  # plant parameters, RobotParams.to_array() layout
    slope: float  # ground inclination, rad
    s0: np.ndarray  # initial 8-state (model.STATE_NAMES)
    first_step: int  # global index of the window's first sample
    n_steps: int  # samples in this window
    n_sub: int  # RK4 substeps per sampling period
    h: float  # RK4 substep, s
    Ts: float  # sampling period, s
    D: np.ndarray  # external torques at the RK4 stage times, (n_steps * n_sub, 9), N m
    noise: np.ndarray  # sensor noise per sample, (n_steps, 2): tilt (rad), gyro (rad/s)
    enc_res: float  # encoder resolution, rad per count (0: ideal encoders)
    torque_limit: float  # actuator limit per wheel, N m
    fall_angle: float  # |theta| beyond this is a fall, rad
    n_delay: int  # actuation delay, substeps
    act: np.ndarray  # actuator configuration, A_* slots (torque mode: all zeros)
    sense: np.ndarray  # sensing/estimation configuration, Z_* slots (today's: zeros)
    imu: np.ndarray  # IMUParams.to_array() (IMU_LAYOUT), zeros without an IMU
    imu_noise: np.ndarray  # standard normals per sample, (n_steps, 9) or (0, 9) w/o IMU
    aux: np.ndarray  # OUTPUT: per-sample actuator/estimator record, (n_steps, X_SIZE)
    # or (0, X_SIZE) when neither a motor nor an IMU is simulated (written by the loop)
    command: np.ndarray  # command per sample, (n_steps, 2): v_d (m/s), omega_d (rad/s)
    # Sampling jitter (SensorModel.sampling_jitter); all three empty without it:
    jitter: np.ndarray  # offsets e_k of the instants from k Ts, s, (n_steps + 1,) or (0,)
    pieces: np.ndarray  # RK4 step lengths of each period t_k .. t_k+1, s, (n_steps, M)
    # (0 marks an unused slot); D then has M rows per sample, one per piece
    switch: np.ndarray  # per period: pieces before this index carry the earlier command


class BatchRuns(NamedTuple):
    """What differs between the runs of a batch (:mod:`mwip.sim.batch`).

    Run ``i`` is in row ``i`` of every field; the rest of the loop's inputs is one
    :class:`LoopInputs`.

    Built by :func:`batch_runs`. Without sampling jitter the external torques are the
    same for every run (``D`` has one row) and the jitter fields are empty.
    """

    P: np.ndarray  # plant parameters, (m, len(RobotParams.to_array()))
    slope: np.ndarray  # ground inclination, rad, (m,)
    noise: np.ndarray  # sensor noise, (m, n_steps, 2)
    imu_noise: np.ndarray  # IMU standard normals, (m, n_steps, 9), or (m, 0, 9)
    jitter: np.ndarray  # sampling-instant offsets, s, (m, n_steps + 1), or (m, 0)
    pieces: np.ndarray  # RK4 piece lengths, s, (m, n_steps, M), or (m, 0, 0)
    switch: np.ndarray  # switching piece per period, (m, n_steps), or (m, 0)
    D: np.ndarray  # external torques, (m, rows, 9) with jitter, else (1, rows, 9)

    def take(self, i: int) -> BatchRuns:
        """Run ``i`` alone, as a batch of one."""
        one = slice(i, i + 1)
        shared_d = self.D.shape[0] == 1
        return BatchRuns._make((*(v[one] for v in self[:-1]), self.D if shared_d else self.D[one]))


def batch_runs(scenarios: Sequence[Scenario], motor_nominal: MotorParams | None = None):
    """Split a study's runs into shared loop inputs and per-run arrays.

    Returns the shared :class:`LoopInputs` (of ``scenarios[0]``) and the
    :class:`BatchRuns` of ``scenarios``, which must differ only in plant, slope and seed.
    """
    Ls = [loop_inputs(s, motor_nominal=motor_nominal) for s in scenarios]
    L = Ls[0]
    jittered = L.jitter.shape[0] > 0

    def stack(name):
        return np.ascontiguousarray(np.stack([getattr(x, name) for x in Ls]))

    runs = BatchRuns(
        P=stack("P"), slope=np.array([x.slope for x in Ls], dtype=np.float64),
        noise=stack("noise"), imu_noise=stack("imu_noise"), jitter=stack("jitter"),
        pieces=stack("pieces"), switch=stack("switch"),
        D=stack("D") if jittered else np.ascontiguousarray(L.D[None]),
    )  # fmt: skip
    return L, runs


#: Samples per window of the compiled loop: between windows the loop returns to Python,
#: so Ctrl-C stops a long run promptly, and the external-torque table and the noise are
#: built one window at a time, so their memory stays bounded however long the run.
WINDOW_STEPS = 20_000
#: Stage-time rows of the external-torque table per window, at most (bounds the memory
#: of very fine substeps).
_WINDOW_SUBSTEPS = 2_000_000
#: Bytes recorded per kept sample: state, measurement, torque and internal signals.
_BYTES_PER_SAMPLE = 8 * (8 + 5 + 2 + N_SIGNALS_ALL)


def _stage_times(scenario: Scenario, first: int = 0, count: int | None = None) -> np.ndarray:
    """Return the times at which the external torque is sampled.

    The (right limit of the) start, the middle and the (left limit of the) end of every
    RK4 substep of samples ``first .. first+count-1``, shape (count * n_substeps, 3).
    """
    n_sub = scenario.n_substeps
    count = scenario.n_steps - first if count is None else count
    h = scenario.substep
    i = np.arange(first * n_sub, (first + count) * n_sub)
    t0 = i * h
    t1 = (i + 1) * h
    # The limits are taken 1e-9 h inside the substep, not one ulp: k * h can round to
    # either side of the literal a pulse edge is written as (52 * 0.001 > 0.052,
    # 5 * 0.0003 < 0.0015), and a one-ulp step then puts the edge in the wrong substep.
    inset = 1e-9 * h
    return np.stack([t0 + inset, t0 + 0.5 * h, t1 - inset], axis=1)


def disturbance_table(scenario: Scenario, first: int = 0, count: int | None = None):
    """Tabulate the external torques at the RK4 stage times of some samples.

    Parameters
    ----------
    scenario : Scenario
        The run whose :attr:`Scenario.disturbance` is sampled.
    first : int
        The first sample.
    count : int, optional
        How many samples (default: to the end of the run).

    Returns
    -------
    numpy.ndarray
        Torques (N m), shape (count * n_substeps, 9): the three rows of (1) at the start,
        middle and end of every substep.
    """
    times = _stage_times(scenario, first, count)
    values = sample_disturbance(scenario.disturbance, times.ravel())
    return np.ascontiguousarray(values.reshape(times.shape[0], 9))


class NoiseStream:
    """The scenario's sensor noise, drawn window by window from one seeded stream.

    The numbers are the same as drawing the whole run at once.
    """

    def __init__(self, scenario: Scenario):
        sens = scenario.sensors
        self._rng = np.random.default_rng(scenario.seed)
        self._scale = np.array([sens.tilt_noise, sens.gyro_noise])

    def take(self, count: int) -> np.ndarray:
        """Draw the next ``count`` samples' noise, shape (count, 2): tilt (rad), gyro (rad/s)."""
        return self._rng.standard_normal((count, 2)) * self._scale


#: The spawn key of the IMU's generator, from the scenario's seed (:class:`IMUNoiseStream`).
IMU_SPAWN_KEY = 1


class IMUNoiseStream:
    """The IMU's standard normals (9 per sample), drawn window by window.

    They come from a second generator spawned from the scenario's seed, so today's two
    noise columns stay exactly what they are.
    """

    def __init__(self, scenario: Scenario):
        self._rng = None  # without an IMU, no generator (building one costs a run ~1%)
        if scenario.imu is not None:
            seq = np.random.SeedSequence(scenario.seed, spawn_key=(IMU_SPAWN_KEY,))
            self._rng = np.random.default_rng(seq)

    def take(self, count: int) -> np.ndarray:
        """Draw the next ``count`` samples' normals, shape (count, 9); (0, 9) without an IMU."""
        if self._rng is None:
            return np.zeros((0, 9))
        return self._rng.standard_normal((count, 9))


class JitterStream:
    """The offsets e_k (s) of the sampling instants t_k = k Ts + e_k, window by window.

    They come from a third generator spawned from the scenario's seed (the sensor noise
    streams stay what they are); e_0 = 0. ``take(count)`` gives the window's count + 1
    offsets, its samples' and the next sample's (where its last period ends), and sets
    :attr:`before` to the offsets of the :data:`~mwip.sim.slots.MAX_DELAY_PERIODS`
    samples before the window (0 before t = 0): a delay longer than a period switches
    at the instant of an earlier sample plus the delay.
    """

    def __init__(self, scenario: Scenario):
        sens = scenario.sensors
        self._std = sens.sampling_jitter
        self._uniform = sens.jitter_distribution == "uniform"
        self._rng = None  # without jitter, no generator (as IMUNoiseStream)
        if self._std != 0.0:
            self._rng = np.random.default_rng(np.random.SeedSequence(scenario.seed, spawn_key=(2,)))
        self._last = 0.0
        self._recent = np.zeros(MAX_DELAY_PERIODS)
        #: Offsets (s) of the samples before the window last taken, oldest first.
        self.before = np.zeros(MAX_DELAY_PERIODS)

    def take(self, count: int) -> np.ndarray:
        """Draw the next window's count + 1 offsets (s); empty without sampling jitter."""
        if self._rng is None:
            return np.zeros(0)
        if self._uniform:
            e = math.sqrt(3.0) * self._std * (2.0 * self._rng.random(count) - 1.0)
        else:
            bound = JITTER_CLIP * self._std
            e = np.clip(self._std * self._rng.standard_normal(count), -bound, bound)
        out = np.concatenate([[self._last], e])
        self._last = float(out[-1])
        self.before = self._recent
        self._recent = np.concatenate([self._recent, out[:-1]])[out.size - 1 :]
        return out


def _jitter_schedule(scenario: Scenario, first: int, offsets: np.ndarray, before: np.ndarray):
    """Cut the jittered periods ``first .. first + count - 1`` into RK4 pieces.

    Here count = len(offsets) - 1: the fixed substep grid i h is cut at t_k, at the
    switching instant in the period and at t_k+1. The switch in period k is that of the
    command of sample k - periods (:func:`~mwip.sim.scenario.delay_split`), at
    t_(k - periods) + delay: t_k + delay for a delay of at most one period, else an
    earlier instant, whose offset is in ``before`` (the samples before the window) when
    it precedes the window. Returns the piece lengths (count, M), the index of the first
    piece after the switch (count,) and the external torques at the pieces' stage times
    (count * M, 9).

    Grid points within 1e-9 h of an instant are dropped (no sliver steps); unused
    slots have length 0 and are skipped by the loop.
    """
    Ts, h = scenario.sampling_period, scenario.substep
    count = offsets.size - 1
    t = (first + np.arange(count + 1)) * Ts + offsets
    t0, t1 = t[:-1], t[1:]
    periods = delay_split(scenario.n_delay_substeps, scenario.n_substeps)[0]
    if periods == 0:
        t_sw = t0 + scenario.actuation_delay
    else:
        e = np.concatenate([before, offsets[:-1]])[before.size - periods :][:count]
        t_from = (first - periods + np.arange(count)) * Ts + e
        # Scenario keeps the switch inside the period; clip the rounding of its sums.
        t_sw = np.clip(t_from + scenario.actuation_delay, t0, t1)
    span = Ts + 2.0 * scenario.sensors.jitter_bound
    n_grid = int(math.ceil(span / h)) + 1
    grid = (np.floor(t0 / h)[:, None] + 1.0 + np.arange(n_grid)[None, :]) * h
    tol = 1e-9 * h
    bad = grid >= (t1 - tol)[:, None]
    for instant in (t0, t_sw):
        bad |= np.abs(grid - instant[:, None]) <= tol
    grid[bad] = np.broadcast_to(t1[:, None], grid.shape)[bad]
    bounds = np.sort(np.concatenate([t0[:, None], t_sw[:, None], grid, t1[:, None]], axis=1))
    pieces = np.ascontiguousarray(np.diff(bounds, axis=1))
    switch = np.sum(bounds[:, 1:] <= t_sw[:, None], axis=1).astype(np.int64)
    start = bounds[:, :-1]
    inset = 1e-9 * pieces  # as _stage_times: just inside each piece
    times = np.stack([start + inset, start + 0.5 * pieces, start + pieces - inset], axis=2)
    values = sample_disturbance(scenario.disturbance, times.ravel())
    D = np.ascontiguousarray(values.reshape(count * pieces.shape[1], 9))
    return pieces, switch, D


def act_config(scenario: Scenario, motor_nominal: MotorParams | None) -> np.ndarray:
    """Pack the actuator configuration of ``scenario`` (the loop's ``A_*`` slots).

    Parameters
    ----------
    scenario : Scenario
        The run; without motors (a torque source) the row is zeros.
    motor_nominal : MotorParams or None
        The firmware's motor of the torque-to-duty conversion; None: the true motor.

    Returns
    -------
    numpy.ndarray
        The row, ``A_SIZE`` entries: mode, true motor, nominal motor.
    """
    act = np.zeros(A_SIZE)
    if scenario.motor is not None:
        act[A_MODE] = 1.0
        act[A_TRUE:A_NOM] = scenario.motor.to_array()
        act[A_NOM:A_SIZE] = (motor_nominal or scenario.motor).to_array()
    return act


def sense_config(scenario: Scenario) -> np.ndarray:
    """Pack the sensing configuration of ``scenario`` (the loop's ``Z_*`` slots).

    Parameters
    ----------
    scenario : Scenario
        The run; without an IMU the row is zeros.

    Returns
    -------
    numpy.ndarray
        The row, ``Z_SIZE`` entries: the estimators' codes and constants (filter
        coefficients, Kalman and observer variances).
    """
    Z = np.zeros(Z_SIZE)
    e = scenario.estimator
    imu = scenario.imu
    if imu is None or e is None:  # Scenario gives every IMU an estimator, and only an IMU
        return Z
    Ts = scenario.sampling_period
    Z[Z_MODE] = 1.0
    Z[Z_TILT] = TILT_ESTIMATORS.index(e.tilt)
    Z[Z_SPEED] = SPEED_ESTIMATORS.index(e.speed)
    Z[Z_COMP_A] = e.time_constant / (e.time_constant + Ts)
    Z[Z_KQA] = (imu.gyro_noise * Ts) ** 2
    Z[Z_KQB] = imu.gyro_bias_walk**2 * Ts
    Z[Z_KR] = e.kalman_tilt_noise**2
    Z[Z_KB0] = e.kalman_initial_bias_std**2
    T = e.speed_time_constant
    Z[Z_LP_A] = math.exp(-Ts / T) if T > 0 else 0.0
    Z[Z_OBS_Q] = e.observer_jerk_density
    Z[Z_OBS_V0] = e.observer_initial_rate_std**2
    return Z


def loop_inputs(scenario: Scenario, first: int = 0, count: int | None = None, *,
                noise: np.ndarray | None = None, imu_noise: np.ndarray | None = None,
                motor_nominal: MotorParams | None = None,
                jitter: np.ndarray | None = None,
                jitter_before: np.ndarray | None = None) -> LoopInputs:  # fmt: skip
    """Return the compiled loop's inputs for some samples of ``scenario``.

    The samples are ``first .. first + count - 1`` (default: the whole run).

    ``noise`` (shape (count, 2)) is the window's sensor noise, ``imu_noise`` its IMU
    normals and ``jitter`` its count + 1 sampling-instant offsets (:class:`JitterStream`),
    ``jitter_before`` the offsets of the samples before the window
    (:attr:`JitterStream.before`, read by a delay longer than a period); by default they
    are drawn from the scenario's seed, which is right for a whole run (``first = 0``).
    """
    count = scenario.n_steps - first if count is None else count
    if noise is None:
        if first != 0:
            raise ParameterError("loop_inputs: pass the window's noise when first > 0")
        noise = NoiseStream(scenario).take(count)
    if imu_noise is None:
        if first != 0 and scenario.imu is not None:
            raise ParameterError("loop_inputs: pass the window's imu_noise when first > 0")
        imu_noise = IMUNoiseStream(scenario).take(count)
    if jitter is None:
        if first != 0 and scenario.sensors.sampling_jitter > 0.0:
            raise ParameterError("loop_inputs: pass the window's jitter when first > 0")
        jitter = JitterStream(scenario).take(count)
    if jitter_before is None:
        if first != 0 and jitter.size:
            raise ParameterError("loop_inputs: pass the window's jitter_before when first > 0")
        jitter_before = np.zeros(MAX_DELAY_PERIODS)
    if jitter.size:
        pieces, switch, D = _jitter_schedule(scenario, first, jitter, jitter_before)
    else:
        pieces, switch = np.zeros((0, 0)), np.zeros(0, dtype=np.int64)
        D = disturbance_table(scenario, first, count)
    recorded = scenario.motor is not None or scenario.imu is not None
    s0 = np.zeros(8)
    s0[: len(scenario.initial_state)] = scenario.initial_state
    return LoopInputs(
        P=scenario.params.to_array(),
        slope=scenario.slope,
        s0=s0,
        first_step=int(first),
        n_steps=int(count),
        n_sub=scenario.n_substeps,
        h=scenario.substep,
        Ts=scenario.sampling_period,
        D=D,
        noise=np.ascontiguousarray(noise, dtype=np.float64),
        enc_res=scenario.sensors.resolution(scenario.params.gear_ratio),
        torque_limit=scenario.torque_limit,
        fall_angle=scenario.fall_angle,
        n_delay=scenario.n_delay_substeps,
        command=command_table(scenario, first, count, jitter),
        act=act_config(scenario, motor_nominal),
        sense=sense_config(scenario),
        imu=scenario.imu.to_array() if scenario.imu is not None else np.zeros(len(IMU_LAYOUT)),
        imu_noise=np.ascontiguousarray(imu_noise, dtype=np.float64),
        aux=np.full((int(count) if recorded else 0, X_SIZE), np.nan),
        jitter=np.ascontiguousarray(jitter, dtype=np.float64),
        pieces=pieces,
        switch=switch,
    )


def command_table(scenario: Scenario, first: int, count: int, jitter=()) -> np.ndarray:
    """Tabulate the command at the sampling instants of samples ``first .. first+count-1``.

    Zeros without a command, shape (count, 2); ``jitter``: their offsets (s), if any.
    """
    if scenario.command is None or count == 0:
        return np.zeros((count, 2))
    t = (first + np.arange(count)) * scenario.sampling_period
    if len(jitter):
        t = t + jitter[:count]
    return np.ascontiguousarray(scenario.command.sample(t))


def windows(scenario: Scenario, motor_nominal: MotorParams | None = None):
    """Yield the loop inputs of consecutive windows covering the whole run."""
    per_window = max(1, min(WINDOW_STEPS, _WINDOW_SUBSTEPS // scenario.n_substeps))
    stream = NoiseStream(scenario)
    imu_stream = IMUNoiseStream(scenario)
    jitter_stream = JitterStream(scenario)
    first = 0
    while first < scenario.n_steps:
        count = min(per_window, scenario.n_steps - first)
        jitter = jitter_stream.take(count)
        yield loop_inputs(
            scenario, first, count, noise=stream.take(count), imu_noise=imu_stream.take(count),
            motor_nominal=motor_nominal, jitter=jitter, jitter_before=jitter_stream.before,
        )  # fmt: skip
        first += count


def memory_estimate(scenario: Scenario, record_every: int = 1) -> int:
    """Estimate the bytes a run of ``scenario`` needs.

    What it records (every ``record_every``-th sample and the last) plus one window of the
    loop.
    """
    return _kept_samples(scenario, record_every) * _BYTES_PER_SAMPLE + _window_bytes(scenario)


def _kept_samples(scenario: Scenario, record_every: int) -> int:
    return scenario.n_steps // record_every + 2


def _window_bytes(scenario: Scenario) -> int:
    window = min(WINDOW_STEPS, scenario.n_steps)
    table = min(window * scenario.n_substeps, _WINDOW_SUBSTEPS)
    return window * (_BYTES_PER_SAMPLE + 16) + table * (9 + 3) * 8


def memory_limit() -> int:
    """Return the most a single run may allocate (bytes).

    ``MWIP_MAX_MEMORY`` bytes if set, else half of this machine's physical memory.
    """
    env = os.environ.get("MWIP_MAX_MEMORY")
    if env:
        try:
            value = int(float(env))
        except ValueError:
            raise ParameterError(f"MWIP_MAX_MEMORY = {env!r}: must be a number of bytes") from None
        if value <= 0:
            raise ParameterError(f"MWIP_MAX_MEMORY = {env!r}: must be > 0 bytes")
        return value
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE") // 2
    except (AttributeError, ValueError, OSError):  # pragma: no cover - non-POSIX
        return 8 << 30


def check_memory(scenario: Scenario, record_every: int) -> None:
    """Refuse a run that would need more memory than :func:`memory_limit` allows.

    Parameters
    ----------
    scenario : Scenario
        The run.
    record_every : int
        Every how many samples the run records.

    Raises
    ------
    ResourceError
        When :func:`memory_estimate` exceeds the limit; the message says which
        ``record_every`` or substep fits.
    """
    need = memory_estimate(scenario, record_every)
    limit = memory_limit()
    if need <= limit:
        return
    head = (
        f"a run of {scenario.duration:g} s at Ts = {scenario.sampling_period:g} s "
        f"(substep {scenario.substep:g} s) needs {_gib(need)} but at most {_gib(limit)} is "
        "allowed (half the memory, or MWIP_MAX_MEMORY)"
    )
    room = limit - _window_bytes(scenario) - 2 * _BYTES_PER_SAMPLE
    if room <= 0:
        raise ResourceError(f"{head}; use a coarser substep")
    suggest = max(record_every + 1, math.ceil(scenario.n_steps * _BYTES_PER_SAMPLE / room))
    raise ResourceError(f"{head}; keep every k-th sample with record_every >= {suggest}")


def _gib(n: int) -> str:
    return f"{n / 2**30:.3g} GiB" if n >= 2**27 else f"{n / 2**20:.3g} MiB"
