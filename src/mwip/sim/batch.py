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

from mwip.control._kernels import M_SIZE_TRACK, N_SIGNALS_ALL
from mwip.plant._kernels import forward_speed
from mwip.sim._kernels import loop_start, run_loop, run_loop_numba, with_run
from mwip.sim.metrics import TOTALS_START, TOTALS_STOP, finish_metrics
from mwip.sim.slots import (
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

__all__ = ["run_batch", "run_batch_numba", "reduce_run", "METRIC_COLUMNS"]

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


@njit(cache=True, nogil=True)
def reduce_run(run, carry, states, n_done, status, o):
    """Reduce one run (``n_done`` samples, ``status``) to its metrics in the row ``o``.

    The columns are :data:`METRIC_COLUMNS`: the loop's metric sums in ``carry``
    reduced by :func:`mwip.sim.metrics.finish_metrics` (what
    :func:`mwip.sim.metrics.run_metrics` reports), and the end of ``states``.
    """
    rms_tilt, rms_yaw, peak, rms_torque, saturation = finish_metrics(
        carry[TOTALS_START:TOTALS_STOP]
    )
    fin = states[n_done]
    o[O_STATUS] = status
    o[O_RMS_TILT] = rms_tilt
    o[O_RMS_YAW] = rms_yaw
    o[O_PEAK_TILT] = peak
    o[O_RMS_TORQUE] = rms_torque
    o[O_FINAL_SPEED] = forward_speed(run.P, run.slope, fin[2], fin[3], fin[5])
    dx = states[n_done, 6] - states[0, 6]
    dy = states[n_done, 7] - states[0, 7]
    o[O_DISTANCE] = math.hypot(dx, dy)
    o[O_SATURATION] = saturation
    o[O_DURATION] = n_done * run.Ts
    if run.jitter.shape[0] > 0:  # the run (one window) ends at the jittered instant
        o[O_DURATION] += run.jitter[n_done]
