"""The summary of a Monte Carlo study: per controller, failures and metric percentiles.

:func:`summarize` gives one :class:`ControllerSummary` per controller (the failure rate
with its 95 % Wilson interval, and the median and 95th percentile of each metric of
:data:`SUMMARY_METRICS` over the runs that did not fail); :func:`summary_markdown` is
``summary.md``; :func:`distribution_values` are the per-run values the study's figure
draws (:func:`mwip.viz.figures.distributions_figure`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from mwip.control.catalog import CONTROLLER_LABELS
from mwip.plant.params import RobotParams
from mwip.sim.protocol import Protocol
from mwip.sim.scenario import EstimatorModel
from mwip.sim.slots import STATUS_COMPLETED
from mwip.studies.montecarlo.spec import MonteCarloSpec
from mwip.studies.montecarlo.table import MonteCarloTable

__all__ = ["SummaryMetric", "SUMMARY_METRICS", "ControllerSummary", "summarize",
           "summary_table_markdown", "summary_markdown", "distribution_values",
           "distributions_title", "FIGURE_METRICS"]  # fmt: skip


class SummaryMetric(NamedTuple):
    """A metric of the summary, and how it is printed.

    Its table ``column`` (SI), the ``key`` of its statistics in the printed unit (the unit
    in the name), the printed ``label``, the ``scale`` from the column's unit to the
    printed one, and whether its absolute value is taken (``absolute``).
    """

    column: str
    key: str
    label: str
    scale: float
    absolute: bool


#: Metrics in the summary.
SUMMARY_METRICS = (
    SummaryMetric("rms_tilt_rad", "rms_tilt_deg", "RMS tilt (deg)", 180.0 / math.pi, False),
    SummaryMetric("rms_yaw_rad", "rms_yaw_deg", "RMS yaw (deg)", 180.0 / math.pi, False),
    SummaryMetric("peak_tilt_rad", "peak_tilt_deg", "peak tilt (deg)", 180.0 / math.pi, False),
    SummaryMetric("rms_torque_Nm", "rms_torque_Nm", "RMS torque (N m)", 1.0, False),
    SummaryMetric("final_speed_mps", "abs_final_speed_mps", "abs. final speed (m/s)", 1.0, True),
    SummaryMetric("saturation_frac", "saturation_pct", "time at torque limit (%)", 100.0, False),
)
#: Metrics drawn in the study's figure (its five panels).
FIGURE_METRICS = SUMMARY_METRICS[:5]


def _wilson(k_: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """95% Wilson score interval of a proportion k/n."""
    if n == 0:
        return (math.nan, math.nan)
    p = k_ / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    # Round-off must not put the interval beside the estimate (k = 0 or k = n).
    return (min(p, max(0.0, centre - half)), max(p, min(1.0, centre + half)))


@dataclass(frozen=True)
class ControllerSummary:
    """One controller over a study.

    ``stats[key] = (median, p95)`` in the printed unit that the key names
    (``rms_tilt_deg``, ``saturation_pct``, ...; see :data:`SUMMARY_METRICS`), over the runs
    that did not fail.

    Parameters
    ----------
    controller : str
        The controller's name.
    runs : int
        Its runs.
    failed : int
        Runs that fell or diverged.
    fell : int
        Runs that fell.
    saturated : int
        Runs with a wheel at the torque limit at least once.
    stats : dict of str to (float, float)
        The median and 95th percentile of each metric.
    """

    controller: str
    runs: int
    failed: int  # fell or diverged
    fell: int
    saturated: int  # runs with a wheel at the torque limit at least once
    stats: dict[str, tuple[float, float]]

    @property
    def failure_rate(self) -> float:
        """Fraction of the runs that failed (nan without runs)."""
        return self.failed / self.runs if self.runs else math.nan

    @property
    def failure_interval(self) -> tuple[float, float]:
        """95% Wilson interval of the failure rate."""
        return _wilson(self.failed, self.runs)


def summarize(table: MonteCarloTable) -> list[ControllerSummary]:
    """Summarise a study per controller: failures, and the median and p95 of each metric.

    Parameters
    ----------
    table : MonteCarloTable
        The study's table.

    Returns
    -------
    list of ControllerSummary
        One per controller, in the table's order; the statistics are over the runs that
        did not fail, in the printed units of :data:`SUMMARY_METRICS`.
    """
    out = []
    for name in table.controllers:
        t = table.for_controller(name)
        ok = t["status"] == STATUS_COMPLETED
        stats = {}
        for m in SUMMARY_METRICS:
            values = t[m.column][ok]
            values = np.abs(values) if m.absolute else values
            if values.size:
                med, p95 = np.percentile(values, [50.0, 95.0])
                stats[m.key] = (float(med) * m.scale, float(p95) * m.scale)
            else:
                stats[m.key] = (math.nan, math.nan)
        out.append(
            ControllerSummary(
                controller=name, runs=len(t), failed=int(np.sum(~ok)), fell=int(np.sum(t["fell"])),
                saturated=int(np.sum(t["saturated"])), stats=stats,
            )
        )  # fmt: skip
    return out


def _fmt(value: float) -> str:
    if not math.isfinite(value):
        return "-"
    if value == 0.0:
        return "0"
    return f"{value:.3g}" if abs(value) < 1000 else f"{value:.0f}"


def summary_table_markdown(summaries: Sequence[ControllerSummary]) -> str:
    """Return the per-controller table of ``summaries`` alone, as Markdown."""
    head = ["controller", "runs", "failed", "failure rate (95% CI)", "runs at torque limit"]
    head += [f"{m.label}: median / p95" for m in SUMMARY_METRICS]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    for s in summaries:
        lo, hi = s.failure_interval
        cells = [
            CONTROLLER_LABELS.get(s.controller, s.controller),
            str(s.runs),
            str(s.failed),
            f"{100 * s.failure_rate:.1f}% ({100 * lo:.1f}-{100 * hi:.1f}%)",
            f"{100 * s.saturated / s.runs:.1f}%",
        ]
        cells += [f"{_fmt(s.stats[m.key][0])} / {_fmt(s.stats[m.key][1])}" for m in SUMMARY_METRICS]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _base_words(spec: MonteCarloSpec) -> str:
    if spec.base is None:
        return "the reference robot"
    return (f"the scenario's robot ({spec.base.plant.total_mass:g} kg, r = "
            f"{spec.base.plant.r:g} m; its whole body scaled)")  # fmt: skip


def _nominal_words(spec: MonteCarloSpec) -> str:
    return "the nominal reference robot" if spec.base is None else "the scenario's nominal robot"


def _factory_words(spec: MonteCarloSpec) -> str:
    names = [e.name for e in spec.entries if e.kind == "factory"]
    if not names:
        return ""
    return f"{', '.join(names)} designed on each drawn robot's own parameters. "


def _sensor_words(pr: Protocol) -> str:
    sens = pr.sensors
    shaft = "motor shaft" if sens.encoder_on_motor_shaft else "wheel"
    if pr.imu is None:
        words = (f"sensor noise (tilt {sens.tilt_noise:g} rad, gyro {sens.gyro_noise:g} rad/s, "
                 f"{sens.encoder_cpr} counts/rev encoders)")  # fmt: skip
    else:
        # The estimator a scenario gets when its protocol names none.
        estimator = pr.estimator if pr.estimator is not None else EstimatorModel()
        words = (f"IMU ({estimator.tilt} tilt estimate), {sens.encoder_cpr} counts/rev "
                 f"encoders on the {shaft}")  # fmt: skip
    if pr.motor is not None:
        words += (f", DC gearmotors (N = {pr.as_built(RobotParams.reference()).gear_ratio:g}) "
                  "driven by voltage through the firmware's torque-to-duty conversion")  # fmt: skip
    if sens.sampling_jitter > 0.0:
        words += (f", sampling jitter {1e6 * sens.sampling_jitter:g} us std "
                  f"({sens.jitter_distribution})")  # fmt: skip
    return words


def summary_markdown(table: MonteCarloTable) -> str:
    """Return ``summary.md``: what was drawn, and the per-controller table."""
    summaries = summarize(table)
    spec = table.spec
    lines = ["# Monte Carlo robustness study", ""]
    if spec is not None:
        pr = spec.protocol
        slope = f"+-{spec.slope_range:g} deg" if spec.slope_range > 0 else "0 deg (flat)"
        lines += [
            f"{spec.n} robots drawn around {_base_words(spec)} (seed {spec.seed}): every "
            f"physical parameter but g scaled by an independent factor in "
            f"[{1 - spec.perturb:g}, {1 + spec.perturb:g}] (the body's on the chassis; "
            "physically impossible inertias redrawn), a point payload of "
            f"{spec.payload_mass[0]:g}-{spec.payload_mass[1]:g} kg at {spec.payload_height[0]:g}-"
            f"{spec.payload_height[1]:g} m above the axle, slope uniform in {slope}, facing "
            "uphill. "
            f"Built-in controllers designed on {_nominal_words(spec)}; {_factory_words(spec)}"
            "Protocol: "
            f"{pr.duration:g} s, Ts = {1e3 * pr.sampling_period:g} ms, RK4 substep "
            f"{1e3 * pr.substep:g} ms, torque limit {pr.torque_limit:g} N m per wheel, "
            f"initial tilt {pr.initial_tilt:g} rad, {len(pr.pushes)} pushes, "
            f"{_sensor_words(pr)}, each run its own noise seed.",
            "",
        ]
    lines += [
        "A run fails when the robot falls (|tilt| > fall angle) or the state diverges. "
        "Medians and 95th percentiles are over the runs that did not fail; the failure "
        "interval is the 95% Wilson score interval.",
        "",
        summary_table_markdown(summaries),
    ]
    return "\n".join(lines)


def distribution_values(table: MonteCarloTable) -> dict[str, dict[str, np.ndarray]]:
    """Return the per-run values of each metric of :data:`FIGURE_METRICS` per controller.

    In the metric's printed unit, over the runs that did not fail:
    ``values[key][controller]``.
    """
    ok = table["status"] == STATUS_COMPLETED
    values: dict[str, dict[str, np.ndarray]] = {}
    for m in FIGURE_METRICS:
        per: dict[str, np.ndarray] = {}
        for name in table.controllers:
            v = table[m.column][ok & (table["controller"] == name)] * m.scale
            per[name] = np.abs(v) if m.absolute else v
        values[m.key] = per
    return values


def distributions_title(spec: MonteCarloSpec | None) -> str | None:
    """Return the title of the study's figure: what was drawn (None without a spec)."""
    if spec is None:
        return None
    slope = f"slope \u00b1{spec.slope_range:g} deg" if spec.slope_range > 0 else "flat"
    return (
        f"Monte Carlo: {spec.n} robots, parameters x [{1 - spec.perturb:g}, "
        f"{1 + spec.perturb:g}], payload {spec.payload_mass[0]:g}-{spec.payload_mass[1]:g} kg, "
        f"{slope}, seed {spec.seed}"
    )
