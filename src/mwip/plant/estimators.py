"""Estimators as robot firmware runs them.

Tilt from gyro + accelerometer, wheel speed from encoder counts (docs/imu.md,
section 5).

Every estimator is a scalar numba kernel ``x_step(config..., state..., measurement...)
-> new state`` with its memory explicit (tuples in, tuples out), in
:mod:`mwip.plant._kernels` (what the loop runs), and a numpy wrapper here that runs it over
a recorded signal.

Tilt (measurement: the pitch gyro rate and the accelerometer's forward and axial
components; the accelerometer's tilt is ``atan2(-f_x, f_z)``, exact at rest):

- complementary filter with time constant ``tau``:
  ``theta^ = a (theta^ + Ts w) + (1 - a) atan2(-f_x, f_z)``, ``a = tau / (tau + Ts)``;
- Kalman filter on ``[theta, gyro bias]``: ``theta+ = theta + Ts (w - b)``, ``b+ = b``,
  process noise from the gyro's white noise and bias walk, measurement the accelerometer
  tilt.

Wheel speed (measurement: the quantised encoder angle, rad):

- differencing: ``(phi_k - phi_{k-1}) / Ts``;
- low-pass: the difference through a first-order filter with time constant ``T``;
- observer: a Kalman filter on ``[angle, rate, acceleration]`` (constant acceleration
  driven by white jerk), measuring the centre of the encoder count interval with the
  quantisation variance ``res^2 / 12``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from mwip._validate import real_number
from mwip.errors import ParameterError
from mwip.plant._kernels import (
    complementary_step,
    difference_step,
    lowpass_step,
    observer_step,
    tilt_kalman_step,
)

__all__ = [
    "complementary_filter",
    "tilt_kalman",
    "wheel_speed_difference",
    "wheel_speed_lowpass",
    "wheel_speed_observer",
]


# --------------------------------------------------------------------------------------
# Wrappers over recorded signals


def _signal(value, name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim != 1 or arr.size == 0:
        raise ParameterError(f"{name} must be a non-empty 1-D signal, got shape {arr.shape}")
    return arr


def _period(Ts) -> float:
    return real_number("estimator", "sampling_period", Ts, lo=0.0, lo_open=True)


@njit(cache=True)
def _run_complementary(a, Ts, theta0, gyro, f_x, f_z, out):
    th = theta0
    for k in range(gyro.size):
        th = complementary_step(a, Ts, th, gyro[k], f_x[k], f_z[k])
        out[k] = th


def complementary_filter(
    gyro, accel_x, accel_z, *, sampling_period: float, time_constant: float,
    initial_tilt: float | None = None,
) -> np.ndarray:  # fmt: skip
    """Estimate the tilt (rad) with a complementary filter, one estimate per sample.

    Parameters
    ----------
    gyro : array_like
        Pitch rate samples (rad/s).
    accel_x, accel_z : array_like
        Specific force along the body's forward axis and long axis (m/s^2).
    sampling_period : float
        Time between samples (s).
    time_constant : float
        The crossover ``tau`` (s): the gyro dominates faster than tau, the accelerometer
        slower.
    initial_tilt : float, optional
        Start value (rad); default the first accelerometer tilt.

    Returns
    -------
    numpy.ndarray
        The tilt estimates (rad), one per sample.
    """
    Ts = _period(sampling_period)
    tau = real_number("complementary_filter", "time_constant", time_constant, lo=0.0)
    g = _signal(gyro, "gyro")
    fx = _signal(accel_x, "accel_x")
    fz = _signal(accel_z, "accel_z")
    th0 = math.atan2(-fx[0], fz[0]) if initial_tilt is None else float(initial_tilt)
    out = np.empty(g.size)
    _run_complementary(tau / (tau + Ts), Ts, th0, g, fx, fz, out)
    return out


@njit(cache=True)
def _run_tilt_kalman(Ts, qa, qb, r, x, gyro, f_x, f_z, out_th, out_b):
    for k in range(gyro.size):
        x = tilt_kalman_step(Ts, qa, qb, r, x, gyro[k], f_x[k], f_z[k])
        out_th[k] = x[0]
        out_b[k] = x[1]


def tilt_kalman(
    gyro, accel_x, accel_z, *, sampling_period: float, gyro_noise: float,
    gyro_bias_walk: float, tilt_noise: float, initial_bias_std: float = 0.05,
    initial_tilt: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Kalman filter on [tilt, gyro bias]: returns (tilt, bias) estimates per sample.

    ``gyro_noise``: the gyro's white noise per sample (rad/s); ``gyro_bias_walk``
    (rad/s/sqrt(s)); ``tilt_noise``: standard deviation of the accelerometer tilt (rad),
    which must cover the robot's own acceleration as well as the sensor noise;
    ``initial_bias_std`` (rad/s): the prior on the bias.
    """
    Ts = _period(sampling_period)
    gn = real_number("tilt_kalman", "gyro_noise", gyro_noise, lo=0.0)
    bw = real_number("tilt_kalman", "gyro_bias_walk", gyro_bias_walk, lo=0.0)
    tn = real_number("tilt_kalman", "tilt_noise", tilt_noise, lo=0.0, lo_open=True)
    b0 = real_number("tilt_kalman", "initial_bias_std", initial_bias_std, lo=0.0)
    g = _signal(gyro, "gyro")
    fx = _signal(accel_x, "accel_x")
    fz = _signal(accel_z, "accel_z")
    th0 = math.atan2(-fx[0], fz[0]) if initial_tilt is None else float(initial_tilt)
    x = (th0, 0.0, tn * tn, 0.0, b0 * b0)
    th = np.empty(g.size)
    b = np.empty(g.size)
    _run_tilt_kalman(Ts, (gn * Ts) ** 2, bw * bw * Ts, tn * tn, x, g, fx, fz, th, b)
    return th, b


def wheel_speed_difference(angle, *, sampling_period: float) -> np.ndarray:
    """Backward differences (rad/s) of encoder angles (rad); the first is 0."""
    Ts = _period(sampling_period)
    a = _signal(angle, "angle")
    out = np.zeros(a.size)
    prev = a[0]
    for k in range(1, a.size):
        out[k], prev = difference_step(Ts, prev, a[k])
    return out


def wheel_speed_lowpass(angle, *, sampling_period: float, time_constant: float) -> np.ndarray:
    """Differenced encoder rate through a first-order low-pass (time constant, s)."""
    Ts = _period(sampling_period)
    T = real_number("wheel_speed_lowpass", "time_constant", time_constant, lo=0.0)
    a = _signal(angle, "angle")
    c = math.exp(-Ts / T) if T > 0 else 0.0
    out = np.zeros(a.size)
    prev = a[0]
    rate = 0.0
    for k in range(1, a.size):
        rate, prev = lowpass_step(c, Ts, prev, rate, a[k])
        out[k] = rate
    return out


@njit(cache=True)
def _run_observer(Ts, q, res, x, angle, out):
    for k in range(angle.size):
        x = observer_step(Ts, q, res, x, angle[k])
        out[k] = x[1]


def wheel_speed_observer(
    angle, *, sampling_period: float, resolution: float, jerk_density: float,
    initial_rate_std: float = 10.0,
) -> np.ndarray:  # fmt: skip
    """Estimate rates (rad/s) with the constant-acceleration Kalman filter.

    The filter runs on encoder angles (rad) with ``resolution`` (rad per count) and white
    jerk of spectral density ``jerk_density`` (rad^2/s^5; larger follows faster and passes
    more noise).
    """
    Ts = _period(sampling_period)
    res = real_number("wheel_speed_observer", "resolution", resolution, lo=0.0)
    q = real_number("wheel_speed_observer", "jerk_density", jerk_density, lo=0.0, lo_open=True)
    v0 = real_number("wheel_speed_observer", "initial_rate_std", initial_rate_std, lo=0.0)
    a = _signal(angle, "angle")
    z0 = a[0] + 0.5 * res
    x = (z0, 0.0, 0.0, res * res / 12.0 + 1e-18, 0.0, 0.0, v0 * v0, 0.0, (10.0 * v0) ** 2)
    out = np.empty(a.size)
    _run_observer(Ts, q, res, x, a, out)
    return out
