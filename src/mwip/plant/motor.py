"""Geared DC motors driven by PWM, and the firmware's torque-to-duty conversion.

Equations and their derivation: ``docs/motor.md``. Per wheel i (both share one supply):

==========================  ==========================================================
duty ``d_i``                 command in [-1, 1] (clipped), minus the deadband
bus voltage ``V``            ``V_s - R_s i_bus`` (supply sag; ``R_s = 0``: no sag)
terminal voltage ``v_i``     ``d_i V`` (the driver limits the current by lowering it)
current ``i_i`` (A)          ``L i' = v - R i - K_b w``; with ``L = 0`` algebraic
electromagnetic torque       ``K_t i`` on the rotor
gearbox input torque         ``tau_in = K_t i - tau_c tanh(w / w_c)`` (Coulomb friction)
wheel torque ``u_i`` (N m)   ``N eta tau_in`` when the motor drives (``tau_in w >= 0``),
                             ``N tau_in / eta`` when the wheel drives the motor
==========================  ==========================================================

``w = N (psi_i' - theta')`` is the motor shaft speed relative to the stator (rad/s),
``N`` the robot's :attr:`mwip.RobotParams.gear_ratio`; the rotor's inertia is part of the
robot model (``docs/rotor.md``), so ``u_i`` is exactly the model's wheel torque input.

The compiled scalar kernels (explicit state: the two currents when ``L > 0``; ``Mp`` is
:meth:`MotorParams.to_array`) are in :mod:`mwip.plant._kernels` (``drive``,
``shaft_speeds``, ``torque_to_duty``); the functions here wrap them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

import numpy as np

from mwip._validate import real_number
from mwip.errors import ParameterError
from mwip.plant import _kernels as kernels
from mwip.plant._kernels import MOTOR_LAYOUT
from mwip.plant.params import RobotParams

__all__ = [
    "MotorParams",
    "MOTOR_LAYOUT",
    "DriveOutput",
    "drive",
    "drive_power_balance",
    "shaft_speeds",
    "torque_to_duty",
]


@dataclass(frozen=True)
class MotorParams:
    """One wheel's DC gearmotor and its driver (both wheels use the same).

    Parameters
    ----------
    supply_voltage : float
        Battery voltage ``V_s`` at no load (V), > 0. Full duty applies it.
    resistance : float
        Armature resistance ``R`` (ohm), > 0, including driver and wiring.
    inductance : float
        Armature inductance ``L`` (H), >= 0. 0: the current follows the voltage
        instantly (algebraic); > 0: the current is a state with time constant L/R.
    torque_constant : float
        ``K_t`` (N m/A) at the motor shaft, > 0.
    back_emf_constant : float
        ``K_b`` (V s/rad) at the motor shaft, > 0. Equal to K_t in SI units for an ideal
        motor; datasheets and identified models (the NXT's) often differ.
    gear_efficiency : float
        ``eta`` in (0, 1]: fraction of the power that passes the gearbox.
    coulomb_friction : float
        ``tau_c`` (N m), >= 0: the motor's and gearbox's dry friction referred to the
        motor shaft (``K_t`` times the no-load current).
    coulomb_speed : float
        ``w_c`` (rad/s at the motor shaft), > 0: the friction is ``tau_c tanh(w / w_c)``,
        a sign function smoothed over this speed (no stiction).
    deadband_voltage : float
        ``V_db`` (V), in [0, V_s): the driver applies nothing below this command and
        ``sign(v) (|v| - V_db)`` above (a duty deadband of ``V_db / V_s``).
    current_limit : float
        ``I_max`` (A), > 0 or ``inf``: the driver keeps ``|i| <= I_max``.
    supply_resistance : float
        ``R_s`` (ohm), in [0, R/2): battery internal resistance; the bus voltage sags by
        ``R_s i_bus``. The bound keeps the sag's fixed point a contraction.
    """

    supply_voltage: float
    resistance: float
    torque_constant: float
    back_emf_constant: float
    inductance: float = 0.0
    gear_efficiency: float = 1.0
    coulomb_friction: float = 0.0
    coulomb_speed: float = 1.0
    deadband_voltage: float = 0.0
    current_limit: float = math.inf
    supply_resistance: float = 0.0

    def __post_init__(self) -> None:
        o = "MotorParams"
        c = real_number
        for name in ("supply_voltage", "resistance", "torque_constant", "back_emf_constant",
                     "coulomb_speed"):  # fmt: skip
            object.__setattr__(self, name, c(o, name, getattr(self, name), lo=0.0, lo_open=True))
        for name in ("inductance", "coulomb_friction"):
            object.__setattr__(self, name, c(o, name, getattr(self, name), lo=0.0))
        eta = c(o, "gear_efficiency", self.gear_efficiency, lo=0.0, lo_open=True, hi=1.0)
        object.__setattr__(self, "gear_efficiency", eta)
        limit = c(o, "current_limit", self.current_limit, lo=0.0, lo_open=True, finite=False,
                  unit="A", why="inf: no limit")  # fmt: skip
        object.__setattr__(self, "current_limit", limit)
        vdb = c(o, "deadband_voltage", self.deadband_voltage, lo=0.0,
                hi=self.supply_voltage, hi_open=True)  # fmt: skip
        object.__setattr__(self, "deadband_voltage", vdb)
        rs = c(o, "supply_resistance", self.supply_resistance, lo=0.0,
               hi=0.5 * self.resistance, hi_open=True)  # fmt: skip
        object.__setattr__(self, "supply_resistance", rs)

    def to_array(self) -> np.ndarray:
        """Pack into the float64 layout of the kernels (``MOTOR_LAYOUT``)."""
        return np.array([getattr(self, n) for n in MOTOR_LAYOUT], dtype=np.float64)

    def replace(self, **changes) -> MotorParams:
        """Return a copy with some fields changed (validated again)."""
        unknown = set(changes) - {f.name for f in fields(self)}
        if unknown:
            allowed = ", ".join(f.name for f in fields(self))
            raise ParameterError(
                f"MotorParams has no field(s) {sorted(unknown)}; allowed: {allowed}"
            )
        return replace(self, **changes)

    def as_dict(self) -> dict[str, float]:
        """Return the fields as a ``{name: value}`` dict (SI units)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @property
    def ideal(self) -> MotorParams:
        """The same motor without friction, deadband, current limit, sag or gear loss."""
        return self.replace(gear_efficiency=1.0, coulomb_friction=0.0, deadband_voltage=0.0,
                            current_limit=math.inf, supply_resistance=0.0)  # fmt: skip

    def stall_torque(self, gear_ratio: float) -> float:
        """Return the wheel torque (N m) of each motor at full duty against stalled wheels.

        Both motors run at full duty; deadband, current limit, sag and gear efficiency are
        included.
        """
        return float(drive(self, gear_ratio, (1.0, 1.0), (0.0, 0.0)).torque[0])


# --------------------------------------------------------------------------------------
# Public wrappers


@dataclass(frozen=True)
class DriveOutput:
    """What both motors do at one instant (arrays of shape (2,): right, left).

    ``torque`` wheel torques (N m); ``current`` (A); ``current_rate`` (A/s, zeros when
    L = 0); ``terminal_voltage`` (V); ``bus_voltage`` (V, scalar).
    """

    torque: np.ndarray
    current: np.ndarray
    current_rate: np.ndarray
    terminal_voltage: np.ndarray
    bus_voltage: float


def _motor_array(motor: MotorParams) -> np.ndarray:
    if not isinstance(motor, MotorParams):
        raise ParameterError(f"motor must be a MotorParams, got {type(motor).__name__}")
    return motor.to_array()


def _gear(gear_ratio) -> float:
    if isinstance(gear_ratio, RobotParams):
        return gear_ratio.gear_ratio
    return real_number("drive", "gear_ratio", gear_ratio, lo=0.0, lo_open=True)


def _pair(value, name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (2,):
        raise ParameterError(f"{name} must have shape (2,) [right, left], got {arr.shape}")
    return arr


def drive(
    motor: MotorParams, gear_ratio: float | RobotParams, duty, shaft_speed, current=(0.0, 0.0)
) -> DriveOutput:
    """Wheel torques of both motors (see the module docstring and ``docs/motor.md``).

    Parameters
    ----------
    motor : MotorParams
    gear_ratio : float or RobotParams
        N (motor turns per wheel turn relative to the body), or the robot to take it from.
    duty : array_like, shape (2,)
        PWM commands in [-1, 1] (clipped), right and left.
    shaft_speed : array_like, shape (2,)
        Motor shaft speeds ``N (psi_i' - theta')`` (rad/s); see :func:`shaft_speeds`.
    current : array_like, shape (2,)
        Current states (A), used only when ``motor.inductance > 0``.
    """
    Mp = _motor_array(motor)
    d = _pair(duty, "duty")
    w = _pair(shaft_speed, "shaft_speed")
    i = _pair(current, "current")
    out = kernels.drive(Mp, _gear(gear_ratio), d[0], d[1], w[0], w[1], i[0], i[1])
    return DriveOutput(
        torque=np.array(out[0:2]),
        current=np.array(out[2:4]),
        current_rate=np.array(out[4:6]),
        terminal_voltage=np.array(out[7:9]),
        bus_voltage=float(out[6]),
    )


def shaft_speeds(params: RobotParams, state) -> np.ndarray:
    """Motor shaft speeds ``N (psi_i' - theta')`` (rad/s) of a model state (6 or 8)."""
    s = np.asarray(state, dtype=np.float64)
    k = params.b / params.r
    return np.array(kernels.shaft_speeds(params.gear_ratio, k, s[3], s[4], s[5]))


def drive_power_balance(
    motor: MotorParams, gear_ratio: float | RobotParams, duty, shaft_speed, current=(0.0, 0.0)
) -> dict[str, np.ndarray | float]:
    """Where the electrical power goes, per wheel (W; arrays (2,), right and left).

    ``supply`` = ``supply_loss`` + sum over wheels of ``electrical``, and per wheel
    ``electrical`` = ``copper`` + ``magnetic`` + ``emf_mismatch`` + ``friction`` +
    ``gear_loss`` + ``mechanical``:

    - ``supply`` = ``V_s i_bus`` (battery), ``supply_loss`` = ``R_s i_bus^2``;
    - ``electrical`` = ``v i`` (terminal), ``copper`` = ``R i^2``,
      ``magnetic`` = ``d/dt (1/2 L i^2) = L i i'``;
    - ``emf_mismatch`` = ``(K_b - K_t) i w``: zero for a motor with K_b = K_t (SI);
    - ``friction`` = ``tau_c tanh(w / w_c) w`` >= 0, ``gear_loss`` >= 0;
    - ``mechanical`` = ``u w / N`` = ``u (psi_i' - theta')``, the input power of the
      robot model (:func:`mwip.plant.model.power_balance`).
    """
    Mp = _motor_array(motor)
    N = _gear(gear_ratio)
    out = drive(motor, N, duty, shaft_speed, current)
    w = _pair(shaft_speed, "shaft_speed")
    i = out.current
    di = out.current_rate
    v = out.terminal_voltage
    tau_in = np.array([kernels.gear_input_torque(Mp, i[j], w[j]) for j in range(2)])
    mech = out.torque * w / N
    bus_current = float(np.sum(v * i)) / out.bus_voltage
    return {
        "supply": motor.supply_voltage * bus_current,
        "supply_loss": motor.supply_resistance * bus_current**2,
        "electrical": v * i,
        "copper": motor.resistance * i**2,
        "magnetic": motor.inductance * i * di,
        "emf_mismatch": (motor.back_emf_constant - motor.torque_constant) * i * w,
        "friction": motor.coulomb_friction * np.tanh(w / motor.coulomb_speed) * w,
        "gear_loss": tau_in * w - mech,
        "mechanical": mech,
    }


def torque_to_duty(
    motor: MotorParams, gear_ratio: float | RobotParams, torque, wheel_rate
) -> np.ndarray:
    """Convert wheel torques to duties as the firmware does.

    The duty for wheel torques ``torque`` (N m) at measured wheel rates relative to the
    body ``wheel_rate`` (rad/s, the encoder rates ``phi_i'``), from the NOMINAL motor
    ``motor``: ``V = R u / (N K_t eta) + K_b N w_rel`` when driving (the efficiency
    multiplies when braking), friction and deadband compensated, clipped to [-1, 1].
    Exact inverse of :func:`drive` for ``L = 0`` without sag or current limit.
    """
    Mn = _motor_array(motor)
    N = _gear(gear_ratio)
    u = _pair(torque, "torque")
    w = _pair(wheel_rate, "wheel_rate")
    return np.array([kernels.torque_to_duty(Mn, N, u[j], w[j]) for j in range(2)])
