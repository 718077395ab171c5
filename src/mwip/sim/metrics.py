"""Performance metrics of a run (the paper's Table IV and what a reader needs beside it).

All values are SI/radians; tables convert to degrees for people.

Each metric is defined once, here, as a sum the loop accumulates on every sample
(:func:`accumulate_start` at t = 0, :func:`accumulate_sample` at the end of each sample,
called by :mod:`mwip.sim._kernels`, into the ``K_SUM_*`` slots of the carried state) and
the reduction of those sums (:func:`finish_metrics`). The loop carries the sums across its
windows, so a run's metrics are those of every sample whatever ``record_every`` keeps;
:func:`mwip.sim.batch.run_batch` reduces the same sums. A result without them (another
engine's) is summed from its record, which holds every sample there.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
from numba import njit

from mwip.plant._kernels import forward_speed
from mwip.sim.result import SimulationResult
from mwip.sim.scenario import AT_LIMIT
from mwip.sim.slots import (
    K_N_AT_LIMIT,
    K_N_SAMPLES,
    K_PEAK_TILT,
    K_SUM_SPEED_ERROR_SQ,
    K_SUM_TILT_SQ,
    K_SUM_TORQUE_SQ,
    K_SUM_YAW_RATE_ERROR_SQ,
    K_SUM_YAW_SQ,
)

__all__ = [
    "RunMetrics", "run_metrics", "METRIC_UNITS",
    "accumulate_start", "accumulate_sample", "accumulate_command", "finish_metrics",
    "metric_totals", "tracking_errors", "accumulate_instant",
    "TOTALS_START", "TOTALS_STOP",
]  # fmt: skip

#: The metric accumulators are ``carry[TOTALS_START:TOTALS_STOP]`` (the ``K_SUM_*`` slots).
TOTALS_START = K_SUM_TILT_SQ
TOTALS_STOP = K_SUM_YAW_RATE_ERROR_SQ + 1


@njit(cache=True)
def accumulate_start(c, s):
    """Start the metric sums of a run in the carried state ``c`` at its initial state ``s``."""
    c[K_SUM_TILT_SQ] = s[1] * s[1]
    c[K_SUM_YAW_SQ] = s[2] * s[2]
    c[K_PEAK_TILT] = abs(s[1])
    c[K_SUM_TORQUE_SQ] = 0.0
    c[K_N_AT_LIMIT] = 0.0
    c[K_N_SAMPLES] = 0.0
    c[K_SUM_SPEED_ERROR_SQ] = 0.0
    c[K_SUM_YAW_RATE_ERROR_SQ] = 0.0


@njit(cache=True)
def accumulate_sample(c, s, ur, ul, torque_limit):
    """Add one controller sample to the metric sums in ``c``.

    ``ur``, ``ul`` are the applied wheel torques (N m, after the clip to
    ``torque_limit``), ``s`` the state at the sample's end. A wheel is at the limit when
    ``|u| >= torque_limit AT_LIMIT``.
    """
    th = s[1]
    al = s[2]
    c[K_SUM_TILT_SQ] += th * th
    c[K_SUM_YAW_SQ] += al * al
    a = abs(th)
    if a > c[K_PEAK_TILT] or math.isnan(a):  # as numpy's max: NaN once NaN
        c[K_PEAK_TILT] = a
    c[K_SUM_TORQUE_SQ] += ur * ur + ul * ul
    limit = torque_limit * AT_LIMIT
    if abs(ur) >= limit or abs(ul) >= limit:
        c[K_N_AT_LIMIT] += 1.0
    c[K_N_SAMPLES] += 1.0


@njit(cache=True)
def accumulate_command(c, speed, yaw_rate, v_d, omega_d):
    """Add one sampling instant's tracking errors to the sums in ``c``.

    ``speed`` is the axle's forward speed over the ground (m/s), ``yaw_rate`` alpha_dot
    (rad/s), at the instant the controller is handed the command ``(v_d, omega_d)``.
    """
    ev = speed - v_d
    ew = yaw_rate - omega_d
    c[K_SUM_SPEED_ERROR_SQ] += ev * ev
    c[K_SUM_YAW_RATE_ERROR_SQ] += ew * ew


@njit(cache=True, inline="always")
def accumulate_instant(L, c, s, j):
    """Add sample ``j``'s start (state ``s``, the command of ``L``) to the sums in ``c``.

    A window without command rows (the environments' Balance task) adds nothing.
    Inlined into the loop's sample: a call would pass the whole of ``L`` every sample,
    which cost more than the sums themselves.
    """
    if L.command.shape[0] == 0:
        return
    speed = forward_speed(L.P, L.slope, s[2], s[3], s[5])
    accumulate_command(c, speed, s[5], L.command[j, 0], L.command[j, 1])


@njit(cache=True)
def finish_metrics(totals):
    """Reduce the metric sums ``totals`` (``carry[TOTALS_START:TOTALS_STOP]``).

    Returns ``(rms_tilt, rms_yaw, peak_tilt, rms_torque, saturation)``: RMS of theta and
    alpha over the sampling instants and the end (rad), max ``|theta|`` (rad), RMS of the
    applied torque over both wheels (N m) and the fraction of controller samples with a
    wheel at the limit.
    """
    n = totals[K_N_SAMPLES - TOTALS_START]
    rms_tilt = math.sqrt(totals[K_SUM_TILT_SQ - TOTALS_START] / (n + 1.0))
    rms_yaw = math.sqrt(totals[K_SUM_YAW_SQ - TOTALS_START] / (n + 1.0))
    peak = totals[K_PEAK_TILT - TOTALS_START]
    if n > 0.0:
        rms_torque = math.sqrt(totals[K_SUM_TORQUE_SQ - TOTALS_START] / (2.0 * n))
        saturation = totals[K_N_AT_LIMIT - TOTALS_START] / n
    else:
        rms_torque = math.nan
        saturation = 0.0
    return rms_tilt, rms_yaw, peak, rms_torque, saturation


@njit(cache=True)
def _totals_of_record(state, torque, torque_limit, speed, command):
    c = np.zeros(TOTALS_STOP)
    accumulate_start(c, state[0])
    for j in range(torque.shape[0]):
        accumulate_command(c, speed[j], state[j, 5], command[j, 0], command[j, 1])
        accumulate_sample(c, state[j + 1], torque[j, 0], torque[j, 1], torque_limit)
    return c[TOTALS_START:TOTALS_STOP].copy()


def tracking_errors(result: SimulationResult) -> tuple[float, float] | None:
    """Return the RMS speed and yaw-rate tracking errors of a run with a command.

    ``(rms_speed_error, rms_yaw_rate_error)``: RMS of (forward speed - v_d) (m/s) and of
    (alpha_dot - omega_d) (rad/s) at every sampling instant, where the controller is
    handed the command; None when the scenario has no command.

    Parameters
    ----------
    result : SimulationResult
        A finished run.

    Returns
    -------
    tuple of float, or None
        The two errors (m/s, rad/s).
    """
    if result.scenario.command is None:
        return None
    totals = metric_totals(result)
    n = totals[K_N_SAMPLES - TOTALS_START]
    if n == 0:
        return math.nan, math.nan
    return (
        math.sqrt(totals[K_SUM_SPEED_ERROR_SQ - TOTALS_START] / n),
        math.sqrt(totals[K_SUM_YAW_RATE_ERROR_SQ - TOTALS_START] / n),
    )


def metric_totals(result: SimulationResult) -> np.ndarray:
    """Return the metric sums of ``result`` (the ``K_SUM_*`` slots, shifted to index 0).

    The loop's own, over every sample (``result.totals``), or, for a result that has none
    (another engine's, which records every sample), summed from its record.

    Parameters
    ----------
    result : SimulationResult
        A finished run.

    Returns
    -------
    numpy.ndarray
        The accumulators, in slot order.
    """
    if result.totals is not None:
        return result.totals
    n = result.torque.shape[0]
    command = result.scenario.command
    sampled = np.zeros((n, 2)) if command is None else command.sample(result.time[:n])
    return _totals_of_record(
        np.ascontiguousarray(result.state, dtype=np.float64),
        np.ascontiguousarray(result.torque, dtype=np.float64),
        float(result.scenario.torque_limit),
        np.ascontiguousarray(result.forward_speed, dtype=np.float64),
        np.ascontiguousarray(sampled, dtype=np.float64),
    )


@dataclass(frozen=True)
class RunMetrics:
    """Scalar summary of one run.

    ``rms_tilt`` and ``rms_yaw`` are the paper's Table IV errors (RMS of theta and alpha
    about zero over the run, at the sampling instants and the end). Every metric is over
    every sample of the run, whatever ``simulate(..., record_every=K)`` kept (module
    docstring). A fallen run is summarised over the part before the fall.
    """

    rms_tilt: float  # rad
    rms_yaw: float  # rad
    peak_tilt: float  # rad, max |theta|
    rms_torque: float  # N m, over both wheels
    final_speed: float  # m/s, forward speed at the end
    distance: float  # m, axle midpoint from its start
    saturation: float  # fraction of samples where a wheel was at the limit
    fell: bool
    status: str
    duration: float  # s, simulated before the end or the fall

    @property
    def saturated(self) -> bool:
        """Whether a wheel was at the torque limit in any sample."""
        return self.saturation > 0.0

    def as_dict(self) -> dict:
        """Return the metrics as a ``{name: value}`` dict (units: :data:`METRIC_UNITS`)."""
        return asdict(self)


METRIC_UNITS = {
    "rms_tilt": "rad",
    "rms_yaw": "rad",
    "peak_tilt": "rad",
    "rms_torque": "N m",
    "final_speed": "m/s",
    "distance": "m",
    "saturation": "1",
    "duration": "s",
}


def run_metrics(result: SimulationResult) -> RunMetrics:
    """Compute the metrics of ``result``.

    They are over every sample of the run, also when the result keeps only every K-th
    (:func:`finish_metrics` of the loop's sums).

    Parameters
    ----------
    result : SimulationResult
        A finished run.

    Returns
    -------
    RunMetrics
        Its metrics (units: :data:`METRIC_UNITS`).
    """
    rms_tilt, rms_yaw, peak, rms_torque, saturation = finish_metrics(metric_totals(result))
    return RunMetrics(
        rms_tilt=rms_tilt,
        rms_yaw=rms_yaw,
        peak_tilt=peak,
        rms_torque=rms_torque,
        final_speed=float(result.forward_speed[-1]),
        distance=result.distance,
        saturation=saturation,
        fell=result.fell,
        status=result.status,
        duration=float(result.time[-1]),
    )
