"""Driving commands: forward speed and yaw rate as piecewise-linear profiles of time.

A :class:`CommandProfile` is a list of knots ``(t_i, v_i, omega_i)``: forward speed
``v_d`` (m/s, along the heading) and yaw rate ``omega_d`` (rad/s), linear between knots
(a ramp), constant before the first and after the last knot (a hold). Two knots at the
same time are a step: the value jumps there (the later knot holds from that time on).

The sampled loop hands the profile's value at each sampling instant ``t = k Ts`` to the
controller (:func:`mwip.sim.inputs.loop_inputs`); position hold is the profile that is
zero everywhere (:meth:`CommandProfile.hold`).

A command must be one the robot can reach: :func:`command_bounds` derives, from the
equations of motion (1), the fastest steady forward speed and yaw rate, and
:class:`~mwip.sim.scenario.Scenario` refuses a command beyond them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mwip._validate import real_number
from mwip.errors import ParameterError
from mwip.plant.motor import MotorParams
from mwip.plant.params import RobotParams

__all__ = ["CommandProfile", "COMMAND_NAMES", "CommandBounds", "command_bounds"]

#: Components of a sampled command row, in order.
COMMAND_NAMES = ("v_d", "omega_d")
#: Most knots one profile may have (a profile is a drive plan, not a recorded signal).
MAX_KNOTS = 100_000


@dataclass(frozen=True)
class CommandProfile:
    """Piecewise-linear forward-speed and yaw-rate command.

    Parameters
    ----------
    time_s : sequence of float
        Knot times (s), non-decreasing, the first >= 0; a time may repeat once (a step).
    speed_m_per_s : sequence of float
        Forward speed ``v_d`` at the knots (m/s).
    yaw_rate_rad_per_s : sequence of float
        Yaw rate ``omega_d`` at the knots (rad/s).
    """

    time_s: tuple[float, ...] = (0.0,)
    speed_m_per_s: tuple[float, ...] = (0.0,)
    yaw_rate_rad_per_s: tuple[float, ...] = (0.0,)

    def __post_init__(self) -> None:
        columns = {}
        for name, unit in (("time_s", "s"), ("speed_m_per_s", "m/s"),
                           ("yaw_rate_rad_per_s", "rad/s")):  # fmt: skip
            raw = getattr(self, name)
            if isinstance(raw, (str, bytes)) or not hasattr(raw, "__len__"):
                raise ParameterError(
                    f"CommandProfile.{name} = {raw!r}: must be a sequence of numbers ({unit})"
                )
            columns[name] = tuple(
                real_number("CommandProfile", f"{name}[{i}]", v, unit=unit)
                for i, v in enumerate(raw)
            )
            object.__setattr__(self, name, columns[name])
        t = columns["time_s"]
        n = len(t)
        if not 1 <= n <= MAX_KNOTS:
            raise ParameterError(f"CommandProfile.time_s has {n} knots: must have 1 to {MAX_KNOTS}")
        for name in ("speed_m_per_s", "yaw_rate_rad_per_s"):
            if len(columns[name]) != n:
                raise ParameterError(
                    f"CommandProfile.{name} has {len(columns[name])} values: must have one "
                    f"per knot of time_s ({n})"
                )
        if t[0] < 0.0:
            raise ParameterError(f"CommandProfile.time_s[0] = {t[0]!r}: must be >= 0 s")
        for i in range(1, n):
            if t[i] < t[i - 1]:
                raise ParameterError(
                    f"CommandProfile.time_s[{i}] = {t[i]!r}: must be >= time_s[{i - 1}] = "
                    f"{t[i - 1]!r} s (non-decreasing)"
                )
            if i >= 2 and t[i] == t[i - 1] == t[i - 2]:
                raise ParameterError(
                    f"CommandProfile.time_s[{i}] = {t[i]!r}: a time may appear at most twice "
                    "(a step)"
                )

    # --- constructors --------------------------------------------------------------
    @classmethod
    def hold(cls) -> CommandProfile:
        """Stand still: v_d = 0, omega_d = 0 (position hold)."""
        return cls()

    @classmethod
    def from_segments(cls, segments, *, start=(0.0, 0.0)) -> CommandProfile:
        """Build from segments ``(kind, duration_s, v_end, omega_end)`` in order.

        ``kind`` is ``"ramp"`` (linear to the end values over ``duration_s``), ``"step"``
        (jump to the end values, then hold them for ``duration_s``) or ``"hold"`` (keep
        the current values for ``duration_s``; the end values must equal them or be None).
        """
        t, v, w = [0.0], [float(start[0])], [float(start[1])]
        for i, seg in enumerate(segments):
            try:
                kind, dur, v1, w1 = seg
            except (TypeError, ValueError):
                raise ParameterError(
                    f"CommandProfile segment #{i + 1} = {seg!r}: must be (kind, duration_s, "
                    "v_end_m_per_s, omega_end_rad_per_s)"
                ) from None
            dur = real_number("CommandProfile", f"segment[{i}].duration_s", dur, lo=0.0,
                              unit="s")  # fmt: skip
            if kind == "hold":
                t.append(t[-1] + dur)
                v.append(v[-1])
                w.append(w[-1])
            elif kind == "ramp":
                t.append(t[-1] + dur)
                v.append(v1)
                w.append(w1)
            elif kind == "step":
                t += [t[-1], t[-1] + dur]
                v += [v1, v1]
                w += [w1, w1]
            else:
                raise ParameterError(
                    f"CommandProfile segment #{i + 1} kind = {kind!r}: choose 'ramp', 'step' "
                    "or 'hold'"
                )
        return cls(tuple(t), tuple(v), tuple(w))

    # --- use -----------------------------------------------------------------------
    def sample(self, t) -> np.ndarray:
        """Return the command at times ``t`` (s), shape (len(t), 2).

        The columns are ``v_d`` (m/s) and ``omega_d`` (rad/s). At a step time the later value
        applies.
        """
        t = np.atleast_1d(np.asarray(t, dtype=np.float64))
        knots = np.asarray(self.time_s)
        out = np.empty((t.size, 2))
        # Index of the last knot at or before t (the later knot of a step).
        i = np.searchsorted(knots, t, side="right") - 1
        n = knots.size
        for col, values in enumerate((self.speed_m_per_s, self.yaw_rate_rad_per_s)):
            vals = np.asarray(values)
            lo = np.clip(i, 0, n - 1)
            hi = np.clip(i + 1, 0, n - 1)
            t0 = knots[lo]
            t1 = knots[hi]
            span = t1 - t0
            with np.errstate(invalid="ignore", divide="ignore"):
                frac = np.where(span > 0.0, (t - t0) / np.where(span > 0, span, 1.0), 0.0)
            frac = np.where(i < 0, 0.0, np.clip(frac, 0.0, 1.0))
            out[:, col] = vals[lo] + frac * (vals[hi] - vals[lo])
        return out

    @property
    def is_zero(self) -> bool:
        """Whether the command is zero everywhere (position hold)."""
        return not any(self.speed_m_per_s) and not any(self.yaw_rate_rad_per_s)

    def to_toml(self) -> str:
        """Write the ``[command]`` table of a scenario file."""

        def arr(values):
            return "[" + ", ".join(repr(float(v)) for v in values) + "]"

        return (
            "[command]\n"
            f"time_s = {arr(self.time_s)}\n"
            f"speed_m_per_s = {arr(self.speed_m_per_s)}\n"
            f"yaw_rate_rad_per_s = {arr(self.yaw_rate_rad_per_s)}\n"
        )

    @property
    def end_time(self) -> float:
        """Time of the last knot (s)."""
        return self.time_s[-1]

    def check_within(self, bounds: CommandBounds, where: str = "CommandProfile") -> None:
        """Refuse a knot whose speed or yaw rate the robot cannot reach.

        Parameters
        ----------
        bounds : CommandBounds
            The robot's reachable speed and yaw rate (:func:`command_bounds`).
        where : str
            What the profile is, for the error (``"Scenario.command"``).

        Raises
        ------
        ParameterError
            Naming the knot, its value, the allowed range and why.
        """
        for name, limit, unit, why in (
            ("speed_m_per_s", bounds.speed_m_per_s, "m/s", bounds.speed_why),
            ("yaw_rate_rad_per_s", bounds.yaw_rate_rad_per_s, "rad/s", bounds.yaw_rate_why),
        ):
            for i, value in enumerate(getattr(self, name)):
                if abs(value) > limit:
                    raise ParameterError(
                        f"{where}.{name}[{i}] = {value!r} {unit}: must be within "
                        f"[-{limit:.4g}, {limit:.4g}] {unit}, {why}"
                    )


@dataclass(frozen=True)
class CommandBounds:
    """The fastest steady forward speed and yaw rate a robot can reach, and why.

    Parameters
    ----------
    speed_m_per_s : float
        Bound on ``|v_d|`` (m/s; inf: none).
    yaw_rate_rad_per_s : float
        Bound on ``|omega_d|`` (rad/s; inf: none).
    speed_why : str
        What sets the speed bound, for an error message.
    yaw_rate_why : str
        What sets the yaw-rate bound.
    """

    speed_m_per_s: float
    yaw_rate_rad_per_s: float
    speed_why: str
    yaw_rate_why: str


def command_bounds(
    params: RobotParams,
    torque_limit: float,
    *,
    slope: float = 0.0,
    motor: MotorParams | None = None,
) -> CommandBounds:
    """Return the fastest steady speed and yaw rate the robot can hold.

    From (1) in steady motion (constant ``psi'`` or ``alpha'``, constant tilt,
    ``theta' = 0``). Driving straight, the psi row gives
    ``2 (Dw + Db) psi' = u_r + u_l - (mb + 2 mw) g r sin(slope)``: each wheel's torque
    ``|u| <= torque_limit`` and gravity on the slope, helping downhill, bound the wheel
    rate, and ``v = r psi'``. Turning in place, the alpha row gives
    ``2 (b/r)^2 (Dw + Db) alpha' = (b/r)(u_r - u_l)``, so
    ``|alpha'| <= r torque_limit / (b (Dw + Db))``. With DC motors the wheel turns
    relative to the body at most at the motor's no-load speed over the gear,
    ``V_s / (K_b N)``, which bounds ``psi'`` and ``(b/r) alpha'`` too. A bound is
    infinite when nothing sets it (no friction, no torque limit and no motor). The bounds
    are each at the other command zero; the fall angle (the lean that balances wheel
    friction, ``Gb sin(theta) = 2 Dw psi'``) and a motor's torque falling with speed
    make the reachable set smaller, so a command within the bounds may still not be met.

    Parameters
    ----------
    params : RobotParams
        The robot.
    torque_limit : float
        Actuator limit per wheel (N m; inf for none).
    slope : float
        Ground inclination (rad).
    motor : MotorParams, optional
        The DC gearmotor of each wheel.

    Returns
    -------
    CommandBounds
        The bounds and what sets them.
    """
    friction = params.Dw + params.Db
    weight = (params.mb + 2.0 * params.mw) * params.g
    gravity = weight * params.r * abs(math.sin(slope))
    torque_rate = (2.0 * torque_limit + gravity) / (2.0 * friction) if friction > 0 else math.inf
    speed = params.r * torque_rate
    yaw = params.r * torque_limit / (params.b * friction) if friction > 0 else math.inf
    on_slope = f" and gravity on the {math.degrees(slope):g} deg slope" if slope else ""
    speed_why = (
        f"the steady speed at which the wheels' viscous friction (Dw + Db = {friction:g} "
        f"N m s) takes the torque limit {torque_limit:g} N m per wheel{on_slope} "
        "(mwip.sim.profiles.command_bounds)"
    )
    yaw_why = (
        f"the steady yaw rate at which the wheels' viscous friction (Dw + Db = {friction:g} "
        f"N m s) takes the torque limit {torque_limit:g} N m per wheel "
        "(mwip.sim.profiles.command_bounds)"
    )
    if motor is not None:
        no_load = motor.supply_voltage / (motor.back_emf_constant * params.gear_ratio)
        if params.r * no_load < speed:
            speed = params.r * no_load
            speed_why = (
                f"the wheel speed at the motors' no-load speed {no_load:.4g} rad/s (supply "
                f"{motor.supply_voltage:g} V / K_b / gear ratio {params.gear_ratio:g}) "
                "(mwip.sim.profiles.command_bounds)"
            )
        if params.r / params.b * no_load < yaw:
            yaw = params.r / params.b * no_load
            yaw_why = (
                f"the yaw rate at which the wheels turn at the motors' no-load speed "
                f"{no_load:.4g} rad/s (mwip.sim.profiles.command_bounds)"
            )
    return CommandBounds(speed, yaw, speed_why, yaw_why)
