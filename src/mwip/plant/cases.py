"""The paper's experiment cases (Sec. V-B), with the project's reference robot.

The paper's Tables II-III (parameters of the robot and of Cases 0-2) are lost. The
project uses the reference robot of :meth:`RobotParams.reference` for Case 0 and builds
the others from it:

- the body is a chassis plus a test load; the chassis is the reference body minus the
  paper's 0.35 kg load, taken as a point mass 0.12 m above the axle;
- Case 1 puts a heavier, taller load on the same chassis: 0.8 kg at 0.18 m;
- Case 2 is the reference robot on a 5 degree slope, facing uphill.

In every case the controllers are designed on the NOMINAL parameters, which are always
the reference robot on flat ground: they do not know that the payload changed or that
there is a slope.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from mwip._validate import real_number
from mwip.errors import ParameterError
from mwip.plant.params import REFERENCE_LOAD, BodyPart, RobotParams

__all__ = ["Case", "CASES", "CHASSIS", "CASE1_LOAD", "get_case", "custom_case"]

#: The chassis: the reference body without its 0.35 kg test load.
CHASSIS: BodyPart = RobotParams.reference().body - REFERENCE_LOAD
#: Case 1's load: heavier and higher than the reference load (point mass).
CASE1_LOAD = BodyPart(mass=0.8, height=0.18)


@dataclass(frozen=True)
class Case:
    """A plant to run controllers on.

    Attributes
    ----------
    name : str
        Short identifier (``case0``).
    title : str
        One line for figures and tables.
    description : str
    plant : RobotParams
        TRUE parameters of the simulated robot.
    nominal : RobotParams
        What the controller designer assumes (always flat ground).
    slope : float
        Ground inclination (rad), robot facing uphill.
    """

    name: str
    title: str
    description: str
    plant: RobotParams
    nominal: RobotParams
    slope: float = 0.0

    def __post_init__(self) -> None:
        for name in ("plant", "nominal"):
            value = getattr(self, name)
            if not isinstance(value, RobotParams):
                raise ParameterError(
                    f"Case.{name} must be a RobotParams, got {type(value).__name__}"
                )
        slope = real_number(
            "Case", "slope", self.slope, lo=-math.pi / 2, hi=math.pi / 2, lo_open=True,
            hi_open=True, unit="rad",
        )  # fmt: skip
        object.__setattr__(self, "slope", slope)

    @property
    def slope_deg(self) -> float:
        """The ground inclination in degrees."""
        return math.degrees(self.slope)


def _cases() -> dict[str, Case]:
    reference = RobotParams.reference()
    heavy = reference.with_body(CHASSIS + CASE1_LOAD)
    return {
        "case0": Case(
            "case0",
            "Case 0: nominal robot",
            "The reference robot (chassis + 0.35 kg load at 0.12 m) on flat ground; the "
            "controllers' model is exact up to friction, which they do not model.",
            reference,
            reference,
        ),
        "case1": Case(
            "case1",
            "Case 1: heavier, taller load",
            "The same chassis with a 0.8 kg load at 0.18 m (body 1.95 kg, CoM 0.114 m); "
            "the controllers still assume the reference robot.",
            heavy,
            reference,
        ),
        "case2": Case(
            "case2",
            "Case 2: 5 degree slope",
            "The reference robot on a 5 degree slope, facing uphill; gravity along the "
            "slope is an unmodelled constant torque on the wheel row.",
            reference,
            reference,
            math.radians(5.0),
        ),
    }


CASES: dict[str, Case] = _cases()


def get_case(name: str) -> Case:
    """Return the case called ``name`` (``case0``, ``case1``, ``case2``).

    Parameters
    ----------
    name : str
        The case's name.

    Returns
    -------
    Case
        The case: true plant, nominal model and slope.
    """
    try:
        return CASES[name]
    except KeyError:
        raise ParameterError(f"unknown case {name!r}; choose one of: {', '.join(CASES)}") from None


def custom_case(
    plant: RobotParams,
    nominal: RobotParams | None = None,
    slope: float = 0.0,
    name: str = "custom",
    title: str | None = None,
) -> Case:
    """Build a case for your own robot.

    Parameters
    ----------
    plant : RobotParams
        The true robot the simulation runs.
    nominal : RobotParams, optional
        The model the controllers are designed on; defaults to ``plant``.
    slope : float
        Ground inclination (rad).
    name : str
        The case's name.
    title : str, optional
        A title for figures and reports; defaults to ``"<name>: user robot"``.

    Returns
    -------
    Case
        The case.
    """
    return Case(
        name,
        title or f"{name}: user robot",
        "A robot defined by the user.",
        plant,
        nominal or plant,
        slope,
    )
