"""Compiled batch of closed-loop runs: many plants, one controller, metrics only.

:func:`run_batch` runs the simulator's own compiled loop (``simulation._run_compiled``)
once per plant, in one compiled call that releases the GIL, and reduces each run to the
metrics of :func:`mwip.metrics.run_metrics` without handing trajectories back to Python.
Threads can therefore run batches in parallel. The trajectories are bit-identical to
:func:`mwip.simulate`'s; the RMS values agree with ``run_metrics`` to round-off (numpy
sums pairwise, this loop sums in order).

Layout of the ``out`` rows (one per run), SI units and radians:
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .control import _kernels as k
from .model import I_R
from .simulation import AT_LIMIT, _run_compiled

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
def run_batch(
    Ps, slopes, C, s0, n_steps, n_sub, h, Ts, D, noise, res, plant_limit, fall_angle, n_delay,
    out,
):  # fmt: skip
    """Run controller ``C`` on every plant ``Ps[i]`` on slope ``slopes[i]`` with sensor
    noise ``noise[i]``; write the metrics of run ``i`` into ``out[i]``.

    The remaining arguments are those of ``simulation._run_compiled``; ``D`` (the external
    torques at the RK4 stage times) is shared by all runs.
    """
    states = np.empty((n_steps + 1, 8))
    ys = np.empty((n_steps, 5))
    us = np.empty((n_steps, 2))
    sigs = np.empty((n_steps, k.N_SIGNALS))
    for i in range(Ps.shape[0]):
        P = Ps[i]
        slope = slopes[i]
        n_done, status = _run_compiled(
            P, slope, C, s0, n_steps, n_sub, h, Ts, D, noise[i], res, plant_limit,
            fall_angle, n_delay, states, ys, us, sigs,
        )  # fmt: skip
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
        limit = plant_limit * AT_LIMIT  # as run_metrics counts it
        for j in range(n_done):
            ur = us[j, 0]
            ul = us[j, 1]
            sq_u += ur * ur + ul * ul
            if abs(ur) >= limit or abs(ul) >= limit:
                n_limit += 1
        # Forward speed of the axle midpoint (SimulationResult.forward_speed).
        t = math.tan(slope)
        alpha = states[n_done, 2]
        ca = math.cos(alpha)
        d1 = -t * math.sin(alpha) / (1.0 + t * t * (ca * ca))
        speed = P[I_R] * (states[n_done, 3] + d1 * states[n_done, 5])
        o = out[i]
        o[O_STATUS] = status
        o[O_RMS_TILT] = math.sqrt(sq_tilt / (n_done + 1))
        o[O_RMS_YAW] = math.sqrt(sq_yaw / (n_done + 1))
        o[O_PEAK_TILT] = peak
        o[O_RMS_TORQUE] = math.sqrt(sq_u / (2 * n_done)) if n_done > 0 else math.nan
        o[O_FINAL_SPEED] = speed
        dx = states[n_done, 6] - states[0, 6]
        dy = states[n_done, 7] - states[0, 7]
        o[O_DISTANCE] = math.hypot(dx, dy)
        o[O_SATURATION] = n_limit / n_done if n_done > 0 else 0.0
        o[O_DURATION] = n_done * Ts
