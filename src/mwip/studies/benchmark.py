"""The controller benchmark: every balance controller of the catalogue, compared fairly.

Every controller that balances (:data:`mwip.control.catalog.REGISTRY`, the entries that
do not track a command; a new registration appears here by itself) is designed
automatically (:func:`mwip.sim.protocol.make_controller`: its catalogue design on the
nominal robot, for the protocol's Ts and torque limit, never re-tuned here) and run
under one protocol on the same robots with the same noise seeds:

- **population**: a Monte Carlo study (:func:`mwip.studies.montecarlo.run`) of ``n``
  robots, every parameter scaled by a factor in [0.8, 1.2), a payload of 0-0.8 kg,
  slopes uniform in [-5, 5] deg, the paper's protocol (10 s, pushes at 3 s and 6 s);
  falls, RMS tilt, yaw and torque and the distance travelled (drift);
- **as built**: Cases 0-2 under the paper's protocol on the robot as built (preset
  ``reference-gearmotor``, ``scenarios/reference_gearmotor.toml``: gearmotors with
  rotor inertia driven by PWM, IMU with a Kalman tilt filter, motor-shaft encoders);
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
  on Case 0, the fastest of a few repeats taken in turn, as a ratio to DSCNDO measured
  in the same run.

:func:`run_benchmark` returns a :class:`Benchmark`; :func:`write_benchmark` writes its
folder (leaderboard.md/.csv, the population table, the figures, summary.md).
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
from mwip.studies.reproduce import INCOMPLETE, StudyTable, prepare_out_dir, run_study

__all__ = [
    "BenchmarkSpec",
    "Benchmark",
    "LeaderboardRow",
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
#: The controller the host time is a ratio to.
REFERENCE = "dscndo"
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
            20 robots, an 11 x 11 grid, coarser stress grids, 3 timing repeats.
        """
        small: dict[str, Any] = dict(n=20, roa_points=11,
                     delays_ms=(0, 10, 20, 40, 60, 100),
                     noise_multiples=(1, 4, 16, 64, 256, 1024),
                     payloads_kg=(0, 1, 2, 4, 8, 12, 16),
                     timing_repeats=3)  # fmt: skip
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
    runs, failed, fell : int
        Population runs, runs that failed (fell or diverged), runs that fell.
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
        Host time per sample over DSCNDO's.
    """

    controller: str
    runs: int
    failed: int
    fell: int
    rms_tilt_deg: float
    rms_yaw_deg: float
    rms_torque_Nm: float
    drift_m: float
    asbuilt_falls: int
    asbuilt_rms_tilt_deg: float
    roa_area_deg2_s: float
    max_delay_ms: float
    max_noise_x: float
    max_payload_kg: float
    host_time_ratio: float


#: Leaderboard columns: (field, printed header, format).
_COLUMNS = (
    ("controller", "controller", "{}"),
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
    """

    spec: BenchmarkSpec
    table: mc.MonteCarloTable
    asbuilt: StudyTable
    roa: dict
    stress: dict
    host_time: dict
    protocol: Protocol = field(default_factory=paper_protocol)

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

    def survived(self, stress: str, controller: str) -> float:
        """Return the largest level up to which ``controller`` survives every level.

        Parameters
        ----------
        stress : str
            One of :data:`STRESSES`.
        controller : str
            The controller.

        Returns
        -------
        float
            The level (nan when it falls at the first).
        """
        best = math.nan
        for level, (fell, _) in zip(self.levels(stress), self.stress[stress][controller],
                                    strict=True):  # fmt: skip
            if fell:
                break
            best = level
        return best

    def roa_area(self, controller: str) -> float:
        """Return the area of ``controller``'s recovering set (deg x deg/s, cell sum).

        Parameters
        ----------
        controller : str
            The controller.

        Returns
        -------
        float
            Number of recovering points times the area of one grid cell.
        """
        k = self.spec.roa_points
        cell = (2 * self.spec.roa_tilt_deg / (k - 1)) * (2 * self.spec.roa_rate_deg_s / (k - 1))
        return float(np.sum(self.roa[controller])) * cell

    def leaderboard(self) -> list[LeaderboardRow]:
        """Return one row per controller, ranked (falls, then median RMS tilt).

        The population columns come from :func:`mwip.studies.montecarlo.summarize` of
        :attr:`table` (drift from its ``distance_m`` column, over the same runs).

        Returns
        -------
        list of LeaderboardRow
            Fewest population falls first, ties broken by the median RMS tilt.
        """
        rows = []
        ref = self.host_time[REFERENCE]
        for s in mc.summarize(self.table):
            name = s.controller
            t = self.table.for_controller(name)
            ok = ~(t["fell"] | (t["status"] != "completed"))
            drift = float(np.median(np.abs(t["distance_m"][ok]))) if ok.any() else math.nan
            case2 = self.asbuilt.get("case2", name)
            rows.append(LeaderboardRow(
                controller=name, runs=s.runs, failed=s.failed, fell=s.fell,
                rms_tilt_deg=s.stats["rms_tilt_deg"][0], rms_yaw_deg=s.stats["rms_yaw_deg"][0],
                rms_torque_Nm=s.stats["rms_torque_Nm"][0], drift_m=drift,
                asbuilt_falls=sum(self.asbuilt.get(c, name).fell for c in self.asbuilt.cases),
                asbuilt_rms_tilt_deg=math.degrees(case2.rms_tilt),
                roa_area_deg2_s=self.roa_area(name),
                max_delay_ms=self.survived("delay", name),
                max_noise_x=self.survived("noise", name),
                max_payload_kg=self.survived("payload", name),
                host_time_ratio=self.host_time[name] / ref,
            ))  # fmt: skip
        return sorted(rows, key=lambda r: (r.failed, _nan_last(r.rms_tilt_deg)))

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
            w.writerow([i, *(repr(getattr(row, n)) if isinstance(getattr(row, n), float)
                             else getattr(row, n) for n in names)])  # fmt: skip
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
            f"Ranked by population failures, then median RMS tilt. Every controller is its "
            f"catalogue's automatic design on the nominal robot (no tuning), Ts = "
            f"{1e3 * self.protocol.sampling_period:g} ms, torque limit "
            f"{self.protocol.torque_limit:g} N m per wheel.\n\n"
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
            f"machine is shared, so only the ratio means anything.\n"
            f"- Tuned rows are missing: `mwip tune` tunes only DSC/DSCNDO gains "
            f"(mwip.studies.tune.TUNABLE_CONTROLLERS), so a same-budget tuning of every "
            f"controller is not available; these are automatic designs only.\n"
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


def _host_times(spec: BenchmarkSpec, protocol: Protocol) -> dict[str, float]:
    """Wall seconds per sample of each controller's Case 0 run, the fastest of the repeats.

    The repeats go round the controllers in turn, so a change of the machine's load
    falls on all of them alike; the minimum is the run least disturbed by other work.
    """
    case0 = CASES["case0"]
    scenario = protocol.scenario(case0)
    samples = round(scenario.duration / scenario.sampling_period)
    controllers = {n: make_controller(n, case0, protocol) for n in spec.controllers}
    for c in controllers.values():
        simulate(c, scenario)  # compile and warm the caches first
    best = dict.fromkeys(controllers, math.inf)
    for _ in range(spec.timing_repeats):
        for name, c in controllers.items():
            t0 = time.perf_counter()
            simulate(c, scenario)
            best[name] = min(best[name], (time.perf_counter() - t0) / samples)
    return best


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
        Local workers of the population study (default: the CPUs).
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
    mc_spec = mc.MonteCarloSpec(n=spec.n, controllers=names, perturb=spec.perturb,
                                slope_range=spec.slope_range_deg, seed=spec.seed,
                                protocol=protocol)  # fmt: skip
    table = mc.run(mc_spec, execution=mc.Execution(workers=workers))
    say(f"population: {spec.n} robots x {len(names)} controllers")
    asbuilt, _ = run_study(asbuilt_protocol(ASBUILT_PRESET), controllers=names,
                           title="Robot as built (reference-gearmotor)")  # fmt: skip
    say("as built: Cases 0-2")
    roa: dict = {}
    stress: dict[str, dict] = {k: {} for k in STRESSES}
    for name in names:
        roa[name] = region_of_attraction(make_controller(name, CASES["case0"], protocol), spec,
                                         protocol)  # fmt: skip
        for k, v in _stress_runs(name, spec, protocol).items():
            stress[k][name] = v
        say(f"{name}: region of attraction and stresses")
    host = _host_times(spec, protocol)
    say("host time")
    return Benchmark(spec, table, asbuilt, roa, stress, host, protocol)


def _summary(b: Benchmark) -> str:
    rows = b.leaderboard()
    rank = {r.controller: i for i, r in enumerate(rows, 1)}
    ref = next(r for r in rows if r.controller == REFERENCE)
    k = len(rows)

    def place(key: str, larger_better: bool) -> tuple[str, str]:
        vals = [(getattr(r, key), r.controller) for r in rows]
        vals = [(v if math.isfinite(v) else (-math.inf if larger_better else math.inf), c)
                for v, c in vals]  # fmt: skip
        vals.sort(key=lambda t: -t[0] if larger_better else t[0])
        best = vals[0]
        mine = getattr(ref, key)
        mine = mine if math.isfinite(mine) else (-math.inf if larger_better else math.inf)
        pos = 1 + sum(1 for v, _ in vals if (v > mine if larger_better else v < mine))
        ties = sum(1 for v, _ in vals if v == mine) - 1
        tie = f", tied with {ties}" if ties else ""
        return f"{pos}{tie}", controller_label(best[1])

    lines = [
        "# Controller benchmark: the paper's claim against the whole field\n",
        "Huang et al. claim that DSCNDO balances better than LQR and DSC (smaller tilt and "
        "yaw errors under model error and disturbances). Here it meets every balance "
        f"controller of the catalogue ({k}), each with its automatic design, on the same "
        "robots, seeds and protocol.\n",
        f"- Overall rank (population failures, then median RMS tilt): DSCNDO is "
        f"**{rank[REFERENCE]} of {k}** ({ref.failed}/{ref.runs} population failures).",
    ]
    losses: list[str] = []
    for key, what, larger in (
        ("rms_tilt_deg", "median RMS tilt", False),
        ("rms_yaw_deg", "median RMS yaw", False),
        ("rms_torque_Nm", "median RMS torque (effort)", False),
        ("drift_m", "drift", False),
        ("asbuilt_rms_tilt_deg", "RMS tilt as built (Case 2)", False),
        ("roa_area_deg2_s", "region-of-attraction area", True),
        ("max_delay_ms", "largest actuation delay survived", True),
        ("max_noise_x", "largest sensor-noise multiple survived", True),
        ("max_payload_kg", "largest payload survived", True),
    ):
        pos, best = place(key, larger)
        v = getattr(ref, key)
        lines.append(f"- {what}: DSCNDO {v:.3g} ranks {pos} of {k} (best: {best}).")
        if not pos.startswith("1"):
            losses.append(f"{what} ({best} is best; DSCNDO ranks {pos.split(',')[0]})")
    lines.append(f"- Cost: DSCNDO's host time per sample is the reference (1.00); the others "
                 f"range {min(r.host_time_ratio for r in rows):.2f}-"
                 f"{max(r.host_time_ratio for r in rows):.2f} x.")  # fmt: skip
    beaten = [
        controller_label(r.controller) for r in rows
        if r.controller != REFERENCE and r.failed <= ref.failed
        and r.rms_tilt_deg < ref.rms_tilt_deg
    ]  # fmt: skip
    if losses:
        lines.append("\nWhere the paper's method loses to another design: " + "; ".join(losses)
                     + ".")  # fmt: skip
    if beaten:
        lines.append(
            "\nOn the ranking itself: " + ", ".join(beaten) + " fail no more often "
            "than DSCNDO on the population and hold a smaller median RMS tilt."
        )
    else:
        lines.append("\nNo controller fails less often than DSCNDO with a smaller median tilt.")
    lines += [
        "",
        "Tuned rows are missing: `mwip tune` tunes only DSC and DSCNDO gains "
        "(mwip.studies.tune.TUNABLE_CONTROLLERS); giving every controller the same tuning "
        "budget needs the tuner extended to every controller's settable gains, which is "
        "not done, so this compares automatic designs only. A controller whose automatic "
        "design is poor may do better tuned.",
        "",
        "## Leaderboard\n",
        b.leaderboard_markdown(),
    ]
    return "\n".join(lines) + "\n"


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
    marker.unlink()
    return files
