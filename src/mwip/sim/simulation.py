"""Sampled-data simulation: plant, sensors, actuator limits and a discrete controller.

One sample of the loop, every ``sampling_period`` (Ts):

1. the sensors read the plant (IMU tilt and gyro with Gaussian noise, quantised wheel
   encoders on the motor angles ``psi_i - theta``);
2. the controller computes a torque from the measurement;
3. the torque is clipped to the actuator limit per wheel and the controller is told the
   applied torque;
4. the plant is integrated over Ts with the torque held (zero-order hold) by classical
   RK4 at a substep that divides Ts, external torques evaluated at the RK4 stage times.

With sampling jitter (``SensorModel.sampling_jitter``) sample k is taken at
``k Ts + e_k`` and the period is integrated in the substep grid's pieces between the
jittered instants and the switching instant (docs/asbuilt.md).

A robot whose tilt leaves ``fall_angle`` has fallen: the run ends there and the result
says so. Non-finite states end the run the same way, with a message.

With a built-in controller (:class:`mwip.control.CompiledController`) the whole loop runs
compiled; any other object with ``reset``/``step`` runs with a Python loop around the same
compiled plant and sensor code.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, fields, replace
from typing import Any, NamedTuple

import numpy as np
from numba import njit

from mwip._validate import is_real, real_number, whole_number
from mwip.control import _kernels as k
from mwip.control.base import MEASUREMENT_NAMES, CompiledController
from mwip.control.motor_drive import VoltageDrive
from mwip.errors import ControllerError, ParameterError, ResourceError
from mwip.plant.estimators import (
    _complementary_step,
    _difference_step,
    _lowpass_step,
    _observer_step,
    _tilt_kalman_step,
)
from mwip.plant.model import (
    I_B,
    I_NG,
    I_R,
    STATE_NAMES,
    _deriv8,
    _forward_speeds,
    _rk4_step,
    _slope_terms,
)
from mwip.plant.motor import I_IMAX as I_MIMAX
from mwip.plant.motor import I_IND as I_MIND
from mwip.plant.motor import I_RES as I_MRES
from mwip.plant.motor import I_TC as I_MTC
from mwip.plant.motor import I_WC as I_MWC
from mwip.plant.motor import MOTOR_LAYOUT, MotorParams, _drive, _shaft_speeds, _torque_to_duty
from mwip.plant.params import RobotParams
from mwip.plant.sensors import I_GBX as I_GB0
from mwip.plant.sensors import (
    IMU_LAYOUT,
    IMUParams,
    _body_rates,
    _imu_sample,
    _quantise,
    _specific_force_at,
    encoder_resolution,
)
from mwip.sim.profiles import CommandProfile

__all__ = [
    "SensorModel",
    "EstimatorModel",
    "Pulse",
    "Scenario",
    "SimulationResult",
    "simulate",
    "STATUS_COMPLETED",
    "STATUS_FELL",
    "STATUS_DIVERGED",
]

#: Most sampling periods one run may cover (about 580 days at Ts = 5 ms).
MAX_STEPS = 10**10
#: Most RK4 substeps one run may take (about ten minutes of computing on one core).
MAX_SUBSTEPS = 2 * 10**9
#: A wheel counts as at the torque limit from this fraction of the limit on (round-off).
AT_LIMIT = 1.0 - 1e-9

STATUS_COMPLETED = "completed"
STATUS_FELL = "fell"
STATUS_DIVERGED = "diverged"


# --------------------------------------------------------------------------------------
# Inputs


JITTER_DISTRIBUTIONS = ("uniform", "gaussian")
#: Gaussian sampling jitter is clipped at this many standard deviations.
JITTER_CLIP = 3.0


@dataclass(frozen=True)
class SensorModel:
    """What the robot's sensors deliver to the controller.

    Parameters
    ----------
    tilt_noise : float
        Standard deviation of the IMU tilt estimate's additive noise (rad).
    gyro_noise : float
        Standard deviation of the pitch-rate gyro's additive noise (rad/s).
    encoder_cpr : int
        Encoder counts per revolution of the shaft it sits on; 0 means ideal encoders
        (exact angles and rates).
    encoder_on_motor_shaft : bool
        False (default, today's model): ``encoder_cpr`` counts per revolution of the
        wheel relative to the body. True: the encoder is on the motor shaft, so a wheel
        revolution is ``encoder_cpr x gear_ratio`` counts
        (:func:`mwip.plant.sensors.encoder_resolution`).
    sampling_jitter : float
        Standard deviation (s) of the sampling instants about the nominal grid: sample
        k is taken at ``t_k = k Ts + e_k`` (e_0 = 0, time counts from the first sample)
        and its torque takes effect at ``t_k + actuation_delay``; the controller still
        assumes the nominal Ts. 0 (default) is today's exact grid, bit for bit.
    jitter_distribution : str
        ``"uniform"`` (e_k uniform on +-sqrt(3) std) or ``"gaussian"`` (normal, clipped
        at +-3 std so the instants stay ordered); see :attr:`jitter_bound`.

    The tilt sensor reads theta; the gyro reads the body's pitch rate (theta_dot on flat
    ground). Wheel speed is the mean encoder rate (backward difference over Ts) plus the
    gyro rate, since the encoders measure the motor angle psi_i - theta; yaw and yaw rate
    come from the encoders' difference, alpha = r (phi_r - phi_l) / (2 b).
    """

    tilt_noise: float = 0.002
    gyro_noise: float = 0.01
    encoder_cpr: int = 1024
    encoder_on_motor_shaft: bool = False
    sampling_jitter: float = 0.0
    jitter_distribution: str = "uniform"

    def __post_init__(self) -> None:
        if not isinstance(self.encoder_on_motor_shaft, bool):
            raise ParameterError(
                f"SensorModel.encoder_on_motor_shaft = {self.encoder_on_motor_shaft!r}: "
                "must be true or false"
            )
        for name, unit in (("tilt_noise", "rad"), ("gyro_noise", "rad/s")):
            value = real_number("SensorModel", name, getattr(self, name), lo=0.0, unit=unit)
            object.__setattr__(self, name, value)
        cpr = whole_number(
            "SensorModel", "encoder_cpr", self.encoder_cpr, minimum=0, maximum=2**31,
            why="counts per revolution; 0 = ideal",
        )  # fmt: skip
        object.__setattr__(self, "encoder_cpr", cpr)
        jitter = real_number("SensorModel", "sampling_jitter", self.sampling_jitter, lo=0.0,
                             unit="s (standard deviation)")  # fmt: skip
        object.__setattr__(self, "sampling_jitter", jitter)
        if self.jitter_distribution not in JITTER_DISTRIBUTIONS:
            raise ParameterError(
                f"SensorModel.jitter_distribution = {self.jitter_distribution!r}: choose one "
                f"of {', '.join(repr(x) for x in JITTER_DISTRIBUTIONS)}"
            )

    def __repr__(self) -> str:
        # Without jitter the repr is the one written before it existed: a study's
        # identity (montecarlo.StudySpec.identity) carries it.
        text = (
            f"SensorModel(tilt_noise={self.tilt_noise!r}, gyro_noise={self.gyro_noise!r}, "
            f"encoder_cpr={self.encoder_cpr!r}, "
            f"encoder_on_motor_shaft={self.encoder_on_motor_shaft!r}"
        )
        if self.sampling_jitter > 0.0:
            text += (
                f", sampling_jitter={self.sampling_jitter!r}, "
                f"jitter_distribution={self.jitter_distribution!r}"
            )
        return text + ")"

    @property
    def jitter_bound(self) -> float:
        """Largest |e_k| (s): sqrt(3) std (uniform) or 3 std (gaussian, clipped)."""
        scale = math.sqrt(3.0) if self.jitter_distribution == "uniform" else JITTER_CLIP
        return scale * self.sampling_jitter

    @classmethod
    def ideal(cls) -> SensorModel:
        """Noise-free sensors and exact encoders."""
        return cls(tilt_noise=0.0, gyro_noise=0.0, encoder_cpr=0)

    @property
    def is_ideal(self) -> bool:
        return self.tilt_noise == 0 and self.gyro_noise == 0 and self.encoder_cpr == 0

    def resolution(self, gear_ratio: float) -> float:
        """Wheel angle relative to the body per count (rad); 0 for ideal encoders."""
        if self.encoder_cpr == 0:
            return 0.0
        if not self.encoder_on_motor_shaft:
            return 2.0 * math.pi / self.encoder_cpr  # today's expression, bit for bit
        return encoder_resolution(self.encoder_cpr, gear_ratio=gear_ratio, on_motor_shaft=True)


TILT_ESTIMATORS = ("noise", "complementary", "kalman")
SPEED_ESTIMATORS = ("difference", "lowpass", "observer")


@dataclass(frozen=True)
class EstimatorModel:
    """How the robot's firmware turns IMU and encoder readings into the measurement.

    Used only with an IMU (``Scenario.imu``); the kernels are in
    :mod:`mwip.plant.estimators` (docs/imu.md, section 5).

    Parameters
    ----------
    tilt : str
        ``"noise"`` (today's tilt sensor: theta plus ``SensorModel.tilt_noise``),
        ``"complementary"`` or ``"kalman"`` (gyro + accelerometer).
    time_constant : float
        Complementary filter crossover tau (s), >= 0.
    kalman_tilt_noise : float
        Kalman filter: standard deviation of the accelerometer tilt (rad), > 0; it must
        cover the robot's own acceleration as well as the sensor noise.
    kalman_initial_bias_std : float
        Kalman filter: prior standard deviation of the gyro bias (rad/s).
    speed : str
        Wheel speed from the encoders: ``"difference"``, ``"lowpass"`` or ``"observer"``.
    speed_time_constant : float
        Low-pass time constant (s), >= 0.
    observer_jerk_density : float
        Observer white-jerk spectral density (rad^2/s^5), > 0.
    observer_initial_rate_std : float
        Observer prior on the rate (rad/s).

    The Kalman filter's gyro noise and bias walk are the IMU's (the firmware is assumed
    to know its sensor's datasheet).
    """

    tilt: str = "complementary"
    time_constant: float = 0.5
    kalman_tilt_noise: float = 0.05
    kalman_initial_bias_std: float = 0.05
    speed: str = "difference"
    speed_time_constant: float = 0.01
    observer_jerk_density: float = 1e6
    observer_initial_rate_std: float = 1.0

    def __post_init__(self) -> None:
        for name, kinds in (("tilt", TILT_ESTIMATORS), ("speed", SPEED_ESTIMATORS)):
            if getattr(self, name) not in kinds:
                raise ParameterError(
                    f"EstimatorModel.{name} = {getattr(self, name)!r}: choose one of "
                    f"{', '.join(repr(x) for x in kinds)}"
                )
        rules = {
            "time_constant": dict(lo=0.0, unit="s"),
            "kalman_tilt_noise": dict(lo=0.0, lo_open=True, unit="rad"),
            "kalman_initial_bias_std": dict(lo=0.0, unit="rad/s"),
            "speed_time_constant": dict(lo=0.0, unit="s"),
            "observer_jerk_density": dict(lo=0.0, lo_open=True, unit="rad^2/s^5"),
            "observer_initial_rate_std": dict(lo=0.0, unit="rad/s"),
        }
        for name, rule in rules.items():
            value = real_number("EstimatorModel", name, getattr(self, name), **rule)
            object.__setattr__(self, name, value)


@dataclass(frozen=True)
class Pulse:
    """A constant external torque ``torque = [tau_psi, tau_theta, tau_alpha]`` (N m) on the
    rows of (1), active for ``start <= t < stop`` (s)."""

    start: float
    stop: float
    torque: tuple[float, float, float]

    def __post_init__(self) -> None:
        try:
            values = list(self.torque)
        except TypeError:
            values = None
        if values is None or len(values) != 3:
            raise ParameterError(f"Pulse.torque = {self.torque!r}: must be 3 finite values (N m)")
        torque = tuple(real_number("Pulse", f"torque[{i}]", v, unit="N m")
                       for i, v in enumerate(values))  # fmt: skip
        object.__setattr__(self, "torque", torque)
        start = real_number("Pulse", "start", self.start, unit="s")
        stop = real_number("Pulse", "stop", self.stop, unit="s")
        if stop < start:
            raise ParameterError(f"Pulse.stop = {self.stop!r}: must be >= start = {self.start!r}")
        object.__setattr__(self, "start", start)
        object.__setattr__(self, "stop", stop)

    def sample(self, t: np.ndarray) -> np.ndarray:
        on = (t >= self.start) & (t < self.stop)
        return on[:, None] * np.asarray(self.torque)[None, :]


def _sample_disturbance(disturbance, t: np.ndarray) -> np.ndarray:
    """External torques at the increasing times ``t``, shape (len(t), 3)."""
    out = np.zeros((t.size, 3))
    if disturbance is None:
        return out
    if callable(disturbance):
        try:
            values = np.asarray(disturbance(t), dtype=np.float64)
            vectorised = values.shape == (t.size, 3)
        except Exception:  # noqa: BLE001 - fall back to calling per time
            vectorised = False
        if not vectorised:
            values = np.array([np.asarray(disturbance(ti), dtype=np.float64) for ti in t])
        if values.shape != (t.size, 3) or not np.all(np.isfinite(values)):
            raise ValueError(
                "disturbance(t) must return 3 finite torques (N m) per time "
                f"(or an array of shape (len(t), 3)); got shape {values.shape}"
            )
        return values
    # Stage times increase monotonically, so each pulse covers one contiguous slice.
    for pulse in disturbance:
        i0, i1 = np.searchsorted(t, (pulse.start, pulse.stop), side="left")
        out[i0:i1] += pulse.torque
    return out


@dataclass(frozen=True)
class Scenario:
    """Everything about a run except the controller.

    Parameters
    ----------
    params : RobotParams
        TRUE plant parameters.
    slope : float
        Ground inclination (rad); > 0 rises ahead when alpha = 0.
    initial_state : sequence of 6 or 8 floats
        ``[psi, theta, alpha, psi_dot, theta_dot, alpha_dot]`` (+ ``[x, y]``), SI units.
    duration : float
        Simulated time (s).
    sampling_period : float
        Controller period Ts (s), zero-order hold.
    substep : float
        RK4 step (s); must divide ``sampling_period``.
    sensors : SensorModel
    torque_limit : float
        Actuator limit per wheel (N m).
    fall_angle : float
        |theta| beyond this ends the run as a fall (rad).
    disturbance : sequence of Pulse, or callable t -> (3,), or None
        External torques on the rows of (1), N m.
    seed : int
        Seed of the sensor noise.
    name : str
    actuation_delay : float
        Time (s) from sampling to the new torque taking effect (computation, bus, PWM
        update); the previous torque acts until then. A multiple of ``substep`` in
        [0, sampling_period]; 0 is the ideal zero-order hold.
    command : CommandProfile or None
        Forward-speed and yaw-rate command handed to the controller at every sample
        (:mod:`mwip.sim.profiles`); None (default): no command, the loop hands zeros, and
        controllers that do not track commands never see it.
    motor : MotorParams or None
        The true DC gearmotor of each wheel (docs/motor.md); None (default) is today's
        ideal torque source. With a motor the controller must drive voltage
        (:class:`VoltageDrive`); the actuation delay then applies to the duty.
    imu : IMUParams or None
        Accelerometer and gyro (docs/imu.md); None (default) is today's tilt sensor with
        noise (``sensors.tilt_noise``, ``sensors.gyro_noise``).
    estimator : EstimatorModel or None
        Tilt and wheel-speed estimation from the IMU and encoders; used with ``imu``
        (default ``EstimatorModel()`` when an IMU is given).
    """

    params: RobotParams = field(default_factory=RobotParams.reference)
    slope: float = 0.0
    initial_state: tuple[float, ...] = (0.0, 0.05, 0.0, 0.0, 0.0, 0.0)
    duration: float = 10.0
    sampling_period: float = 0.005
    substep: float = 0.001
    sensors: SensorModel = field(default_factory=SensorModel)
    torque_limit: float = 1.5
    fall_angle: float = math.radians(60.0)
    disturbance: Sequence[Pulse] | Callable[[Any], Any] | None = ()
    seed: int = 0
    name: str = "scenario"
    actuation_delay: float = 0.0
    motor: MotorParams | None = None
    imu: IMUParams | None = None
    estimator: EstimatorModel | None = None
    command: CommandProfile | None = None

    def __post_init__(self) -> None:
        if self.command is not None and not isinstance(self.command, CommandProfile):
            raise ParameterError(
                "Scenario.command must be a CommandProfile or None, got "
                f"{type(self.command).__name__}"
            )
        for name, kind in (("motor", MotorParams), ("imu", IMUParams),
                           ("estimator", EstimatorModel)):  # fmt: skip
            value = getattr(self, name)
            if value is not None and not isinstance(value, kind):
                raise ParameterError(
                    f"Scenario.{name} must be a {kind.__name__} or None, got {type(value).__name__}"
                )
        if self.estimator is not None and self.imu is None:
            raise ParameterError("Scenario.estimator needs an imu (Scenario.imu is None)")
        if self.imu is not None and self.estimator is None:
            object.__setattr__(self, "estimator", EstimatorModel())
        if self.motor is not None and self.motor.inductance > 0.0:
            limit = 2.5 * self.motor.inductance / self.motor.resistance
            if self.substep >= limit:
                raise ParameterError(
                    f"Scenario.substep = {self.substep!r}: with motor inductance "
                    f"{self.motor.inductance!r} H it must be < 2.5 L/R = {limit:.3g} s "
                    "(RK4 stability of the current, docs/motor.md)"
                )
        if not isinstance(self.params, RobotParams):
            raise ValueError(
                f"Scenario.params must be a RobotParams, got {type(self.params).__name__}"
            )
        if not isinstance(self.sensors, SensorModel):
            raise ValueError(
                f"Scenario.sensors must be a SensorModel, got {type(self.sensors).__name__}"
            )
        rules = {
            "slope": dict(lo=-math.pi / 2, hi=math.pi / 2, lo_open=True, hi_open=True,
                          unit="rad"),
            "duration": dict(lo=0.0, lo_open=True, unit="s"),
            "sampling_period": dict(lo=0.0, lo_open=True, unit="s"),
            "substep": dict(lo=0.0, lo_open=True, unit="s"),
            "torque_limit": dict(lo=0.0, lo_open=True, finite=False, unit="N m (inf for none)"),
            "fall_angle": dict(lo=0.0, hi=math.pi, lo_open=True, unit="rad"),
        }  # fmt: skip
        for name, rule in rules.items():
            object.__setattr__(self, name, real_number("Scenario", name, getattr(self, name),
                                                       **rule))  # fmt: skip
        delay = self.actuation_delay
        ok = is_real(delay) and math.isfinite(delay)
        ok = ok and 0.0 <= delay <= self.sampling_period * (1 + 1e-9)
        if not ok or abs(delay / self.substep - round(delay / self.substep)) > 1e-6:
            raise ParameterError(
                f"Scenario.actuation_delay = {delay!r}: must be a multiple of substep = "
                f"{self.substep!r} s in [0, sampling_period = {self.sampling_period!r} s]"
            )
        object.__setattr__(self, "actuation_delay", float(delay))
        bound = self.sensors.jitter_bound
        if 2.0 * bound + self.actuation_delay > self.sampling_period * (1 + 1e-9):
            raise ParameterError(
                f"Scenario.sensors.sampling_jitter = {self.sensors.sampling_jitter!r} s "
                f"({self.sensors.jitter_distribution}): the instants move by up to "
                f"{bound:.3g} s; 2 x {bound:.3g} s + actuation_delay {self.actuation_delay:g} s "
                f"must be <= sampling_period = {self.sampling_period!r} s, so that every "
                "torque takes effect before the next sample"
            )
        ratio = self.sampling_period / self.substep
        if ratio < 1.0 - 1e-9 or abs(ratio - round(ratio)) > 1e-6:
            raise ParameterError(
                f"Scenario.substep = {self.substep!r}: must divide sampling_period = "
                f"{self.sampling_period!r} a whole number of times"
            )
        periods = self.duration / self.sampling_period
        if periods > MAX_STEPS:
            raise ParameterError(
                f"Scenario.duration = {self.duration!r}: at most {MAX_STEPS:.0e} sampling "
                f"periods of {self.sampling_period!r} s may be simulated, this is {periods:.3g}"
            )
        if periods * ratio > MAX_SUBSTEPS:
            raise ParameterError(
                f"Scenario.substep = {self.substep!r}: {periods * ratio:.3g} RK4 substeps "
                f"over {self.duration!r} s, at most {MAX_SUBSTEPS:.0e} (hours of computing); "
                "use a coarser substep or a shorter duration"
            )
        state = np.asarray(self.initial_state, dtype=np.float64)
        if state.shape not in ((6,), (8,)) or not np.all(np.isfinite(state)):
            raise ValueError(
                f"Scenario.initial_state = {self.initial_state!r}: must be 6 finite values "
                "[psi, theta, alpha, psi_dot, theta_dot, alpha_dot], optionally + [x, y]"
            )
        object.__setattr__(self, "initial_state", tuple(float(v) for v in state))
        if self.disturbance is not None and not callable(self.disturbance):
            pulses = tuple(self.disturbance)
            for p in pulses:
                if not isinstance(p, Pulse):
                    raise ValueError(
                        "Scenario.disturbance must be Pulse objects, a callable t -> 3 torques, "
                        f"or None; got an item of type {type(p).__name__}"
                    )
            object.__setattr__(self, "disturbance", pulses)
        seed = whole_number("Scenario", "seed", self.seed, minimum=0)
        object.__setattr__(self, "seed", seed)

    @property
    def n_steps(self) -> int:
        return int(round(self.duration / self.sampling_period))

    @property
    def n_substeps(self) -> int:
        return int(round(self.sampling_period / self.substep))

    @property
    def n_delay_substeps(self) -> int:
        return int(round(self.actuation_delay / self.substep))

    def replace(self, **changes) -> Scenario:
        allowed = {f.name for f in fields(self)}
        unknown = set(changes) - allowed
        if unknown:
            raise ValueError(
                f"Scenario has no field(s) {sorted(unknown)}; allowed: {', '.join(sorted(allowed))}"
            )
        return replace(self, **changes)


# --------------------------------------------------------------------------------------
# Compiled loop


@njit(cache=True)
def _encoder_angles(P, s):
    k_ = P[I_B] / P[I_R]
    return s[0] + k_ * s[2] - s[1], s[0] - k_ * s[2] - s[1]


@njit(cache=True)
def _measure(P, slope, s, res, Ts, noise_tilt, noise_gyro, prev_r, prev_l, y):
    """Write the measurement of state ``s`` into ``y``; return the encoder readings."""
    _, d1, _ = _slope_terms(slope, s[2])
    gyro = s[4] + d1 * s[5] + noise_gyro  # body pitch rate about the axle
    y[0] = s[1] + noise_tilt
    y[1] = gyro
    phi_r, phi_l = _encoder_angles(P, s)
    half_track = P[I_R] / (2.0 * P[I_B])
    if res > 0.0:
        enc_r = math.floor(phi_r / res) * res
        enc_l = math.floor(phi_l / res) * res
        rate_r = (enc_r - prev_r) / Ts
        rate_l = (enc_l - prev_l) / Ts
    else:
        enc_r = phi_r
        enc_l = phi_l
        k_ = P[I_B] / P[I_R]
        psin_dot = s[3] + d1 * s[5]
        phi_dot = s[4] + d1 * s[5]
        rate_r = psin_dot + k_ * s[5] - phi_dot
        rate_l = psin_dot - k_ * s[5] - phi_dot
    y[2] = 0.5 * (rate_r + rate_l) + gyro
    y[3] = half_track * (enc_r - enc_l)
    y[4] = half_track * (rate_r - rate_l)
    return enc_r, enc_l


@njit(cache=True)
def _initial_encoders(P, s, res, Ts):
    """Encoder readings one period before t = 0, extrapolated with the initial rates."""
    phi_r, phi_l = _encoder_angles(P, s)
    k_ = P[I_B] / P[I_R]
    rate_r = s[3] + k_ * s[5] - s[4]
    rate_l = s[3] - k_ * s[5] - s[4]
    pr = phi_r - rate_r * Ts
    pl = phi_l - rate_l * Ts
    if res > 0.0:
        return math.floor(pr / res) * res, math.floor(pl / res) * res
    return pr, pl


@njit(cache=True)
def _advance(P, slope, s, ur_prev, ul_prev, ur, ul, n_delay, D, i0, n_sub, h):
    """Integrate over one sampling period: n_sub RK4 steps from global substep i0.

    The new torque (ur, ul) takes effect after ``n_delay`` substeps (actuation delay);
    until then the previous one still acts.
    """
    for j in range(n_sub):
        d = D[i0 + j]
        a = ur_prev if j < n_delay else ur
        b = ul_prev if j < n_delay else ul
        s = _rk4_step(
            P, slope, s, a, b, (d[0], d[1], d[2]), (d[3], d[4], d[5]), (d[6], d[7], d[8]), h
        )
    return s


@njit(cache=True)
def _finite(s):
    for v in s:
        if not math.isfinite(v):
            return False
    return True


class LoopInputs(NamedTuple):
    """Everything the compiled loop reads about a run, built by :func:`loop_inputs`.

    One object feeds :func:`simulate`, the batch kernel (:mod:`mwip.sim.batch`) and the
    benchmarks. A run may be cut into windows of consecutive samples
    (``first_step .. first_step + n_steps - 1``); ``D`` and ``noise`` cover that window.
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
    switch: np.ndarray  # per period: pieces before this index carry the previous torque


# Actuator configuration slots (LoopInputs.act).
A_MODE = 0  # 0: ideal torque source (today's); 1: DC motors driven by a duty
A_TRUE = 1  # the true motor, MOTOR_LAYOUT (len(MOTOR_LAYOUT) slots)
A_NOM = A_TRUE + len(MOTOR_LAYOUT)  # the nominal motor of the firmware conversion
A_SIZE = A_NOM + len(MOTOR_LAYOUT)

# Sensing configuration slots (LoopInputs.sense).
Z_MODE = 0  # 0: today's tilt sensor with noise; 1: IMU + estimators
Z_TILT = 1  # index into TILT_ESTIMATORS
Z_SPEED = 2  # index into SPEED_ESTIMATORS
Z_COMP_A = 3  # complementary a = tau / (tau + Ts)
Z_KQA = 4  # Kalman process variance of the tilt per step, (gyro_noise Ts)^2
Z_KQB = 5  # Kalman process variance of the bias per step, walk^2 Ts
Z_KR = 6  # Kalman accelerometer tilt variance, rad^2
Z_KB0 = 7  # Kalman prior bias variance
Z_LP_A = 8  # low-pass exp(-Ts / T)
Z_OBS_Q = 9  # observer jerk density
Z_OBS_V0 = 10  # observer prior rate variance
Z_SIZE = 11

# Per-sample record slots (LoopInputs.aux).
X_DUTY_R = 0  # duty commanded this period (before clipping to [-1, 1])
X_DUTY_L = 1
X_I_R = 2  # motor currents at the sample instant, A
X_I_L = 3
X_VBUS = 4  # bus voltage at the sample instant, V
X_VLIM = 5  # 1 when a wheel's duty command reached |d| >= 1 (voltage limit)
X_ILIM = 6  # 1 when a wheel's current is at current_limit at the sample instant
X_U_R = 7  # true wheel torques at the sample instant, N m
X_U_L = 8
X_TILT_EST = 9  # estimated tilt, rad
X_BIAS_EST = 10  # estimated gyro bias (Kalman), rad/s
X_E_EL = 11  # since t = 0: electrical energy into the motor terminals, both wheels, J
X_E_CU = 12  # copper loss R i^2, J
X_E_FR = 13  # Coulomb friction tau_c tanh(w/w_c) w, J
X_E_MECH = 14  # mechanical work on the wheels sum u_i (psi_i' - theta'), J
X_ACC_X = 15  # accelerometer reading, body forward / lateral / axial, m/s^2
X_ACC_Y = 16
X_ACC_Z = 17
X_GYRO = 18  # pitch gyro reading (with bias and noise), rad/s
X_SIZE = 19


# Slots of the loop's carried state (``carry``), so a run can continue in a later window.
K_S = 0  # the 8-state
K_PREV_R = 8  # encoder readings of the previous sample (rad)
K_PREV_L = 9
K_UR = 10  # torque applied over the previous period (N m)
K_UL = 11
K_IR = 12  # motor currents (A; states when the inductance is > 0)
K_IL = 13
K_DR = 14  # duty held over the previous period
K_DL = 15
K_BIAS = 16  # gyro bias state (3, rad/s)
K_TILT = 19  # tilt estimator state (5: theta^, b^, P11, P12, P22)
K_RATE_R = 24  # estimated wheel rates relative to the body (rad/s)
K_RATE_L = 25
K_OBS_R = 26  # wheel-speed observer states (9 each)
K_OBS_L = 35
K_E = 44  # energy accumulators (4: electrical, copper, friction, mechanical), J
K_SIZE = 48

#: Status codes of the compiled loop, indexed by code.
STATUS_NAMES = (STATUS_COMPLETED, STATUS_FELL, STATUS_DIVERGED)
_CODE_COMPLETED, _CODE_FELL, _CODE_DIVERGED = range(3)


class BatchRuns(NamedTuple):
    """What differs between the runs of a batch (:mod:`mwip.sim.batch`), run ``i`` in row
    ``i`` of every field; the rest of the loop's inputs is one :class:`LoopInputs`.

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
        return BatchRuns(*(v[one] for v in self[:-1]), self.D if shared_d else self.D[one])


def batch_runs(scenarios: Sequence[Scenario], motor_nominal: MotorParams | None = None):
    """The shared :class:`LoopInputs` (of ``scenarios[0]``) and the :class:`BatchRuns` of
    ``scenarios``, which must differ only in plant, slope and seed (a study's runs)."""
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


@njit(cache=True)
def _with_run(L, R, i):
    """``L`` with run ``i`` of the batch ``R`` (:class:`BatchRuns`)."""
    jittered = R.jitter.shape[1] > 0
    D = R.D[i] if jittered else R.D[0]
    jitter = R.jitter[i] if jittered else L.jitter
    pieces = R.pieces[i] if jittered else L.pieces
    switch = R.switch[i] if jittered else L.switch
    imu_noise = R.imu_noise[i] if R.imu_noise.shape[1] > 0 else L.imu_noise
    return LoopInputs(
        R.P[i], R.slope[i], L.s0, L.first_step, L.n_steps, L.n_sub, L.h, L.Ts, D, R.noise[i],
        L.enc_res, L.torque_limit, L.fall_angle, L.n_delay, L.act, L.sense, L.imu, imu_noise,
        L.aux, L.command, jitter, pieces, switch,
    )  # fmt: skip


@njit(cache=True)
def _loop_start(L, carry):
    """The carried state before the first sample: initial state, encoders, no torque."""
    s0 = L.s0
    s = (s0[0], s0[1], s0[2], s0[3], s0[4], s0[5], s0[6], s0[7])
    for i in range(8):
        carry[K_S + i] = s[i]
    carry[K_PREV_R], carry[K_PREV_L] = _initial_encoders(L.P, s, L.enc_res, L.Ts)
    carry[K_UR] = 0.0
    carry[K_UL] = 0.0
    for i in range(K_IR, K_SIZE):
        carry[i] = 0.0
    for i in range(3):
        carry[K_BIAS + i] = L.imu[I_GB0 + i]


@njit(cache=True)
def _sense(L, c, s, j, y):
    """Sensing stage: write sample ``j``'s measurement of state ``s`` into ``y``.

    Today's tilt sensor with noise (``sense[Z_MODE] == 0``) is :func:`_measure`
    unchanged; with an IMU the accelerometer sees the specific force under the torques
    acting at t_k, the gyro the body rates, both with errors, and the chosen estimators
    make the tilt and the wheel rates (docs/rotor.md, "One sample, in order").
    """
    Z = L.sense
    if Z[Z_MODE] == 0.0:
        c[K_PREV_R], c[K_PREV_L] = _measure(
            L.P, L.slope, s, L.enc_res, L.Ts, L.noise[j, 0], L.noise[j, 1], c[K_PREV_R],
            c[K_PREV_L], y,
        )  # fmt: skip
        half_track = L.P[I_R] / (2.0 * L.P[I_B])
        mean = y[2] - y[1]
        diff = y[4] / half_track
        c[K_RATE_R] = mean + 0.5 * diff
        c[K_RATE_L] = mean - 0.5 * diff
        return
    P = L.P
    Ip = L.imu
    first = L.first_step + j == 0
    # Wheel torques acting at t_k (before the new command).
    u_r, u_l = c[K_UR], c[K_UL]
    if L.act[A_MODE] != 0.0:
        out = _motor_at(L, c, s, c[K_DR], c[K_DL])
        u_r, u_l = out[0], out[1]
    d = L.D[j * _rows_per_sample(L)]
    f = _specific_force_at(P, L.slope, s, u_r, u_l, d[0], d[1], d[2], Ip[0], Ip[1], Ip[2])
    w = _body_rates(L.slope, s)
    n = L.imu_noise[j]
    bias = (c[K_BIAS], c[K_BIAS + 1], c[K_BIAS + 2])
    acc, gyro, nxt = _imu_sample(Ip, L.Ts, f, w, bias, n)
    c[K_BIAS], c[K_BIAS + 1], c[K_BIAS + 2] = nxt
    g = gyro[1]
    phi_r, phi_l = _encoder_angles(P, s)
    res = L.enc_res
    tilt_sensor = s[1] + L.noise[j, 0] if Z[Z_TILT] == 0.0 else 0.0
    th, b_est = _estimate(L, c, g, acc[0], acc[2], _quantise(phi_r, res),
                          _quantise(phi_l, res), first, tilt_sensor, y)  # fmt: skip
    if L.aux.shape[0] > 0:
        L.aux[j, X_TILT_EST] = th
        L.aux[j, X_BIAS_EST] = b_est
        L.aux[j, X_ACC_X] = acc[0]
        L.aux[j, X_ACC_Y] = acc[1]
        L.aux[j, X_ACC_Z] = acc[2]
        L.aux[j, X_GYRO] = g


@njit(cache=True)
def _estimate(L, c, g, f_x, f_z, enc_r, enc_l, first, tilt_sensor, y):
    """The firmware's estimation from one sample of raw readings; returns the tilt and
    gyro bias estimates and writes the measurement ``y``.

    ``g`` the pitch gyro (rad/s), ``f_x``, ``f_z`` the accelerometer's forward and axial
    components (m/s^2), ``enc_r``, ``enc_l`` the encoder readings (rad: whole counts
    times ``L.enc_res``), ``first`` whether this is the run's first sample;
    ``tilt_sensor`` is today's tilt sensor reading, used by the ``"noise"`` kind only.
    Updates the estimator states in ``c``. The generated C module of
    :mod:`mwip.codegen.io` computes exactly this, in the same order.
    """
    Z = L.sense
    kind = Z[Z_TILT]
    b_est = 0.0
    if kind == 0.0:
        th = tilt_sensor
    elif kind == 1.0:
        if first:
            th = math.atan2(-f_x, f_z)
        else:
            th = _complementary_step(Z[Z_COMP_A], L.Ts, c[K_TILT], g, f_x, f_z)
        c[K_TILT] = th
    else:
        if first:
            x = (math.atan2(-f_x, f_z), 0.0, Z[Z_KR], 0.0, Z[Z_KB0])
        else:
            x = (c[K_TILT], c[K_TILT + 1], c[K_TILT + 2], c[K_TILT + 3], c[K_TILT + 4])
            x = _tilt_kalman_step(L.Ts, Z[Z_KQA], Z[Z_KQB], Z[Z_KR], x, g, f_x, f_z)
        for i in range(5):
            c[K_TILT + i] = x[i]
        th = x[0]
        b_est = x[1]
    gyro_est = g - b_est
    rate_r = _wheel_rate(L, c, K_OBS_R, K_PREV_R, K_RATE_R, enc_r, first)
    rate_l = _wheel_rate(L, c, K_OBS_L, K_PREV_L, K_RATE_L, enc_l, first)
    half_track = L.P[I_R] / (2.0 * L.P[I_B])
    y[0] = th
    y[1] = gyro_est
    y[2] = 0.5 * (rate_r + rate_l) + gyro_est
    y[3] = half_track * (enc_r - enc_l)
    y[4] = half_track * (rate_r - rate_l)
    return th, b_est


@njit(cache=True)
def _replay_io(L, c, raw, torque, ys, duties):
    """The firmware's sensing and actuation over recorded raw readings (``raw``, rows of
    :data:`RAW_NAMES`) and wheel torque commands (N m): ``ys`` the measurements,
    ``duties`` the PWM duties (nominal motor ``act[A_NOM]``, estimated wheel rates), as
    the loop computes them. ``c`` holds the carried state (previous encoder readings)."""
    res = L.enc_res
    Mn = L.act[A_NOM:A_SIZE]
    N = L.P[I_NG]
    for j in range(raw.shape[0]):
        r = raw[j]
        _estimate(L, c, r[0], r[1], r[2], r[3] * res, r[4] * res, j == 0, 0.0, ys[j])
        duties[j, 0] = _torque_to_duty(Mn, N, torque[j, 0], c[K_RATE_R])
        duties[j, 1] = _torque_to_duty(Mn, N, torque[j, 1], c[K_RATE_L])


@njit(cache=True)
def _wheel_rate(L, c, k_obs, k_prev, k_rate, angle, first):
    """One wheel's estimated rate relative to the body from its encoder reading."""
    Z = L.sense
    kind = Z[Z_SPEED]
    if kind == 0.0:
        rate, c[k_prev] = _difference_step(L.Ts, c[k_prev], angle)
    elif kind == 1.0:
        prev_rate = 0.0 if first else c[k_rate]
        rate, c[k_prev] = _lowpass_step(Z[Z_LP_A], L.Ts, c[k_prev], prev_rate, angle)
    else:
        res = L.enc_res
        if first:
            var0 = res * res / 12.0 + 1e-18
            x = (angle + 0.5 * res, 0.0, 0.0, var0, 0.0, 0.0, Z[Z_OBS_V0], 0.0,
                 100.0 * Z[Z_OBS_V0])  # fmt: skip
        else:
            x = (c[k_obs], c[k_obs + 1], c[k_obs + 2], c[k_obs + 3], c[k_obs + 4],
                 c[k_obs + 5], c[k_obs + 6], c[k_obs + 7], c[k_obs + 8])  # fmt: skip
            x = _observer_step(L.Ts, Z[Z_OBS_Q], res, x, angle)
        for i in range(9):
            c[k_obs + i] = x[i]
        rate = x[1]
        c[k_prev] = angle
    c[k_rate] = rate
    return rate


@njit(cache=True)
def _motor_at(L, c, s, d_r, d_l):
    """Both motors at state ``s`` with duties held: ``motor._drive``'s output."""
    Mp = L.act[A_TRUE:A_NOM]
    P = L.P
    w_r, w_l = _shaft_speeds(P[I_NG], P[I_B] / P[I_R], s[3], s[4], s[5])
    return _drive(Mp, P[I_NG], d_r, d_l, w_r, w_l, c[K_IR], c[K_IL])


@njit(cache=True)
def _motor_deriv(L, s, i_r, i_l, d_r, d_l, tau):
    """Derivative of the 8-state, the currents and the energy accumulators with the
    motors driven at duties (d_r, d_l)."""
    Mp = L.act[A_TRUE:A_NOM]
    P = L.P
    N = P[I_NG]
    w_r, w_l = _shaft_speeds(N, P[I_B] / P[I_R], s[3], s[4], s[5])
    out = _drive(Mp, N, d_r, d_l, w_r, w_l, i_r, i_l)
    u_r, u_l = out[0], out[1]
    ds = _deriv8(P, L.slope, s, u_r, u_l, tau[0], tau[1], tau[2])
    a_r, a_l = out[2], out[3]
    e_el = out[7] * a_r + out[8] * a_l
    e_cu = Mp[I_MRES] * (a_r * a_r + a_l * a_l)
    e_fr = Mp[I_MTC] * (math.tanh(w_r / Mp[I_MWC]) * w_r + math.tanh(w_l / Mp[I_MWC]) * w_l)
    e_me = (u_r * w_r + u_l * w_l) / N
    return ds, out[4], out[5], e_el, e_cu, e_fr, e_me


@njit(cache=True)
def _motor_rk4(L, s, cur, e, d_r, d_l, tau_a, tau_m, tau_b, h):
    """One RK4 step of the plant, the currents (when L > 0) and the energies."""
    inductive = L.act[A_TRUE + I_MIND] > 0.0
    h2 = 0.5 * h
    k1 = _motor_deriv(L, s, cur[0], cur[1], d_r, d_l, tau_a)
    s2 = _axpy(s, h2, k1[0])
    c2 = (cur[0] + h2 * k1[1], cur[1] + h2 * k1[2]) if inductive else cur
    k2 = _motor_deriv(L, s2, c2[0], c2[1], d_r, d_l, tau_m)
    s3 = _axpy(s, h2, k2[0])
    c3 = (cur[0] + h2 * k2[1], cur[1] + h2 * k2[2]) if inductive else cur
    k3 = _motor_deriv(L, s3, c3[0], c3[1], d_r, d_l, tau_m)
    s4 = _axpy(s, h, k3[0])
    c4 = (cur[0] + h * k3[1], cur[1] + h * k3[2]) if inductive else cur
    k4 = _motor_deriv(L, s4, c4[0], c4[1], d_r, d_l, tau_b)
    h6 = h / 6.0
    sn = (
        s[0] + h6 * (k1[0][0] + 2.0 * k2[0][0] + 2.0 * k3[0][0] + k4[0][0]),
        s[1] + h6 * (k1[0][1] + 2.0 * k2[0][1] + 2.0 * k3[0][1] + k4[0][1]),
        s[2] + h6 * (k1[0][2] + 2.0 * k2[0][2] + 2.0 * k3[0][2] + k4[0][2]),
        s[3] + h6 * (k1[0][3] + 2.0 * k2[0][3] + 2.0 * k3[0][3] + k4[0][3]),
        s[4] + h6 * (k1[0][4] + 2.0 * k2[0][4] + 2.0 * k3[0][4] + k4[0][4]),
        s[5] + h6 * (k1[0][5] + 2.0 * k2[0][5] + 2.0 * k3[0][5] + k4[0][5]),
        s[6] + h6 * (k1[0][6] + 2.0 * k2[0][6] + 2.0 * k3[0][6] + k4[0][6]),
        s[7] + h6 * (k1[0][7] + 2.0 * k2[0][7] + 2.0 * k3[0][7] + k4[0][7]),
    )
    if inductive:
        cn = (
            cur[0] + h6 * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1]),
            cur[1] + h6 * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2]),
        )
    else:
        cn = cur
    en = (
        e[0] + h6 * (k1[3] + 2.0 * k2[3] + 2.0 * k3[3] + k4[3]),
        e[1] + h6 * (k1[4] + 2.0 * k2[4] + 2.0 * k3[4] + k4[4]),
        e[2] + h6 * (k1[5] + 2.0 * k2[5] + 2.0 * k3[5] + k4[5]),
        e[3] + h6 * (k1[6] + 2.0 * k2[6] + 2.0 * k3[6] + k4[6]),
    )
    return sn, cn, en


@njit(cache=True)
def _axpy(s, a, d):
    return (
        s[0] + a * d[0], s[1] + a * d[1], s[2] + a * d[2], s[3] + a * d[3],
        s[4] + a * d[4], s[5] + a * d[5], s[6] + a * d[6], s[7] + a * d[7],
    )  # fmt: skip


@njit(cache=True)
def _rows_per_sample(L):
    """Rows of ``L.D`` per sample: RK4 substeps, or with jitter the period's pieces."""
    return L.pieces.shape[1] if L.jitter.shape[0] > 0 else L.n_sub


@njit(cache=True)
def _actuate(L, c, s, ur, ul, j):
    """Actuation stage: turn the controller's (clipped) wheel torques into the plant's
    motion over sample ``j``'s period; returns the state at its end.

    Torque mode (``act[A_MODE] == 0``) without jitter is :func:`_advance` unchanged.
    Voltage mode: the firmware conversion (nominal motor, estimated wheel rates) gives
    the duties, held over the period after the actuation delay; the true motors drive
    the wheels in every RK4 stage. With sampling jitter the period runs from t_k to
    t_k+1 in the pieces of ``L.pieces[j]`` (the substep grid cut at t_k, at the
    switching instant t_k + delay and at t_k+1), the previous input before the switch.
    """
    jittered = L.jitter.shape[0] > 0
    torque_mode = L.act[A_MODE] == 0.0
    if torque_mode and not jittered:
        return _advance(L.P, L.slope, s, c[K_UR], c[K_UL], ur, ul, L.n_delay, L.D,
                        j * L.n_sub, L.n_sub, L.h)  # fmt: skip
    n_pieces = _rows_per_sample(L)
    i0 = j * n_pieces
    switch = L.switch[j] if jittered else L.n_delay
    if torque_mode:
        for m in range(n_pieces):
            h = L.pieces[j, m]
            if h > 0.0:
                d = L.D[i0 + m]
                a, b = (c[K_UR], c[K_UL]) if m < switch else (ur, ul)
                s = _rk4_step(L.P, L.slope, s, a, b, (d[0], d[1], d[2]), (d[3], d[4], d[5]),
                              (d[6], d[7], d[8]), h)  # fmt: skip
        return s
    Mn = L.act[A_NOM:A_SIZE]
    N = L.P[I_NG]
    d_r = _torque_to_duty(Mn, N, ur, c[K_RATE_R])
    d_l = _torque_to_duty(Mn, N, ul, c[K_RATE_L])
    return _drive_period(L, c, s, d_r, d_l, j)


@njit(cache=True)
def _drive_period(L, c, s, d_r, d_l, j):
    """Voltage mode: the duties ``d_r``, ``d_l`` held over sample ``j``'s period after
    the actuation delay, the true motors driving the wheels in every RK4 stage; records
    the sample's actuator row and returns the state at the period's end (with sampling
    jitter, over the pieces of ``L.pieces[j]``, as :func:`_actuate` says)."""
    jittered = L.jitter.shape[0] > 0
    n_pieces = _rows_per_sample(L)
    i0 = j * n_pieces
    switch = L.switch[j] if jittered else L.n_delay
    record = L.aux.shape[0] > 0
    if record:
        now = _motor_at(L, c, s, c[K_DR], c[K_DL])
        a = L.aux[j]
        a[X_DUTY_R] = d_r
        a[X_DUTY_L] = d_l
        a[X_I_R] = now[2]
        a[X_I_L] = now[3]
        a[X_VBUS] = now[6]
        a[X_VLIM] = 1.0 if (abs(d_r) >= AT_LIMIT or abs(d_l) >= AT_LIMIT) else 0.0
        imax = L.act[A_TRUE + I_MIMAX] * AT_LIMIT
        a[X_ILIM] = 1.0 if (abs(now[2]) >= imax or abs(now[3]) >= imax) else 0.0
        a[X_U_R] = now[0]
        a[X_U_L] = now[1]
        for i in range(4):
            a[X_E_EL + i] = c[K_E + i]
    cur = (c[K_IR], c[K_IL])
    e = (c[K_E], c[K_E + 1], c[K_E + 2], c[K_E + 3])
    for m in range(n_pieces):
        h = L.pieces[j, m] if jittered else L.h
        if h > 0.0:
            d = L.D[i0 + m]
            a_r = c[K_DR] if m < switch else d_r
            a_l = c[K_DL] if m < switch else d_l
            s, cur, e = _motor_rk4(L, s, cur, e, a_r, a_l, (d[0], d[1], d[2]),
                                   (d[3], d[4], d[5]), (d[6], d[7], d[8]), h)  # fmt: skip
    c[K_IR], c[K_IL] = cur  # states when L > 0; unused (algebraic) when L = 0
    c[K_DR] = d_r
    c[K_DL] = d_l
    for i in range(4):
        c[K_E + i] = e[i]
    return s


@njit(cache=True)
def _run_compiled(L, C, carry, mem, states, ys, us, sigs):
    """The loop compiled, over the window of ``L``; returns (samples done, status code).

    ``carry`` and the controller memory ``mem`` are read at the start and hold the
    loop's state at the end, so the next window continues the run exactly. ``states[0]``
    is the state at the window's start, ``states[j + 1]`` after its sample ``j``.
    """
    c = carry
    s = (c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7])
    for i in range(8):
        states[0, i] = s[i]
    mem_next = np.empty(k.M_SIZE_TRACK)
    limit = L.torque_limit
    n_done = L.n_steps
    status = _CODE_COMPLETED
    for j in range(L.n_steps):
        y = ys[j]
        _sense(L, c, s, j, y)
        if L.first_step + j == 0:
            k.ctrl_reset(C, y, mem)
        ur, ul = k.ctrl_step(C, mem, y, mem_next, sigs[j], L.command[j, 0], L.command[j, 1])
        ur = min(max(ur, -limit), limit)
        ul = min(max(ul, -limit), limit)
        k.ctrl_applied(mem_next, ur, ul)
        mem[:] = mem_next
        us[j, 0] = ur
        us[j, 1] = ul
        s = _actuate(L, c, s, ur, ul, j)
        c[K_UR] = ur
        c[K_UL] = ul
        for i in range(8):
            states[j + 1, i] = s[i]
        if not _finite(s):
            n_done, status = j + 1, _CODE_DIVERGED
            break
        if abs(s[1]) > L.fall_angle:
            n_done, status = j + 1, _CODE_FELL
            break
    for i in range(8):
        c[K_S + i] = s[i]
    return n_done, status


# --------------------------------------------------------------------------------------
# Result


@dataclass(frozen=True, eq=False)
class SimulationResult:
    """Outcome of :func:`simulate`.

    ``time`` has one entry per recorded sample plus the final instant; ``state`` is the
    true 8-state at those instants (see :mod:`mwip.plant.model`); ``measurement``, ``torque``
    (applied, after the actuator limit) and ``signals`` have one row per controller
    sample, at ``time[:-1]``. A run that ended early (fall, divergence) is shorter.
    """

    time: np.ndarray
    state: np.ndarray
    measurement: np.ndarray
    torque: np.ndarray
    signals: dict[str, np.ndarray]
    status: str
    message: str
    scenario: Scenario
    controller: str
    aux: dict[str, np.ndarray] = field(default_factory=dict)

    units = {
        "psi": "rad", "theta": "rad", "alpha": "rad", "psi_dot": "rad/s",
        "theta_dot": "rad/s", "alpha_dot": "rad/s", "x": "m", "y": "m",
        "u_r": "N m", "u_l": "N m",
    }  # fmt: skip

    @property
    def fell(self) -> bool:
        return self.status == STATUS_FELL

    @property
    def success(self) -> bool:
        return self.status == STATUS_COMPLETED

    def __getattr__(self, name: str) -> np.ndarray:
        # State components by name: result.theta, result.x, ...
        if name in STATE_NAMES:
            return self.state[:, STATE_NAMES.index(name)]
        raise AttributeError(name)

    @property
    def at_limit(self) -> np.ndarray:
        """Per controller sample: whether a wheel's applied torque was at the plant's limit."""
        return np.any(np.abs(self.torque) >= self.scenario.torque_limit * AT_LIMIT, axis=1)

    @property
    def saturated(self) -> bool:
        """Whether the applied torque reached the plant's limit at any sample."""
        return bool(np.any(self.at_limit))

    @property
    def distance(self) -> float:
        """Straight-line distance of the axle midpoint from its start (m)."""
        d = self.state[-1, 6:8] - self.state[0, 6:8]
        return float(np.hypot(d[0], d[1]))

    @property
    def forward_speed(self) -> np.ndarray:
        """Forward speed of the axle midpoint over the ground (m/s), at ``time``."""
        sc = self.scenario
        return _forward_speeds(sc.params.to_array(), sc.slope, self.state)

    def to_dataframe(self):
        """The samples as a pandas DataFrame (needs pandas)."""
        try:
            import pandas as pd
        except ImportError as exc:  # pragma: no cover - depends on the environment
            raise ImportError("to_dataframe() needs pandas: pip install pandas") from exc
        return pd.DataFrame(self.columns())

    def column_units(self) -> dict[str, str]:
        """The unit of every column of :meth:`columns` ("" where none is known)."""
        y_units = ("rad", "rad/s", "rad/s", "rad", "rad/s")
        units = {"time": "s"}
        units.update({n: self.units[n] for n in STATE_NAMES})
        units.update({f"meas_{n}": u for n, u in zip(MEASUREMENT_NAMES, y_units, strict=True)})
        units.update(u_r="N m", u_l="N m")
        known = dict(zip(k.ALL_SIGNAL_NAMES, k.ALL_SIGNAL_UNITS, strict=True))
        units.update({n: known.get(n, "") for n in self.signals})
        return units

    def columns(self) -> dict[str, np.ndarray]:
        """Flat named columns, one row per controller sample (the final state dropped)."""
        n = self.torque.shape[0]
        cols: dict[str, np.ndarray] = {"time": self.time[:n]}
        for i, name in enumerate(STATE_NAMES):
            cols[name] = self.state[:n, i]
        for i, name in enumerate(MEASUREMENT_NAMES):
            cols[f"meas_{name}"] = self.measurement[:, i]
        cols["u_r"] = self.torque[:, 0]
        cols["u_l"] = self.torque[:, 1]
        for name, values in self.signals.items():
            cols[name] = values
        return cols


# --------------------------------------------------------------------------------------
# Entry point

#: Samples per window of the compiled loop: between windows the loop returns to Python,
#: so Ctrl-C stops a long run promptly, and the external-torque table and the noise are
#: built one window at a time, so their memory stays bounded however long the run.
WINDOW_STEPS = 20_000
#: Stage-time rows of the external-torque table per window, at most (bounds the memory
#: of very fine substeps).
_WINDOW_SUBSTEPS = 2_000_000
#: Bytes recorded per kept sample: state, measurement, torque and internal signals.
_BYTES_PER_SAMPLE = 8 * (8 + 5 + 2 + k.N_SIGNALS_ALL)


def _stage_times(scenario: Scenario, first: int = 0, count: int | None = None) -> np.ndarray:
    """Times at which the external torque is sampled: (right limit of) the start, middle
    and (left limit of) the end of every RK4 substep of samples ``first .. first+count-1``,
    shape (count * n_substeps, 3)."""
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


def _disturbance_table(scenario: Scenario, first: int = 0, count: int | None = None):
    times = _stage_times(scenario, first, count)
    values = _sample_disturbance(scenario.disturbance, times.ravel())
    return np.ascontiguousarray(values.reshape(times.shape[0], 9))


class _NoiseStream:
    """The scenario's sensor noise, drawn window by window from one seeded stream (the
    same numbers as drawing the whole run at once)."""

    def __init__(self, scenario: Scenario):
        sens = scenario.sensors
        self._rng = np.random.default_rng(scenario.seed)
        self._scale = np.array([sens.tilt_noise, sens.gyro_noise])

    def take(self, count: int) -> np.ndarray:
        return self._rng.standard_normal((count, 2)) * self._scale


class _IMUNoiseStream:
    """The IMU's standard normals (9 per sample), from a second generator spawned from
    the scenario's seed, so today's two noise columns stay exactly what they are."""

    def __init__(self, scenario: Scenario):
        self._on = scenario.imu is not None
        seq = np.random.SeedSequence(scenario.seed, spawn_key=(1,))
        self._rng = np.random.default_rng(seq)

    def take(self, count: int) -> np.ndarray:
        if not self._on:
            return np.zeros((0, 9))
        return self._rng.standard_normal((count, 9))


class _JitterStream:
    """The offsets e_k (s) of the sampling instants t_k = k Ts + e_k, window by window,
    from a third generator spawned from the scenario's seed (the sensor noise streams
    stay what they are); e_0 = 0. ``take(count)`` gives the window's count + 1 offsets,
    its samples' and the next sample's (where its last period ends)."""

    def __init__(self, scenario: Scenario):
        sens = scenario.sensors
        self._std = sens.sampling_jitter
        self._uniform = sens.jitter_distribution == "uniform"
        seq = np.random.SeedSequence(scenario.seed, spawn_key=(2,))
        self._rng = np.random.default_rng(seq)
        self._last = 0.0

    def take(self, count: int) -> np.ndarray:
        if self._std == 0.0:
            return np.zeros(0)
        if self._uniform:
            e = math.sqrt(3.0) * self._std * (2.0 * self._rng.random(count) - 1.0)
        else:
            bound = JITTER_CLIP * self._std
            e = np.clip(self._std * self._rng.standard_normal(count), -bound, bound)
        out = np.concatenate([[self._last], e])
        self._last = float(out[-1])
        return out


def _jitter_schedule(scenario: Scenario, first: int, offsets: np.ndarray):
    """The RK4 pieces of the jittered periods ``first .. first + count - 1`` (count =
    len(offsets) - 1): the fixed substep grid i h cut at t_k, at the switching instant
    t_k + delay and at t_k+1. Returns the piece lengths (count, M), the index of the
    first piece after the switch (count,) and the external torques at the pieces' stage
    times (count * M, 9).

    Grid points within 1e-9 h of an instant are dropped (no sliver steps); unused
    slots have length 0 and are skipped by the loop.
    """
    Ts, h = scenario.sampling_period, scenario.substep
    count = offsets.size - 1
    t = (first + np.arange(count + 1)) * Ts + offsets
    t0, t1 = t[:-1], t[1:]
    t_sw = t0 + scenario.actuation_delay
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
    values = _sample_disturbance(scenario.disturbance, times.ravel())
    D = np.ascontiguousarray(values.reshape(count * pieces.shape[1], 9))
    return pieces, switch, D


def _act_config(scenario: Scenario, motor_nominal: MotorParams | None) -> np.ndarray:
    act = np.zeros(A_SIZE)
    if scenario.motor is not None:
        act[A_MODE] = 1.0
        act[A_TRUE:A_NOM] = scenario.motor.to_array()
        act[A_NOM:A_SIZE] = (motor_nominal or scenario.motor).to_array()
    return act


def _sense_config(scenario: Scenario) -> np.ndarray:
    Z = np.zeros(Z_SIZE)
    if scenario.imu is None:
        return Z
    e = scenario.estimator
    imu = scenario.imu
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
                jitter: np.ndarray | None = None) -> LoopInputs:  # fmt: skip
    """The compiled loop's inputs for samples ``first .. first + count - 1`` (default:
    the whole run) of ``scenario``.

    ``noise`` (shape (count, 2)) is the window's sensor noise, ``imu_noise`` its IMU
    normals and ``jitter`` its count + 1 sampling-instant offsets (:class:`_JitterStream`);
    by default they are drawn from the scenario's seed, which is right for a whole run
    (``first = 0``).
    """
    count = scenario.n_steps - first if count is None else count
    if noise is None:
        if first != 0:
            raise ValueError("loop_inputs: pass the window's noise when first > 0")
        noise = _NoiseStream(scenario).take(count)
    if imu_noise is None:
        if first != 0 and scenario.imu is not None:
            raise ValueError("loop_inputs: pass the window's imu_noise when first > 0")
        imu_noise = _IMUNoiseStream(scenario).take(count)
    if jitter is None:
        if first != 0 and scenario.sensors.sampling_jitter > 0.0:
            raise ValueError("loop_inputs: pass the window's jitter when first > 0")
        jitter = _JitterStream(scenario).take(count)
    if jitter.size:
        pieces, switch, D = _jitter_schedule(scenario, first, jitter)
    else:
        pieces, switch = np.zeros((0, 0)), np.zeros(0, dtype=np.int64)
        D = _disturbance_table(scenario, first, count)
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
        command=_command_table(scenario, first, count, jitter),
        act=_act_config(scenario, motor_nominal),
        sense=_sense_config(scenario),
        imu=scenario.imu.to_array() if scenario.imu is not None else np.zeros(len(IMU_LAYOUT)),
        imu_noise=np.ascontiguousarray(imu_noise, dtype=np.float64),
        aux=np.full((int(count) if recorded else 0, X_SIZE), np.nan),
        jitter=np.ascontiguousarray(jitter, dtype=np.float64),
        pieces=pieces,
        switch=switch,
    )


def _command_table(scenario: Scenario, first: int, count: int, jitter=()) -> np.ndarray:
    """The command at the sampling instants of samples ``first .. first+count-1``
    (zeros without a command), shape (count, 2); ``jitter``: their offsets (s), if any."""
    if scenario.command is None or count == 0:
        return np.zeros((count, 2))
    t = (first + np.arange(count)) * scenario.sampling_period
    if len(jitter):
        t = t + jitter[:count]
    return np.ascontiguousarray(scenario.command.sample(t))


def _windows(scenario: Scenario, motor_nominal: MotorParams | None = None):
    """Yield the loop inputs of consecutive windows covering the whole run."""
    per_window = max(1, min(WINDOW_STEPS, _WINDOW_SUBSTEPS // scenario.n_substeps))
    stream = _NoiseStream(scenario)
    imu_stream = _IMUNoiseStream(scenario)
    jitter_stream = _JitterStream(scenario)
    first = 0
    while first < scenario.n_steps:
        count = min(per_window, scenario.n_steps - first)
        yield loop_inputs(
            scenario, first, count, noise=stream.take(count), imu_noise=imu_stream.take(count),
            motor_nominal=motor_nominal, jitter=jitter_stream.take(count),
        )  # fmt: skip
        first += count


def memory_estimate(scenario: Scenario, record_every: int = 1) -> int:
    """Bytes a run of ``scenario`` needs: what it records (every ``record_every``-th
    sample and the last) plus one window of the loop."""
    return _kept_samples(scenario, record_every) * _BYTES_PER_SAMPLE + _window_bytes(scenario)


def _kept_samples(scenario: Scenario, record_every: int) -> int:
    return scenario.n_steps // record_every + 2


def _window_bytes(scenario: Scenario) -> int:
    window = min(WINDOW_STEPS, scenario.n_steps)
    table = min(window * scenario.n_substeps, _WINDOW_SUBSTEPS)
    return window * (_BYTES_PER_SAMPLE + 16) + table * (9 + 3) * 8


def memory_limit() -> int:
    """The most a single run may allocate: ``MWIP_MAX_MEMORY`` bytes if set, else half
    of this machine's physical memory."""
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


def _check_memory(scenario: Scenario, record_every: int) -> None:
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


def _message(status: int, n_done: int, scenario: Scenario, state: np.ndarray) -> str:
    t = n_done * scenario.sampling_period
    if status == _CODE_FELL:
        return (
            f"the robot fell: |theta| = {math.degrees(abs(state[1])):.1f} deg passed the fall "
            f"angle {math.degrees(scenario.fall_angle):.1f} deg at t = {t:.3f} s"
        )
    if status == _CODE_DIVERGED:
        return (
            f"the state became non-finite at t = {t:.3f} s: the run diverged; check the "
            "controller gains and torque limit, or reduce the substep"
        )
    if math.isclose(t, scenario.duration, rel_tol=1e-9, abs_tol=0.0):
        return f"completed {t:g} s"
    return (
        f"completed {t:g} s, {n_done} sampling periods of {scenario.sampling_period:g} s: "
        f"the requested duration {scenario.duration:g} s is not a whole number of periods"
    )


#: Engines other than mwip's own model that :func:`simulate` runs the loop on, by the
#: name of its ``plant`` argument: each takes ``(controller, scenario, **changes)`` and
#: returns a :class:`SimulationResult`. An engine registers itself from above the loop
#: (:func:`register_plant`), so the loop imports none of them.
PLANTS: dict[str, Callable[..., SimulationResult]] = {}


def register_plant(name: str, run: Callable[..., SimulationResult]) -> None:
    """Make ``simulate(..., plant=name)`` run the loop on ``run``'s engine."""
    if name == "mwip":
        raise ValueError("plant 'mwip' is the built-in model and cannot be replaced")
    PLANTS[name] = run


def simulate(
    controller,
    scenario: Scenario | None = None,
    /,
    *,
    record_every: int = 1,
    plant: str = "mwip",
    **changes,
) -> SimulationResult:
    """Run ``controller`` in closed loop on ``scenario``.

    Parameters
    ----------
    controller
        A built-in controller from :mod:`mwip.control`, or any object with
        ``reset(y0)`` and ``step(memory, y)`` (see :mod:`mwip.control.base`).
    scenario : Scenario, optional
        The plant, sensors and protocol; defaults to ``Scenario()`` (the reference robot).
    record_every : int
        Keep every k-th sample in the result (and the last one), for long soak runs whose
        full record would not fit in memory. The run itself is the same.
    plant : str
        ``"mwip"`` (the model (1)-(4), compiled) or another engine registered in
        :data:`PLANTS` (:func:`register_plant`): ``"mujoco"`` is the robot in MuJoCo
        (:func:`mwip.mujoco.plant.simulate_mujoco`; needs ``mwip[mujoco]``; keeps every
        sample).
    **changes
        Fields of :class:`Scenario` to override, e.g. ``duration=3.0``.

    Returns
    -------
    SimulationResult
        A robot that falls is a result (``status == "fell"``), not an exception.

    Raises
    ------
    ResourceError
        When the record would not fit in memory (:func:`memory_limit`); the message says
        which ``record_every`` would.
    """
    if plant != "mwip":
        if plant not in PLANTS:
            known = ", ".join(repr(p) for p in ("mwip", *PLANTS))
            raise ValueError(f"plant = {plant!r}: choose one of {known}")
        if record_every != 1:
            raise ValueError("record_every applies to plant='mwip' only")
        return PLANTS[plant](controller, scenario, **changes)
    scenario = scenario or Scenario()
    if changes:
        scenario = scenario.replace(**changes)
    record_every = whole_number("simulate", "record_every", record_every, minimum=1)
    ts = getattr(controller, "sampling_period", None)
    if ts is not None and not math.isclose(ts, scenario.sampling_period, rel_tol=1e-9):
        raise ParameterError(
            f"controller {getattr(controller, 'name', controller)!r} was built for a sampling "
            f"period of {ts!r} s but the scenario samples every {scenario.sampling_period!r} s; "
            "build the controller with sampling_period equal to the scenario's"
        )
    _check_memory(scenario, record_every)
    controller, motor_nominal = _unwrap_drive(controller, scenario)
    compiled = isinstance(controller, CompiledController)
    if compiled:
        signal_names = controller.signal_names
        run_window = _compiled_runner(controller)
    elif _is_numba(controller):
        signal_names, run_window = (), _numba_runner(controller)
    else:
        signal_names, run_window = _python_runner(controller)
    record = _Record(record_every)
    carry = np.empty(K_SIZE)
    status = _CODE_COMPLETED
    n_done = 0
    aux_parts = []
    for index, L in enumerate(_windows(scenario, motor_nominal)):
        if index == 0:
            _loop_start(L, carry)
        states = np.full((L.n_steps + 1, 8), np.nan)
        ys = np.full((L.n_steps, 5), np.nan)
        us = np.full((L.n_steps, 2), np.nan)
        sigs = np.full((L.n_steps, k.N_SIGNALS_ALL), np.nan)
        done, status = run_window(L, carry, states, ys, us, sigs)
        record.add(L.first_step, done, states, ys, us, sigs, L.jitter)
        if L.aux.shape[0]:
            j = np.arange(done)
            aux_parts.append(L.aux[j[(L.first_step + j) % record_every == 0]])
        n_done = L.first_step + done
        if status != _CODE_COMPLETED:
            break
    name = getattr(controller, "name", type(controller).__name__)
    kept, state, ys, us, sigs = record.arrays()
    time = kept * scenario.sampling_period
    if record.offsets:  # sampling jitter: the instants the samples were taken at
        time = time + np.concatenate(record.offsets + [record.final_offset])
    if compiled:
        signals = {n: sigs[:, k.ALL_SIGNAL_NAMES.index(n)].copy() for n in signal_names}
    else:
        steps = kept[:-1]
        signals = {n: np.asarray(v)[steps] for n, v in run_window.collected.items()}
    return SimulationResult(
        time=time,
        state=state,
        measurement=ys,
        torque=us,
        signals=signals,
        status=STATUS_NAMES[status],
        message=_message(status, n_done, scenario, carry[K_S : K_S + 8]),
        scenario=scenario,
        controller=str(name),
        aux=_aux_columns(aux_parts, scenario, carry),
    )


def require_exact_grid(scenario: Scenario, where: str) -> None:
    """Refuse sampling jitter in a loop that samples on the exact grid only."""
    if scenario.sensors.sampling_jitter > 0.0:
        raise ParameterError(
            f"{where} samples on the exact grid: Scenario.sensors.sampling_jitter = "
            f"{scenario.sensors.sampling_jitter!r} s must be 0 here (mwip.simulate runs it)"
        )


def _unwrap_drive(controller, scenario: Scenario):
    """The torque controller and the nominal motor of a :class:`VoltageDrive`."""
    if getattr(controller, "raw_io", False):
        if scenario.motor is None or scenario.imu is None or scenario.sensors.encoder_cpr == 0:
            raise ParameterError(
                f"controller {getattr(controller, 'name', controller)!r} reads the raw IMU and "
                "encoder counts and returns PWM duties: the scenario needs motors "
                "(Scenario.motor), an IMU (Scenario.imu) and encoders (encoder_cpr > 0)"
            )
        return controller, None
    if isinstance(controller, VoltageDrive):
        if scenario.motor is None:
            raise ParameterError(
                f"controller {controller.name!r} drives voltage (VoltageDrive) but the "
                "scenario has no motor (Scenario.motor / [motor] table)"
            )
        return controller.controller, controller.motor_nominal
    if scenario.motor is not None:
        raise ParameterError(
            f"the scenario has DC motors (Scenario.motor) but controller "
            f"{getattr(controller, 'name', controller)!r} outputs torque; wrap it: "
            "VoltageDrive(controller, motor_nominal)"
        )
    return controller, None


#: The raw readings handed to a ``raw_io`` controller each sample: pitch gyro (rad/s),
#: accelerometer forward and axial (m/s^2), encoder counts right and left (whole numbers;
#: the wheel angle relative to the body over ``SensorModel.resolution``).
RAW_NAMES = ("gyro", "accel_x", "accel_z", "count_r", "count_l")

#: Names of the per-sample actuator/estimator record (SimulationResult.aux), X_* order.
AUX_NAMES = (
    "duty_r", "duty_l", "current_r", "current_l", "bus_voltage", "at_voltage_limit",
    "at_current_limit", "wheel_torque_r", "wheel_torque_l", "tilt_estimate",
    "gyro_bias_estimate", "energy_electrical", "energy_copper", "energy_friction",
    "energy_mechanical", "accel_x", "accel_y", "accel_z", "gyro_pitch",
)  # fmt: skip


def _aux_columns(parts, scenario: Scenario, carry) -> dict[str, np.ndarray]:
    if not parts:
        return {}
    a = np.concatenate(parts)
    out = {n: a[:, i].copy() for i, n in enumerate(AUX_NAMES)}
    if scenario.motor is not None:
        out["final_energies"] = carry[K_E : K_E + 4].copy()
        out["final_currents"] = carry[K_IR : K_IL + 1].copy()  # states when L > 0
    return out


class _Record:
    """Collects the kept samples of consecutive windows."""

    def __init__(self, every: int):
        self.every = every
        self.index: list[np.ndarray] = []
        self.parts: list[tuple[np.ndarray, ...]] = []
        self.final: tuple | None = None
        self.offsets: list[np.ndarray] = []  # jitter of the kept instants
        self.final_offset = np.zeros(0)

    def add(self, first, done, states, ys, us, sigs, jitter):
        j = np.arange(done)
        keep = j[(first + j) % self.every == 0]
        self.index.append(first + keep)
        self.parts.append((states[keep], ys[keep], us[keep], sigs[keep]))
        self.final = (first + done, states[done])
        if jitter.shape[0]:
            self.offsets.append(jitter[keep])
            self.final_offset = jitter[done : done + 1]

    def arrays(self):
        n_final, s_final = self.final
        kept = np.concatenate(self.index)
        state = np.concatenate([p[0] for p in self.parts] + [s_final[None, :]])
        return (
            np.concatenate([kept, [n_final]]),
            state,
            np.concatenate([p[1] for p in self.parts]),
            np.concatenate([p[2] for p in self.parts]),
            np.concatenate([p[3] for p in self.parts]),
        )


def _compiled_runner(controller):
    C = controller.config
    mem = np.zeros(k.M_SIZE_TRACK)

    def run_window(L, carry, states, ys, us, sigs):
        return _run_compiled(L, C, carry, mem, states, ys, us, sigs)

    return run_window


def _is_numba(controller) -> bool:
    from mwip.control.numba_controller import NumbaController

    return isinstance(controller, NumbaController)


def _numba_runner(controller):
    """The compiled loop with a user's numba step (:mod:`mwip.sim.numba_loop`)."""
    from mwip.sim.numba_loop import run_numba

    mem = np.zeros(controller.memory_size)
    c = controller

    def run_window(L, carry, states, ys, us, sigs):
        return run_numba(L, c.step_fn, c.reset_fn, c.params, carry, mem, states, ys, us)

    run_window.collected = {}
    return run_window


def _python_runner(controller):
    """The loop for controllers written in Python (same plant and sensor code).

    A controller with ``raw_io = True`` is firmware with its own sensing and actuation
    (:mod:`mwip.firmware`, :mod:`mwip.codegen.io`): it is reset with the encoder counts
    one period before t = 0 and stepped with the raw readings (:data:`RAW_NAMES`) in
    place of y; after each step its ``duty(memory)`` gives the PWM duties that drive the
    motors (the loop's own torque-to-duty conversion is not used). The measurement the
    run records is the loop's own estimate from the same readings.
    """
    for attr in ("reset", "step"):
        if not callable(getattr(controller, attr, None)):
            raise ParameterError(
                f"controller {controller!r} has no {attr}() method; a controller needs "
                "reset(y0) -> memory and step(memory, y) -> (torque, memory)"
            )
    applied = getattr(controller, "applied", None)
    takes_command = bool(getattr(controller, "accepts_command", False))
    raw_io = bool(getattr(controller, "raw_io", False))
    names = tuple(getattr(controller, "signal_names", ()))
    box: dict[str, Any] = {"memory": None}
    collected: dict[str, list] = {n: [] for n in names}

    def run_window(L, carry, states, ys, us, sigs):
        c = carry
        s = tuple(c[K_S : K_S + 8])
        states[0] = s
        limit = L.torque_limit
        memory = box["memory"]
        n_done, status = L.n_steps, _CODE_COMPLETED
        for j in range(L.n_steps):
            step = L.first_step + j
            y = ys[j]
            if raw_io and step == 0:
                memory = controller.reset(_counts(L, c))  # the counts one period before t = 0
            _sense(L, c, s, j, y)
            y_view = y.copy()
            if raw_io:
                y_view = np.concatenate(([L.aux[j, X_GYRO], L.aux[j, X_ACC_X],
                                          L.aux[j, X_ACC_Z]], _counts(L, c)))  # fmt: skip
            elif step == 0:
                memory = controller.reset(y_view)
            if names:
                for n, v in controller.signals(memory, y_view).items():
                    collected[n].append(v)
            command = L.command[j].copy() if takes_command else None
            torque, memory = _step_output(controller, memory, y_view, step, command)
            u = np.clip(torque, -limit, limit)
            if applied is not None:
                memory = applied(memory, u)
            us[j] = u
            if raw_io:
                duty = _duty_output(controller, memory, step)
                s = _drive_period(L, c, s, duty[0], duty[1], j)
            else:
                s = _actuate(L, c, s, u[0], u[1], j)
            c[K_UR], c[K_UL] = u[0], u[1]
            states[j + 1] = s
            if not _finite(s):
                n_done, status = j + 1, _CODE_DIVERGED
                break
            if abs(s[1]) > L.fall_angle:
                n_done, status = j + 1, _CODE_FELL
                break
        box["memory"] = memory
        c[K_S : K_S + 8] = s
        return n_done, status

    run_window.collected = collected
    return names, run_window


def _counts(L, c) -> np.ndarray:
    """The encoder readings of the carried state as whole counts (exact: a reading is
    ``floor(phi / res) res``, and |count| < 2^51)."""
    return np.array([round(c[K_PREV_R] / L.enc_res), round(c[K_PREV_L] / L.enc_res)], dtype=float)


def _duty_output(controller, memory, step: int) -> np.ndarray:
    """A raw-io controller's PWM duties of this step, 2 finite floats, or a ControllerError."""
    try:
        d = np.asarray(controller.duty(memory), dtype=np.float64)
        ok = d.shape == (2,) and bool(np.all(np.isfinite(d)))
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise ControllerError(
            f"controller duty() must return 2 finite PWM duties [d_r, d_l] at step {step}"
        )
    return d


def _step_output(controller, memory, y, step: int, command=None):
    """``controller.step``'s torque as 2 finite floats, or a ControllerError saying why.

    ``command`` ([v_d, omega_d]) is passed only to controllers that declare
    ``accepts_command = True``; the others are called ``step(memory, y)`` as always.
    """
    out = controller.step(memory, y) if command is None else controller.step(memory, y, command)
    if not isinstance(out, tuple) or len(out) != 2:
        got = f"{len(out)} values" if isinstance(out, tuple) else type(out).__name__
        raise ControllerError(
            f"controller step() must return (torque, memory); got {got} at step {step}"
        )
    torque, memory = out
    try:
        u = np.asarray(torque)
        ok = u.shape == (2,) and u.dtype.kind in "iuf"
    except Exception:  # noqa: BLE001 - anything numpy cannot read is reported below
        ok = False
    if not ok:
        raise ControllerError(
            f"controller step() returned torque {torque!r} at step {step}: must be 2 real "
            "numbers [u_r, u_l] (N m)"
        )
    u = u.astype(np.float64)
    if not np.all(np.isfinite(u)):
        raise ControllerError(
            f"controller step() returned a non-finite torque {torque!r} at step {step}"
        )
    return u, memory
