"""The controller benchmark: every balance controller of the catalogue, compared fairly.

Every controller that balances (:data:`mwip.control.catalog.REGISTRY`, the entries that
do not track a command; a new registration appears here by itself) is measured twice:

- **automatic**: its catalogue design (:func:`mwip.sim.protocol.make_controller`: on the
  nominal robot, for the protocol's Ts and torque limit, with the protocol's gain
  settings);
- **tuned**: the same design after a search of its declared values by
  :func:`mwip.studies.tune.search` with one budget for every controller
  (``tune_evals`` candidates, each run on ``tune_n`` TRAINING robots drawn with seed
  ``seed + 1`` from the population's ranges: other robots than the benchmark's, which is
  the held-out population), one objective for every controller (``tune_objective``:
  J = mean RMS tilt (deg) + mean RMS yaw (deg), any fall infeasible) and the automatic
  design as the start. Yaw is in J because the paper reports tilt and yaw errors, and
  because a search on tilt alone gives up the heading for tilt (a pole placement whose
  yaw loop it slowed to a crawl, LQR/LQG/MPC weights that drive the wheels unequally) and
  a ranking on tilt would then reward a controller that spins; a weight on the two
  wheels is searched as one value (:class:`mwip.control.lqr.SharedDiagonal`), the robot
  being left-right symmetric. The tuned values then
  replace the protocol's gains (``Protocol.replace(controllers=...)``) and every measure
  below is run again by the same code; the paper's printed LQR has no settable gains and
  appears automatic only. A controller whose search finds no fall-free candidate has a
  tuned row that says so, never its automatic design in its place.

Each is run under one protocol on the same robots with the same noise seeds:

- **population**: a Monte Carlo study (:func:`mwip.studies.montecarlo.run`) of ``n``
  robots, every parameter scaled by a factor in [0.8, 1.2), a payload of 0-0.8 kg,
  slopes uniform in [-5, 5] deg, the paper's protocol (10 s, pushes at 3 s and 6 s);
  falls, RMS tilt, yaw and torque and the distance travelled (drift);
- **as built**: Cases 0-2 under the paper's protocol on the robot as built (preset
  ``reference-gearmotor``, ``scenarios/reference_gearmotor.toml``: gearmotors with
  rotor inertia driven by PWM, IMU with a Kalman tilt filter, motor-shaft encoders);
  tuned: the tuned values (design values, DSC's gains) set on that protocol, so each
  design rule is applied to the robot as built, as the automatic one is;
- **region of attraction**: the reference robot, flat, no pushes, the paper's sensor
  noise, started from every point of a grid of initial tilt x tilt rate; a point
  recovers when the run does not fall and stays within :data:`RECOVERED_TILT` of upright
  over its last :data:`SETTLE_WINDOW` seconds;
- **stresses**: the reference robot on Case 0 under the paper's protocol (pushes
  included) with an actuation delay, a multiple of the sensor noise or a payload, each
  on a stated grid; a controller *survives* a level when it does not fall, and its
  largest survived level is the last level of the grid up to which it survives every
  level (the controller is designed once, for the unstressed protocol);
- **host time**: the wall time of :func:`mwip.simulate` per sample (plant included)
  on Case 0, the fastest of a few repeats taken in turn (automatic and tuned in one
  round), as a ratio to the automatic DSCNDO measured in the same run.

:func:`run_benchmark` returns a :class:`Benchmark`; :func:`write_benchmark` writes its
folder (leaderboard.md/.csv, the population tables, the figures, summary.md, and
tuned.toml: the scenario file of the tuned gains).
"""

from __future__ import annotations

import csv
import io
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from mwip._files import write_file
from mwip._validate import real_number, whole_number
from mwip.control.catalog import REGISTRY, controller_label
from mwip.errors import ParameterError
from mwip.plant.cases import CASES, Case, custom_case
from mwip.plant.params import BodyPart, RobotParams, body_from_parts
from mwip.sim.loop import simulate
from mwip.sim.metrics import run_metrics
from mwip.sim.protocol import Protocol, asbuilt_protocol, make_controller, paper_protocol
from mwip.sim.scenario import MAX_DELAY_PERIODS
from mwip.studies import montecarlo as mc
from mwip.studies import tune as tn
from mwip.studies.reproduce import INCOMPLETE, StudyTable, prepare_out_dir, run_study

__all__ = [
    "BenchmarkSpec",
    "Benchmark",
    "LeaderboardRow",
    "Measures",
    "Tuning",
    "AUTOMATIC",
    "TUNED",
    "balance_controllers",
    "run_benchmark",
    "write_benchmark",
    "region_of_attraction",
    "RECOVERED_TILT",
    "STRESS_PAYLOAD_HEIGHT",
    "SETTLE_WINDOW",
    "STRESSES",
    "REFERENCE",
    "ASBUILT_PRESET",
]

#: A run of the region of attraction recovers when it does not fall and its tilt stays
#: within this (rad) of upright over its last :data:`SETTLE_WINDOW` seconds: a limit
#: cycle smaller than this counts as upright (the paper's LQR chatters by ~13 deg).
RECOVERED_TILT = math.radians(15.0)
#: The final part of a region-of-attraction run that must stay upright (s).
SETTLE_WINDOW = 1.0
#: The stresses, with the unit their levels are given in.
STRESSES = {"delay": "ms", "noise": "x", "payload": "kg"}
#: The controller the host time is a ratio to (its automatic design).
REFERENCE = "dscndo"
#: The two designs of every controller.
AUTOMATIC, TUNED = "automatic", "tuned"
#: The robot as built (scenarios/reference_gearmotor.toml names this preset).
ASBUILT_PRESET = "reference-gearmotor"
#: Height of the stress payload above the axle (m): the middle of the Monte Carlo draw's
#: range (:data:`mwip.studies.montecarlo.draws.PAYLOAD_HEIGHT`, 0.10-0.20 m).
STRESS_PAYLOAD_HEIGHT = 0.15


def balance_controllers() -> tuple[str, ...]:
    """Return every balance controller of the catalogue, in registration order.

    Returns
    -------
    tuple of str
        The names of the entries of :data:`mwip.control.catalog.REGISTRY` that do not
        track the loop's command.
    """
    return tuple(name for name, entry in REGISTRY.items() if not entry.tracks)


def _levels(name: str, values, minimum: float = 0.0) -> tuple[float, ...]:
    out = tuple(real_number("", name, v, lo=minimum) for v in values)
    if not out or any(b <= a for a, b in zip(out, out[1:], strict=False)):
        raise ParameterError(f"{name} = {values!r}: must be a non-empty increasing sequence")
    return out


@dataclass(frozen=True)
class BenchmarkSpec:
    """What the benchmark runs (validated on construction; SI inside, units in the names).

    Parameters
    ----------
    n : int
        Robots of the Monte Carlo population, >= 1.
    seed : int
        Population seed, >= 0 (the same robots and noise for every controller).
    perturb : float
        Parameter factors in [1 - perturb, 1 + perturb).
    slope_range_deg : float
        Slopes uniform in [-slope_range_deg, slope_range_deg].
    roa_points : int
        Points per axis of the region-of-attraction grid (odd, so the origin is on it).
    roa_tilt_deg : float
        The grid spans initial tilt in [-roa_tilt_deg, roa_tilt_deg] ...
    roa_rate_deg_s : float
        ... and initial tilt rate in [-roa_rate_deg_s, roa_rate_deg_s].
    roa_duration : float
        Length of a region-of-attraction run (s).
    delays_ms : sequence of float
        Actuation delays tried (ms), increasing; the loop models delays of whole
        substeps up to :data:`~mwip.sim.scenario.MAX_DELAY_PERIODS` sampling periods
        (0-100 ms under the paper's protocol).
    noise_multiples : sequence of float
        Multiples of the protocol's tilt and gyro noise tried, increasing.
    payloads_kg : sequence of float
        Payloads tried (kg at :data:`STRESS_PAYLOAD_HEIGHT` above the axle), increasing.
    timing_repeats : int
        Repeats of the host-time measurement (the fastest is kept).
    controllers : tuple of str, optional
        The controllers (default: :func:`balance_controllers`); must include DSCNDO.
    tune_evals : int
        Candidates each controller's search evaluates (the same for every controller);
        0: no tuned rows.
    tune_n : int
        Training robots each candidate runs on (seed ``seed + 1``, the population's
        ranges), >= 1.
    tune_objective : mwip.studies.tune.Objective
        The objective of every search (default: mean RMS tilt + mean RMS yaw, deg; the
        module docstring says why yaw is in it).
    """

    n: int = 1000
    seed: int = 0
    perturb: float = 0.2
    slope_range_deg: float = 5.0
    roa_points: int = 31
    roa_tilt_deg: float = 58.0
    roa_rate_deg_s: float = 1500.0
    roa_duration: float = 5.0
    delays_ms: tuple = (0, 5, 10, 15, 20, 30, 40, 50, 60, 80, 100)
    noise_multiples: tuple = (1, 2, 4, 8, 16, 32, 64, 128, 256, 512, 1024)
    payloads_kg: tuple = (0, 0.5, 1, 1.5, 2, 3, 4, 5, 6, 8, 10, 12, 16, 20)
    timing_repeats: int = 5
    controllers: tuple = field(default_factory=balance_controllers)
    tune_evals: int = 40
    tune_n: int = 10
    tune_objective: tn.Objective = tn.Objective(tilt=1.0, yaw=1.0)

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "n", whole_number("", "n (robots)", self.n, minimum=1))
        set_(self, "seed", whole_number("", "seed", self.seed, minimum=0))
        set_(self, "perturb", mc.MonteCarloSpec(1, perturb=self.perturb).perturb)
        set_(self, "slope_range_deg", real_number("", "slope_range_deg", self.slope_range_deg,
                                                  lo=0.0, hi=90.0, hi_open=True))  # fmt: skip
        pts = whole_number("", "roa_points", self.roa_points, minimum=3)
        if pts % 2 == 0:
            raise ParameterError(f"roa_points = {pts}: must be odd (the origin on the grid)")
        set_(self, "roa_points", pts)
        for name, hi in (("roa_tilt_deg", 90.0), ("roa_rate_deg_s", 10_000.0)):
            set_(self, name, real_number("", name, getattr(self, name), lo=0.0, hi=hi,
                                         lo_open=True, hi_open=True))  # fmt: skip
        set_(self, "roa_duration", real_number("", "roa_duration", self.roa_duration, lo=0.1))
        set_(self, "delays_ms", _levels("delays_ms", self.delays_ms))
        set_(self, "noise_multiples", _levels("noise_multiples", self.noise_multiples))
        set_(self, "payloads_kg", _levels("payloads_kg", self.payloads_kg))
        set_(self, "timing_repeats", whole_number("", "timing_repeats", self.timing_repeats,
                                                  minimum=1))  # fmt: skip
        names = tuple(self.controllers)
        unknown = [c for c in names if c not in balance_controllers()]
        if unknown or not names:
            raise ParameterError(
                f"controllers = {names!r}: choose from {', '.join(balance_controllers())}"
            )
        if REFERENCE not in names:
            raise ParameterError(f"controllers = {names!r}: must include {REFERENCE!r} "
                                 "(host time is a ratio to it)")  # fmt: skip
        set_(self, "controllers", names)
        set_(self, "tune_evals", whole_number("", "tune_evals", self.tune_evals, minimum=0))
        set_(self, "tune_n", whole_number("", "tune_n", self.tune_n, minimum=1))
        if not isinstance(self.tune_objective, tn.Objective):
            raise ParameterError(f"tune_objective = {self.tune_objective!r}: must be a "
                                 "mwip.studies.tune.Objective")  # fmt: skip

    @property
    def tune_seed(self) -> int:
        """The training population's seed: ``seed + 1`` (its robots are not the benchmark's)."""
        return self.seed + 1

    def tune_spec(self, controller: str, protocol: Protocol) -> tn.TuneSpec:
        """Return the search of ``controller`` that the tuned rows come from.

        Parameters
        ----------
        controller : str
            A controller with settable gains.
        protocol : Protocol
            The benchmark's protocol (its gains are the start: the automatic design).

        Returns
        -------
        TuneSpec
            The objective ``tune_objective``, ``tune_n`` training robots of seed
            :attr:`tune_seed` drawn from this population's ranges, ``tune_evals``
            candidates (its own held-out check is not used: the benchmark's population
            is the held-out one).
        """
        return tn.TuneSpec(controller, n=self.tune_n, n_holdout=1, seed=self.tune_seed,
                           perturb=self.perturb, slope_range=self.slope_range_deg,
                           protocol=protocol, max_evals=self.tune_evals,
                           objective=self.tune_objective)  # fmt: skip

    @classmethod
    def small(cls, **changes) -> BenchmarkSpec:
        """Return the small benchmark of CI (a few minutes on 2 cores).

        Parameters
        ----------
        **changes
            Fields to set on top of the small defaults.

        Returns
        -------
        BenchmarkSpec
            20 robots, an 11 x 11 grid, coarser stress grids, 3 timing repeats, a
            tuning budget of 8 candidates on 3 training robots.
        """
        small: dict[str, Any] = dict(n=20, roa_points=11,
                     delays_ms=(0, 10, 20, 40, 60, 100),
                     noise_multiples=(1, 4, 16, 64, 256, 1024),
                     payloads_kg=(0, 1, 2, 4, 8, 12, 16),
                     timing_repeats=3, tune_evals=8, tune_n=3)  # fmt: skip
        return cls(**(small | changes))

    def as_text(self) -> str:
        """Return the spec as ``name = value`` lines (written into the outputs).

        Returns
        -------
        str
            One line per field.
        """
        return "".join(f"{f.name} = {getattr(self, f.name)!r}\n" for f in fields(self))

    def roa_axes(self) -> tuple[np.ndarray, np.ndarray]:
        """Return the grid's initial tilts (rad) and tilt rates (rad/s).

        Returns
        -------
        tilt, tilt_rate : ndarray
            ``roa_points`` values each, symmetric about 0.
        """
        k = self.roa_points
        return (np.radians(np.linspace(-self.roa_tilt_deg, self.roa_tilt_deg, k)),
                np.radians(np.linspace(-self.roa_rate_deg_s, self.roa_rate_deg_s, k)))  # fmt: skip


@dataclass(frozen=True)
class LeaderboardRow:
    """One controller's line of the leaderboard (printed units in the names).

    Parameters
    ----------
    controller : str
        Its name.
    design : str
        :data:`AUTOMATIC` or :data:`TUNED`.
    runs, failed, fell : int or None
        Population runs, runs that failed (fell or diverged), runs that fell (None: a
        tuned row without a tuned controller, see ``note``).
    rms_tilt_deg, rms_yaw_deg, rms_torque_Nm, drift_m : float
        Medians over the population runs that did not fail (drift: |distance|).
    asbuilt_falls : int
        Falls of Cases 0-2 on the robot as built.
    asbuilt_rms_tilt_deg : float
        RMS tilt of Case 2 on the robot as built (before the fall, if it fell).
    roa_area_deg2_s : float
        Area of the recovering set (deg x deg/s).
    max_delay_ms, max_noise_x, max_payload_kg : float
        Largest survived stress level (nan: not even the first).
    host_time_ratio : float
        Host time per sample over the automatic DSCNDO's.
    note : str
        Why a row has no numbers (a search without a fall-free candidate); empty otherwise.
    """

    controller: str
    design: str
    runs: int | None
    failed: int | None
    fell: int | None
    rms_tilt_deg: float
    rms_yaw_deg: float
    rms_torque_Nm: float
    drift_m: float
    asbuilt_falls: int | None
    asbuilt_rms_tilt_deg: float
    roa_area_deg2_s: float
    max_delay_ms: float
    max_noise_x: float
    max_payload_kg: float
    host_time_ratio: float
    note: str = ""

    def rank_key(self) -> tuple:
        """Return the ranking key: failures, then median RMS tilt; rows without numbers last.

        Returns
        -------
        tuple
            Sorts ascending.
        """
        return (self.failed is None, self.failed or 0, _nan_last(self.rms_tilt_deg))


#: Leaderboard columns: (field, printed header, format).
_COLUMNS = (
    ("controller", "controller", "{}"),
    ("design", "design", "{}"),
    ("fell", "falls", "{}"),
    ("rms_tilt_deg", "RMS tilt (deg)", "{:.3g}"),
    ("rms_yaw_deg", "RMS yaw (deg)", "{:.3g}"),
    ("rms_torque_Nm", "RMS torque (N m)", "{:.3g}"),
    ("drift_m", "drift (m)", "{:.3g}"),
    ("asbuilt_falls", "as built: falls of 3", "{}"),
    ("asbuilt_rms_tilt_deg", "as built: RMS tilt Case 2 (deg)", "{:.3g}"),
    ("roa_area_deg2_s", "ROA area (deg x deg/s)", "{:.0f}"),
    ("max_delay_ms", "max delay (ms)", "{:g}"),
    ("max_noise_x", "max noise (x)", "{:g}"),
    ("max_payload_kg", "max payload (kg)", "{:g}"),
    ("host_time_ratio", "host time (x DSCNDO)", "{:.2f}"),
)


#: The leaderboard's stress columns and their stress.
_STRESS_COLUMNS = {"max_delay_ms": "delay", "max_noise_x": "noise", "max_payload_kg": "payload"}


@dataclass(frozen=True)
class Measures:
    """Every measure of one field of designs, as :class:`Benchmark` holds the automatic one.

    Parameters
    ----------
    controllers : tuple of str
        The controllers measured.
    protocol : Protocol
        The protocol of the population, the region of attraction and the stresses (its
        gains are the field's).
    table : MonteCarloTable
        The population study's per-run table.
    asbuilt : StudyTable
        Cases 0-2 x controllers on the robot as built.
    roa : dict of str to ndarray
        Per controller, the recovering grid points.
    stress : dict
        ``stress[name][controller]`` = per-level (fell, rms tilt rad).
    """

    controllers: tuple
    protocol: Protocol
    table: mc.MonteCarloTable
    asbuilt: StudyTable
    roa: dict
    stress: dict


@dataclass(frozen=True)
class Tuning:
    """The same-budget tuning of every controller with settable gains, and its measures.

    Parameters
    ----------
    searches : dict of str to mwip.studies.tune.Search
        Each tunable controller's search on the training population.
    measures : Measures or None
        The measures of the controllers with a fall-free candidate, under the protocol
        with their tuned gains (None: no controller has one).
    host_time : dict of str to float
        Wall seconds per sample of each tuned controller (timed in one round with the
        automatic ones).
    """

    searches: dict
    measures: Measures | None
    host_time: dict

    @property
    def tuned(self) -> tuple[str, ...]:
        """The controllers whose search found a fall-free candidate, in benchmark order."""
        return tuple(n for n, s in self.searches.items() if s.best is not None)


@dataclass(frozen=True)
class Benchmark:
    """The benchmark's results.

    Parameters
    ----------
    spec : BenchmarkSpec
        What was run.
    table : MonteCarloTable
        The population study's per-run table.
    asbuilt : StudyTable
        Cases 0-2 x controllers on the robot as built.
    roa : dict of str to ndarray
        Per controller, the recovering grid points (bool, [tilt rate, tilt]).
    stress : dict
        ``stress[name][controller]`` = per-level (fell, rms tilt rad).
    host_time : dict of str to float
        Wall seconds per sample of each controller's run.
    protocol : Protocol
        The protocol of the population, the region of attraction and the stresses.
    tuning : Tuning or None
        The tuned field (None: ``spec.tune_evals == 0``).
    """

    spec: BenchmarkSpec
    table: mc.MonteCarloTable
    asbuilt: StudyTable
    roa: dict
    stress: dict
    host_time: dict
    protocol: Protocol = field(default_factory=paper_protocol)
    tuning: Tuning | None = None

    def measures(self, design: str = AUTOMATIC) -> Measures | None:
        """Return the measures of the ``design`` field (None: no tuned controller).

        Parameters
        ----------
        design : str
            :data:`AUTOMATIC` or :data:`TUNED`.

        Returns
        -------
        Measures or None
            The field's tables, grids and stress runs.
        """
        if design == AUTOMATIC:
            return Measures(self.spec.controllers, self.protocol, self.table, self.asbuilt,
                            self.roa, self.stress)  # fmt: skip
        return self.tuning.measures if self.tuning is not None else None

    def _field(self, design: str) -> Measures:
        m = self.measures(design)
        if m is None:
            raise ParameterError(f"design {design!r}: no controller of this benchmark has one")
        return m

    def tuned_toml(self) -> str:
        """Return the scenario file of the tuned rows (the protocol with the tuned gains).

        Returns
        -------
        str
            TOML; ``mwip montecarlo --scenario tuned.toml`` runs the tuned designs.
        """
        if self.tuning is None or self.tuning.measures is None:
            return ""
        s = self.spec
        head = (f"# mwip benchmark: the tuned gains of {', '.join(self.tuning.tuned)}; "
                f"each searched with {s.tune_evals} candidates on {s.tune_n} training robots "
                f"(seed {s.tune_seed}), objective: {s.tune_objective.text()}\n")  # fmt: skip
        return head + self.tuning.measures.protocol.to_toml()

    def levels(self, stress: str) -> tuple[float, ...]:
        """Return the levels of ``stress`` (see :data:`STRESSES`), in its printed unit.

        Parameters
        ----------
        stress : str
            ``"delay"``, ``"noise"`` or ``"payload"``.

        Returns
        -------
        tuple of float
            The grid.
        """
        return {"delay": self.spec.delays_ms, "noise": self.spec.noise_multiples,
                "payload": self.spec.payloads_kg}[stress]  # fmt: skip

    def survived(self, stress: str, controller: str, design: str = AUTOMATIC) -> float:
        """Return the largest level up to which ``controller`` survives every level.

        Parameters
        ----------
        stress : str
            One of :data:`STRESSES`.
        controller : str
            The controller.
        design : str
            :data:`AUTOMATIC` or :data:`TUNED`.

        Returns
        -------
        float
            The level (nan when it falls at the first).
        """
        best = math.nan
        runs = self._field(design).stress[stress][controller]
        for level, (fell, _) in zip(self.levels(stress), runs, strict=True):
            if fell:
                break
            best = level
        return best

    def roa_area(self, controller: str, design: str = AUTOMATIC) -> float:
        """Return the area of ``controller``'s recovering set (deg x deg/s, cell sum).

        Parameters
        ----------
        controller : str
            The controller.
        design : str
            :data:`AUTOMATIC` or :data:`TUNED`.

        Returns
        -------
        float
            Number of recovering points times the area of one grid cell.
        """
        k = self.spec.roa_points
        cell = (2 * self.spec.roa_tilt_deg / (k - 1)) * (2 * self.spec.roa_rate_deg_s / (k - 1))
        return float(np.sum(self._field(design).roa[controller])) * cell

    def leaderboard(self, design: str | None = None) -> list[LeaderboardRow]:
        """Return one row per controller and design, ranked (falls, then median RMS tilt).

        The population columns come from :func:`mwip.studies.montecarlo.summarize` of
        each field's table (drift from its ``distance_m`` column, over the same runs).

        Parameters
        ----------
        design : str, optional
            :data:`AUTOMATIC` or :data:`TUNED` for that field alone; None: both, ranked
            together.

        Returns
        -------
        list of LeaderboardRow
            Fewest population falls first, ties broken by the median RMS tilt; a tuned
            row of a search without a fall-free candidate (no numbers) last.
        """
        rows = []
        designs = (AUTOMATIC, TUNED) if design is None else (design,)
        for d in designs:
            rows += self._rows(d)
        return sorted(rows, key=LeaderboardRow.rank_key)

    def _rows(self, design: str) -> list[LeaderboardRow]:
        ref = self.host_time[REFERENCE]
        rows = []
        measured = self.measures(design)
        host = self.host_time if design == AUTOMATIC else (
            self.tuning.host_time if self.tuning is not None else {})  # fmt: skip
        for s in mc.summarize(measured.table) if measured is not None else ():
            m = self._field(design)
            name = s.controller
            t = m.table.for_controller(name)
            ok = ~(t["fell"] | (t["status"] != "completed"))
            drift = float(np.median(np.abs(t["distance_m"][ok]))) if ok.any() else math.nan
            case2 = m.asbuilt.get("case2", name)
            rows.append(LeaderboardRow(
                controller=name, design=design, runs=s.runs, failed=s.failed, fell=s.fell,
                rms_tilt_deg=s.stats["rms_tilt_deg"][0], rms_yaw_deg=s.stats["rms_yaw_deg"][0],
                rms_torque_Nm=s.stats["rms_torque_Nm"][0], drift_m=drift,
                asbuilt_falls=sum(m.asbuilt.get(c, name).fell for c in m.asbuilt.cases),
                asbuilt_rms_tilt_deg=math.degrees(case2.rms_tilt),
                roa_area_deg2_s=self.roa_area(name, design),
                max_delay_ms=self.survived("delay", name, design),
                max_noise_x=self.survived("noise", name, design),
                max_payload_kg=self.survived("payload", name, design),
                host_time_ratio=host[name] / ref,
            ))  # fmt: skip
        if design == TUNED and self.tuning is not None:
            nan = math.nan
            for name, found in self.tuning.searches.items():
                if found.best is None:
                    rows.append(LeaderboardRow(
                        name, TUNED, None, None, None, nan, nan, nan, nan, None, nan, nan,
                        nan, nan, nan, nan,
                        note=f"no fall-free candidate in {found.evaluations} evaluations on "
                        f"{self.spec.tune_n} training robots",
                    ))  # fmt: skip
        return rows

    def leaderboard_csv(self) -> str:
        """Return the leaderboard as CSV (every field of :class:`LeaderboardRow`, repr floats).

        Returns
        -------
        str
            A header and one line per controller, ranked.
        """
        buf = io.StringIO()
        names = [f.name for f in fields(LeaderboardRow)]
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(["rank", *names])
        for i, row in enumerate(self.leaderboard(), 1):
            w.writerow([i if row.failed is not None else "",
                        *(repr(getattr(row, n)) if isinstance(getattr(row, n), float)
                          else "" if getattr(row, n) is None else getattr(row, n)
                          for n in names)])  # fmt: skip
        return buf.getvalue()

    def leaderboard_markdown(self) -> str:
        """Return the leaderboard as a Markdown table with its protocol in a note.

        Returns
        -------
        str
            The table, ranked, then what each column is.
        """
        head = ["rank", *(h for _, h, _ in _COLUMNS)]
        lines = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
        for i, row in enumerate(self.leaderboard(), 1):
            if row.note:
                cells = ["-", controller_label(row.controller), row.design, row.note]
                cells += ["-"] * (len(head) - len(cells))
                lines.append("| " + " | ".join(cells) + " |")
                continue
            cells = [str(i)]
            for name, _, fmt in _COLUMNS:
                v = getattr(row, name)
                if name == "controller":
                    cells.append(controller_label(v))
                elif name == "fell":
                    cells.append(f"{row.failed}/{row.runs}")
                elif isinstance(v, float) and not math.isfinite(v):
                    cells.append("-")
                elif name in _STRESS_COLUMNS and v == self.levels(_STRESS_COLUMNS[name])[-1]:
                    cells.append(f">= {v:g}")  # survived the whole grid
                else:
                    cells.append(fmt.format(v))
            lines.append("| " + " | ".join(cells) + " |")
        return "\n".join(lines) + "\n\n" + self.protocol_text()

    def protocol_text(self) -> str:
        """Return, in words, the objective and the protocol of every column.

        Returns
        -------
        str
            Markdown paragraphs.
        """
        s = self.spec
        which = ("the paper's protocol" if self.protocol == paper_protocol()
                 else "the study's protocol (protocol.toml)")  # fmt: skip
        return (
            f"Ranked by population failures, then median RMS tilt, automatic and tuned "
            f"designs together. Automatic: the catalogue's design on the nominal robot, Ts = "
            f"{1e3 * self.protocol.sampling_period:g} ms, torque limit "
            f"{self.protocol.torque_limit:g} N m per wheel. {self.tuning_text()}\n\n"
            f"- Population: {s.n} robots (seed {s.seed}), every parameter scaled by a factor "
            f"in [{1 - s.perturb:g}, {1 + s.perturb:g}), a payload of 0-0.8 kg, slopes uniform "
            f"in [-{s.slope_range_deg:g}, {s.slope_range_deg:g}] deg, {which} "
            f"(paper's: 10 s, pushes at 3 s and 6 s, its sensor noise); the same robots and "
            f"noise seeds for every controller. RMS tilt/yaw/torque and drift (|distance "
            f"travelled|) are medians over the runs that did not fall.\n"
            f"- As built: Cases 0-2 under the paper's protocol on preset {ASBUILT_PRESET!r} "
            f"(scenarios/reference_gearmotor.toml).\n"
            f"- ROA: reference robot, flat, no pushes, {which}'s sensor noise, "
            f"{s.roa_points} x {s.roa_points} grid over initial tilt in "
            f"[-{s.roa_tilt_deg:g}, {s.roa_tilt_deg:g}] deg x tilt rate in "
            f"[-{s.roa_rate_deg_s:g}, {s.roa_rate_deg_s:g}] deg/s, {s.roa_duration:g} s "
            f"runs; a point recovers when the robot does not fall (60 deg) and its tilt stays "
            f"within {math.degrees(RECOVERED_TILT):g} deg over the last {SETTLE_WINDOW:g} s; "
            f"area = recovering points x cell area.\n"
            f"- Stresses on Case 0 (reference robot, {which}'s pushes), designed for the "
            f"unstressed protocol; the largest level survived (no fall) with every lower "
            f"level survived too ('>= top level' when it survives the whole grid; the loop "
            f"models delays up to {MAX_DELAY_PERIODS} sampling periods), on the grids delay "
            f"{list(s.delays_ms)} ms, noise "
            f"{list(s.noise_multiples)} x the paper's tilt and gyro noise, payload "
            f"{list(s.payloads_kg)} kg at {STRESS_PAYLOAD_HEIGHT:g} m above the axle; '-': fell at "
            f"the first level.\n"
            f"- Host time: wall time of the simulated run per sample (plant included), "
            f"fastest of {s.timing_repeats} taken in turn, over DSCNDO's in the same run; the "
            f"machine is shared, so only the ratio means anything; the ratio is to the "
            f"automatic DSCNDO.\n"
        )

    def tuning_text(self) -> str:
        """Return, in one paragraph, how the tuned rows were tuned (or that they were not).

        Returns
        -------
        str
            Markdown.
        """
        s = self.spec
        if self.tuning is None:
            return "Tuned rows were not run (tune_evals = 0)."
        return (
            f"Tuned: every controller with settable gains, its declared values "
            f"(mwip.control.gains.SEARCHED_KEYS: DSC's gains; the others' bandwidths, weights "
            f"or rates) searched by `mwip tune` from its automatic design with one budget, "
            f"{s.tune_evals} candidates each run on the same {s.tune_n} training robots "
            f"(seed {s.tune_seed}, the population's ranges; not the robots below, which are "
            f"the held-out population), one objective for every controller, "
            f"{s.tune_objective.text()} (yaw is in it because the paper reports tilt and "
            f"yaw, and tilt alone let searches give up the heading); a weight on the two "
            f"wheels (R of LQR, "
            f"LQG, MPC) searched as one value, R = r I2, the robot being symmetric; the "
            f"tuned values "
            f"(tuned.toml) then run through every measure below, the as-built ones on the "
            f"robot as built. The paper's printed LQR has no settable gains: automatic only."
        )


def _nan_last(v: float) -> float:
    return v if math.isfinite(v) else math.inf


def region_of_attraction(controller, spec: BenchmarkSpec,
                         protocol: Protocol | None = None) -> np.ndarray:  # fmt: skip
    """Return which initial (tilt, tilt rate) of the grid ``controller`` recovers from.

    Parameters
    ----------
    controller
        A controller object (reset by the loop at the start of every run).
    spec : BenchmarkSpec
        The grid and run length.
    protocol : Protocol, optional
        Its timing, sensors and limits (default the paper's); its pushes are dropped.

    Returns
    -------
    ndarray of bool
        ``[i, j]``: the run from tilt rate ``rates[i]`` and tilt ``tilts[j]``
        (:meth:`BenchmarkSpec.roa_axes`) recovers.
    """
    protocol = (protocol or paper_protocol()).replace(pushes=(), duration=spec.roa_duration)
    base = protocol.scenario(CASES["case0"])
    tilts, rates = spec.roa_axes()
    out = np.zeros((rates.size, tilts.size), dtype=bool)
    for i, rate in enumerate(rates):
        for j, tilt in enumerate(tilts):
            r = simulate(controller, base, initial_state=(0.0, tilt, 0.0, 0.0, rate, 0.0))
            last = r.time >= r.time[-1] - SETTLE_WINDOW
            out[i, j] = (r.status == "completed"
                         and float(np.max(np.abs(r.state[last, 1]))) <= RECOVERED_TILT)  # fmt: skip
    return out


def _payload_case(mass: float) -> Case:
    ref = RobotParams.reference()
    if mass <= 0.0:
        return CASES["case0"]
    body = body_from_parts(ref.body, BodyPart(mass, STRESS_PAYLOAD_HEIGHT))
    plant = ref.replace(mb=body.mass, l=body.height, Ixx=body.Ixx, Iyy=body.Iyy, Izz=body.Izz)
    return custom_case(plant, nominal=ref, slope=0.0, name=f"payload{mass:g}kg")


def _stress_runs(name: str, spec: BenchmarkSpec, protocol: Protocol) -> dict:
    case0 = CASES["case0"]
    controller = make_controller(name, case0, protocol)
    out = {}

    def one(scenario) -> tuple[bool, float]:
        m = run_metrics(simulate(controller, scenario))
        return (m.fell or m.status != "completed", m.rms_tilt)

    out["delay"] = [one(protocol.replace(actuation_delay=d * 1e-3).scenario(case0))
                    for d in spec.delays_ms]  # fmt: skip
    sens = protocol.sensors
    out["noise"] = [
        one(protocol.replace(sensors=replace(sens, tilt_noise=sens.tilt_noise * k,
                                             gyro_noise=sens.gyro_noise * k)).scenario(case0))
        for k in spec.noise_multiples
    ]  # fmt: skip
    out["payload"] = [one(protocol.scenario(_payload_case(m))) for m in spec.payloads_kg]
    return out


def _host_times(controllers: dict, protocol: Protocol, repeats: int) -> dict:
    """Wall seconds per sample of each controller's Case 0 run, the fastest of the repeats.

    ``controllers`` maps a key to a built controller. The repeats go round the
    controllers in turn, so a change of the machine's load falls on all of them alike;
    the minimum is the run least disturbed by other work.
    """
    scenario = protocol.scenario(CASES["case0"])
    samples = round(scenario.duration / scenario.sampling_period)
    for c in controllers.values():
        simulate(c, scenario)  # compile and warm the caches first
    best = dict.fromkeys(controllers, math.inf)
    for _ in range(repeats):
        for key, c in controllers.items():
            t0 = time.perf_counter()
            simulate(c, scenario)
            best[key] = min(best[key], (time.perf_counter() - t0) / samples)
    return best


def _measure(names: tuple, spec: BenchmarkSpec, protocol: Protocol, asbuilt: Protocol,
             workers, say, design: str) -> Measures:  # fmt: skip
    """Run every measure but the host time of controllers ``names`` under ``protocol``."""
    mc_spec = mc.MonteCarloSpec(n=spec.n, controllers=names, perturb=spec.perturb,
                                slope_range=spec.slope_range_deg, seed=spec.seed,
                                protocol=protocol)  # fmt: skip
    table = mc.run(mc_spec, execution=mc.Execution(workers=workers))
    say(f"{design}: population: {spec.n} robots x {len(names)} controllers")
    built, _ = run_study(asbuilt, controllers=names,
                         title="Robot as built (reference-gearmotor)")  # fmt: skip
    say(f"{design}: as built: Cases 0-2")
    roa: dict = {}
    stress: dict[str, dict] = {k: {} for k in STRESSES}
    for name in names:
        roa[name] = region_of_attraction(make_controller(name, CASES["case0"], protocol), spec,
                                         protocol)  # fmt: skip
        for k, v in _stress_runs(name, spec, protocol).items():
            stress[k][name] = v
        say(f"{design}: {name}: region of attraction and stresses")
    return Measures(names, protocol, table, built, roa, stress)


def _tune_all(spec: BenchmarkSpec, protocol: Protocol, workers, say) -> dict:
    """Search every tunable controller of the spec with the same budget (module docstring)."""
    searches = {}
    for name in spec.controllers:
        if name not in tn.TUNABLE_CONTROLLERS:
            continue
        found = tn.search(spec.tune_spec(name, protocol), workers=workers)
        best = found.best
        start = f"{found.start.J:.4g}" if found.start.feasible else "infeasible"
        what = f"J {start} -> {best.J:.4g}" if best is not None else "no fall-free candidate"
        say(f"tuning: {name}: {found.evaluations} evaluations, {what}")
        searches[name] = found
    return searches


def run_benchmark(spec: BenchmarkSpec, *, protocol: Protocol | None = None,
                  workers: int | None = None,
                  progress: Callable[[str], None] | None = None) -> Benchmark:  # fmt: skip
    """Run the benchmark (see the module docstring).

    Parameters
    ----------
    spec : BenchmarkSpec
        What to run.
    protocol : Protocol, optional
        The protocol of the population, the region of attraction and the stresses
        (default :func:`mwip.paper_protocol`; the as-built runs always use the paper's
        protocol on the robot as built).
    workers : int, optional
        Local workers of the population study and the tuning (default: the CPUs).
    progress : callable(str), optional
        Called with a line after each stage and controller.

    Returns
    -------
    Benchmark
        The results.
    """
    if not isinstance(spec, BenchmarkSpec):
        raise ParameterError(f"spec must be a BenchmarkSpec, got {type(spec).__name__}")
    say = progress or (lambda _msg: None)
    protocol = protocol or paper_protocol()
    if not isinstance(protocol, Protocol):
        raise ParameterError(f"protocol must be a Protocol, got {type(protocol).__name__}")
    names = spec.controllers
    asbuilt = asbuilt_protocol(ASBUILT_PRESET)
    auto = _measure(names, spec, protocol, asbuilt, workers, say, AUTOMATIC)
    timed = {(AUTOMATIC, n): make_controller(n, CASES["case0"], protocol) for n in names}
    tuning = None
    if spec.tune_evals:
        searches = _tune_all(spec, protocol, workers, say)
        tuned = tuple(n for n, s in searches.items() if s.best is not None)
        gains, built_gains = protocol.controllers, asbuilt.controllers
        for n in tuned:
            best = searches[n].best.settings
            gains = tn.candidate_protocol(spec.tune_spec(n, protocol.replace(controllers=gains)),
                                          best).controllers  # fmt: skip
            built_gains = replace(built_gains, **{n: gains.get(n)})
        measures = None
        if tuned:
            tuned_protocol = protocol.replace(controllers=gains)
            measures = _measure(tuned, spec, tuned_protocol,
                                asbuilt.replace(controllers=built_gains), workers, say,
                                TUNED)  # fmt: skip
            timed |= {(TUNED, n): make_controller(n, CASES["case0"], tuned_protocol)
                      for n in tuned}  # fmt: skip
        tuning = Tuning(searches, measures, {})
    host = _host_times(timed, protocol, spec.timing_repeats)
    say("host time")
    if tuning is not None:
        tuning = replace(tuning, host_time={n: v for (d, n), v in host.items() if d == TUNED})
    return Benchmark(spec, auto.table, auto.asbuilt, auto.roa, auto.stress,
                     {n: v for (d, n), v in host.items() if d == AUTOMATIC}, protocol,
                     tuning)  # fmt: skip


def _place(rows: list, ref: LeaderboardRow, key: str, larger_better: bool) -> tuple[str, str]:
    """Return DSCNDO's place on ``key`` among ``rows`` ("2" or "1, tied with 3") and the best."""
    worst = -math.inf if larger_better else math.inf
    vals = [(v if math.isfinite(v) else worst, r.controller)
            for r in rows for v in [getattr(r, key)]]  # fmt: skip
    vals.sort(key=lambda t: -t[0] if larger_better else t[0])
    mine = getattr(ref, key)
    mine = mine if math.isfinite(mine) else worst
    pos = 1 + sum(1 for v, _ in vals if (v > mine if larger_better else v < mine))
    ties = sum(1 for v, _ in vals if v == mine) - 1
    tie = f", tied with {ties}" if ties else ""
    return f"{pos}{tie}", controller_label(vals[0][1])


_CLAIMS = (
    ("rms_tilt_deg", "median RMS tilt", False),
    ("rms_yaw_deg", "median RMS yaw", False),
    ("rms_torque_Nm", "median RMS torque (effort)", False),
    ("drift_m", "drift", False),
    ("asbuilt_rms_tilt_deg", "RMS tilt as built (Case 2)", False),
    ("roa_area_deg2_s", "region-of-attraction area", True),
    ("max_delay_ms", "largest actuation delay survived", True),
    ("max_noise_x", "largest sensor-noise multiple survived", True),
    ("max_payload_kg", "largest payload survived", True),
)


def _claim(rows: list, ref: LeaderboardRow) -> tuple[list[str], list[str]]:
    """DSCNDO's place on every measure among ``rows``: the lines and where it loses."""
    k = len(rows)
    rank = 1 + [r.controller for r in rows].index(REFERENCE)
    lines = [f"- Overall rank (population failures, then median RMS tilt): DSCNDO is "
             f"**{rank} of {k}** ({ref.failed}/{ref.runs} population failures)."]  # fmt: skip
    losses: list[str] = []
    for key, what, larger in _CLAIMS:
        pos, best = _place(rows, ref, key, larger)
        lines.append(f"- {what}: DSCNDO {getattr(ref, key):.3g} ranks {pos} of {k} "
                     f"(best: {best}).")  # fmt: skip
        if not pos.startswith("1"):
            losses.append(f"{what} ({best} is best; DSCNDO ranks {pos.split(',')[0]})")
    return lines, losses


def _beaten(rows: list, ref: LeaderboardRow) -> list[str]:
    return [controller_label(r.controller) for r in rows
            if r.controller != REFERENCE and r.failed <= ref.failed
            and r.rms_tilt_deg < ref.rms_tilt_deg]  # fmt: skip


def _summary(b: Benchmark) -> str:
    rows = b.leaderboard(AUTOMATIC)
    ref = next(r for r in rows if r.controller == REFERENCE)
    k = len(rows)
    lines = [
        "# Controller benchmark: the paper's claim against the whole field\n",
        "Huang et al. claim that DSCNDO balances better than LQR and DSC (smaller tilt and "
        "yaw errors under model error and disturbances). Here it meets every balance "
        f"controller of the catalogue ({k}) on the same robots, seeds and protocol, first "
        "each with its automatic design, then each tuned with the same budget.\n",
        "## Automatic designs\n",
    ]
    claim, losses = _claim(rows, ref)
    lines += claim
    lines.append(f"- Cost: DSCNDO's host time per sample is the reference (1.00); the others "
                 f"range {min(r.host_time_ratio for r in rows):.2f}-"
                 f"{max(r.host_time_ratio for r in rows):.2f} x.")  # fmt: skip
    if losses:
        lines.append("\nWhere the paper's method loses to another design: " + "; ".join(losses)
                     + ".")  # fmt: skip
    beaten = _beaten(rows, ref)
    if beaten:
        lines.append("\nOn the ranking itself: " + ", ".join(beaten) + " fail no more "
                     "often than DSCNDO on the population and hold a smaller median RMS "
                     "tilt.")  # fmt: skip
    else:
        lines.append("\nNo controller fails less often than DSCNDO with a smaller median tilt.")
    lines += ["", "## Every controller tuned with the same budget\n", b.tuning_text(), ""]
    lines += _tuned_summary(b, rows)
    lines += ["", "## Leaderboard\n", b.leaderboard_markdown()]
    return "\n".join(lines) + "\n"


def _tuned_summary(b: Benchmark, automatic: list) -> list[str]:
    """Return the claim re-asked of the tuned field, and what tuning changed per controller."""
    if b.tuning is None:
        return ["So this compares automatic designs only; a controller whose automatic design "
                "is poor may do better tuned."]  # fmt: skip
    all_tuned = b.leaderboard(TUNED)
    rows = [r for r in all_tuned if not r.note]
    lines = []
    missing = [r for r in all_tuned if r.note]
    if missing:
        lines.append("No fall-free candidate, so no tuned row: " + "; ".join(
            f"{controller_label(r.controller)} ({r.note})" for r in missing) + ".")  # fmt: skip
    ref = next((r for r in rows if r.controller == REFERENCE), None)
    if ref is None:
        lines.append("DSCNDO's search found no fall-free candidate: the claim cannot be asked "
                     "of the tuned field.")  # fmt: skip
        return lines
    tilt_pos, tilt_best = _place(rows, ref, "rms_tilt_deg", False)
    first = tilt_pos.startswith("1")
    lines.append(
        f"**Does DSCNDO still rank first on tilt when everyone is tuned? "
        f"{'Yes' if first else 'No'}.** Tuned DSCNDO's median RMS tilt is "
        f"{ref.rms_tilt_deg:.3g} deg, {tilt_pos} of {len(rows)} tuned controllers"
        + ("" if first else f"; the smallest is {tilt_best}'s "
           f"({min(r.rms_tilt_deg for r in rows if math.isfinite(r.rms_tilt_deg)):.3g} deg)")
        + ".\n"
    )  # fmt: skip
    claim, losses = _claim(rows, ref)
    lines += claim
    if losses:
        lines.append("\nWhere tuned DSCNDO loses to another tuned design: " + "; ".join(losses)
                     + ".")  # fmt: skip
    beaten = _beaten(rows, ref)
    if beaten:
        lines.append("\nOn the tuned ranking: " + ", ".join(beaten) + " fail no more often "
                     "than tuned DSCNDO and hold a smaller median RMS tilt.")  # fmt: skip
    auto = {r.controller: r for r in automatic}
    changes, worse = [], []
    for r in rows:
        a = auto[r.controller]
        changes.append(f"{controller_label(r.controller)} {a.rms_tilt_deg:.3g} -> "
                       f"{r.rms_tilt_deg:.3g}")  # fmt: skip
        if r.failed > a.failed:
            worse.append(f"{controller_label(r.controller)} ({a.failed} -> {r.failed} of "
                         f"{r.runs})")  # fmt: skip
    lines.append("\nMedian RMS tilt on the held-out population, automatic -> tuned (deg): "
                 + "; ".join(changes) + ".")  # fmt: skip
    if worse:
        lines.append("Tuned on a few training robots, these fail more often on the "
                     "held-out population than their automatic design: " + "; ".join(worse)
                     + ".")  # fmt: skip
    return lines


def write_benchmark(b: Benchmark, out: str | Path, *, overwrite: bool = False) -> list[Path]:
    """Write the benchmark's folder (an ``INCOMPLETE`` marker until it is whole).

    Parameters
    ----------
    b : Benchmark
        The results.
    out : path
        The folder: new or empty, or any with ``overwrite``.
    overwrite : bool
        Replace the files of a non-empty folder.

    Returns
    -------
    list of Path
        The files written.
    """
    out = Path(out)
    prepare_out_dir(out, overwrite)
    marker = out / INCOMPLETE
    write_file(marker, "This benchmark was interrupted before it finished; its files are "
                       "partial. Run it again with --force.\n")  # fmt: skip
    files = []

    def write(name: str, text: str) -> None:
        files.append(write_file(out / name, text))

    write("leaderboard.md", "# Controller benchmark\n\n" + b.leaderboard_markdown())
    write("leaderboard.csv", b.leaderboard_csv())
    write("asbuilt.md", f"# {b.asbuilt.title}\n\n" + b.asbuilt.to_markdown())
    files.append(b.table.write(out / "population_runs.csv"))
    tuned = b.measures(TUNED)
    if tuned is not None:
        write("asbuilt_tuned.md", f"# {tuned.asbuilt.title}, tuned designs\n\n"
              + tuned.asbuilt.to_markdown())  # fmt: skip
        files.append(tuned.table.write(out / "population_runs_tuned.csv"))
        write("tuned.toml", b.tuned_toml())
    write("summary.md", _summary(b))
    write("spec.txt", b.spec.as_text())
    write("protocol.toml", b.protocol.to_toml())
    from mwip.viz import figures as plots

    tilts, rates = b.spec.roa_axes()
    files.append(plots.roa_figure(
        {c: b.roa[c] for c in b.spec.controllers}, np.degrees(tilts), np.degrees(rates),
        out / "roa.png",
    ))  # fmt: skip
    panels = {
        f"{k} ({u})": (b.levels(k), {c: b.stress[k][c] for c in b.spec.controllers})
        for k, u in STRESSES.items()
    }
    files.append(plots.robustness_figure(panels, out / "robustness.png"))
    if tuned is not None:
        # The tuned field in figures of its own, each controller in its automatic colour.
        files.append(plots.roa_figure(
            {c: tuned.roa[c] for c in tuned.controllers}, np.degrees(tilts), np.degrees(rates),
            out / "roa_tuned.png", title="tuned designs", field=b.spec.controllers,
        ))  # fmt: skip
        panels = {
            f"{k} ({u})": (b.levels(k), {c: tuned.stress[k][c] for c in tuned.controllers})
            for k, u in STRESSES.items()
        }
        files.append(plots.robustness_figure(panels, out / "robustness_tuned.png",
                                             title="tuned designs",
                                             field=b.spec.controllers))  # fmt: skip
    marker.unlink()
    return files
