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

The ``_``-prefixed functions are scalar numba kernels (``cache=True``) with explicit
state (the two currents when ``L > 0``); ``Mp`` is :meth:`MotorParams.to_array`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

import numpy as np
from numba import njit

from mwip._validate import real_number
from mwip.errors import ParameterError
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

MOTOR_LAYOUT = (
    "supply_voltage", "resistance", "inductance", "torque_constant", "back_emf_constant",
    "gear_efficiency", "coulomb_friction", "coulomb_speed", "deadband_voltage",
    "current_limit", "supply_resistance",
)  # fmt: skip
(
    I_VS, I_RES, I_IND, I_KT, I_KB, I_ETA, I_TC, I_WC, I_VDB, I_IMAX, I_RS,
) = range(len(MOTOR_LAYOUT))  # fmt: skip

# The supply-sag fixed point: stop when the bus voltage moves by less than this fraction
# of the supply voltage (it contracts by 2 R_s / R < 1 per pass, see MotorParams).
_SAG_RTOL = 1e-14
_SAG_MAX_ITER = 200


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
        """A copy with some fields changed (validated again)."""
        unknown = set(changes) - {f.name for f in fields(self)}
        if unknown:
            allowed = ", ".join(f.name for f in fields(self))
            raise ParameterError(
                f"MotorParams has no field(s) {sorted(unknown)}; allowed: {allowed}"
            )
        return replace(self, **changes)

    def as_dict(self) -> dict[str, float]:
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @property
    def ideal(self) -> MotorParams:
        """The same motor without friction, deadband, current limit, sag or gear loss."""
        return self.replace(gear_efficiency=1.0, coulomb_friction=0.0, deadband_voltage=0.0,
                            current_limit=math.inf, supply_resistance=0.0)  # fmt: skip

    def stall_torque(self, gear_ratio: float) -> float:
        """Wheel torque (N m) of each motor when both run at full duty against stalled
        wheels: deadband, current limit, sag and gear efficiency included."""
        return float(drive(self, gear_ratio, (1.0, 1.0), (0.0, 0.0)).torque[0])


# --------------------------------------------------------------------------------------
# Kernels


@njit(cache=True)
def _effective_duty(Mp, duty):
    """Duty clipped to [-1, 1] with the deadband removed."""
    d = min(max(duty, -1.0), 1.0)
    a = abs(d) - Mp[I_VDB] / Mp[I_VS]
    if a <= 0.0:
        return 0.0
    return a if d > 0.0 else -a


@njit(cache=True)
def _wheel_electrics(Mp, d, v_bus, w, i_state):
    """One motor at bus voltage ``v_bus``: (current, current rate, terminal voltage,
    bus current).

    With ``L = 0`` the current is algebraic and ``i_state`` is ignored; with ``L > 0`` it
    is ``i_state``. At the current limit the driver lowers the terminal voltage to hold
    the current (``L = 0``: ``i = +-I_max``; ``L > 0``: ``i' = 0`` while pushing outward).
    """
    R = Mp[I_RES]
    L = Mp[I_IND]
    imax = Mp[I_IMAX]
    emf = Mp[I_KB] * w
    v = d * v_bus
    limited = False
    if L == 0.0:
        i = (v - emf) / R
        di = 0.0
        if i > imax or i < -imax:
            i = imax if i > 0.0 else -imax
            limited = True
    else:
        i = i_state
        di = (v - R * i - emf) / L
        if (i >= imax and di > 0.0) or (i <= -imax and di < 0.0):
            di = 0.0
            limited = True
    if limited:
        # The driver chops: terminal voltage R i + K_b w, duty v / v_bus; the bridge
        # passes power unchanged, v_bus i_bus = v i.
        v = R * i + emf
        return i, di, v, v * i / v_bus
    return i, di, v, d * i


@njit(cache=True)
def _drive(Mp, N, duty_r, duty_l, w_r, w_l, i_r, i_l):
    """Both motors on one supply.

    Parameters: duties (commands in [-1, 1]), motor shaft speeds ``w = N (psi_i' -
    theta')`` (rad/s), current states (A; used only when ``L > 0``).

    Returns ``(u_r, u_l, i_r, i_l, di_r, di_l, v_bus, v_r, v_l)``: wheel torques (N m),
    currents (A), current rates (A/s; 0 when ``L = 0``), bus and terminal voltages (V).
    """
    d_r = _effective_duty(Mp, duty_r)
    d_l = _effective_duty(Mp, duty_l)
    Vs = Mp[I_VS]
    Rs = Mp[I_RS]
    v_bus = Vs
    a_r = _wheel_electrics(Mp, d_r, v_bus, w_r, i_r)
    a_l = _wheel_electrics(Mp, d_l, v_bus, w_l, i_l)
    if Rs > 0.0:
        # v_bus = Vs - Rs i_bus(v_bus): a contraction (factor <= 2 Rs / R < 1).
        for _ in range(_SAG_MAX_ITER):
            v_new = Vs - Rs * (a_r[3] + a_l[3])
            done = abs(v_new - v_bus) <= _SAG_RTOL * Vs
            v_bus = v_new
            a_r = _wheel_electrics(Mp, d_r, v_bus, w_r, i_r)
            a_l = _wheel_electrics(Mp, d_l, v_bus, w_l, i_l)
            if done:
                break
    u_r = _wheel_torque(Mp, N, a_r[0], w_r)
    u_l = _wheel_torque(Mp, N, a_l[0], w_l)
    return u_r, u_l, a_r[0], a_l[0], a_r[1], a_l[1], v_bus, a_r[2], a_l[2]


@njit(cache=True)
def _gear_input_torque(Mp, i, w):
    """Torque into the gearbox: electromagnetic torque minus Coulomb friction."""
    return Mp[I_KT] * i - Mp[I_TC] * math.tanh(w / Mp[I_WC])


@njit(cache=True)
def _wheel_torque(Mp, N, i, w):
    """Wheel torque from current ``i`` at shaft speed ``w``, gear efficiency by direction
    of the power flow."""
    tau_in = _gear_input_torque(Mp, i, w)
    if tau_in * w >= 0.0:  # the motor drives the wheel
        return N * Mp[I_ETA] * tau_in
    return N * tau_in / Mp[I_ETA]  # the wheel drives the motor


@njit(cache=True)
def _shaft_speeds(N, k, psi_dot, theta_dot, alpha_dot):
    """Motor shaft speeds ``N (psi_i' - theta')``, ``k = b / r``; the same on a slope
    (the tilt shift cancels in psi_i - theta, docs/slope.md)."""
    return (
        N * (psi_dot + k * alpha_dot - theta_dot),
        N * (psi_dot - k * alpha_dot - theta_dot),
    )


@njit(cache=True)
def _torque_to_duty(Mn, N, u, w_rel):
    """Firmware conversion: the duty that makes the NOMINAL motor ``Mn`` deliver wheel
    torque ``u`` (N m) at the measured wheel rate relative to the body ``w_rel`` (rad/s).

    Inverts ``_wheel_torque`` and the current law for ``L = 0`` without sag or current
    limit: gear efficiency by power direction, Coulomb friction and deadband
    compensated; clipped to [-1, 1].
    """
    w = N * w_rel
    eta = Mn[I_ETA]
    tau_in = u / (N * eta) if u * w >= 0.0 else u * eta / N
    i = (tau_in + Mn[I_TC] * math.tanh(w / Mn[I_WC])) / Mn[I_KT]
    v = Mn[I_RES] * i + Mn[I_KB] * w  # V = R u / (N K_t eta) + K_b N w_rel (motoring)
    d = v / Mn[I_VS]
    db = Mn[I_VDB] / Mn[I_VS]
    if d > 0.0:
        d += db
    elif d < 0.0:
        d -= db
    return min(max(d, -1.0), 1.0)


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
    out = _drive(Mp, _gear(gear_ratio), d[0], d[1], w[0], w[1], i[0], i[1])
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
    return np.array(_shaft_speeds(params.gear_ratio, k, s[3], s[4], s[5]))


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
    tau_in = np.array([_gear_input_torque(Mp, i[j], w[j]) for j in range(2)])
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
    """The firmware's duty for wheel torques ``torque`` (N m) at measured wheel rates
    relative to the body ``wheel_rate`` (rad/s, the encoder rates ``phi_i'``), from the
    NOMINAL motor ``motor``: ``V = R u / (N K_t eta) + K_b N w_rel`` when driving (the
    efficiency multiplies when braking), friction and deadband compensated, clipped to
    [-1, 1]. Exact inverse of :func:`drive` for ``L = 0`` without sag or current limit.
    """
    Mn = _motor_array(motor)
    N = _gear(gear_ratio)
    u = _pair(torque, "torque")
    w = _pair(wheel_rate, "wheel_rate")
    return np.array([_torque_to_duty(Mn, N, u[j], w[j]) for j in range(2)])
