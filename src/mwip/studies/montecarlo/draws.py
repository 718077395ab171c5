"""The draw of a Monte Carlo run: a true plant around the base robot, a slope, a noise seed.

Each run ``i`` of a study with seed ``S`` draws from ``numpy.random.default_rng([S, i])``
alone, so a run's draw, and hence its result, never depends on how the study was split
into chunks, on the number of workers or on the executor. The draw, in this order:

1. the sensor-noise seed of the run (an integer in [0, 2**63 - 1));
2. a payload, a point mass uniform in ``payload_mass`` kg (default :data:`PAYLOAD_MASS`)
   at a height above the axle uniform in ``payload_height`` m (default
   :data:`PAYLOAD_HEIGHT`);
3. the ground slope, uniform in [-slope_range, +slope_range] degrees, the robot facing
   uphill (a negative slope is downhill);
4. a factor ``f = 1 + p (2 u - 1)`` in [1 - p, 1 + p), independent uniform ``u``, for each
   of the 12 primary parameters but ``g`` (``PERTURBED``). The body factors (``mb``, ``l``,
   ``Ixx``, ``Iyy``, ``Izz``) scale the chassis (:data:`mwip.plant.cases.CHASSIS`, the reference
   body without its 0.35 kg test load); the payload is then added to it
   (:func:`mwip.body_from_parts`). Factors that give an impossible rigid body are
   **redrawn** (all 12, from the same stream, so deterministically): the chassis inertias
   must satisfy the triangle inequalities, and the wheel ``Iwa <= 2 Iwd`` (axisymmetric
   body) and ``Iwa <= mw r^2`` (no mass outside the radius). The reference wheel is a thin
   solid disc (``Iwa = 2 Iwd``), so about half the first draws are redrawn; the accepted
   factors are uniform over the physically valid part of the box, and every factor stays
   in [1 - p, 1 + p).

Every range of the draw is a study argument (:data:`DRAW_RANGES`: its field, its key in a
scenario file's ``[montecarlo]`` table and in ``study.json``, its command-line option, its
default and its check). A range changes where the uniform numbers land, never which
numbers a run draws, so two studies that differ only in a range share their noise seeds
and each other's factors.

The base robot is the reference robot, or the ``[robot]`` of the protocol's scenario file
(:attr:`mwip.Protocol.robot`): the draws then perturb around it, its whole body playing
the chassis (no test load is known to take off), its slope added to the drawn one, its
motor fields kept, and its ``[nominal]`` (default: the robot) is the controllers' model.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from mwip._validate import is_real, real_number, whole_number
from mwip.errors import ParameterError, ScenarioFileError
from mwip.plant.cases import CHASSIS, Case, custom_case
from mwip.plant.params import BodyPart, RobotParams, body_from_parts
from mwip.sim.protocol import Protocol, paper_protocol, read_scenario
from mwip.sim.scenario import Scenario

__all__ = ["RunDraw", "draw_run", "check_perturb", "check_slope_range", "check_payload_mass",
           "check_payload_height", "check_payload", "DrawRange", "DRAW_RANGES",
           "ranges_from_scenario", "PERTURBED",
           "BODY_FIELDS", "PAYLOAD_MASS", "PAYLOAD_HEIGHT", "DRAW_SCHEME"]  # fmt: skip

#: Primary parameters scaled by the perturbation (all but g).
PERTURBED = ("mb", "mw", "r", "b", "l", "Ixx", "Iyy", "Izz", "Iwa", "Iwd", "Dw", "Db")
#: The perturbed parameters that scale the chassis (the rest scale the wheels and axle).
BODY_FIELDS = ("mb", "l", "Ixx", "Iyy", "Izz")
#: Default payload mass range (kg) and height range above the axle (m), uniform.
PAYLOAD_MASS = (0.0, 0.8)
PAYLOAD_HEIGHT = (0.10, 0.20)
#: Largest payload mass (kg) and height (m) a range may reach: RobotParams's plausible
#: body mass and length (mwip.plant.params).
PAYLOAD_MASS_MAX = 1e3
PAYLOAD_HEIGHT_MAX = 10.0
#: Version of the draw, part of a study's identity: bump it when the draw changes, so
#: that resume refuses the studies drawn before.
DRAW_SCHEME = 1
_MAX_DRAWS = 10_000
_RTOL = 1e-12  # slack on the inertia inequalities, as RobotParams allows


def check_perturb(value, name: str = "perturb") -> float:
    """Return ``perturb`` as a float in [0, 1), or raise a ParameterError naming ``name``."""
    return real_number(
        "", name, value, lo=0.0, hi=1.0, hi_open=True,
        why="each parameter is scaled by a factor in [1 - p, 1 + p], which must stay positive",
    )  # fmt: skip


def check_slope_range(value, name: str = "slope_range") -> float:
    """Return ``slope_range`` (deg) as a float in [0, 90), or raise a ParameterError."""
    return real_number("", name, value, lo=0.0, hi=90.0, hi_open=True, unit="deg")


def _check_interval(value, name: str, hi: float, unit: str) -> tuple[float, float]:
    """Return ``value`` as ``(lo, hi)`` floats with 0 <= lo <= hi <= ``hi``, or raise."""
    allowed = f"[LO, HI] with 0 <= LO <= HI <= {hi:g} {unit}"
    if isinstance(value, str) or not hasattr(value, "__len__") or len(value) != 2:
        raise ParameterError(f"{name} = {value!r}: must be two numbers {allowed}")
    if not all(is_real(v) and math.isfinite(float(v)) for v in value):
        raise ParameterError(f"{name} = {value!r}: must be two finite numbers {allowed}")
    a, b = float(value[0]), float(value[1])
    if not 0.0 <= a <= b <= hi:
        raise ParameterError(f"{name} = {value!r}: must be {allowed}")
    return (a, b)


def check_payload_mass(value, name: str = "payload_mass") -> tuple[float, float]:
    """Return the payload mass range (kg) as ``(lo, hi)``, 0 <= lo <= hi <= 1000, or raise."""
    return _check_interval(value, name, PAYLOAD_MASS_MAX, "kg")


def check_payload_height(value, name: str = "payload_height") -> tuple[float, float]:
    """Return the payload height range (m above the axle) as ``(lo, hi)``, or raise.

    0 <= lo <= hi <= 10 m: a payload sits on the body, above the axle.
    """
    return _check_interval(value, name, PAYLOAD_HEIGHT_MAX, "m")


class DrawRange(NamedTuple):
    """A range of the draw that a study sets.

    Its :class:`~mwip.studies.montecarlo.MonteCarloSpec` ``field``, its ``key`` (unit in
    the name) in a scenario file's ``[montecarlo]`` table and in ``study.json``, its
    command-line ``option``, its ``default`` and its ``check(value, name)``, which returns
    the value checked or raises a ParameterError naming ``name``, the value and what is
    allowed; its ``unit`` and what it ``means`` (the reference page of scenario files is
    written from these).
    """

    field: str
    key: str
    option: str
    default: object
    check: Callable
    unit: str
    means: str


#: Every range of the draw: one definition for the spec, the scenario file, the command
#: line and study.json.
DRAW_RANGES = (
    DrawRange("perturb", "perturb", "--perturb", 0.2, check_perturb, "--",
              "the factors of the perturbed parameters uniform in [1 - p, 1 + p)"),
    DrawRange("slope_range", "slope_range_deg", "--slope-range", 0.0, check_slope_range, "deg",
              "slope uniform in [-x, x], added to the base robot's"),
    DrawRange("payload_mass", "payload_mass_kg", "--payload-mass", PAYLOAD_MASS,
              check_payload_mass, "kg", "payload mass uniform in [lo, hi]"),
    DrawRange("payload_height", "payload_height_m", "--payload-height", PAYLOAD_HEIGHT,
              check_payload_height, "m", "the payload's height above the axle, uniform in "
              "[lo, hi]"),
)  # fmt: skip


def ranges_from_scenario(path) -> dict:
    """Return the ranges of the draw that a scenario file's ``[montecarlo]`` table sets.

    Parameters
    ----------
    path : path
        The scenario file (:func:`mwip.sim.protocol.read_scenario`).

    Returns
    -------
    dict
        ``{field: value}`` of each :data:`DRAW_RANGES` key the table holds, checked; an
        unknown key or a bad value raises an error naming the file, the key and the value.
    """
    table = read_scenario(path).get("montecarlo", {})
    where = f"{path} [montecarlo]"
    by_key = {r.key: r for r in DRAW_RANGES}
    extra = sorted(set(table) - set(by_key))
    if extra:
        raise ScenarioFileError(f"{where}: unknown key(s) {', '.join(map(repr, extra))}; "
                                f"allowed: {', '.join(by_key)}")  # fmt: skip
    return {by_key[k].field: by_key[k].check(v, f"{where} {k}") for k, v in table.items()}


@dataclass(frozen=True)
class RunDraw:
    """What run ``index`` of a study draws: the true plant, slope and noise seed.

    Parameters
    ----------
    index : int
        The run's index in the study.
    factors : dict of str to float
        The factor of each parameter of :data:`PERTURBED`.
    payload_mass : float
        Payload mass (kg).
    payload_height : float
        Payload height above the axle (m).
    slope_deg : float
        Ground slope (deg), > 0 uphill.
    noise_seed : int
        The run's sensor-noise seed.
    plant : RobotParams
        The true plant, payload included.
    nominal : RobotParams, optional
        The controllers' model; None: the reference robot.
    """

    index: int
    factors: dict[str, float]
    payload_mass: float  # kg
    payload_height: float  # m
    slope_deg: float
    noise_seed: int
    plant: RobotParams
    nominal: RobotParams | None = None  # the controllers' model; None: the reference

    @property
    def slope(self) -> float:
        """Ground slope (rad)."""
        return math.radians(self.slope_deg)

    def case(self) -> Case:
        """Return this run as a :class:`mwip.Case`.

        Its plant is the drawn one, its nominal the base robot's nominal model (the
        reference robot by default).
        """
        return custom_case(
            self.plant, nominal=self.nominal or RobotParams.reference(), slope=self.slope,
            name=f"run{self.index}", title=f"Monte Carlo run {self.index}",
        )  # fmt: skip

    def scenario(self, protocol: Protocol | None = None) -> Scenario:
        """Return the run's scenario under ``protocol`` (default: the paper's), own noise seed."""
        return (protocol or paper_protocol()).scenario(self.case(), seed=self.noise_seed)


def _uniform(rng, lo: float, hi: float) -> float:
    return lo + (hi - lo) * float(rng.random())


def _valid(chassis: BodyPart, mw: float, r: float, Iwa: float, Iwd: float) -> bool:
    a, b, c = chassis.Ixx, chassis.Iyy, chassis.Izz
    slack = 1.0 + _RTOL
    if a > (b + c) * slack or b > (a + c) * slack or c > (a + b) * slack:
        return False
    return Iwa <= 2.0 * Iwd * slack and Iwa <= mw * r * r * slack


def draw_run(
    index: int,
    *,
    seed: int = 0,
    perturb: float = 0.2,
    slope_range: float = 0.0,
    base: Case | None = None,
    payload_mass: tuple[float, float] = PAYLOAD_MASS,
    payload_height: tuple[float, float] = PAYLOAD_HEIGHT,
) -> RunDraw:
    """Draw run ``index`` of a study (see the module docstring).

    Parameters
    ----------
    index : int
        Run index, >= 0.
    seed : int
        Study seed, >= 0.
    perturb : float
        p: each parameter is scaled by a factor in [1 - p, 1 + p), 0 <= p < 1.
    slope_range : float
        Slopes are uniform in [-slope_range, slope_range] degrees.
    base : Case, optional
        The robot the draws perturb around (a scenario file's ``[robot]``,
        :attr:`mwip.Protocol.robot`); default the reference robot. For a user robot the
        body factors scale its whole body (no test load is known to take off), the
        payload is added to it, the drawn slope is added to its slope, and its motor
        fields (rotor inertia, gear ratio) are kept.
    payload_mass : (float, float)
        The payload mass is uniform in this range (kg).
    payload_height : (float, float)
        The payload height above the axle is uniform in this range (m).

    Returns
    -------
    RunDraw
        The run's true plant, slope and noise seed.
    """
    whole_number("", "index", index, minimum=0)
    whole_number("", "seed", seed, minimum=0)
    check_perturb(perturb)
    check_slope_range(slope_range)
    mass_range = check_payload_mass(payload_mass)
    height_range = check_payload_height(payload_height)
    rng = np.random.default_rng([seed, index])
    noise_seed = int(rng.integers(0, np.iinfo(np.int64).max))
    m_payload = _uniform(rng, *mass_range)
    h_payload = _uniform(rng, *height_range)
    u_slope = float(rng.random())
    slope_deg = slope_range * (2.0 * u_slope - 1.0) if slope_range > 0.0 else 0.0
    ref = RobotParams.reference() if base is None else base.plant
    body0 = CHASSIS if base is None else base.plant.body
    for _ in range(_MAX_DRAWS):
        u = rng.random(len(PERTURBED))
        f = {
            name: 1.0 + perturb * (2.0 * float(ui) - 1.0)
            for name, ui in zip(PERTURBED, u, strict=True)
        }
        chassis, wheel = _scaled(ref, body0, f)
        if _valid(chassis, wheel["mw"], wheel["r"], wheel["Iwa"], wheel["Iwd"]):
            break
    else:  # pragma: no cover - the valid region has a large share of the box for p < 1
        raise RuntimeError(f"no physically valid plant in {_MAX_DRAWS} draws (perturb={perturb})")
    plant = _plant(ref, chassis, wheel, m_payload, h_payload)
    if base is None:
        return RunDraw(index, f, m_payload, h_payload, slope_deg, noise_seed, plant)
    return RunDraw(
        index, f, m_payload, h_payload, base.slope_deg + slope_deg, noise_seed, plant,
        base.nominal,
    )  # fmt: skip


def _scaled(ref: RobotParams, body0: BodyPart, f: dict) -> tuple[BodyPart, dict]:
    """Scale the chassis ``body0`` and the wheels and axle of ``ref`` by the factors ``f``."""
    chassis = BodyPart(
        mass=body0.mass * f["mb"], height=body0.height * f["l"],
        Ixx=body0.Ixx * f["Ixx"], Iyy=body0.Iyy * f["Iyy"], Izz=body0.Izz * f["Izz"],
    )  # fmt: skip
    return chassis, {n: getattr(ref, n) * f[n] for n in PERTURBED if n not in BODY_FIELDS}


def _plant(ref: RobotParams, chassis: BodyPart, wheel: dict, mass: float,
           height: float) -> RobotParams:  # fmt: skip
    """Return the true plant: ``ref`` with ``chassis`` and ``wheel``, and the payload."""
    body = body_from_parts(chassis, BodyPart(mass, height)) if mass > 0.0 else chassis
    return ref.replace(
        mb=body.mass, l=body.height, Ixx=body.Ixx, Iyy=body.Iyy, Izz=body.Izz, **wheel
    )


def check_payload(
    base: Case | None,
    perturb: float,
    payload_mass: tuple[float, float],
    payload_height: tuple[float, float],
) -> None:
    """Refuse ranges of the draw that could give a robot outside RobotParams's ranges.

    The corners of the draw (every factor at ``1 - p`` or at ``1 + p``, the heaviest
    payload at the lowest and the highest height) are built; the payload moves the body's
    mass, height and inertias monotonically, so a study whose corners are plausible draws
    only plausible robots.

    Parameters
    ----------
    base : Case or None
        The robot the draws perturb around (None: the reference robot).
    perturb : float
        The parameter spread p.
    payload_mass, payload_height : (float, float)
        The payload ranges, checked (kg, m).

    Raises
    ------
    ParameterError
        Naming the payload ranges and the parameter that leaves its range.
    """
    ref = RobotParams.reference() if base is None else base.plant
    body0 = CHASSIS if base is None else base.plant.body
    for factor in (1.0 - perturb, 1.0 + perturb):
        chassis, wheel = _scaled(ref, body0, dict.fromkeys(PERTURBED, factor))
        for height in payload_height:
            try:
                _plant(ref, chassis, wheel, payload_mass[1], height)
            except ParameterError as exc:
                raise ParameterError(
                    f"perturb = {perturb!r}, payload_mass = {list(payload_mass)!r} kg, "
                    f"payload_height = {list(payload_height)!r} m: the draws around this "
                    f"robot can be implausible ({exc}); narrow the ranges"
                ) from None
