"""The paper's experiment study in simulation: Cases 0-2 x LQR, DSC, DSCNDO (Sec. V-B).

Every controller is designed on the case's NOMINAL robot and runs on its TRUE plant,
under one protocol (:mod:`mwip.sim.protocol`). :func:`reproduce` runs the study, writes the
figures (the paper's Figs. 5-7 layout), Table IV with the extra columns a reader needs,
a summary that checks the paper's claim against the numbers just computed, and the raw
trajectories.
"""

from __future__ import annotations

import csv
import io
import json
import math
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field, replace
from datetime import datetime
from pathlib import Path

import numpy as np

from mwip._files import INCOMPLETE, mark_complete, mark_incomplete, save_with, write_file
from mwip.control.catalog import CONTROLLER_LABELS, CONTROLLERS, PAPER_CONTROLLERS, controller_label
from mwip.errors import OutputExistsError
from mwip.plant.cases import CASES, Case
from mwip.plant.params import RobotParams
from mwip.sim.loop import simulate
from mwip.sim.metrics import RunMetrics, run_metrics
from mwip.sim.protocol import Protocol, asbuilt_protocol, paper_protocol
from mwip.sim.result import SimulationResult
from mwip.sim.slots import STATUS_COMPLETED
from mwip.studies.entries import study_controllers

__all__ = [
    "run_study",
    "StudyTable",
    "Study",
    "reproduce",
    "INCOMPLETE",
    "run_asbuilt",
    "save_trajectories",
]


@dataclass(frozen=True)
class StudyRow:
    """One row of a :class:`StudyTable`: a case, a controller and the metrics of its run."""

    case: str
    controller: str
    metrics: RunMetrics


@dataclass(frozen=True)
class StudyTable:
    """Table IV and the extra columns, one row per (case, controller)."""

    rows: tuple[StudyRow, ...]
    title: str = "Table IV"

    def get(self, case: str, controller: str) -> RunMetrics:
        """Return the metrics of ``controller`` on ``case``; KeyError if there is no such row."""
        for row in self.rows:
            if row.case == case and row.controller == controller:
                return row.metrics
        raise KeyError((case, controller))

    @property
    def cases(self) -> tuple[str, ...]:
        """The cases of the rows, in the order they first appear."""
        return tuple(dict.fromkeys(r.case for r in self.rows))

    @property
    def controllers(self) -> tuple[str, ...]:
        """The controllers of the rows, in the order they first appear."""
        return tuple(dict.fromkeys(r.controller for r in self.rows))

    COLUMNS = (
        ("case", "case", None),
        ("controller", "controller", None),
        ("rms_tilt_deg", "RMS tilt (deg)", "rms_tilt"),
        ("rms_yaw_deg", "RMS yaw (deg)", "rms_yaw"),
        ("peak_tilt_deg", "peak tilt (deg)", "peak_tilt"),
        ("rms_torque_Nm", "RMS torque (N m)", "rms_torque"),
        ("final_speed_mps", "final speed (m/s)", "final_speed"),
        ("distance_m", "distance (m)", "distance"),
        ("saturation_pct", "at torque limit (% of samples)", "saturation"),
        ("fell", "fell", "fell"),
    )

    def records(self) -> list[dict]:
        """Return the rows as dicts in SI-with-degrees units, as written to CSV."""
        out = []
        for row in self.rows:
            m = row.metrics
            out.append(
                {
                    "case": row.case,
                    "controller": row.controller,
                    "rms_tilt_deg": math.degrees(m.rms_tilt),
                    "rms_yaw_deg": math.degrees(m.rms_yaw),
                    "peak_tilt_deg": math.degrees(m.peak_tilt),
                    "rms_torque_Nm": m.rms_torque,
                    "final_speed_mps": m.final_speed,
                    "distance_m": m.distance,
                    "saturation_pct": 100.0 * m.saturation,
                    "fell": m.fell,
                }
            )
        return out

    def to_csv(self) -> str:
        """Return the table as CSV text: :meth:`records`, floats to 6 significant digits."""
        buf = io.StringIO()
        writer = csv.DictWriter(buf, fieldnames=[c[0] for c in self.COLUMNS], lineterminator="\n")
        writer.writeheader()
        for rec in self.records():
            writer.writerow(
                {k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in rec.items()}
            )
        return buf.getvalue()

    def to_markdown(self) -> str:
        """Return the table as Markdown, the units in the column titles."""
        head = "| " + " | ".join(c[1] for c in self.COLUMNS) + " |"
        rule = "|" + "|".join("---" for _ in self.COLUMNS) + "|"
        lines = [head, rule]
        for rec in self.records():
            cells = [
                rec["case"],
                CONTROLLER_LABELS.get(rec["controller"], rec["controller"]),
                f"{rec['rms_tilt_deg']:.3f}",
                f"{rec['rms_yaw_deg']:.3f}",
                f"{rec['peak_tilt_deg']:.2f}",
                f"{rec['rms_torque_Nm']:.3f}",
                f"{rec['final_speed_mps']:+.3f}",
                f"{rec['distance_m']:.3f}",
                f"{rec['saturation_pct']:.1f}",
                "yes" if rec["fell"] else "no",
            ]
            lines.append("| " + " | ".join(cells) + " |")
        return "\n".join(lines) + "\n"


@dataclass(frozen=True, eq=False)
class AsBuiltStudy:
    """Table IV on the robot as built (:func:`mwip.sim.protocol.asbuilt_protocol`).

    The table, the runs, and per run the fraction of samples at the voltage or current
    limit (from the loop's actuator record).
    """

    table: StudyTable
    results: dict[tuple[str, str], SimulationResult]
    protocol: Protocol

    def drive_limit(self, case: str, controller: str) -> float:
        """Return the fraction of samples at a wheel's voltage limit (|d| = 1) or current limit."""
        aux = self.results[(case, controller)].aux
        hit = (aux["at_voltage_limit"] > 0) | (aux["at_current_limit"] > 0)
        return float(np.mean(hit)) if hit.size else 0.0

    def records(self) -> list[dict]:
        """Return the table's records, each with ``drive_limit_pct`` (% of samples)."""
        out = []
        for rec, row in zip(self.table.records(), self.table.rows, strict=True):
            rec = dict(rec)
            rec["drive_limit_pct"] = 100.0 * self.drive_limit(row.case, row.controller)
            out.append(rec)
        return out

    FIELDS = ("case", "controller", "rms_tilt_deg", "rms_yaw_deg", "peak_tilt_deg",
              "rms_torque_Nm", "drive_limit_pct", "saturation_pct", "final_speed_mps",
              "distance_m", "fell")  # fmt: skip

    def to_csv(self) -> str:
        """Return the table as CSV text (:attr:`FIELDS`), floats to 6 significant digits."""
        buf = io.StringIO()
        writer = csv.DictWriter(buf, fieldnames=self.FIELDS, lineterminator="\n")
        writer.writeheader()
        for rec in self.records():
            writer.writerow(
                {k: (f"{rec[k]:.6g}" if isinstance(rec[k], float) else rec[k])
                 for k in self.FIELDS}
            )  # fmt: skip
        return buf.getvalue()

    def to_markdown(self) -> str:
        """Return the table as Markdown, the units in the column titles."""
        head = (
            "| case | controller | RMS tilt (deg) | RMS yaw (deg) | peak tilt (deg) | "
            "RMS torque command (N m) | at voltage or current limit (% of samples) | "
            "torque command at its limit (% of samples) | final speed (m/s) | "
            "distance (m) | fell |"
        )
        lines = [head, "|" + "|".join("---" for _ in self.FIELDS) + "|"]
        for r in self.records():
            lines.append(
                f"| {r['case']} | {CONTROLLER_LABELS.get(r['controller'], r['controller'])} | "
                f"{r['rms_tilt_deg']:.3f} | {r['rms_yaw_deg']:.3f} | {r['peak_tilt_deg']:.2f} | "
                f"{r['rms_torque_Nm']:.3f} | {r['drive_limit_pct']:.1f} | "
                f"{r['saturation_pct']:.1f} | {r['final_speed_mps']:+.3f} | "
                f"{r['distance_m']:.3f} | {'yes' if r['fell'] else 'no'} |"
            )
        return "\n".join(lines) + "\n"


def run_asbuilt(
    protocol: Protocol | None = None,
    *,
    progress: Callable[[int, int, str], None] | None = None,
) -> AsBuiltStudy:
    """Run Cases 0-2 x the paper's controllers on the robot as built.

    Parameters
    ----------
    protocol : Protocol, optional
        Default :func:`mwip.sim.protocol.asbuilt_protocol` (the paper's pushes).
    progress : callable(done, total, message), optional
        Called after each run.

    Returns
    -------
    AsBuiltStudy
        The table, the runs and the protocol.
    """
    protocol = protocol or asbuilt_protocol()
    table, results = run_study(
        protocol, controllers=PAPER_CONTROLLERS, progress=progress,
        title="Robot as built: 12 V 30:1 gearmotors with rotor inertia, IMU with a Kalman "
        "tilt filter, 64-count encoders on the motor shafts",
    )  # fmt: skip
    return AsBuiltStudy(table, results, protocol)


def asbuilt_summary(ab: AsBuiltStudy) -> list[str]:
    """Return the as-built section of the summary (Markdown lines), stated from its numbers.

    Parameters
    ----------
    ab : AsBuiltStudy
        The study on the robot as built (:func:`run_asbuilt`).

    Returns
    -------
    list of str
        The lines: the set-up, the claim per case and the table.
    """
    t = ab.table
    lines = [f"## {t.title}", ""]
    p = ab.protocol
    # A protocol without a rotor inertia or gear ratio leaves the robot's own.
    built = p.as_built(RobotParams.reference())
    lines.append(
        f"Same cases, pushes and seed; the plant has rotor inertia J_m = "
        f"{built.rotor_inertia:g} kg m^2 at N = {built.gear_ratio:g} (in the controllers' "
        "nominal model too), each wheel a DC gearmotor driven by a PWM duty from the "
        "firmware's torque-to-duty conversion, tilt from a Kalman filter on gyro + "
        f"accelerometer, wheel speed differenced from {p.sensors.encoder_cpr} counts per "
        f"motor revolution ({p.sensors.encoder_cpr * built.gear_ratio:g} per wheel revolution)."
    )
    lines.append("")
    for case in t.cases:
        checks = claim_holds(t, case)
        failed = [k for k, ok in checks.items() if not ok]
        parts = ", ".join(
            f"{CONTROLLER_LABELS[c]} {math.degrees(t.get(case, c).rms_tilt):.3f} / "
            f"{math.degrees(t.get(case, c).rms_yaw):.3f} deg, "
            f"{100 * ab.drive_limit(case, c):.1f}% at the voltage/current limit"
            + (" (fell)" if t.get(case, c).fell else "")
            for c in t.controllers
        )
        verdict = "holds" if not failed else "does not hold (fails: " + ", ".join(failed) + ")"
        lines.append(f"- {case}: claim {verdict}. RMS tilt / yaw: {parts}.")
    lines.append("")
    lines.append(ab.to_markdown())
    return lines


@dataclass(frozen=True, eq=False)
class Study:
    """A study's table and the runs behind it."""

    table: StudyTable
    results: dict[tuple[str, str], SimulationResult]
    protocol: Protocol
    cases: dict[str, Case]
    out_dir: Path | None = None
    files: tuple[Path, ...] = field(default_factory=tuple)
    variant_table: StudyTable | None = None
    asbuilt: AsBuiltStudy | None = None


def run_study(
    protocol: Protocol | None = None,
    cases: Iterable[Case] | None = None,
    controllers: Iterable = CONTROLLERS,
    *,
    progress: Callable[[int, int, str], None] | None = None,
    title: str = "Table IV",
) -> tuple[StudyTable, dict[tuple[str, str], SimulationResult]]:
    """Run every controller on every case.

    Parameters
    ----------
    protocol : Protocol, optional
        Default :func:`mwip.paper_protocol`.
    cases : iterable of Case, optional
        Default Cases 0-2 (:data:`mwip.plant.cases.CASES`).
    controllers : iterable
        Built-in names, controller objects, ``(name, controller)`` or ``(name, factory)``
        pairs (:mod:`mwip.studies.entries`); a factory is called with each case's
        nominal robot and the protocol, as the built-ins are designed.
    progress : callable(done, total, message), optional
        Called after each run.
    title : str
        The table's title.

    Returns
    -------
    table : StudyTable
        One row per (case, controller).
    results : dict
        The run of each ``(case name, controller name)``.
    """
    protocol = protocol or paper_protocol()
    cases = list(cases if cases is not None else CASES.values())
    entries = study_controllers(controllers)
    rows = []
    results = {}
    total = len(cases) * len(entries)
    done = 0
    for case in cases:
        scenario = protocol.scenario(case)
        for entry in entries:
            name = entry.name
            result = simulate(entry.build(case, protocol), scenario)
            results[(case.name, name)] = result
            rows.append(StudyRow(case.name, name, run_metrics(result)))
            done += 1
            if progress is not None:
                progress(done, total, f"{case.name} {name}: {result.status}")
    return StudyTable(tuple(rows), title), results


def _beats(table: StudyTable, case: str, metric: str, winner: str, loser: str) -> bool:
    """Return whether ``winner`` has the lower ``metric`` on ``case``.

    A run that did not complete (fell or diverged) loses every comparison, whatever its
    metric over the part before the end: a robot that fell at 1.3 s, before the yaw push,
    has an RMS yaw of 0.
    """
    a = table.get(case, winner)
    b = table.get(case, loser)
    if a.status != STATUS_COMPLETED:
        return False
    if b.status != STATUS_COMPLETED:
        return True
    return getattr(a, metric) < getattr(b, metric)


def claim_holds(table: StudyTable, case: str) -> dict[str, bool]:
    """Check the paper's claim on ``case``: DSCNDO has lower RMS tilt and yaw than DSC and LQR.

    Parameters
    ----------
    table : StudyTable
        A table with the rows ``dscndo``, ``dsc`` and ``lqr-paper`` of ``case``.
    case : str
        The case's name.

    Returns
    -------
    dict of str to bool
        One verdict per comparison, keyed ``"<metric> dscndo<<other>"``; a run that fell
        or diverged loses every comparison it is in (see :func:`_beats`).
    """
    out = {}
    for metric in ("rms_tilt", "rms_yaw"):
        for other in ("dsc", "lqr-paper"):
            out[f"{metric} dscndo<{other}"] = _beats(table, case, metric, "dscndo", other)
    return out


def summary_markdown(study: Study) -> str:
    """Return ``summary.md``: the study's conclusions, stated from the numbers in its tables."""
    t = study.table
    lines = ["# Reproduction summary", ""]
    lines.append(
        "Simulation of the paper's experiment (Huang et al. 2015, Sec. V-B), not hardware: "
        "a sampled-data loop at Ts = "
        f"{1e3 * study.protocol.sampling_period:g} ms with sensor noise, quantised encoders, "
        f"a {study.protocol.torque_limit:g} N m torque limit per wheel, friction the "
        "controllers do not model, and for Cases 1-2 a plant that differs from the "
        "controllers' model. All numbers below come from the run that wrote this file."
    )
    lines.append("")
    lines.append("## The paper's claim, case by case")
    lines.append("")
    lines.append(
        "Claim: DSCNDO has a lower RMS tilt and a lower RMS yaw error than DSC and than the "
        "LQR with the paper's gains, in every case."
    )
    lines.append("")
    all_hold = True
    for case in t.cases:
        checks = claim_holds(t, case)
        holds = all(checks.values())
        all_hold &= holds
        title = study.cases[case].title if case in study.cases else case
        m = {c: t.get(case, c) for c in t.controllers}
        parts = ", ".join(
            f"{controller_label(c)} {math.degrees(m[c].rms_tilt):.3f} deg / "
            f"{math.degrees(m[c].rms_yaw):.3f} deg"
            + (f" (fell at {m[c].duration:.2f} s)" if m[c].fell else "")
            for c in t.controllers
        )
        failed = [k for k, v in checks.items() if not v]
        verdict = "**holds**" if holds else "**does not hold** (fails: " + ", ".join(failed) + ")"
        lines.append(f"- {title}: {verdict}. RMS tilt / yaw: {parts}.")
    lines.append("")
    lines.append(
        "Overall: the claim "
        + ("holds in every case." if all_hold else "does not hold in every case.")
    )
    lines.append("")
    sat = [
        (case, c, t.get(case, c).saturation)
        for case in t.cases
        for c in t.controllers
        if t.get(case, c).saturation > 0.05
    ]
    if sat:
        lines.append("## Saturation")
        lines.append("")
        lines.append(
            "Runs with a wheel at the torque limit in more than 5% of the samples: "
            + "; ".join(f"{case} {controller_label(c)} {100 * s:.0f}%" for case, c, s in sat)
            + ". Their RMS errors measure a loop chattering at the limit, not the linear "
            "design; see the lag-free variant below and the README for why."
        )
        lines.append("")
    lines.append("## Forward drift (not regulated by DSC/DSCNDO)")
    lines.append("")
    lines.append(
        "The DSC law regulates tilt and yaw only: nothing feeds back wheel speed or "
        "position, and x1 (18) integrates the uncompensated tau_d1 + tau_d2 (21a). The LQR "
        "feeds back wheel speed (not position)."
    )
    lines.append("")
    lines.append("| case | controller | final speed (m/s) | distance (m) |")
    lines.append("|---|---|---|---|")
    for case in t.cases:
        for c in t.controllers:
            run = t.get(case, c)
            lines.append(
                f"| {case} | {controller_label(c)} | {run.final_speed:+.3f} | {run.distance:.3f} |"
            )
    lines.append("")
    lines.extend(_slope_lines(study))
    if study.variant_table is not None:
        v = study.variant_table
        lines.append(f"## {v.title}")
        lines.append("")
        for case in v.cases:
            checks = claim_holds(v, case)
            holds = all(checks.values())
            failed = [k for k, ok in checks.items() if not ok]
            lines.append(
                f"- {case}: claim "
                + ("holds" if holds else "does not hold (fails: " + ", ".join(failed) + ")")
                + "; max saturation "
                + f"{100 * max(v.get(case, c).saturation for c in v.controllers):.1f}% of samples."
            )
        lines.append("")
        lines.append(v.to_markdown())
    if study.asbuilt is not None:
        lines.extend(asbuilt_summary(study.asbuilt))
    return "\n".join(lines) + "\n"


def _slope_lines(study: Study) -> list[str]:
    """Explain what "tilt error" means on a slope, from the runs' last two seconds."""
    sloped = [c for c in study.table.cases if study.cases[c].slope != 0.0]
    lines = []
    for case in sloped:
        lines.append(f"## On the slope ({case})")
        lines.append("")
        p = study.cases[case].plant
        hold = math.asin(p.total_mass * p.g * p.r * math.sin(study.cases[case].slope) / p.Gb)
        lines.append(
            "To stand still on a slope the body must lean uphill, so that gravity on the body "
            "balances the wheel torque that holds the robot: theta = asin((mb + 2 mw) g r "
            f"sin(slope) / (mb g l)) = {math.degrees(hold):.2f} deg here. A controller that "
            "keeps theta at zero cannot hold its place. Mean tilt over the last 2 s and where "
            "each robot went:"
        )
        lines.append("")
        for c in study.table.controllers:
            res = study.results[(case, c)]
            tail = res.time >= res.time[-1] - 2.0
            lean = math.degrees(float(np.mean(res.state[tail, 1])))
            x = float(res.state[-1, 6])
            direction = "uphill" if x > 0 else "downhill"
            lines.append(
                f"- {controller_label(c)}: tilt {lean:+.2f} deg, {abs(x):.2f} m {direction}, "
                f"final speed {res.forward_speed[-1]:+.2f} m/s" + (" (fell)" if res.fell else "")
            )
        lines.append("")
        lines.append(
            "RMS tilt about zero, the paper's measure, therefore rewards keeping the body "
            "upright over holding position: DSC and DSCNDO keep it upright and roll downhill "
            "until wheel friction balances gravity."
        )
        lines.append("")
    return lines


def _default_out_dir() -> Path:
    return Path("results") / datetime.now().strftime("reproduce-%Y%m%d-%H%M%S")


def prepare_out_dir(out_dir: Path, overwrite: bool) -> None:
    """Create the study folder ``out_dir`` (the driving study's too).

    Parameters
    ----------
    out_dir : Path
        The folder; an existing non-empty one is refused unless ``overwrite``
        (:class:`~mwip.errors.OutputExistsError`), as is a path that is not a folder.
    overwrite : bool
        Write into a non-empty folder.
    """
    if out_dir.exists() and not out_dir.is_dir():
        raise OutputExistsError(f"output path {str(out_dir)!r} exists and is not a folder")
    if out_dir.exists() and any(out_dir.iterdir()) and not overwrite:
        raise OutputExistsError(
            f"output folder {str(out_dir)!r} is not empty; choose another with --out, or pass "
            "--force to overwrite the files in it"
        )
    out_dir.mkdir(parents=True, exist_ok=True)


def save_trajectories(path: Path, results: dict[tuple[str, str], SimulationResult]) -> None:
    """Save every run in one .npz, atomically.

    Parameters
    ----------
    path : Path
        The file to write.
    results : dict
        The run of each ``(case, controller)``; its columns are stored under the keys
        ``<case>/<controller>/<column>`` (SI units), its last state under
        ``<case>/<controller>/final_state``.
    """
    arrays = {}
    for (case, ctrl), res in results.items():
        for name, values in res.columns().items():
            arrays[f"{case}/{ctrl}/{name}"] = values
        arrays[f"{case}/{ctrl}/final_state"] = res.state[-1]
    # The keys are <case>/<controller>/<column> paths, never savez's own allow_pickle.
    save_with(path, lambda tmp: np.savez_compressed(tmp, **arrays))  # type: ignore[arg-type]


def _study_gains(entries, protocol: Protocol) -> dict:
    """Return ``{case: {controller: gains}}`` as the study ran them.

    The gains are :func:`mwip.control.gains.controller_gains`'s.
    """
    from mwip.control.gains import controller_gains

    return {name: {e.name: controller_gains(e.build(case, protocol)) for e in entries}
            for name, case in CASES.items()}  # fmt: skip


def _extra_items(extra) -> tuple:
    from mwip.control.base import CompiledController

    if isinstance(extra, CompiledController):
        return (extra,)
    return tuple(extra)


def reproduce(
    out_dir: str | Path | None = None,
    *,
    protocol: Protocol | None = None,
    overwrite: bool = False,
    progress: Callable[[int, int, str], None] | None = None,
    figures: bool = True,
    animations: bool = False,
    extra_controllers: Iterable = (),
) -> Study:
    """Run the reproduction study and write its outputs to ``out_dir``.

    Writes ``fig5_case0.png``, ``fig6_case1.png``, ``fig7_case2.png`` (tilt and yaw),
    ``drive_<case>.png`` (wheel speed, torques), ``table4.md``/``.csv``, the lag-free
    sensor variant ``table4_lagfree.md``/``.csv``, the robot as built
    ``table4_asbuilt.md``/``.csv`` (:func:`run_asbuilt`), ``summary.md``, ``trajectories.npz``,
    the protocol used and ``gains.json`` (every controller's gains per case); with
    ``animations``, ``anim_<case>.gif`` of DSCNDO per case (:mod:`mwip.viz.animation`).
    An ``INCOMPLETE`` file in the folder says, until the study has finished, that its
    files are partial; ``run_info.txt`` holds the number of runs and the wall time.

    Parameters
    ----------
    out_dir : path, optional
        Output folder (default ``results/reproduce-<time>``).
    protocol : Protocol, optional
        Default :func:`mwip.paper_protocol`. The as-built table is run only under the
        paper's protocol.
    overwrite : bool
        Write into a non-empty folder (refused otherwise).
    progress : callable(done, total, message), optional
        Called after each run.
    figures : bool
        Write the figures.
    animations : bool
        Also write ``anim_<case>.gif``.
    extra_controllers : iterable
        Controller objects, ``(name, controller)`` or ``(name, factory)`` pairs
        (:mod:`mwip.studies.entries`): they run after the built-in ones on the same cases
        under the same protocol and appear as extra rows of the main and lag-free tables;
        the built-in rows are unchanged.

    Returns
    -------
    Study
        ``study.table`` is Table IV as data.
    """
    out = Path(out_dir) if out_dir is not None else _default_out_dir()
    prepare_out_dir(out, overwrite)
    mark_incomplete(
        out,
        "This study was interrupted or failed before it finished; its files are partial.\n"
        "Run it again (mwip reproduce --out THIS_FOLDER --force).",
    )
    protocol = protocol or paper_protocol()
    t0 = time.perf_counter()
    controllers = study_controllers((*CONTROLLERS, *_extra_items(extra_controllers)))
    n_variant = len(CASES) * len(controllers)

    def main_progress(i, n, msg):
        if progress:
            progress(i, n + n_variant, msg)

    table, results = run_study(protocol, controllers=controllers, progress=main_progress)
    lagfree = protocol.replace(sensors=replace(protocol.sensors, encoder_cpr=0))

    def variant_progress(i, n, msg):
        if progress:
            progress(n_variant + i, 2 * n_variant, "lag-free " + msg)

    variant, _ = run_study(
        lagfree,
        controllers=controllers,
        progress=variant_progress,
        title="Variant: lag-free wheel speed (ideal encoders; IMU noise as in the protocol)",
    )
    n_asbuilt = len(CASES) * len(PAPER_CONTROLLERS)

    def asbuilt_progress(i, n, msg):
        if progress:
            progress(2 * n_variant + i, 2 * n_variant + n, "as built " + msg)

    asbuilt = run_asbuilt(progress=asbuilt_progress) if protocol == paper_protocol() else None
    files: list[Path] = []
    study = Study(table, results, protocol, dict(CASES), out, (), variant, asbuilt)

    def write(name: str, text: str) -> None:
        path = out / name
        write_file(path, text)
        files.append(path)

    write(
        "table4.md", f"# {table.title}: RMS tilt and yaw errors, and more\n\n" + table.to_markdown()
    )
    write("table4.csv", table.to_csv())
    write("table4_lagfree.md", f"# {variant.title}\n\n" + variant.to_markdown())
    write("table4_lagfree.csv", variant.to_csv())
    if asbuilt is not None:
        write("table4_asbuilt.md", f"# {asbuilt.table.title}\n\n" + asbuilt.to_markdown())
        write("table4_asbuilt.csv", asbuilt.to_csv())
    write("summary.md", summary_markdown(study))
    traj = out / "trajectories.npz"
    save_trajectories(traj, results)
    files.append(traj)
    write("protocol.toml", protocol.to_toml())
    write("gains.json", json.dumps(_study_gains(controllers, protocol), indent=2) + "\n")
    if figures:
        from mwip.viz import figures as plots

        files.extend(plots.study_figures(study, out))
    info = ""
    if animations:
        from mwip.viz.animation import animate

        t_anim = time.perf_counter()
        for case in CASES:
            files.append(animate(results[(case, "dscndo")], out / f"anim_{case}.gif",
                                 size=(480, 300)))  # fmt: skip
        info = f"animation time: {time.perf_counter() - t_anim:.2f} s\n"
    elapsed = time.perf_counter() - t0
    runs = 2 * n_variant + (n_asbuilt if asbuilt is not None else 0)
    write("run_info.txt", f"runs: {runs}\nwall time: {elapsed:.2f} s\n{info}")
    mark_complete(out)
    return replace(study, files=tuple(files))
