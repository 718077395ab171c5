"""What a run is, apart from the controller: the robot, its sensors, the protocol.

:class:`Scenario` holds everything :func:`mwip.simulate` needs besides the controller:
the true plant, the slope and the initial state, the sampling period and the RK4
substep, the sensors (:class:`SensorModel`), the actuator limit and the fall angle,
external pushes (:class:`Pulse`), the seed of every noise stream, the actuation delay,
the command, and optionally the DC motors, the IMU and the firmware's estimators
(:class:`EstimatorModel`). Every field is validated on construction.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np

from mwip._validate import is_real, real_number, whole_number
from mwip.errors import ParameterError
from mwip.plant.motor import MotorParams
from mwip.plant.params import RobotParams
from mwip.plant.sensors import IMUParams, encoder_resolution
from mwip.sim.profiles import CommandProfile, command_bounds
from mwip.sim.slots import MAX_DELAY_PERIODS

__all__ = [
    "SensorModel",
    "EstimatorModel",
    "Pulse",
    "Scenario",
    "sample_disturbance",
    "require_exact_grid",
    "MAX_STEPS",
    "MAX_SUBSTEPS",
    "AT_LIMIT",
    "JITTER_DISTRIBUTIONS",
    "JITTER_CLIP",
    "TILT_ESTIMATORS",
    "SPEED_ESTIMATORS",
    "MAX_DELAY_PERIODS",
    "delay_split",
]


def delay_split(n_delay: int, n_sub: int) -> tuple[int, int]:
    """Split an actuation delay of ``n_delay`` substeps into ``(periods, rest)``.

    The one rule of the delayed zero-order hold: the torque commanded at sample k acts
    from t_k + delay until the next one takes effect at t_k+1 + delay. Over the period
    t_k .. t_k+1 (``n_sub`` substeps) the command of sample ``k - periods - 1`` acts for
    the first ``rest`` substeps and that of sample ``k - periods`` after the switch
    (commands before the run's first are zero). ``rest`` is in [1, n_sub] for a delay
    > 0, so a delay of at most one period has ``periods = 0`` and ``rest = n_delay``,
    and a whole number of periods ends its period with the later command.

    Parameters
    ----------
    n_delay : int
        The delay in RK4 substeps (>= 0).
    n_sub : int
        RK4 substeps per sampling period (>= 1).

    Returns
    -------
    tuple of int
        ``(periods, rest)``, with ``n_delay = periods * n_sub + rest``.
    """
    if n_delay <= n_sub:
        return 0, n_delay
    periods = (n_delay - 1) // n_sub
    return periods, n_delay - periods * n_sub


#: Most sampling periods one run may cover (about 580 days at Ts = 5 ms).
MAX_STEPS = 10**10
#: Most RK4 substeps one run may take (about ten minutes of computing on one core).
MAX_SUBSTEPS = 2 * 10**9
#: A wheel counts as at the torque limit from this fraction of the limit on (round-off).
AT_LIMIT = 1.0 - 1e-9

#: How the sampling instants may be jittered (SensorModel.jitter_distribution).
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
        """Largest ``|e_k|`` (s): sqrt(3) std (uniform) or 3 std (gaussian, clipped)."""
        scale = math.sqrt(3.0) if self.jitter_distribution == "uniform" else JITTER_CLIP
        return scale * self.sampling_jitter

    @classmethod
    def ideal(cls) -> SensorModel:
        """Noise-free sensors and exact encoders."""
        return cls(tilt_noise=0.0, gyro_noise=0.0, encoder_cpr=0)

    @property
    def is_ideal(self) -> bool:
        """Whether the sensors are ideal: no noise, exact encoders."""
        return self.tilt_noise == 0 and self.gyro_noise == 0 and self.encoder_cpr == 0

    def resolution(self, gear_ratio: float) -> float:
        """Wheel angle relative to the body per count (rad); 0 for ideal encoders."""
        if self.encoder_cpr == 0:
            return 0.0
        if not self.encoder_on_motor_shaft:
            return 2.0 * math.pi / self.encoder_cpr  # today's expression, bit for bit
        return encoder_resolution(self.encoder_cpr, gear_ratio=gear_ratio, on_motor_shaft=True)


#: The tilt and wheel-speed estimators of EstimatorModel (their index is the loop's code).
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
        rules: dict[str, dict[str, Any]] = {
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
    """A constant external torque on the rows of (1).

    The torque is ``torque = [tau_psi, tau_theta, tau_alpha]`` (N m), active for
    ``start <= t < stop`` (s).
    """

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
        """Return the torque (N m) at times ``t`` (s), shape (len(t), 3)."""
        on = (t >= self.start) & (t < self.stop)
        return on[:, None] * np.asarray(self.torque)[None, :]


def sample_disturbance(disturbance, t: np.ndarray) -> np.ndarray:
    """Return the external torques (N m) of a :attr:`Scenario.disturbance` at times ``t``.

    ``t`` (s) is increasing; the result has shape (len(t), 3). The disturbance is pulses,
    a callable or None.
    """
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
            raise ParameterError(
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
        ``|theta|`` beyond this ends the run as a fall (rad).
    disturbance : sequence of Pulse, or callable t -> (3,), or None
        External torques on the rows of (1), N m.
    seed : int
        Seed of the sensor noise.
    name : str
    actuation_delay : float
        Time (s) from sampling to the new torque taking effect (computation, bus, PWM
        update, bus, filters); the torques commanded before it act until then, and before
        the first command takes effect the wheels get none. A multiple of ``substep``
        in [0, MAX_DELAY_PERIODS x sampling_period] (:data:`MAX_DELAY_PERIODS` = 20:
        100 ms at Ts = 5 ms); 0 is the ideal zero-order hold. With sampling jitter the
        delay past its whole periods must keep each switch inside one jittered period.
    command : CommandProfile or None
        Forward-speed and yaw-rate command handed to the controller at every sample
        (:mod:`mwip.sim.profiles`); None (default): no command, the loop hands zeros, and
        controllers that do not track commands never see it. Its speeds and yaw rates
        must be within the robot's reach (:func:`mwip.sim.profiles.command_bounds`).
    motor : MotorParams or None
        The true DC gearmotor of each wheel (docs/motor.md); None (default) is today's
        ideal torque source. With a motor the controller must drive voltage
        (:class:`mwip.control.motor_drive.VoltageDrive`); the actuation delay then
        applies to the duty.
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
            raise ParameterError(
                f"Scenario.params must be a RobotParams, got {type(self.params).__name__}"
            )
        if not isinstance(self.sensors, SensorModel):
            raise ParameterError(
                f"Scenario.sensors must be a SensorModel, got {type(self.sensors).__name__}"
            )
        rules: dict[str, dict[str, Any]] = {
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
        self._check_delay()
        ratio = self.sampling_period / self.substep
        if ratio < 1.0 - 1e-9 or abs(ratio - round(ratio)) > 1e-6:
            raise ParameterError(
                f"Scenario.substep = {self.substep!r}: must divide sampling_period = "
                f"{self.sampling_period!r} a whole number of times"
            )
        periods = self.duration / self.sampling_period
        if periods < 1.0 and round(periods) < 1:
            raise ParameterError(
                f"Scenario.duration = {self.duration!r} s: a run needs at least one sampling "
                f"period; use a duration >= sampling_period = {self.sampling_period!r} s"
            )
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
            raise ParameterError(
                f"Scenario.initial_state = {self.initial_state!r}: must be 6 finite values "
                "[psi, theta, alpha, psi_dot, theta_dot, alpha_dot], optionally + [x, y]"
            )
        object.__setattr__(self, "initial_state", tuple(float(v) for v in state))
        if self.disturbance is not None and not callable(self.disturbance):
            pulses = tuple(self.disturbance)
            for p in pulses:
                if not isinstance(p, Pulse):
                    raise ParameterError(
                        "Scenario.disturbance must be Pulse objects, a callable t -> 3 torques, "
                        f"or None; got an item of type {type(p).__name__}"
                    )
            object.__setattr__(self, "disturbance", pulses)
        seed = whole_number("Scenario", "seed", self.seed, minimum=0)
        object.__setattr__(self, "seed", seed)
        if self.command is not None:
            bounds = command_bounds(self.params, self.torque_limit, slope=self.slope,
                                    motor=self.motor)  # fmt: skip
            self.command.check_within(bounds, "Scenario.command")

    @property
    def n_steps(self) -> int:
        """The number of sampling periods in the duration."""
        return int(round(self.duration / self.sampling_period))

    def _check_delay(self) -> None:
        """Check the actuation delay: substeps, at most MAX_DELAY_PERIODS periods, jitter."""
        delay, Ts, h = self.actuation_delay, self.sampling_period, self.substep
        most = MAX_DELAY_PERIODS * Ts
        ok = is_real(delay) and math.isfinite(delay)
        ok = ok and 0.0 <= delay <= most * (1 + 1e-9)
        if not ok or abs(delay / h - round(delay / h)) > 1e-6:
            raise ParameterError(
                f"Scenario.actuation_delay = {delay!r}: must be a multiple of substep = "
                f"{h!r} s in [0, {MAX_DELAY_PERIODS} x sampling_period = {most:g} s]"
            )
        object.__setattr__(self, "actuation_delay", float(delay))
        bound = self.sensors.jitter_bound
        if bound == 0.0:
            return
        periods, rest = delay_split(self.n_delay_substeps, self.n_substeps)
        rest_s = rest * h
        if periods == 0 and 2.0 * bound + delay > Ts * (1 + 1e-9):
            raise ParameterError(
                f"Scenario.sensors.sampling_jitter = {self.sensors.sampling_jitter!r} s "
                f"({self.sensors.jitter_distribution}): the instants move by up to "
                f"{bound:.3g} s; 2 x {bound:.3g} s + actuation_delay {delay:g} s "
                f"must be <= sampling_period = {Ts!r} s, so that every "
                "torque takes effect before the next sample"
            )
        if periods > 0 and not 2.0 * bound <= rest_s * (1 + 1e-9) <= (Ts - 2.0 * bound) * (
            1 + 2e-9
        ):
            raise ParameterError(
                f"Scenario.actuation_delay = {delay!r}: with sampling jitter (instants move "
                f"by up to {bound:.3g} s) the delay past {periods} x sampling_period, "
                f"{rest_s:.6g} s, must be in [2 x {bound:.3g} s, sampling_period - 2 x "
                f"{bound:.3g} s], so that one torque takes effect in each jittered period"
            )

    @property
    def n_substeps(self) -> int:
        """The number of RK4 substeps per sampling period."""
        return int(round(self.sampling_period / self.substep))

    @property
    def n_delay_substeps(self) -> int:
        """The number of substeps of the actuation delay."""
        return int(round(self.actuation_delay / self.substep))

    def replace(self, **changes) -> Scenario:
        """Return a copy with some fields changed (unknown field names are refused)."""
        allowed = {f.name for f in fields(self)}
        unknown = set(changes) - allowed
        if unknown:
            raise ParameterError(
                f"Scenario has no field(s) {sorted(unknown)}; allowed: {', '.join(sorted(allowed))}"
            )
        return replace(self, **changes)


def require_exact_grid(scenario: Scenario, where: str) -> None:
    """Refuse sampling jitter in a loop that samples on the exact grid only."""
    if scenario.sensors.sampling_jitter > 0.0:
        raise ParameterError(
            f"{where} samples on the exact grid: Scenario.sensors.sampling_jitter = "
            f"{scenario.sensors.sampling_jitter!r} s must be 0 here (mwip.simulate runs it)"
        )
