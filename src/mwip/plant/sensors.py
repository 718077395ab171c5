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
  alpha' cos(phi)]``; its pitch component phi' is what the loop (:mod:`mwip.sim.loop`)
  feeds the controller as theta_dot.
- Sensor errors (:class:`IMUParams`): white noise per sample, constant accelerometer bias,
  gyro bias with a random walk.
- Encoders: quantised angle of the wheel relative to the body, counted on the motor shaft
  (``cpr x N`` counts per wheel revolution) or on the wheel.

The compiled scalar kernels (explicit state; noise enters as standard-normal draws passed
in by the caller, seeded by the loop, never drawn inside) are in :mod:`mwip.plant._kernels`
(``specific_force_at``, ``body_rates``, ``imu_sample``, ``quantise``); the functions here
wrap them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

import numpy as np

from mwip._validate import real_number, whole_number
from mwip.errors import ParameterError
from mwip.plant import _kernels as kernels
from mwip.plant._arrays import params_array, state_array, vector
from mwip.plant._kernels import IMU_LAYOUT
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
        """Return a copy with some fields changed (unknown field names are refused)."""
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
    """Return the true accelerometer reading (m/s^2) in body components [forward, left, up-axis].

    The specific force ``a - g_vec`` at ``position`` (m, body frame, from the axle
    midpoint), with the accelerations of the model at ``state`` under ``torque`` (N m)
    and ``tau_ext``. At rest it is ``g`` times the body-frame components of the upward
    vertical; with theta the tilt, ``atan2(-f[0], f[2]) = theta`` at rest at any heading
    and slope (docs/imu.md).
    """
    P = params_array(params)
    s = np.zeros(8)
    st = state_array(state)
    s[: st.size] = st
    u = vector(torque, 2, "torque")
    tau = vector(tau_ext, 3, "tau_ext")
    pos = vector(position, 3, "position")
    return np.array(
        kernels.specific_force_at(P, float(slope), s, u[0], u[1], tau[0], tau[1], tau[2], *pos)
    )


def body_rates(state, *, slope: float = 0.0) -> np.ndarray:
    """Return the true gyro reading (rad/s) in body components [roll, pitch, yaw-axis]."""
    s = state_array(state)
    return np.array(kernels.body_rates(float(slope), s))


def imu_sample(
    imu: IMUParams, sampling_period: float, specific_force, rates, bias, normals
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Add the IMU's errors to true readings: returns (accel, gyro, next gyro bias).

    ``normals``: 9 standard-normal draws (accelerometer, gyro, bias walk).
    """
    if not isinstance(imu, IMUParams):
        raise ParameterError(f"imu must be an IMUParams, got {type(imu).__name__}")
    Ts = real_number("imu_sample", "sampling_period", sampling_period, lo=0.0, lo_open=True)
    f = vector(specific_force, 3, "specific_force")
    w = vector(rates, 3, "rates")
    b = vector(bias, 3, "bias")
    n = vector(normals, 9, "normals")
    acc, gyro, nxt = kernels.imu_sample(imu.to_array(), Ts, tuple(f), tuple(w), tuple(b), n)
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
    """Quantise ``angle`` to encoder readings ``floor(angle / resolution) resolution`` (rad).

    Elementwise.
    """
    res = real_number("quantise", "resolution", resolution, lo=0.0)
    a = np.asarray(angle, dtype=np.float64)
    return np.floor(a / res) * res if res > 0 else a.copy()
