"""The experiment protocol and its TOML scenario files.

One protocol is applied to every case and controller of a study. It lives in a TOML file
(``mwip/data/paper_protocol.toml`` is the reproduction study's), read with ``tomllib``;
every key is validated and unknown keys are errors. :data:`SCENARIO_KEYS` is the table of
every key (its unit, range and meaning) that the reader validates with and the manual's
schema page prints. Angles in the file are in degrees where the key says ``_deg`` (for
people), converted to radians on reading.

File layout (all tables and keys optional; defaults are the reproduction protocol)::

    [protocol]
    duration = 10.0          # s
    sampling_period = 0.005  # s
    substep = 0.001          # s, RK4 step, divides sampling_period
    initial_tilt_rad = 0.05  # rad
    torque_limit = 1.5       # N m per wheel
    fall_angle_deg = 60.0
    seed = 1
    actuation_delay = 0.0    # s from sampling to the new torque (multiple of substep)

    [sensors]
    tilt_noise = 0.002       # rad (standard deviation)
    gyro_noise = 0.01        # rad/s
    encoder_cpr = 1024       # counts per revolution, 0 = ideal
    sampling_jitter_s = 0.0  # optional: std of the sampling instants about k Ts
    jitter_distribution = "uniform"   # or "gaussian" (clipped at 3 std)

    [[push]]                 # external torque pulses, N m on the rows of (1)
    start = 3.0
    stop = 3.2
    torque = [0.0, 0.3, 0.0]

    [command]                # optional: drive command (mwip.sim.profiles), piecewise linear
    time_s = [0.0, 2.0, 6.0, 8.0]          # knots; a repeated time is a step
    speed_m_per_s = [0.0, 0.5, 0.5, 0.0]   # forward speed v_d at the knots
    yaw_rate_rad_per_s = [0.0, 0.0, 1.0, 0.0]

    [robot]                  # optional: your own robot (RobotParams fields, SI)
    mb = 1.5
    ...
    [nominal]                # optional: the controllers' model (default: [robot])
    slope_deg = 0.0          # optional, in [robot]'s file: see below

The robot as built (all optional; without them the plant is an ideal torque source and
the controller reads today's tilt sensor)::

    [protocol]
    robot = "reference-gearmotor"   # a preset (mwip.plant.robots): its rotor inertia and gear
                                    # ratio on every case, its motor, IMU and encoder
    [sensors]
    encoder_on_motor_shaft = true   # encoder_cpr counts per MOTOR revolution (x N)
    [motor]                         # DC gearmotor per wheel (MotorParams), voltage drive
    supply_voltage_V = 12.0
    resistance_ohm = 2.18
    torque_constant_Nm_per_A = 0.0112
    back_emf_constant_Vs_per_rad = 0.0112
    inductance_H = 0.0              # also: gear_efficiency, coulomb_friction_Nm,
                                    # coulomb_speed_rad_per_s, deadband_voltage_V,
                                    # current_limit_A, supply_resistance_ohm
    [imu]                           # accelerometer + gyro (IMUParams)
    position_m = [0.0, 0.0, 0.1]    # also: accel_noise_m_per_s2, accel_bias_m_per_s2,
    gyro_noise_rad_per_s = 8.7e-4   # gyro_bias_rad_per_s, gyro_bias_walk_rad_per_s_sqrt_s
    [estimator]                     # EstimatorModel (needs an IMU)
    tilt = "kalman"                 # "noise", "complementary", "kalman"
    speed = "difference"            # "difference", "lowpass", "observer"
    time_constant_s = 0.5           # also: kalman_tilt_noise_rad,
                                    # kalman_initial_bias_std_rad_per_s,
                                    # speed_time_constant_s, observer_jerk_density_rad2_per_s5,
                                    # observer_initial_rate_std_rad_per_s

A preset's values are the starting point; ``[motor]``/``[imu]``/``[estimator]`` keys
change them. The firmware's nominal motor (torque-to-duty) is the ``[motor]`` motor.

    [controller.dscndo]      # optional: gains, see mwip.control.gains
    k11_per_s = 35.0
    ...

A Monte Carlo study's draw (read by ``mwip montecarlo``, :mod:`mwip.studies.montecarlo`;
not part of the protocol, which every other command runs without it)::

    [montecarlo]
    perturb = 0.2                    # parameter factors in [1 - p, 1 + p)
    slope_range_deg = 0.0            # slopes uniform in [-x, x]
    payload_mass_kg = [0.0, 0.8]     # payload mass uniform in [lo, hi]
    payload_height_m = [0.1, 0.2]    # its height above the axle, uniform in [lo, hi]

``[robot]`` takes any subset of :class:`~mwip.RobotParams` fields (the rest come from the
reference robot) plus ``slope_deg``. ``[controller.dsc]``, ``[controller.dscndo]`` and
``[controller.lqr]`` set the built-in controllers' gains (:mod:`mwip.control.gains`).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, fields, replace
from importlib import resources
from pathlib import Path
from typing import Any

from mwip._validate import real_number
from mwip.control.catalog import design_controller
from mwip.control.gains import ControllerGains, gains_from_dict
from mwip.control.motor_drive import VoltageDrive
from mwip.errors import ParameterError, ScenarioFileError
from mwip.plant.cases import Case, custom_case
from mwip.plant.motor import MotorParams
from mwip.plant.params import RobotParams
from mwip.plant.sensors import IMUParams
from mwip.sim.profiles import CommandProfile
from mwip.sim.scenario import (
    JITTER_DISTRIBUTIONS,
    SPEED_ESTIMATORS,
    TILT_ESTIMATORS,
    EstimatorModel,
    Pulse,
    Scenario,
    SensorModel,
)

__all__ = ["Protocol", "asbuilt_protocol", "load_protocol", "paper_protocol",
           "protocol_from_dict", "read_scenario", "STUDY_TABLES", "ScenarioKey",
           "SCENARIO_KEYS", "SCENARIO_TABLES", "key_default", "make_controller"]  # fmt: skip


@dataclass(frozen=True)
class Protocol:
    """How every run of a study is done (SI units, radians)."""

    duration: float = 10.0
    sampling_period: float = 0.005
    substep: float = 0.001
    initial_tilt: float = 0.05
    torque_limit: float = 1.5
    fall_angle: float = math.radians(60.0)
    seed: int = 1
    actuation_delay: float = 0.0
    sensors: SensorModel = field(default_factory=SensorModel)
    pushes: tuple[Pulse, ...] = (
        Pulse(3.0, 3.2, (0.0, 0.3, 0.0)),
        Pulse(6.0, 6.2, (0.0, 0.0, 0.05)),
    )
    robot: Case | None = None  # a user robot from the file's [robot] table
    motor: MotorParams | None = None  # DC motors (voltage drive); None: torque source
    imu: IMUParams | None = None  # IMU + estimators; None: today's tilt sensor
    estimator: EstimatorModel | None = None
    rotor_inertia: float | None = None  # J_m (kg m^2) put on every case; None: the case's
    gear_ratio: float | None = None  # N put on every case; None: the case's
    preset: str | None = None  # the [protocol] robot preset's name, for to_toml
    command: CommandProfile | None = None  # the file's [command] table (None: no command)
    #: Gains of the built-in controllers, the file's [controller.*] tables
    #: (:mod:`mwip.control.gains`). Not in the repr, which studies written before it
    #: carry in their identity; a study adds them to its identity when set.
    controllers: ControllerGains = field(default_factory=ControllerGains, repr=False)

    def __post_init__(self) -> None:
        # Scenario validates the shared fields; build one to fail early with its message.
        self.scenario(custom_case(RobotParams.reference()))

    def as_built(self, robot: RobotParams) -> RobotParams:
        """``robot`` with this protocol's rotor inertia and gear ratio (if set)."""
        changes = {}
        if self.rotor_inertia is not None:
            changes["rotor_inertia"] = self.rotor_inertia
        if self.gear_ratio is not None:
            changes["gear_ratio"] = self.gear_ratio
        return robot.replace(**changes) if changes else robot

    def motor_drive(self, controller):
        """Return ``controller`` as it runs under this protocol.

        It runs through the firmware's torque-to-duty conversion when the protocol has motors.
        """
        return VoltageDrive(controller, self.motor) if self.motor is not None else controller

    def scenario(self, case: Case, *, seed: int | None = None) -> Scenario:
        """Return the scenario of this protocol on ``case``'s true plant."""
        return Scenario(
            params=self.as_built(case.plant),
            motor=self.motor,
            imu=self.imu,
            estimator=self.estimator,
            slope=case.slope,
            initial_state=(0.0, self.initial_tilt, 0.0, 0.0, 0.0, 0.0),
            duration=self.duration,
            sampling_period=self.sampling_period,
            substep=self.substep,
            sensors=self.sensors,
            torque_limit=self.torque_limit,
            fall_angle=self.fall_angle,
            disturbance=self.pushes,
            seed=self.seed if seed is None else seed,
            name=case.name,
            actuation_delay=self.actuation_delay,
            command=self.command,
        )

    def replace(self, **changes) -> Protocol:
        """Return a copy with some fields changed."""
        return replace(self, **changes)

    def to_toml(self) -> str:
        """Write this protocol as a scenario file that :func:`load_protocol` reads back."""
        lines = [
            "[protocol]",
            f"duration = {self.duration!r}",
            f"sampling_period = {self.sampling_period!r}",
            f"substep = {self.substep!r}",
            f"initial_tilt_rad = {self.initial_tilt!r}",
            f"torque_limit = {self.torque_limit!r}",
            f"fall_angle_deg = {math.degrees(self.fall_angle)!r}",
            f"seed = {self.seed}",
            f"actuation_delay = {self.actuation_delay!r}",
            "",
            "[sensors]",
            f"tilt_noise = {self.sensors.tilt_noise!r}",
            f"gyro_noise = {self.sensors.gyro_noise!r}",
            f"encoder_cpr = {self.sensors.encoder_cpr}",
        ]
        if self.sensors.encoder_on_motor_shaft:
            lines.append("encoder_on_motor_shaft = true")
        if self.sensors.sampling_jitter > 0.0:
            lines.append(f"sampling_jitter_s = {self.sensors.sampling_jitter!r}")
            lines.append(f"jitter_distribution = {self.sensors.jitter_distribution!r}")
        if self.preset is not None:
            lines.insert(1, f"robot = {self.preset!r}")
        for table, keys, obj in (("motor", _MOTOR_KEYS, self.motor),
                                 ("imu", _IMU_KEYS, self.imu),
                                 ("estimator", _ESTIMATOR_KEYS, self.estimator)):  # fmt: skip
            if obj is not None:
                lines += ["", f"[{table}]"]
                for key, name in keys.items():
                    v = getattr(obj, name)
                    v = list(v) if isinstance(v, tuple) else v
                    lines.append(f"{key} = {_toml_value(v)}")
        for p in self.pushes:
            lines += ["", "[[push]]", f"start = {p.start!r}", f"stop = {p.stop!r}",
                      f"torque = [{', '.join(repr(v) for v in p.torque)}]"]  # fmt: skip
        if self.robot is not None:
            lines += ["", "[robot]"]
            lines += [f"{k} = {v!r}" for k, v in self.robot.plant.as_dict().items()]
            lines.append(f"slope_deg = {math.degrees(self.robot.slope)!r}")
            lines += ["", "[nominal]"]
            lines += [f"{k} = {v!r}" for k, v in self.robot.nominal.as_dict().items()]
        if self.command is not None:
            lines += [""] + self.command.to_toml().rstrip("\n").split("\n")
        # A file without [[push]] tables has the paper's pushes: no pushes is said so.
        head = "push = []\n\n" if not self.pushes else ""
        return head + "\n".join(lines) + "\n" + self.controllers.to_toml()


@dataclass(frozen=True)
class ScenarioKey:
    """One key of a scenario file: what the reader checks and what the manual prints.

    Parameters
    ----------
    table : str
        The file's table (``"protocol"``, ``"sensors"``, ``"push"``, ...).
    key : str
        The key as written in the file.
    field : str
        The field it sets (of :class:`Protocol`, :class:`~mwip.SensorModel`,
        :class:`~mwip.plant.motor.MotorParams`, :class:`~mwip.plant.sensors.IMUParams`,
        :class:`~mwip.sim.scenario.EstimatorModel`, :class:`~mwip.Pulse` or
        :class:`~mwip.sim.profiles.CommandProfile`).
    kind : str
        ``"float"``, ``"int"``, ``"bool"``, ``"str"``, ``"vector3"`` (3 numbers) or
        ``"array"`` (numbers).
    unit : str
        The unit of the value in the file ("" for none).
    scale : float or None
        File value times ``scale`` is the field's value (SI, radians); None: no scaling.
    lo, hi : float or None
        The allowed range (None: unbounded on that side).
    lo_open, hi_open : bool
        Whether the bound itself is excluded.
    choices : tuple of str
        The allowed strings of a ``"str"`` key.
    about : str
        What the key means and any rule beyond its range.
    """

    table: str
    key: str
    field: str
    kind: str
    unit: str = ""
    scale: float | None = 1.0
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    choices: tuple[str, ...] = ()
    about: str = ""

    @property
    def python_type(self) -> type:
        """The type the reader converts a scalar value to."""
        return {"int": int, "bool": bool, "str": str}.get(self.kind, float)

    @property
    def kind_text(self) -> str:
        """The value's type as a reader of the file sees it."""
        return {"float": "number", "int": "integer", "bool": "true/false", "str": "string",
                "vector3": "3 numbers", "array": "numbers"}[self.kind]  # fmt: skip

    @property
    def allowed_text(self) -> str:
        """The allowed values and the key's meaning, in one sentence."""
        parts = []
        if self.choices:
            parts.append("one of " + ", ".join(f"``{c!r}``" for c in self.choices))
        if self.lo is not None or self.hi is not None:
            lo = "(-inf" if self.lo is None else ("(" if self.lo_open else "[") + _text(self.lo)
            hi = "inf)" if self.hi is None else _text(self.hi) + (")" if self.hi_open else "]")
            parts.append(f"in {lo}, {hi}")
        if self.about:
            parts.append(self.about)
        return "; ".join(parts)


def _text(x: float) -> str:
    return str(int(x)) if float(x).is_integer() else f"{x:g}"


_DEG = math.pi / 180.0
_K = ScenarioKey
#: Every key of a scenario file's tables with scalar settings, in the order of the manual
#: (the reader's one definition; [robot]/[nominal] take RobotParams' fields and
#: [controller.*] the tables of mwip.control.gains).
SCENARIO_KEYS: tuple[ScenarioKey, ...] = (
    _K("protocol", "duration", "duration", "float", "s", lo=0.0, lo_open=True,
       about="length of a run; at least one sampling period"),
    _K("protocol", "sampling_period", "sampling_period", "float", "s", lo=0.0, lo_open=True,
       about="the controller's period Ts"),
    _K("protocol", "substep", "substep", "float", "s", lo=0.0, lo_open=True,
       about="the RK4 step of the plant; divides sampling_period"),
    _K("protocol", "initial_tilt_rad", "initial_tilt", "float", "rad",
       about="the tilt theta at t = 0, the other states 0"),
    _K("protocol", "torque_limit", "torque_limit", "float", "N m", lo=0.0, lo_open=True,
       about="per wheel; inf for none"),
    _K("protocol", "fall_angle_deg", "fall_angle", "float", "deg", _DEG, lo=0.0, hi=180.0,
       lo_open=True, about="a run stops as fallen beyond this tilt"),
    _K("protocol", "seed", "seed", "int", "", None, lo=0.0, about="the noise seed"),
    _K("protocol", "actuation_delay", "actuation_delay", "float", "s", lo=0.0,
       about="from sampling to the new torque; a multiple of substep, at most "
             "20 x sampling_period (MAX_DELAY_PERIODS)"),
    _K("protocol", "robot", "preset", "str", "", None,
       about="a preset of mwip.plant.robots (rotor, gear, motor, IMU, encoder); "
             "the other tables change its values"),
    _K("sensors", "tilt_noise", "tilt_noise", "float", "rad", lo=0.0,
       about="standard deviation of the tilt sensor's noise"),
    _K("sensors", "gyro_noise", "gyro_noise", "float", "rad/s", lo=0.0,
       about="standard deviation of the gyro's noise"),
    _K("sensors", "encoder_cpr", "encoder_cpr", "int", "counts/rev", None, lo=0.0, hi=2.0**31,
       about="encoder counts per revolution; 0 = ideal (exact wheel speed)"),
    _K("sensors", "encoder_on_motor_shaft", "encoder_on_motor_shaft", "bool", "", None,
       about="encoder_cpr counts per motor revolution (x the gear ratio at the wheel)"),
    _K("sensors", "sampling_jitter_s", "sampling_jitter", "float", "s", lo=0.0,
       about="standard deviation of the sampling instants about k Ts; 0 = none"),
    _K("sensors", "jitter_distribution", "jitter_distribution", "str", "", None,
       choices=JITTER_DISTRIBUTIONS, about="gaussian is clipped at 3 standard deviations"),
    _K("push", "start", "start", "float", "s", about="start of the torque pulse"),
    _K("push", "stop", "stop", "float", "s", about="end of the pulse; >= start"),
    _K("push", "torque", "torque", "vector3", "N m",
       about="[psi, theta, alpha] rows of (1); required with start and stop"),
    _K("command", "time_s", "time_s", "array", "s",
       about="knots of the piecewise-linear command; a repeated time is a step"),
    _K("command", "speed_m_per_s", "speed_m_per_s", "array", "m/s",
       about="forward speed v_d at the knots"),
    _K("command", "yaw_rate_rad_per_s", "yaw_rate_rad_per_s", "array", "rad/s",
       about="yaw rate omega_d at the knots"),
    _K("motor", "supply_voltage_V", "supply_voltage", "float", "V", lo=0.0, lo_open=True,
       about="required without a preset"),
    _K("motor", "resistance_ohm", "resistance", "float", "ohm", lo=0.0, lo_open=True,
       about="armature resistance; required without a preset"),
    _K("motor", "torque_constant_Nm_per_A", "torque_constant", "float", "N m/A", lo=0.0,
       lo_open=True, about="at the motor shaft; required without a preset"),
    _K("motor", "back_emf_constant_Vs_per_rad", "back_emf_constant", "float", "V s/rad",
       lo=0.0, lo_open=True, about="required without a preset"),
    _K("motor", "inductance_H", "inductance", "float", "H", lo=0.0,
       about="< 2.5 L/R of the sampling period; 0: current follows the voltage"),
    _K("motor", "gear_efficiency", "gear_efficiency", "float", "", lo=0.0, hi=1.0,
       lo_open=True),
    _K("motor", "coulomb_friction_Nm", "coulomb_friction", "float", "N m", lo=0.0,
       about="at the motor shaft"),
    _K("motor", "coulomb_speed_rad_per_s", "coulomb_speed", "float", "rad/s", lo=0.0,
       lo_open=True, about="speed over which the Coulomb friction is smoothed"),
    _K("motor", "deadband_voltage_V", "deadband_voltage", "float", "V", lo=0.0,
       about="< supply_voltage_V"),
    _K("motor", "current_limit_A", "current_limit", "float", "A", lo=0.0, lo_open=True,
       about="inf: no limit"),
    _K("motor", "supply_resistance_ohm", "supply_resistance", "float", "ohm", lo=0.0,
       about="< resistance_ohm / 2; the supply's sag"),
    _K("imu", "position_m", "position", "vector3", "m",
       about="[x, y, z] of the IMU in the body frame, from the axle midpoint"),
    _K("imu", "accel_noise_m_per_s2", "accel_noise", "float", "m/s^2", lo=0.0,
       about="standard deviation per axis"),
    _K("imu", "accel_bias_m_per_s2", "accel_bias", "vector3", "m/s^2"),
    _K("imu", "gyro_noise_rad_per_s", "gyro_noise", "float", "rad/s", lo=0.0,
       about="standard deviation per axis"),
    _K("imu", "gyro_bias_rad_per_s", "gyro_bias", "vector3", "rad/s"),
    _K("imu", "gyro_bias_walk_rad_per_s_sqrt_s", "gyro_bias_walk", "float", "rad/s/sqrt(s)",
       lo=0.0, about="random walk of the gyro bias"),
    _K("estimator", "tilt", "tilt", "str", "", None,
       choices=TILT_ESTIMATORS, about="the firmware's tilt estimate"),
    _K("estimator", "time_constant_s", "time_constant", "float", "s", lo=0.0,
       about="of the complementary filter"),
    _K("estimator", "kalman_tilt_noise_rad", "kalman_tilt_noise", "float", "rad", lo=0.0,
       lo_open=True, about="the Kalman filter's accelerometer-tilt noise"),
    _K("estimator", "kalman_initial_bias_std_rad_per_s", "kalman_initial_bias_std", "float",
       "rad/s", lo=0.0),
    _K("estimator", "speed", "speed", "str", "", None,
       choices=SPEED_ESTIMATORS, about="the wheel-speed estimate"),
    _K("estimator", "speed_time_constant_s", "speed_time_constant", "float", "s", lo=0.0,
       about="of the low-pass speed filter"),
    _K("estimator", "observer_jerk_density_rad2_per_s5", "observer_jerk_density", "float",
       "rad^2/s^5", lo=0.0, lo_open=True, about="the speed observer's process noise"),
    _K("estimator", "observer_initial_rate_std_rad_per_s", "observer_initial_rate_std",
       "float", "rad/s", lo=0.0),
)  # fmt: skip


def _keys(table: str) -> dict[str, ScenarioKey]:
    return {k.key: k for k in SCENARIO_KEYS if k.table == table}


_PROTOCOL_KEYS = {key: (k.field, k.python_type, k.scale)
                  for key, k in _keys("protocol").items() if key != "robot"}  # fmt: skip
_SENSOR_KEYS = {key: k.python_type for key, k in _keys("sensors").items()}
#: File keys of [sensors] whose SensorModel field is named without the unit.
_SENSOR_FIELDS = {key: k.field for key, k in _keys("sensors").items() if k.field != key}
_PUSH_KEYS = set(_keys("push"))
_COMMAND_KEYS = tuple(_keys("command"))
#: Top-level tables of a scenario file that are a study's, not the protocol's: the
#: protocol reader checks only that each is a table; the study reads and checks its keys.
STUDY_TABLES = ("montecarlo",)
#: File key (unit in the name) -> MotorParams field.
_MOTOR_KEYS = {key: k.field for key, k in _keys("motor").items()}
_MOTOR_REQUIRED = ("supply_voltage_V", "resistance_ohm", "torque_constant_Nm_per_A",
                   "back_emf_constant_Vs_per_rad")  # fmt: skip
_IMU_KEYS = {key: k.field for key, k in _keys("imu").items()}
_IMU_VECTORS = {key for key, k in _keys("imu").items() if k.kind == "vector3"}
_ESTIMATOR_KEYS = {key: k.field for key, k in _keys("estimator").items()}
_ESTIMATOR_NAMES = {key for key, k in _keys("estimator").items() if k.kind == "str"}
#: The tables of a scenario file and what each holds, in the order of the manual.
SCENARIO_TABLES = {
    "protocol": "How every run is done: timing, initial tilt, actuator limit, seed.",
    "sensors": "The measurement y the controller reads (tilt sensor, gyro, encoders).",
    "push": "External torque pulses, any number of ``[[push]]`` tables, N m on the rows "
    "of (1). Without one: the protocol's two pushes; each needs all three keys.",
    "command": "A drive command (:class:`mwip.sim.profiles.CommandProfile`), piecewise "
    "linear; all three keys, arrays of one length.",
    "robot": "Your robot: any subset of :class:`mwip.RobotParams`' fields (SI units; the "
    "rest from the reference robot) plus ``slope_deg``.",
    "nominal": "The controllers' model of the robot (default: ``[robot]``), the same fields "
    "without ``slope_deg``.",
    "motor": "DC gearmotor per wheel (:class:`mwip.plant.motor.MotorParams`), voltage drive "
    "through the firmware's torque-to-duty conversion. On top of a preset's values.",
    "imu": "Accelerometer and gyro (:class:`mwip.plant.sensors.IMUParams`). On top of a "
    "preset's values.",
    "estimator": "The firmware's estimators (:class:`mwip.sim.scenario.EstimatorModel`); "
    "needs an IMU.",
    "controller": "Gains of the built-in controllers: ``[controller.dsc]``, "
    "``[controller.dscndo]``, ``[controller.lqr]`` and the classic controllers' tables "
    "(:mod:`mwip.control.gains`).",
    "montecarlo": "The ranges a Monte Carlo study draws from (``mwip montecarlo``, "
    "``mwip tune``): read and checked by the study (:data:`mwip.studies.montecarlo.draws."
    "DRAW_RANGES`), not by the protocol.",
}
_TOP_KEYS = set(SCENARIO_TABLES)


def key_default(key: ScenarioKey) -> str:
    """Return the value a file without ``key`` gets, as text in the file's unit.

    Parameters
    ----------
    key : ScenarioKey
        An entry of :data:`SCENARIO_KEYS`.

    Returns
    -------
    str
        The default of the reproduction protocol (``[protocol]``, ``[sensors]``), of the
        dataclass the table fills (``[motor]``, ``[imu]``, ``[estimator]``: the values a
        table without a preset starts from; "required" where there is none), or "--".
    """
    owners: dict[str, Any] = {"protocol": paper_protocol(), "sensors": paper_protocol().sensors,
                              "estimator": EstimatorModel(), "imu": IMUParams()}  # fmt: skip
    if key.table == "motor":
        defaults = {f.name: f.default for f in fields(MotorParams)}
        value = defaults.get(key.field)
        if key.key in _MOTOR_REQUIRED or value is None or not isinstance(value, (int, float)):
            return "required"
    elif key.table in owners and hasattr(owners[key.table], key.field):
        value = getattr(owners[key.table], key.field)
    else:
        return "--"
    if value is None:
        return "--"
    if key.scale not in (None, 1.0) and isinstance(value, float):
        value = value / key.scale
    if isinstance(value, float):
        value = round(value, 12)
    return f"``{_toml_value(list(value) if isinstance(value, tuple) else value)}``"


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v + '"'
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, float) and math.isinf(v):
        return "inf" if v > 0 else "-inf"
    return repr(v)


_ROBOT_FIELDS = {f.name for f in fields(RobotParams)}


def _fail(where: str, message: str) -> ScenarioFileError:
    return ScenarioFileError(f"{where}: {message}")


def _unknown(where: str, table: dict, allowed) -> None:
    extra = sorted(set(table) - set(allowed))
    if extra:
        raise _fail(
            where,
            f"unknown key(s) {', '.join(map(repr, extra))}; allowed: {', '.join(sorted(allowed))}",
        )


def _number(where: str, key: str, value, kind):
    if kind is str:
        if not isinstance(value, str):
            raise _fail(where, f"{key} = {value!r} must be a string")
        return value
    if kind is bool:
        if not isinstance(value, bool):
            raise _fail(where, f"{key} = {value!r} must be true or false")
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise _fail(where, f"{key} = {value!r} must be a number")
    if kind is int:
        if isinstance(value, float) and not value.is_integer():
            raise _fail(where, f"{key} = {value!r} must be a whole number")
        return int(value)
    return float(value)


def _table(where: str, data: dict, key: str) -> dict:
    value = data.get(key, {})
    if not isinstance(value, dict):
        raise _fail(where, f"[{key}] must be a table")
    return value


def protocol_from_dict(data: dict, where: str = "scenario") -> Protocol:
    """Build a :class:`Protocol` from parsed TOML, validating every key.

    The study tables (:data:`STUDY_TABLES`) must be tables; their keys are the study's to
    check (:func:`read_scenario`).
    """
    _unknown(where, data, _TOP_KEYS)
    for name in STUDY_TABLES:
        _table(where, data, name)
    kwargs: dict = {}
    proto = dict(_table(where, data, "protocol"))
    _unknown(f"{where} [protocol]", proto, set(_PROTOCOL_KEYS) | {"robot"})
    preset = proto.pop("robot", None)
    if preset is not None:
        _preset(f"{where} [protocol]", preset, kwargs)
    for key, value in proto.items():
        name, kind, scale = _PROTOCOL_KEYS[key]
        number = _number(f"{where} [protocol]", key, value, kind)
        kwargs[name] = number * scale if scale is not None else number
    sensors = _table(where, data, "sensors")
    _unknown(f"{where} [sensors]", sensors, _SENSOR_KEYS)
    if sensors:
        values = {
            _SENSOR_FIELDS.get(k, k): _number(f"{where} [sensors]", k, v, _SENSOR_KEYS[k])
            for k, v in sensors.items()
        }
        try:
            kwargs["sensors"] = replace(kwargs.get("sensors", SensorModel()), **values)
        except ValueError as exc:
            raise _fail(f"{where} [sensors]", str(exc)) from None
    if "push" in data:
        pushes = data["push"]
        if not isinstance(pushes, list):
            raise _fail(where, "push must be an array of tables: [[push]]")
        out = []
        for i, item in enumerate(pushes):
            w = f"{where} [[push]] #{i + 1}"
            if not isinstance(item, dict):
                raise _fail(w, "must be a table with start, stop, torque")
            _unknown(w, item, _PUSH_KEYS)
            missing = sorted(_PUSH_KEYS - set(item))
            if missing:
                raise _fail(w, f"missing key(s) {', '.join(missing)}")
            torque = item["torque"]
            if not isinstance(torque, list) or len(torque) != 3:
                raise _fail(w, f"torque = {torque!r} must be 3 numbers [psi, theta, alpha] (N m)")
            try:
                out.append(
                    Pulse(
                        _number(w, "start", item["start"], float),
                        _number(w, "stop", item["stop"], float),
                        tuple(_number(w, "torque", t, float) for t in torque),
                    )
                )
            except ValueError as exc:
                raise _fail(w, str(exc)) from None
        kwargs["pushes"] = tuple(out)
    robot = _table(where, data, "robot")
    nominal = _table(where, data, "nominal")
    if robot or nominal:
        kwargs["robot"] = _robot_case(where, robot, nominal)
    if "command" in data:
        kwargs["command"] = _command(f"{where} [command]", _table(where, data, "command"))
    _as_built(where, data, kwargs)
    if "controller" in data:
        try:
            kwargs["controllers"] = gains_from_dict(data["controller"], f"{where} [controller]")
        except ScenarioFileError:
            raise
        except ValueError as exc:
            raise ScenarioFileError(str(exc)) from None
    try:
        return Protocol(**kwargs)
    except ValueError as exc:
        raise _fail(f"{where} [protocol]", str(exc)) from None


def _preset(where: str, name, kwargs: dict) -> None:
    """Start from preset robot ``name``: rotor, motor, IMU (Kalman tilt), encoder."""
    from mwip.plant.robots import ROBOTS

    if not isinstance(name, str) or name not in ROBOTS:
        raise _fail(where, f"robot = {name!r}: choose one of {', '.join(map(repr, ROBOTS))}")
    p = ROBOTS[name]
    rigid = p.params.replace(rotor_inertia=0.0, gear_ratio=1.0)
    if rigid != RobotParams.reference():
        # A robot of its own (NXTway-GS): it is the file's robot, as a [robot] table is.
        kwargs["robot"] = custom_case(p.params, name="custom", title="User robot")
    kwargs["preset"] = name
    kwargs["rotor_inertia"] = p.params.rotor_inertia
    kwargs["gear_ratio"] = p.params.gear_ratio
    kwargs["motor"] = p.motor
    kwargs["imu"] = p.imu
    kwargs["estimator"] = EstimatorModel(tilt="kalman" if p.accelerometer else "noise")
    kwargs["sensors"] = replace(SensorModel(), encoder_cpr=p.encoder_cpr,
                                encoder_on_motor_shaft=p.encoder_on_motor_shaft)  # fmt: skip


def _as_built(where: str, data: dict, kwargs: dict) -> None:
    """Read the [motor], [imu] and [estimator] tables (on top of a preset's values)."""
    for table, keys, kind in (("motor", _MOTOR_KEYS, MotorParams), ("imu", _IMU_KEYS, IMUParams),
                              ("estimator", _ESTIMATOR_KEYS, EstimatorModel)):  # fmt: skip
        values = _table(where, data, table)
        w = f"{where} [{table}]"
        _unknown(w, values, keys)
        if not values:
            continue
        fields_: dict[str, Any] = {}
        for key, value in values.items():
            if table == "imu" and key in _IMU_VECTORS:
                if not isinstance(value, list) or len(value) != 3:
                    raise _fail(w, f"{key} = {value!r} must be 3 numbers [x, y, z]")
                fields_[keys[key]] = tuple(_number(w, key, v, float) for v in value)
            elif table == "estimator" and key in _ESTIMATOR_NAMES:
                if not isinstance(value, str):
                    raise _fail(w, f"{key} = {value!r} must be a string")
                fields_[keys[key]] = value
            else:
                fields_[keys[key]] = _number(w, key, value, float)
        try:
            base = kwargs.get(table)
            if base is not None:
                kwargs[table] = replace(base, **fields_)
            elif table == "motor":
                missing = [k for k in _MOTOR_REQUIRED if k not in values]
                if missing:
                    raise _fail(w, f"missing key(s) {', '.join(missing)} (no robot preset)")
                kwargs[table] = MotorParams(**fields_)
            else:
                kwargs[table] = kind(**fields_)
        except (ValueError, ParameterError) as exc:
            if isinstance(exc, ScenarioFileError):
                raise
            raise _fail(w, str(exc)) from None


def _robot_case(where: str, robot: dict, nominal: dict) -> Case:
    _unknown(f"{where} [robot]", robot, _ROBOT_FIELDS | {"slope_deg"})
    _unknown(f"{where} [nominal]", nominal, _ROBOT_FIELDS)
    reference = RobotParams.reference()
    try:
        plant_values = {
            k: _number(f"{where} [robot]", k, v, float)
            for k, v in robot.items()
            if k != "slope_deg"
        }
        plant = reference.replace(**plant_values)
        nominal_values = {k: _number(f"{where} [nominal]", k, v, float) for k, v in nominal.items()}
        nom = plant.replace(**nominal_values) if nominal else plant
    except ValueError as exc:
        raise _fail(where, str(exc)) from None
    slope_deg = _number(f"{where} [robot]", "slope_deg", robot.get("slope_deg", 0.0), float)
    try:
        real_number("", "slope_deg", slope_deg, lo=-90.0, hi=90.0, lo_open=True, hi_open=True,
                    unit="deg")  # fmt: skip
    except ValueError as exc:
        raise _fail(f"{where} [robot]", str(exc)) from None
    return custom_case(plant, nom, math.radians(slope_deg), name="custom", title="User robot")


def _command(where: str, table: dict) -> CommandProfile:
    _unknown(where, table, _COMMAND_KEYS)
    missing = [key for key in _COMMAND_KEYS if key not in table]
    if missing:
        raise _fail(where, f"missing key(s) {', '.join(missing)}")
    columns = {}
    for key in _COMMAND_KEYS:
        values = table[key]
        if not isinstance(values, list):
            raise _fail(where, f"{key} = {values!r} must be an array of numbers")
        columns[key] = tuple(_number(where, key, v, float) for v in values)
    try:
        return CommandProfile(**columns)
    except ValueError as exc:
        raise _fail(where, str(exc)) from None


def load_protocol(path: str | Path) -> Protocol:
    """Read a TOML scenario file; a bad file raises :class:`ScenarioFileError`."""
    return protocol_from_dict(read_scenario(path), where=str(path))


def read_scenario(path: str | Path) -> dict:
    """Return the parsed TOML of the scenario file ``path``, its text checked.

    Parameters
    ----------
    path : path
        The file.

    Returns
    -------
    dict
        Its tables, as ``tomllib`` reads them; an unreadable file, or one that is not
        UTF-8 TOML text, raises :class:`ScenarioFileError`. The keys are not checked here:
        :func:`protocol_from_dict` checks the protocol's, a study its own table's.
    """
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ScenarioFileError(
            f"cannot read scenario file {str(path)!r}: {exc.strerror}"
        ) from None
    try:
        text = raw.decode("utf-8-sig")  # a byte-order mark, as some editors write, is fine
    except UnicodeDecodeError as exc:
        raise ScenarioFileError(
            f"{path}: not a UTF-8 text file (byte {exc.start} is {raw[exc.start]:#04x}); "
            "a scenario file is TOML text"
        ) from None
    if "\x00" in text:
        raise ScenarioFileError(f"{path}: holds NUL bytes; a scenario file is TOML text")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioFileError(f"{path}: not valid TOML: {exc}") from None
    return data


def paper_protocol() -> Protocol:
    """Return the reproduction study's protocol (``mwip/data/paper_protocol.toml``)."""
    text = resources.files("mwip").joinpath("data/paper_protocol.toml").read_text("utf-8")
    return protocol_from_dict(tomllib.loads(text), where="paper_protocol.toml")


def asbuilt_protocol(preset: str = "reference-gearmotor") -> Protocol:
    """Return the reproduction protocol on the robot as built.

    The paper's pushes, seed and timing with preset ``preset``'s rotor inertia, motors,
    IMU (Kalman tilt) and encoders (``[protocol] robot = ...`` on top of
    ``paper_protocol.toml``).
    """
    text = resources.files("mwip").joinpath("data/paper_protocol.toml").read_text("utf-8")
    data = tomllib.loads(text)
    data["protocol"]["robot"] = preset
    data.pop("sensors", None)  # the preset's encoder; the IMU replaces the tilt sensor
    return protocol_from_dict(data, where=f"paper_protocol.toml + robot = {preset!r}")


def make_controller(name: str, case: Case, protocol: Protocol):
    """Design controller ``name`` on ``case.nominal`` for the protocol's Ts and limit.

    It uses the protocol's gain settings (:attr:`mwip.Protocol.controllers`, the scenario
    file's ``[controller.*]``; :mod:`mwip.control.gains`) where it has them
    (:func:`mwip.control.catalog.design_controller`).

    Under a protocol of the robot as built (rotor inertia, motors) the nominal robot gets
    the protocol's rotor inertia and gear ratio, and the controller drives the motors
    through the firmware's torque-to-duty conversion (:meth:`Protocol.motor_drive`).
    """
    gains = getattr(protocol, "controllers", None)
    settings = gains.get(name) if gains is not None else None
    controller = design_controller(
        name, protocol.as_built(case.nominal), sampling_period=protocol.sampling_period,
        torque_limit=protocol.torque_limit, settings=settings, sensors=protocol.sensors,
    )  # fmt: skip
    return protocol.motor_drive(controller)
