"""Compiled batch of closed-loop runs: many plants, one controller, metrics only.

:func:`run_batch` runs the simulator's own loop (:func:`mwip.sim._kernels.run_loop`, the
sample written once) once per plant, in one compiled call that releases the GIL, and
reduces each run to the metrics of :func:`mwip.sim.metrics.run_metrics` without handing
trajectories back to Python. Threads can therefore run batches in parallel. The
trajectories are bit-identical to :func:`mwip.simulate`'s, and so are the metrics: both
reduce the sums the loop accumulates on every sample (:mod:`mwip.sim.metrics`).
:func:`run_batch_numba` is the same batch for a user's numba controller
(:class:`mwip.control.numba_controller.NumbaController`).

Layout of the ``out`` rows (one per run; the ``O_*`` slots of :mod:`mwip.sim.slots`),
SI units and radians:
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from mwip.control import _kernels as ctrl
from mwip.control._kernels import M_SIZE_TRACK, N_SIGNALS_ALL
from mwip.plant._kernels import forward_speed
from mwip.plant._lanes import B_D, B_P, B_S, B_U, D_ROWS, LANES, lane_state, period_lanes
from mwip.sim._kernels import (
    borrowed,
    carried_state,
    clip_torque,
    loop_start,
    run_loop,
    run_loop_numba,
    sample_finish,
    sample_start,
    with_run,
)
from mwip.sim.inputs import BatchRuns
from mwip.sim.metrics import TOTALS_START, TOTALS_STOP, finish_metrics
from mwip.sim.slots import (
    A_MODE,
    CODE_COMPLETED,
    K_S,
    K_SIZE,
    METRIC_COLUMNS,
    O_DISTANCE,
    O_DURATION,
    O_FINAL_SPEED,
    O_PEAK_TILT,
    O_RMS_TILT,
    O_RMS_TORQUE,
    O_RMS_YAW,
    O_SATURATION,
    O_STATUS,
)

__all__ = ["run_batch", "run_batch_numba", "run_batch_lanes", "lane_ready", "reduce_run",
           "reduce_ends", "METRIC_COLUMNS"]  # fmt: skip

if __doc__ is not None:  # None under python -OO
    __doc__ += "\n" + "\n".join(f"- ``{name}``" for name in METRIC_COLUMNS) + "\n"


def _runs(R, L, params, step, reset, mem_size, out):
    """Every run of ``R`` through the loop, its metrics into ``out`` (one row per run)."""
    n_steps = L.n_steps
    states = np.empty((n_steps + 1, 8))
    ys = np.empty((n_steps, 5))
    us = np.empty((n_steps, 2))
    sigs = np.empty((n_steps, N_SIGNALS_ALL))
    carry = np.empty(K_SIZE)
    mem = np.zeros(mem_size)
    for i in range(R.P.shape[0]):
        run = with_run(L, R, i)
        loop_start(run, carry)
        if step is None:
            n_done, status = run_loop(run, params, None, None, carry, mem, states, ys, us,
                                      sigs)  # fmt: skip
        else:
            n_done, status = run_loop_numba(run, params, step, reset, carry, mem, states, ys,
                                            us, sigs)  # fmt: skip
        reduce_run(run, carry, states, n_done, status, out[i])


# The batch for the built-in controllers is cached on disk, the one for a user's numba
# functions is compiled in every process (as the loops, mwip.sim._kernels).
_runs_builtin = njit(cache=True, nogil=True)(_runs)
_runs_numba = njit(nogil=True)(_runs)


@njit(cache=True, nogil=True)
def run_batch(R, L, C, out):
    """Run the built-in controller of configuration ``C`` on every run of ``R``.

    ``R`` is a :class:`mwip.sim.inputs.BatchRuns` (plant, slope, sensor and IMU noise,
    sampling jitter); the metrics of run ``i`` go into ``out[i]`` (:data:`METRIC_COLUMNS`).

    ``L`` (:func:`mwip.sim.inputs.batch_runs`) gives everything the runs share: the
    protocol, the motors and the firmware's nominal motor, the IMU and estimators.
    """
    _runs_builtin(R, L, C, None, None, M_SIZE_TRACK, out)


@njit(nogil=True)
def run_batch_numba(R, L, step, reset, params, mem_size, out):
    """Run a numba controller on every run of ``R``, as :func:`run_batch` does.

    The controller is ``step``, ``reset``, ``params`` and its memory size
    (:class:`mwip.control.numba_controller.NumbaController`); the metrics of every run
    ``i`` of ``R`` go into ``out[i]`` (same columns and reductions).
    """
    _runs_numba(R, L, params, step, reset, mem_size, out)


# --------------------------------------------------------------------------------------
# The batch with the plant in SIMD lanes


@njit(cache=True, nogil=True)
def lane_ready(R, L, i):
    """Whether run ``i`` of ``R`` can take a lane of :func:`run_batch_lanes`.

    The lanes integrate the period as :func:`mwip.sim._kernels.sample_end` does on flat
    ground with a torque source and no actuation delay (:func:`mwip.plant._lanes.period_lanes`):
    no slope, no DC motors, no delay, no sampling jitter. The sensors (the tilt sensor,
    or the IMU and the firmware's estimators) run per run and may be any.
    """
    return (
        R.slope[i] == 0.0
        and L.n_delay == 0
        and L.act[A_MODE] == 0.0
        and R.jitter.shape[1] == 0
        and L.jitter.shape[0] == 0
    )


@njit(cache=True, nogil=True)
def run_batch_lanes(R, L, C, out):
    """:func:`run_batch` with the plant's period of every block of LANES runs in SIMD lanes.

    The same arguments and metric columns. The runs enter the :data:`~mwip.plant._lanes.LANES`
    lanes in order; a run that ends (completed, fallen or diverged) leaves its lane to
    the next. Each sample of a lane's run is the loop's, run by run: the sensors
    (``sample_start``), the built-in controller of ``C`` (its reset at the first sample),
    the clip (``clip_torque``); then one call advances every lane over the period
    (:func:`mwip.plant._lanes.period_lanes`, the RK4 substeps with the polynomial sine and
    cosine), and each run ends its sample with the loop's ``sample_finish`` and tells
    the controller the applied torque, as :func:`mwip.sim._kernels.run_loop` does. A run
    the lanes cannot take (:func:`lane_ready`) runs in the scalar loop, as in
    :func:`run_batch`. The metrics differ from :func:`run_batch`'s only by the rounding of
    the polynomial sine and cosine in the plant (``tests/sim/test_batch_lanes.py``
    bounds the difference).
    """
    one = _one_run(R, L)
    _lanes_loop(R, L, C, out, one, with_run(L, one, 0), _workspace(R, L))


@njit(cache=True, nogil=True)
def _workspace(R, L):
    """Return the buffers of :func:`_lanes_loop`: the lanes' and the scalar loop's."""
    n_steps = L.n_steps
    return (
        np.zeros((B_D + D_ROWS * L.n_sub) * LANES),  # B: mwip.plant._lanes.period_rows
        np.empty((LANES, K_SIZE)),  # carry
        np.zeros((LANES, M_SIZE_TRACK)),  # mem
        np.empty((LANES, M_SIZE_TRACK)),  # mem_next
        np.empty((LANES, 5)),  # ys
        np.empty((LANES, N_SIGNALS_ALL)),  # sigs
        np.full(LANES, -1, dtype=np.int64),  # run_of: the run in each lane, -1: idle
        np.zeros(LANES, dtype=np.int64),  # step_of: the lane's run's next sample
        np.zeros((LANES, 2)),  # u: the torques applied over the period
        # The scalar loop's buffers, for the runs the lanes cannot take.
        np.empty((n_steps + 1, 8)),  # states
        np.empty((n_steps, 5)),  # ys_run
        np.empty((n_steps, 2)),  # us_run
        np.empty((n_steps, N_SIGNALS_ALL)),  # sigs_run
        np.empty(K_SIZE),  # carry_run
        np.zeros(M_SIZE_TRACK),  # mem_run
    )


@njit(cache=True, nogil=True)
def _one_run(R, L):
    """Return a batch of one flat run whose parameters and noise are buffers to fill.

    Its other rows are run 0's of ``R`` (the lanes take runs without jitter, whose
    external torques are the shared ones).
    """
    imu_noise = np.zeros((1, R.imu_noise.shape[1], R.imu_noise.shape[2]))
    return BatchRuns(np.empty((1, R.P.shape[1])), np.zeros(1), np.zeros((1, L.n_steps, 2)),
                     imu_noise, R.jitter[:1], R.pieces[:1], R.switch[:1], R.D[:1])  # fmt: skip


@njit(cache=True, nogil=True)
def _lanes_loop(R, L, C, out, one, lane_in, work):
    """Run the loop of :func:`run_batch_lanes`; ``lane_in`` is the loop inputs of ``one``.

    Every lane's sensors read ``lane_in``, into which a run's parameters and the noise
    of its sample are copied before it (a few numbers; loop inputs made per run and
    sample, or held anywhere but in an argument, cost more in numba's reference counts
    than the sensors themselves: the kernel ran 1.98x the scalar one that way, 2.14x so).
    ``work`` is :func:`_workspace`'s buffers. Every argument is taken borrowed
    (:func:`mwip.sim._kernels.borrowed`): the caller holds them for the call, and the
    views the samples take of them count no references.
    """
    R, L, C, out, one, lane_in = borrowed((R, L, C, out, one, lane_in))
    B, carry, mem, mem_next, ys, sigs, run_of, step_of, u = borrowed(work[:9])
    states, ys_run, us_run, sigs_run, carry_run, mem_run = borrowed(work[9:])
    n_runs = R.P.shape[0]
    n_steps = L.n_steps
    n_sub = L.n_sub
    n_p = R.P.shape[1]
    for lane in range(LANES):  # idle lanes: the first robot at rest, finite
        for k in range(n_p):
            B[(B_P + k) * LANES + lane] = R.P[0, k]
    upcoming = 0
    while True:
        active = 0
        for lane in range(LANES):
            while run_of[lane] < 0 and upcoming < n_runs:
                i = upcoming
                upcoming += 1
                run = with_run(L, R, i)
                if not lane_ready(R, L, i):
                    loop_start(run, carry_run)
                    n_done, status = run_loop(run, C, None, None, carry_run, mem_run, states,
                                              ys_run, us_run, sigs_run)  # fmt: skip
                    reduce_run(run, carry_run, states, n_done, status, out[i])
                    continue
                run_of[lane] = i
                step_of[lane] = 0
                loop_start(run, carry[lane])
                for k in range(n_p):
                    B[(B_P + k) * LANES + lane] = R.P[i, k]
            if run_of[lane] >= 0:
                active += 1
        if active == 0:
            return
        for lane in range(LANES):
            i = run_of[lane]
            if i < 0:
                for k in range(8):
                    B[(B_S + k) * LANES + lane] = 0.0
                B[B_U * LANES + lane] = 0.0
                B[(B_U + 1) * LANES + lane] = 0.0
                continue
            c = carry[lane]
            j = step_of[lane]
            for k in range(n_p):
                one.P[0, k] = R.P[i, k]
            one.noise[0, j, 0] = R.noise[i, j, 0]
            one.noise[0, j, 1] = R.noise[i, j, 1]
            for k in range(R.imu_noise.shape[2] if R.imu_noise.shape[1] > 0 else 0):
                one.imu_noise[0, j, k] = R.imu_noise[i, j, k]
            s = carried_state(c)
            y = ys[lane]
            sample_start(lane_in, c, s, j, y)
            m = mem[lane]
            mn = mem_next[lane]
            if j == 0:
                ctrl.ctrl_reset(C, y, m)
            ur, ul = ctrl.ctrl_step(C, m, y, mn, sigs[lane], L.command[j, 0],
                                    L.command[j, 1])  # fmt: skip
            ur, ul = clip_torque(L.torque_limit, ur, ul)
            u[lane, 0] = ur
            u[lane, 1] = ul
            for k in range(8):
                B[(B_S + k) * LANES + lane] = s[k]
            B[B_U * LANES + lane] = ur
            B[(B_U + 1) * LANES + lane] = ul
            first = j * n_sub  # the sample's rows of the shared table (no jitter)
            for sub in range(n_sub):
                row = B_D + D_ROWS * sub
                for k in range(D_ROWS):
                    B[(row + k) * LANES + lane] = L.D[first + sub, k]
        period_lanes(B, L.h, n_sub)
        for lane in range(LANES):
            i = run_of[lane]
            if i < 0:
                continue
            c = carry[lane]
            s = lane_state(B, lane)
            ur = u[lane, 0]
            ul = u[lane, 1]
            # The end of the sample reads the limit and the fall angle only, the runs'.
            s, ur, ul, status = sample_finish(L, c, s, ur, ul)
            m = mem[lane]
            mn = mem_next[lane]
            ctrl.ctrl_applied(mn, ur, ul)
            for k in range(M_SIZE_TRACK):
                m[k] = mn[k]
            step_of[lane] += 1
            n_done = step_of[lane]
            if status != CODE_COMPLETED or n_done == n_steps:
                run = with_run(L, R, i)
                reduce_ends(run, c, run.s0, c[K_S : K_S + 8], n_done, status, out[i])
                run_of[lane] = -1


@njit(cache=True, nogil=True)
def reduce_run(run, carry, states, n_done, status, o):
    """Reduce one run (``n_done`` samples, ``status``) to its metrics in the row ``o``.

    The columns are :data:`METRIC_COLUMNS`: the loop's metric sums in ``carry``
    reduced by :func:`mwip.sim.metrics.finish_metrics` (what
    :func:`mwip.sim.metrics.run_metrics` reports), and the end of ``states``.
    """
    reduce_ends(run, carry, states[0], states[n_done], n_done, status, o)


@njit(cache=True, nogil=True)
def reduce_ends(run, carry, first, fin, n_done, status, o):
    """:func:`reduce_run` from the run's first and last states ``first`` and ``fin``.

    For a runner that keeps no trajectory (:func:`run_batch_lanes`): the metric sums in
    ``carry``, the state at the start and after the run's ``n_done`` samples.
    """
    rms_tilt, rms_yaw, peak, rms_torque, saturation = finish_metrics(
        carry[TOTALS_START:TOTALS_STOP]
    )
    o[O_STATUS] = status
    o[O_RMS_TILT] = rms_tilt
    o[O_RMS_YAW] = rms_yaw
    o[O_PEAK_TILT] = peak
    o[O_RMS_TORQUE] = rms_torque
    o[O_FINAL_SPEED] = forward_speed(run.P, run.slope, fin[2], fin[3], fin[5])
    dx = fin[6] - first[6]
    dy = fin[7] - first[7]
    o[O_DISTANCE] = math.hypot(dx, dy)
    o[O_SATURATION] = saturation
    o[O_DURATION] = n_done * run.Ts
    if run.jitter.shape[0] > 0:  # the run (one window) ends at the jittered instant
        o[O_DURATION] += run.jitter[n_done]
