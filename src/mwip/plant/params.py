"""Physical parameters of a mobile wheeled inverted pendulum (MWIP).

Primary parameters are stored; the paper's lumped constants (3) are derived from them on
demand, so they can never go stale.

Symbols follow Huang et al. (2015) and ``docs/equations.md``:

=================  ========  ==============================================================
field              unit      meaning
=================  ========  ==============================================================
``mb``             kg        body mass (chassis plus payload)
``mw``             kg        mass of ONE wheel
``r``              m         wheel radius
``b``              m         HALF the distance between the wheel contact points
``l``              m         distance from the axle to the body centre of mass
``g``              m/s^2     gravitational acceleration
``Ixx``            kg m^2    body roll inertia (forward axis) about the body CoM
``Iyy``            kg m^2    body pitch inertia (wheel axis) about the body CoM
``Izz``            kg m^2    body yaw inertia (long axis, vertical when upright) about the CoM
``Iwa``            kg m^2    inertia of one wheel about its axle
``Iwd``            kg m^2    inertia of one wheel about a diameter
``Dw``             N m s     viscous friction between wheel and ground (per wheel)
``Db``             N m s     viscous friction between body and wheel (per motor bearing)
``rotor_inertia``  kg m^2    J_m: inertia of ONE motor rotor about its own axis (parallel
                             to the axle), not included in ``Iyy``; 0 leaves the paper's model
``gear_ratio``     1         N: motor shaft turns per wheel turn relative to the body (> 0)
=================  ========  ==============================================================

The rotor of motor i turns at ``N (psi_i - theta)`` relative to the body, so it adds
constants to the mass matrix (``docs/rotor.md``): ``2 J_m N^2`` to m11, ``2 J_m (1-N)^2``
to m22, ``2 J_m N^2 b^2/r^2`` to m33, and the constant coupling ``m12c = 2 J_m N (1-N)``
to the psi-theta entry, ``M12 = m12 cos(theta) + m12c``. With ``rotor_inertia = 0`` all
four are exactly zero and the constants are the paper's (3).
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from typing import Any

import numpy as np

from mwip._validate import real_number
from mwip.errors import ParameterError

__all__ = ["RobotParams", "BodyPart", "body_from_parts", "REFERENCE_LOAD", "PARAM_UNITS"]

_POSITIVE = ("mb", "mw", "r", "b", "l", "g", "Ixx", "Iyy", "Iwa", "Iwd", "gear_ratio")
_NON_NEGATIVE = ("Izz", "Dw", "Db", "rotor_inertia")
# Plausible ranges, upper bound per field. They span every wheeled inverted pendulum from
# a palm-sized toy (grams, millimetres) to a ride-on vehicle with some margin, and they
# keep every derived constant of (3) and every gain computed from them finite and far
# from overflow and underflow in float64 (b^2/r^2 <= 1e10, m11 <= 1e6, ...).
_MASS_RANGE = (1e-4, 1e4)  # kg
_LENGTH_RANGE = (1e-4, 10.0)  # m
_INERTIA_MAX = 1e4  # kg m^2
_FRICTION_MAX = 1e3  # N m s
_G_MAX = 100.0  # m/s^2 (about 10 g)
_RANGES = {
    "mb": (_MASS_RANGE, "kg"), "mw": (_MASS_RANGE, "kg"),
    "r": (_LENGTH_RANGE, "m"), "b": (_LENGTH_RANGE, "m"), "l": (_LENGTH_RANGE, "m"),
    "g": ((0.0, _G_MAX), "m/s^2"),
    "Ixx": ((0.0, _INERTIA_MAX), "kg m^2"), "Iyy": ((0.0, _INERTIA_MAX), "kg m^2"),
    "Izz": ((0.0, _INERTIA_MAX), "kg m^2"), "Iwa": ((0.0, _INERTIA_MAX), "kg m^2"),
    "Iwd": ((0.0, _INERTIA_MAX), "kg m^2"),
    "Dw": ((0.0, _FRICTION_MAX), "N m s"), "Db": ((0.0, _FRICTION_MAX), "N m s"),
    "rotor_inertia": ((0.0, _INERTIA_MAX), "kg m^2"), "gear_ratio": ((1e-3, 1e4), ""),
}  # fmt: skip
#: Unit of every field and derived constant of RobotParams (SI).
PARAM_UNITS = {name: unit for name, (_, unit) in _RANGES.items()} | {
    "m11": "kg m^2", "m12": "kg m^2", "m12c": "kg m^2", "m22": "kg m^2", "m33": "kg m^2",
    "Ibl": "kg m^2", "Gb": "N m",
}  # fmt: skip
_WHY = "plausible range for a wheeled inverted pendulum, see mwip.plant.params"
# Relative slack on the rigid-body triangle inequalities, so that a body built from
# point masses (which meets them with equality) is not rejected for round-off.
_TRIANGLE_RTOL = 1e-12


@dataclass(frozen=True)
class RobotParams:
    """Physical parameters of an MWIP (SI units, see the module docstring).

    Construction validates every field: finite; masses, lengths, ``g`` and inertias
    positive except ``Izz >= 0``; frictions and ``rotor_inertia`` non-negative;
    ``gear_ratio`` positive; body inertias satisfying the triangle inequalities of a
    rigid body; and within a plausible range (masses 1e-4 to 1e4 kg, lengths 1e-4 to
    10 m, inertias up to 1e4 kg m^2, frictions up to 1e3 N m s, g up to 100 m/s^2, gear
    ratios 1e-3 to 1e4), wide enough for any wheeled inverted pendulum from a palm-sized
    toy to a ride-on vehicle, and narrow enough that every derived constant and every
    gain designed from them stays finite. A bad value raises
    :class:`mwip.errors.ParameterError` (a ValueError) that names the field, the value
    and the rule.
    """

    mb: float
    mw: float
    r: float
    b: float
    l: float
    g: float
    Ixx: float
    Iyy: float
    Izz: float
    Iwa: float
    Iwd: float
    Dw: float
    Db: float
    rotor_inertia: float = 0.0
    gear_ratio: float = 1.0

    def __post_init__(self) -> None:
        for f in fields(self):
            (lo, hi), unit = _RANGES[f.name]
            positive = f.name in _POSITIVE
            value = real_number("RobotParams", f.name, getattr(self, f.name))
            if value < 0.0 or (positive and value == 0.0):
                sign = "> 0" if positive else ">= 0"
                raise ParameterError(f"RobotParams.{f.name} = {value!r}: must be {sign} {unit}")
            if not lo <= value <= hi:
                raise ParameterError(
                    f"RobotParams.{f.name} = {value!r}: outside the plausible range "
                    f"[{lo:g}, {hi:g}] {unit} ({_WHY})"
                )
            object.__setattr__(self, f.name, value)
        inertia = {"Ixx": self.Ixx, "Iyy": self.Iyy, "Izz": self.Izz}
        for name, value in inertia.items():
            others = [v for k, v in inertia.items() if k != name]
            bound = sum(others)
            if value > bound * (1.0 + _TRIANGLE_RTOL):
                o1, o2 = (k for k in inertia if k != name)
                raise ParameterError(
                    f"RobotParams.{name} = {value!r}: a rigid body needs "
                    f"{name} <= {o1} + {o2} = {bound!r} (triangle inequality)"
                )

    # --- the paper's constants (3), general-inertia form (docs/equations.md, "Body inertia")
    @property
    def m11(self) -> float:
        """``(mb + 2 mw) r^2 + 2 Iwa`` (3), plus ``2 J_m N^2`` (rotors, docs/rotor.md)."""
        return (
            (self.mb + 2.0 * self.mw) * self.r**2
            + 2.0 * self.Iwa
            + 2.0 * self.rotor_inertia * self.gear_ratio**2
        )

    @property
    def m12(self) -> float:
        """``mb l r`` (3)."""
        return self.mb * self.l * self.r

    @property
    def m12c(self) -> float:
        """``2 J_m N (1 - N)``: the constant part of M12 = m12 cos(theta) + m12c.

        From the rotors (docs/rotor.md); zero without rotor inertia or with N = 1.
        """
        return 2.0 * self.rotor_inertia * self.gear_ratio * (1.0 - self.gear_ratio)

    @property
    def m22(self) -> float:
        """``mb l^2 + Iyy`` (3), with the paper's Iyyb = Iyy, plus ``2 J_m (1 - N)^2``.

        The last term is the rotors' (docs/rotor.md).
        """
        return (
            self.mb * self.l**2 + self.Iyy + 2.0 * self.rotor_inertia * (1.0 - self.gear_ratio) ** 2
        )

    @property
    def Ibl(self) -> float:
        """``Ixx - Izz + mb l^2``; the paper's ``Izzb + mb l^2`` (3) when Izz = 0."""
        return self.Ixx - self.Izz + self.mb * self.l**2

    @property
    def m33(self) -> float:
        """``2 Iwd + (2 b^2 / r^2)(Iwa + mw r^2 + J_m N^2) + Izz``.

        The paper's (3) when Izz = 0 and J_m = 0 (rotor term: docs/rotor.md).
        """
        return (
            2.0 * self.Iwd
            + 2.0 * self.b**2 / self.r**2 * (self.Iwa + self.mw * self.r**2)
            + self.Izz
            + 2.0 * self.b**2 / self.r**2 * self.rotor_inertia * self.gear_ratio**2
        )

    @property
    def Gb(self) -> float:
        """``mb g l`` (3)."""
        return self.mb * self.g * self.l

    @property
    def total_mass(self) -> float:
        """Body plus both wheels, kg."""
        return self.mb + 2.0 * self.mw

    def replace(self, **changes: float) -> RobotParams:
        """Return a copy with some fields changed (validated again)."""
        unknown = set(changes) - {f.name for f in fields(self)}
        if unknown:
            allowed = ", ".join(f.name for f in fields(self))
            raise ParameterError(
                f"RobotParams has no field(s) {sorted(unknown)}; allowed: {allowed}"
            )
        return replace(self, **changes)

    def as_dict(self) -> dict[str, float]:
        """Return the fields as a ``{name: value}`` dict (SI units)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}

    def to_array(self) -> np.ndarray:
        """Pack into the float64 layout used by the compiled kernels (see ``PARAM_LAYOUT``)."""
        return np.array([getattr(self, name) for name in PARAM_LAYOUT], dtype=np.float64)

    @classmethod
    def reference(cls) -> RobotParams:
        """Return the project's reference robot (Case 0, including the 0.35 kg test load).

        The paper's Table II is lost; this robot is chosen so that the paper's printed
        LQR gains stabilise it and an LQR designed with the paper's weights lands near
        them: a 0.18 x 0.08 x 0.16 m box-like body, solid-disc wheels.
        """
        return cls(
            mb=1.5,
            mw=0.15,
            r=0.05,
            b=0.09,
            l=0.08,
            g=9.81,
            Ixx=7.3e-3,
            Iyy=4.0e-3,
            Izz=4.9e-3,
            Iwa=1.875e-4,
            Iwd=9.375e-5,
            Dw=2.0e-3,
            Db=2.0e-3,
        )

    def with_body(self, body: BodyPart) -> RobotParams:
        """Return the same wheels and friction with another body (mass, CoM height, inertias)."""
        return self.replace(mb=body.mass, l=body.height, Ixx=body.Ixx, Iyy=body.Iyy, Izz=body.Izz)

    @property
    def body(self) -> BodyPart:
        """The body (above the axle) as a :class:`BodyPart`."""
        return BodyPart(self.mb, self.l, self.Ixx, self.Iyy, self.Izz)


# Order of the values in RobotParams.to_array(); derived constants follow the primaries.
# The rotor fields came later and are appended, so the first 19 indices never moved.
PARAM_LAYOUT = (
    "mb", "mw", "r", "b", "l", "g", "Ixx", "Iyy", "Izz", "Iwa", "Iwd", "Dw", "Db",
    "m11", "m12", "m22", "m33", "Ibl", "Gb",
    "rotor_inertia", "gear_ratio", "m12c",
)  # fmt: skip


@dataclass(frozen=True)
class BodyPart:
    """A rigid part of the body.

    Its mass (kg), CoM height above the axle (m), and its inertias about its own CoM
    (kg m^2; all zero for a point mass).

    Parts are assumed to have their CoMs on the body's long axis, with principal axes
    aligned with the body's.
    """

    mass: float
    height: float
    Ixx: float = 0.0
    Iyy: float = 0.0
    Izz: float = 0.0

    def __post_init__(self) -> None:
        for f in fields(self):
            rule: dict[str, Any] = {"lo": 0.0, "lo_open": True} if f.name == "mass" else {}
            if f.name in ("Ixx", "Iyy", "Izz"):
                rule = {"lo": 0.0}
            value = real_number("BodyPart", f.name, getattr(self, f.name), **rule)
            object.__setattr__(self, f.name, value)

    def __add__(self, other: BodyPart) -> BodyPart:
        return body_from_parts(self, other)

    def __sub__(self, other: BodyPart) -> BodyPart:
        """Return the part that, combined with ``other``, gives ``self`` (chassis = body - load)."""
        mass = self.mass - other.mass
        if mass <= 0.0:
            raise ParameterError(
                f"BodyPart subtraction: removing {other.mass!r} kg from {self.mass!r} kg "
                "leaves no mass"
            )
        height = (self.mass * self.height - other.mass * other.height) / mass
        # Parallel-axis theorem about the combined CoM (self.height), solved for the rest.
        shift = other.mass * (other.height - self.height) ** 2 + mass * (height - self.height) ** 2
        return BodyPart(
            mass=mass,
            height=height,
            Ixx=self.Ixx - other.Ixx - shift,
            Iyy=self.Iyy - other.Iyy - shift,
            Izz=self.Izz - other.Izz,
        )


def body_from_parts(*parts: BodyPart) -> BodyPart:
    """Combine rigid parts stacked on the body's long axis (parallel-axis theorem).

    Roll and pitch inertias gain ``m_i (h_i - l)^2`` about the combined CoM height ``l``;
    the yaw inertia (about the long axis) is the plain sum.
    """
    if not parts:
        raise ParameterError("body_from_parts needs at least one part")
    mass = sum(p.mass for p in parts)
    height = sum(p.mass * p.height for p in parts) / mass
    shift = sum(p.mass * (p.height - height) ** 2 for p in parts)
    return BodyPart(
        mass=mass,
        height=height,
        Ixx=sum(p.Ixx for p in parts) + shift,
        Iyy=sum(p.Iyy for p in parts) + shift,
        Izz=sum(p.Izz for p in parts),
    )


# The test load that the reference robot carries (paper, Sec. V-A: 0.35 kg in a
# container on the body), treated as a point mass 0.12 m above the axle.
REFERENCE_LOAD = BodyPart(mass=0.35, height=0.12)
