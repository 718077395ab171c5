"""Compiled batch of closed-loop runs: many plants, one controller, metrics only.

:func:`run_batch` runs the simulator's own compiled loop (``simulation._run_compiled``)
once per plant, in one compiled call that releases the GIL, and reduces each run to the
metrics of :func:`mwip.sim.metrics.run_metrics` without handing trajectories back to Python.
Threads can therefore run batches in parallel. The trajectories are bit-identical to
:func:`mwip.simulate`'s; the RMS values agree with ``run_metrics`` to round-off (numpy
sums pairwise, this loop sums in order).

Layout of the ``out`` rows (one per run), SI units and radians:
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from mwip.control import _kernels as k
from mwip.plant.model import _forward_speed
from mwip.sim.simulation import AT_LIMIT, K_SIZE, _loop_start, _run_compiled, _with_run

__all__ = ["run_batch", "METRIC_COLUMNS"]

#: Columns of ``run_batch``'s output, in order (SI units, radians).
METRIC_COLUMNS = (
    "status",  # 0 completed, 1 fell, 2 diverged
    "rms_tilt",
    "rms_yaw",
    "peak_tilt",
    "rms_torque",
    "final_speed",
    "distance",
    "saturation",
    "duration",
)
(
    O_STATUS, O_RMS_TILT, O_RMS_YAW, O_PEAK_TILT, O_RMS_TORQUE, O_FINAL_SPEED, O_DISTANCE,
    O_SATURATION, O_DURATION,
) = range(len(METRIC_COLUMNS))  # fmt: skip
__doc__ += "\n" + "\n".join(f"- ``{name}``" for name in METRIC_COLUMNS) + "\n"


@njit(cache=True, nogil=True)
def run_batch(R, L, C, out):
    """Run controller ``C`` on every run ``i`` of ``R`` (:class:`mwip.sim.simulation.BatchRuns`:
    plant, slope, sensor and IMU noise, sampling jitter); write its metrics into ``out[i]``.

    ``L`` (:func:`mwip.sim.simulation.batch_runs`) gives everything the runs share: the
    protocol, the motors and the firmware's nominal motor, the IMU and estimators.
    """
    n_steps = L.n_steps
    states = np.empty((n_steps + 1, 8))
    ys = np.empty((n_steps, 5))
    us = np.empty((n_steps, 2))
    sigs = np.empty((n_steps, k.N_SIGNALS_ALL))
    carry = np.empty(K_SIZE)
    mem = np.zeros(k.M_SIZE_TRACK)
    for i in range(R.P.shape[0]):
        run = _with_run(L, R, i)
        _loop_start(run, carry)
        n_done, status = _run_compiled(run, C, carry, mem, states, ys, us, sigs)
        reduce_run(run, states, us, n_done, status, out[i])


@njit(cache=True, nogil=True)
def reduce_run(run, states, us, n_done, status, o):
    """The metrics of one run (``n_done`` samples, ``status``) into the row ``o``
    (:data:`METRIC_COLUMNS`), as :func:`mwip.sim.metrics.run_metrics` computes them."""
    sq_tilt = 0.0
    sq_yaw = 0.0
    peak = 0.0
    any_nan = False
    for j in range(n_done + 1):
        th = states[j, 1]
        al = states[j, 2]
        sq_tilt += th * th
        sq_yaw += al * al
        a = abs(th)
        if a > peak:
            peak = a
        elif math.isnan(a):
            any_nan = True
    if any_nan:  # as numpy's max: a NaN anywhere makes it NaN
        peak = math.nan
    sq_u = 0.0
    n_limit = 0
    limit = run.torque_limit * AT_LIMIT  # as run_metrics counts it
    for j in range(n_done):
        ur = us[j, 0]
        ul = us[j, 1]
        sq_u += ur * ur + ul * ul
        if abs(ur) >= limit or abs(ul) >= limit:
            n_limit += 1
    fin = states[n_done]
    o[O_STATUS] = status
    o[O_RMS_TILT] = math.sqrt(sq_tilt / (n_done + 1))
    o[O_RMS_YAW] = math.sqrt(sq_yaw / (n_done + 1))
    o[O_PEAK_TILT] = peak
    o[O_RMS_TORQUE] = math.sqrt(sq_u / (2 * n_done)) if n_done > 0 else math.nan
    o[O_FINAL_SPEED] = _forward_speed(run.P, run.slope, fin[2], fin[3], fin[5])
    dx = states[n_done, 6] - states[0, 6]
    dy = states[n_done, 7] - states[0, 7]
    o[O_DISTANCE] = math.hypot(dx, dy)
    o[O_SATURATION] = n_limit / n_done if n_done > 0 else 0.0
    o[O_DURATION] = n_done * run.Ts
    if run.jitter.shape[0] > 0:  # the run (one window) ends at the jittered instant
        o[O_DURATION] += run.jitter[n_done]
