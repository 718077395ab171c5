"""The packed arrays of the loop, each laid out by one ``(name, width)`` table.

The compiled loop keeps its state and configuration in flat float64 arrays, read and
written through named slots, never bare indices. Every layout is written once, as a
table below; :func:`layout` derives the slots from it at import: ``PREFIX_NAME`` is the
offset of slot ``name`` (its first entry when it is wider than one) and ``PREFIX_SIZE``
the array's length. The names are module-level ints, so numba reads them as
compile-time constants in the kernels (:mod:`mwip.sim._kernels`) exactly as if they
were written out. (dm_control's named indexers are the model: one layout source, the
named slots derived from it.)

One robot's loop packed into rows, for a caller that steps it one sample at a time and
keeps its state (the environments, :mod:`mwip.envs._kernel`), is laid out here the same
way: its configuration row, devices, memory (the carried state inside) and observation.
Changing a table recompiles every kernel once (:mod:`mwip._numba_cache` keys the kernel
cache on every source file of the package).

The slots each table defines are listed at the end of this docstring.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

from mwip.plant.motor import MOTOR_LAYOUT
from mwip.plant.sensors import IMU_LAYOUT

__all__ = [
    "layout", "codes", "MAX_DELAY_PERIODS",
    "CARRY", "ACT", "SENSE", "AUX", "RAW", "METRICS",
    "CONFIG", "DEVICES", "MEMORY", "RANDOM", "OBSERVATION",
    "AUX_NAMES", "RAW_NAMES", "METRIC_COLUMNS",
    "STATUS_COMPLETED", "STATUS_FELL", "STATUS_DIVERGED", "STATUS_NAMES",
]  # fmt: skip


if TYPE_CHECKING:
    # The slots are made module globals at import (:func:`_define`), which mypy cannot
    # follow: to it every other name of this module is an int slot. A misspelt slot still
    # fails at import (``from mwip.sim.slots import K_TYPO`` raises ImportError).
    def __getattr__(name: str) -> int: ...


def layout(prefix: str, table: Sequence[tuple[str, int]]) -> dict[str, int]:
    """Return the slots of a ``(name, width)`` table.

    They are ``{prefix + NAME: offset}`` in table order, and ``prefix + "SIZE"``: the total
    width.

    Parameters
    ----------
    prefix : str
        What every slot name of this array starts with, e.g. ``"K_"``.
    table : sequence of (str, int)
        The array's slots in order: a lower-case name and a width >= 1 (entries).

    Returns
    -------
    dict
        Slot name to offset (entries from the array's start), plus the size.
    """
    slots: dict[str, int] = {}
    offset = 0
    for name, width in table:
        key = prefix + name.upper()
        if not name.isidentifier() or key in slots or name.upper() == "SIZE":
            raise ValueError(f"layout {prefix!r}: slot name {name!r} is not a new identifier")
        if not isinstance(width, int) or width < 1:
            raise ValueError(f"layout {prefix!r}: slot {name!r} has width {width!r}, need >= 1")
        slots[key] = offset
        offset += width
    slots[prefix + "SIZE"] = offset
    return slots


def codes(prefix: str, names: Sequence[str]) -> dict[str, int]:
    """Numbered codes ``{prefix + NAME: index}`` of ``names``, in order."""
    found = layout(prefix, [(name, 1) for name in names])
    del found[prefix + "SIZE"]
    return found


def _describe(title: str, prefix: str, slots: dict[str, int]) -> str:
    items = ", ".join(f"``{name}`` = {offset}" for name, offset in slots.items())
    return f"- {title} (``{prefix}*``): {items}"


_TABLES: list[tuple[str, str, dict[str, int]]] = []


def _define(title: str, prefix: str, slots: dict[str, int]) -> dict[str, int]:
    """Make the slots module globals (what numba reads) and list them in the docstring."""
    clash = set(slots) & set(globals())
    if clash:
        raise ValueError(f"slots {sorted(clash)} are defined twice")
    globals().update(slots)
    __all__.extend(slots)
    _TABLES.append((title, prefix, slots))
    return slots


# --------------------------------------------------------------------------------------
#: The longest actuation delay the loop carries, in sampling periods
#: (``Scenario.actuation_delay <= MAX_DELAY_PERIODS x sampling_period``): 100 ms at the
#: paper's Ts = 5 ms, past what a balance controller of these robots survives (the
#: pendulum's unstable pole is about 5 rad/s, so a delay near 1/pole = 0.2 s is
#: unstabilisable) and past the delays of a slow CAN bus, motor driver or radio link
#: (10-50 ms). It sizes the ring of pending commands (``K_PENDING``): the carried state
#: grows by two entries per period of delay, kept only by runs whose delay exceeds one
#: period.
MAX_DELAY_PERIODS = 20

# The loop's carried state (``carry``): everything a run needs to continue in a later
# window (or an environment in its next step).

CARRY = (
    ("s", 8),  # the true 8-state (mwip.plant.model.STATE_NAMES)
    ("prev_r", 1),  # encoder readings of the previous sample (rad)
    ("prev_l", 1),
    ("ur", 1),  # torque applied over the previous period (N m)
    ("ul", 1),
    ("ir", 1),  # motor currents (A; states when the inductance is > 0)
    ("il", 1),
    ("dr", 1),  # duty held over the previous period
    ("dl", 1),
    ("bias", 3),  # gyro bias state (rad/s)
    ("tilt", 5),  # tilt estimator state: theta^, b^, P11, P12, P22
    ("rate_r", 1),  # estimated wheel rates relative to the body (rad/s)
    ("rate_l", 1),
    ("obs_r", 9),  # wheel-speed observer states (angle, rate, acceleration, covariance)
    ("obs_l", 9),
    ("e", 4),  # energy accumulators: electrical, copper, friction, mechanical (J)
    # The run's metric accumulators, over every sample whatever is recorded
    # (mwip.sim.metrics: accumulate_start, accumulate_sample, finish_metrics).
    ("sum_tilt_sq", 1),  # sum of theta^2 over the sampling instants and the end (rad^2)
    ("sum_yaw_sq", 1),  # sum of alpha^2, the same instants (rad^2)
    ("peak_tilt", 1),  # max |theta| over them (rad; NaN once theta was NaN)
    ("sum_torque_sq", 1),  # sum of u_r^2 + u_l^2 of the applied torques (N^2 m^2)
    ("n_at_limit", 1),  # controller samples with a wheel at the actuator limit
    ("n_samples", 1),  # controller samples taken
    ("sum_speed_error_sq", 1),  # sum of (forward speed - v_d)^2 at the sampling instants
    ("sum_yaw_rate_error_sq", 1),  # sum of (alpha_dot - omega_d)^2 there ((rad/s)^2)
    # The actuator inputs commanded 2, 3, ... MAX_DELAY_PERIODS samples ago (the last one
    # is ur, ul or dr, dl), right and left in turn: torques (N m) with a torque source,
    # duties with motors. Kept as far as the delay reaches (mwip.sim._kernels.hold).
    ("pending", 2 * (MAX_DELAY_PERIODS - 1)),
)
_carry = _define("carried state", "K_", layout("K_", CARRY))

# Actuator configuration (``LoopInputs.act``).
ACT = (
    ("mode", 1),  # 0: ideal torque source; 1: DC motors driven by a duty
    ("true", len(MOTOR_LAYOUT)),  # the true motor (MOTOR_LAYOUT)
    ("nom", len(MOTOR_LAYOUT)),  # the nominal motor of the firmware's conversion
)
_act = _define("actuator configuration", "A_", layout("A_", ACT))

# Sensing and estimation configuration (``LoopInputs.sense``).
SENSE = (
    ("mode", 1),  # 0: the tilt sensor with noise; 1: IMU + estimators
    ("tilt", 1),  # index into scenario.TILT_ESTIMATORS
    ("speed", 1),  # index into scenario.SPEED_ESTIMATORS
    ("comp_a", 1),  # complementary a = tau / (tau + Ts)
    ("kqa", 1),  # Kalman process variance of the tilt per step, (gyro_noise Ts)^2
    ("kqb", 1),  # Kalman process variance of the bias per step, walk^2 Ts
    ("kr", 1),  # Kalman accelerometer tilt variance, rad^2
    ("kb0", 1),  # Kalman prior bias variance
    ("lp_a", 1),  # low-pass exp(-Ts / T)
    ("obs_q", 1),  # observer jerk density
    ("obs_v0", 1),  # observer prior rate variance
)
_sense = _define("sensing configuration", "Z_", layout("Z_", SENSE))

# The per-sample actuator and estimator record (``LoopInputs.aux``, written by the loop);
# its names are the keys of ``SimulationResult.aux``.
AUX = (
    ("duty_r", 1),  # duty commanded this period (before clipping to [-1, 1])
    ("duty_l", 1),
    ("current_r", 1),  # motor currents at the sample instant, A
    ("current_l", 1),
    ("bus_voltage", 1),  # bus voltage at the sample instant, V
    ("at_voltage_limit", 1),  # 1 when a wheel's duty command reached |d| >= 1
    ("at_current_limit", 1),  # 1 when a wheel's current is at current_limit
    ("wheel_torque_r", 1),  # true wheel torques at the sample instant, N m
    ("wheel_torque_l", 1),
    ("tilt_estimate", 1),  # estimated tilt, rad
    ("gyro_bias_estimate", 1),  # estimated gyro bias (Kalman), rad/s
    ("energy_electrical", 1),  # since t = 0, both wheels: into the motor terminals, J
    ("energy_copper", 1),  # copper loss R i^2, J
    ("energy_friction", 1),  # Coulomb friction tau_c tanh(w/w_c) w, J
    ("energy_mechanical", 1),  # work on the wheels sum u_i (psi_i' - theta'), J
    ("accel_x", 1),  # accelerometer reading, body forward / lateral / axial, m/s^2
    ("accel_y", 1),
    ("accel_z", 1),
    ("gyro_pitch", 1),  # pitch gyro reading (with bias and noise), rad/s
)
_define("per-sample record", "X_", layout("X_", AUX))
#: Names of the per-sample actuator/estimator record (``SimulationResult.aux``).
AUX_NAMES = tuple(name for name, _ in AUX)

# The raw readings handed to a ``raw_io`` controller each sample (firmware with its own
# sensing and actuation): encoder counts are whole numbers, the wheel angle relative to
# the body over ``SensorModel.resolution``.
RAW = (
    ("gyro", 1),  # pitch gyro, rad/s
    ("accel_x", 1),  # accelerometer forward, m/s^2
    ("accel_z", 1),  # accelerometer axial, m/s^2
    ("count_r", 1),  # encoder counts right
    ("count_l", 1),  # and left
)
_define("raw readings", "RAW_", layout("RAW_", RAW))
#: The raw readings of a ``raw_io`` controller, in order.
RAW_NAMES = tuple(name for name, _ in RAW)

# One row of the batch kernel's output per run (:mod:`mwip.sim.batch`; SI units, rad).
METRICS = (
    ("status", 1),  # a status code (CODE_*)
    ("rms_tilt", 1),
    ("rms_yaw", 1),
    ("peak_tilt", 1),
    ("rms_torque", 1),
    ("final_speed", 1),
    ("distance", 1),
    ("saturation", 1),
    ("duration", 1),
)
_define("batch metrics", "O_", layout("O_", METRICS))
#: Columns of the batch kernel's output, in order.
METRIC_COLUMNS = tuple(name for name, _ in METRICS)

# --------------------------------------------------------------------------------------
# One robot's loop packed into rows (the environments, mwip.envs._kernel), one row each.

# Configuration row ``K`` (float64; counts stored as whole numbers).
CONFIG = (
    ("slope", 1),  # ground slope (rad)
    ("res", 1),  # encoder resolution (rad per count); 0 = ideal encoders
    ("ts", 1),  # sampling period Ts (s)
    ("h", 1),  # RK4 substep (s)
    ("nsub", 1),  # substeps per period
    ("ndelay", 1),  # actuation delay (substeps)
    ("limit", 1),  # actuator limit per wheel (N m); an action of 1 is this torque
    ("fall", 1),  # fall angle (rad)
    ("nsteps", 1),  # steps per episode (truncation)
    ("task", 1),  # what the reward is, and whether the observation carries the command
    ("tilt_noise", 1),  # standard deviation of the tilt sensor's noise (rad)
    ("gyro_noise", 1),  # standard deviation of the gyro's noise (rad/s)
)
_define("packed loop: configuration", "CFG_", layout("CFG_", CONFIG))

# Device row ``X``: the loop's act, sense and imu arrays, in that order.
DEVICES = (("act", _act["A_SIZE"]), ("sense", _sense["Z_SIZE"]), ("imu", len(IMU_LAYOUT)))
_define("packed loop: devices", "DEV_", layout("DEV_", DEVICES))

# Loop memory ``W`` (float64): the loop's carried state, then the episode's.
MEMORY = (
    ("carry", _carry["K_SIZE"]),  # the loop's carried state (K_* slots from here)
    ("step", 1),  # steps taken since reset
    ("x0", 1),  # axle position at reset (m)
    ("y0", 1),
)
_define("packed loop: memory", "W_", layout("W_", MEMORY))

# Random streams (uint64): PCG64 states of mwip.envs._random, 4 words each, drawn
# inside the compiled step; and the episode's sensor-noise seed.
RANDOM = (
    ("noise", 4),  # the sensor noise, NoiseStream's generator (seeded with the seed below)
    ("imu", 4),  # the IMU's normals, IMUNoiseStream's generator
    ("episode", 4),  # the robot's np_random in a vector env: draws the next noise seed
    ("seed", 1),  # the episode's sensor-noise seed (Scenario.seed)
)
_define("packed loop: random streams", "RNG_", layout("RNG_", RANDOM))

# The observation: the measurement y, then (when the task has one) the command.
OBSERVATION = (
    ("y", 5),  # the measurement [theta, theta_dot, psi_dot, alpha, alpha_dot]
    ("v_d", 1),  # commanded forward speed (m/s)
    ("omega_d", 1),  # commanded yaw rate (rad/s)
)
_define("packed loop: observation", "OBS_", layout("OBS_", OBSERVATION))

# --------------------------------------------------------------------------------------
# How a sample ended: the loop's status codes index the result's status names.

STATUS_COMPLETED = "completed"
STATUS_FELL = "fell"
STATUS_DIVERGED = "diverged"
#: The result's status, indexed by the loop's status code (``CODE_*``).
STATUS_NAMES = (STATUS_COMPLETED, STATUS_FELL, STATUS_DIVERGED)
_define("status codes", "CODE_", codes("CODE_", STATUS_NAMES))

if __doc__ is not None:  # None under python -OO
    __doc__ += "\n" + "\n".join(_describe(*t) for t in _TABLES) + "\n"
