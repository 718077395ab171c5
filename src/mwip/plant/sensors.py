"""What the robot's sensors measure: IMU (accelerometer, gyro) and encoders.

Derivation: ``docs/imu.md``. Frames as in ``docs/slope.md``: P the ground plane (P.z its
normal), A the heading frame (A.x forward, A.y the axle, left), B the body (A turned by
the plane pitch ``phi = theta + delta(alpha)`` about A.y; B.z along the body's long axis).
Body-frame components are ``[B.x, B.y, B.z]``: forward, left, up the body axis.

- Accelerometer: the specific force ``a - g_vec`` of the IMU point, in body components.
  The point sits ``imu_position = [forward, lateral, up]`` (m) from the axle midpoint in
  the body frame (``up``: along the body axis). The acceleration comes from the model's
  accelerations (:func:`mwip.plant.model.state_derivative`), so it contains the robot's own
  acceleration, the yaw terms (turn centripetal, spin, Euler) and the slope.
- Gyro: the body's angular velocity in body components, ``[-alpha' sin(phi), phi',
  alpha' cos(phi)]``; its pitch component phi' is what ``mwip.sim.simulation`` feeds the
  controller as theta_dot.
- Sensor errors (:class:`IMUParams`): white noise per sample, constant accelerometer bias,
  gyro bias with a random walk.
- Encoders: quantised angle of the wheel relative to the body, counted on the motor shaft
  (``cpr x N`` counts per wheel revolution) or on the wheel.

The ``_``-prefixed functions are numba kernels with explicit state; noise enters as
standard-normal draws passed in by the caller (seeded by the loop), never drawn inside.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

import numpy as np
from numba import njit

from mwip._validate import real_number, whole_number
from mwip.errors import ParameterError
from mwip.plant.model import I_G, I_R, _accel, _params_array, _slope_terms, _state, _vector
from mwip.plant.params import RobotParams

__all__ = [
    "IMUParams",
    "IMU_LAYOUT",
    "specific_force",
    "body_rates",
    "imu_sample",
    "encoder_resolution",
    "quantise",
]

IMU_LAYOUT = (
    "forward", "lateral", "up",
    "accel_noise", "accel_bias_x", "accel_bias_y", "accel_bias_z",
    "gyro_noise", "gyro_bias_x", "gyro_bias_y", "gyro_bias_z", "gyro_bias_walk",
)  # fmt: skip
(
    I_FWD, I_LAT, I_UP, I_AN, I_ABX, I_ABY, I_ABZ, I_GN, I_GBX, I_GBY, I_GBZ, I_GBW,
) = range(len(IMU_LAYOUT))  # fmt: skip


@dataclass(frozen=True)
class IMUParams:
    """Mounting and error model of a 3-axis accelerometer plus 3-axis gyro.

    Parameters
    ----------
    position : (forward, lateral, up)
        IMU position relative to the axle midpoint in the body frame (m); ``up`` is the
        distance along the body axis.
    accel_noise : float
        Standard deviation of the accelerometer's white noise per sample (m/s^2, each
        axis). From a datasheet's noise density ``n`` (m/s^2/sqrt(Hz)) and the filter
        bandwidth ``B`` (Hz): ``n sqrt(B)``.
    accel_bias : (x, y, z)
        Constant accelerometer bias (m/s^2), body axes.
    gyro_noise : float
        Standard deviation of the gyro's white noise per sample (rad/s, each axis).
    gyro_bias : (x, y, z)
        Initial gyro bias (rad/s), body axes.
    gyro_bias_walk : float
        Bias random walk (rad/s/sqrt(s)): per sample of period Ts each bias component
        moves by ``gyro_bias_walk sqrt(Ts)`` times a standard normal.
    """

    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    accel_noise: float = 0.0
    accel_bias: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gyro_noise: float = 0.0
    gyro_bias: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gyro_bias_walk: float = 0.0

    def __post_init__(self) -> None:
        o = "IMUParams"
        for name in ("position", "accel_bias", "gyro_bias"):
            value = getattr(self, name)
            try:
                items = tuple(value)
            except TypeError:
                items = ()
            if len(items) != 3:
                raise ParameterError(f"{o}.{name} = {value!r}: must be 3 numbers (x, y, z)")
            object.__setattr__(
                self, name, tuple(real_number(o, f"{name}[{i}]", v) for i, v in enumerate(items))
            )
        for name in ("accel_noise", "gyro_noise", "gyro_bias_walk"):
            object.__setattr__(self, name, real_number(o, name, getattr(self, name), lo=0.0))

    def to_array(self) -> np.ndarray:
        """Pack into the float64 layout of the kernels (``IMU_LAYOUT``)."""
        return np.array(
            [*self.position, self.accel_noise, *self.accel_bias, self.gyro_noise,
             *self.gyro_bias, self.gyro_bias_walk],
            dtype=np.float64,
        )  # fmt: skip

    def replace(self, **changes) -> IMUParams:
        unknown = set(changes) - {f.name for f in fields(self)}
        if unknown:
            allowed = ", ".join(f.name for f in fields(self))
            raise ParameterError(f"IMUParams has no field(s) {sorted(unknown)}; allowed: {allowed}")
        return replace(self, **changes)

    @property
    def ideal(self) -> IMUParams:
        """Same mounting, no noise or bias."""
        return IMUParams(position=self.position)


# --------------------------------------------------------------------------------------
# Kernels


@njit(cache=True)
def _cross(a0, a1, a2, b0, b1, b2):
    return a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0


@njit(cache=True)
def _specific_force(P, slope, s, psi_dd, theta_dd, alpha_dd, fwd, lat, up):
    """Specific force (m/s^2) at the IMU point in body components, from the state ``s``
    (8-tuple or array) and the accelerations (psi'', theta'', alpha'') of the model.

    Vectors are written in the orthonormal basis (A.x, A.y, P.z) and turned into body
    components at the end (docs/imu.md).
    """
    alpha = s[2]
    alpha_dot = s[5]
    delta, d1, d2 = _slope_terms(slope, alpha)
    phi = s[1] + delta
    phi_dot = s[4] + d1 * alpha_dot
    psin_dot = s[3] + d1 * alpha_dot
    shift = d2 * alpha_dot * alpha_dot + d1 * alpha_dd  # q_n'' - q'' (docs/slope.md)
    psin_dd = psi_dd + shift
    phi_dd = theta_dd + shift
    r = P[I_R]
    cp = math.cos(phi)
    sp = math.sin(phi)
    # IMU offset rho = fwd B.x + lat A.y + up B.z, B.x = (cp, 0, -sp), B.z = (sp, 0, cp).
    rx = fwd * cp + up * sp
    ry = lat
    rz = -fwd * sp + up * cp
    # Body angular velocity and acceleration (inertial derivative) in (A.x, A.y, P.z).
    wx, wy, wz = 0.0, phi_dot, alpha_dot
    ex, ey, ez = -phi_dot * alpha_dot, phi_dd, alpha_dd
    # Axle midpoint: v = r psi_n' A.x, so a = r psi_n'' A.x + v alpha' A.y.
    ax = r * psin_dd
    ay = r * psin_dot * alpha_dot
    az = 0.0
    t = _cross(ex, ey, ez, rx, ry, rz)
    wr = _cross(wx, wy, wz, rx, ry, rz)
    c = _cross(wx, wy, wz, wr[0], wr[1], wr[2])
    g = P[I_G]
    ss = math.sin(slope)
    # Specific force f = a + g E.z, E.z = (sin b cos alpha, -sin b sin alpha, cos b).
    fx = ax + t[0] + c[0] + g * ss * math.cos(alpha)
    fy = ay + t[1] + c[1] - g * ss * math.sin(alpha)
    fz = az + t[2] + c[2] + g * math.cos(slope)
    return fx * cp - fz * sp, fy, fx * sp + fz * cp


@njit(cache=True)
def _specific_force_at(P, slope, s, u_r, u_l, tau1, tau2, tau3, fwd, lat, up):
    """:func:`_specific_force` with the accelerations from the model under the torques."""
    psi_dd, theta_dd, alpha_dd, _ = _accel(
        P, slope, s[1], s[2], s[3], s[4], s[5], u_r, u_l, tau1, tau2, tau3
    )
    return _specific_force(P, slope, s, psi_dd, theta_dd, alpha_dd, fwd, lat, up)


@njit(cache=True)
def _body_rates(slope, s):
    """Body angular velocity in body components (rad/s): (B.x, B.y, B.z)."""
    delta, d1, _ = _slope_terms(slope, s[2])
    phi = s[1] + delta
    alpha_dot = s[5]
    return -alpha_dot * math.sin(phi), s[4] + d1 * alpha_dot, alpha_dot * math.cos(phi)


@njit(cache=True)
def _imu_sample(Ip, Ts, f, w, bias, n):
    """One IMU sample with errors.

    ``f``, ``w``: true specific force and body rates (3-tuples); ``bias``: the gyro bias
    state (3-tuple, rad/s); ``n``: 9 standard-normal draws (accel 3, gyro 3, bias walk 3).
    Returns ``(accel 3-tuple, gyro 3-tuple, next bias 3-tuple)``.
    """
    an = Ip[I_AN]
    gn = Ip[I_GN]
    walk = Ip[I_GBW] * math.sqrt(Ts)
    acc = (
        f[0] + Ip[I_ABX] + an * n[0],
        f[1] + Ip[I_ABY] + an * n[1],
        f[2] + Ip[I_ABZ] + an * n[2],
    )
    gyro = (w[0] + bias[0] + gn * n[3], w[1] + bias[1] + gn * n[4], w[2] + bias[2] + gn * n[5])
    nxt = (bias[0] + walk * n[6], bias[1] + walk * n[7], bias[2] + walk * n[8])
    return acc, gyro, nxt


@njit(cache=True)
def _quantise(angle, res):
    """Encoder reading of ``angle`` (rad) with resolution ``res`` (rad per count; 0:
    exact): the angle of the last count passed, ``floor(angle / res) res``."""
    if res > 0.0:
        return math.floor(angle / res) * res
    return angle


# --------------------------------------------------------------------------------------
# Public wrappers


def specific_force(
    params: RobotParams,
    state,
    torque,
    *,
    tau_ext=(0.0, 0.0, 0.0),
    slope: float = 0.0,
    position=(0.0, 0.0, 0.0),
) -> np.ndarray:
    """True accelerometer reading (m/s^2) in body components [forward, left, up-axis].

    The specific force ``a - g_vec`` at ``position`` (m, body frame, from the axle
    midpoint), with the accelerations of the model at ``state`` under ``torque`` (N m)
    and ``tau_ext``. At rest it is ``g`` times the body-frame components of the upward
    vertical; with theta the tilt, ``atan2(-f[0], f[2]) = theta`` at rest at any heading
    and slope (docs/imu.md).
    """
    P = _params_array(params)
    s = np.zeros(8)
    st = _state(state)
    s[: st.size] = st
    u = _vector(torque, 2, "torque")
    tau = _vector(tau_ext, 3, "tau_ext")
    pos = _vector(position, 3, "position")
    return np.array(
        _specific_force_at(P, float(slope), s, u[0], u[1], tau[0], tau[1], tau[2], *pos)
    )


def body_rates(state, *, slope: float = 0.0) -> np.ndarray:
    """True gyro reading (rad/s) in body components [roll, pitch, yaw-axis]."""
    s = _state(state)
    return np.array(_body_rates(float(slope), s))


def imu_sample(
    imu: IMUParams, sampling_period: float, specific_force, rates, bias, normals
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Add the IMU's errors to true readings: returns (accel, gyro, next gyro bias).

    ``normals``: 9 standard-normal draws (accelerometer, gyro, bias walk).
    """
    if not isinstance(imu, IMUParams):
        raise ParameterError(f"imu must be an IMUParams, got {type(imu).__name__}")
    Ts = real_number("imu_sample", "sampling_period", sampling_period, lo=0.0, lo_open=True)
    f = _vector(specific_force, 3, "specific_force")
    w = _vector(rates, 3, "rates")
    b = _vector(bias, 3, "bias")
    n = _vector(normals, 9, "normals")
    acc, gyro, nxt = _imu_sample(imu.to_array(), Ts, tuple(f), tuple(w), tuple(b), n)
    return np.array(acc), np.array(gyro), np.array(nxt)


def encoder_resolution(counts_per_rev: int, *, gear_ratio: float = 1.0,
                       on_motor_shaft: bool = True) -> float:  # fmt: skip
    """Wheel angle per count (rad) relative to the body.

    ``counts_per_rev`` are counts per revolution of the shaft the encoder is on (after
    quadrature decoding). On the motor shaft a wheel revolution is ``gear_ratio`` motor
    revolutions: ``2 pi / (counts_per_rev N)``; on the wheel, ``2 pi / counts_per_rev``.
    """
    cpr = whole_number("encoder_resolution", "counts_per_rev", counts_per_rev, minimum=1)
    n = real_number("encoder_resolution", "gear_ratio", gear_ratio, lo=0.0, lo_open=True)
    return 2.0 * math.pi / (cpr * n if on_motor_shaft else cpr)


def quantise(angle, resolution: float) -> np.ndarray:
    """Encoder readings ``floor(angle / resolution) resolution`` (rad), elementwise."""
    res = real_number("quantise", "resolution", resolution, lo=0.0)
    a = np.asarray(angle, dtype=np.float64)
    return np.floor(a / res) * res if res > 0 else a.copy()
