"""Figures: they consume results and never drive a computation.

matplotlib is imported here only, and only inside the functions, so ``import mwip``
stays light.

Wheel torques, and the speed of a run that chatters at the torque limit (a wheel at the
limit in more than :data:`CHATTER_FRAC` of the samples), change sign from one sample to
the next and would fill their panel as a solid block; they are drawn as an envelope
instead: a band from the minimum to the maximum over consecutive
:data:`ENVELOPE_WINDOW` windows and a line at the window mean, with the raw samples of a
short stretch in a zoom panel beside the torques.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np

from mwip._files import save_with
from mwip.errors import ParameterError
from mwip.viz.animation import animate  # noqa: F401  (mwip.viz.figures.animate; matplotlib loaded lazily)

__all__ = [
    "plot_result",
    "case_figure",
    "drive_figure",
    "rms_figure",
    "study_figures",
    "distributions_figure",
    "driving_figures",
    "roa_figure",
    "robustness_figure",
    "animate",
    "CHATTER_FRAC",
    "ENVELOPE_WINDOW",
]

#: A run is drawn as an envelope when a wheel is at the torque limit in more than this
#: fraction of its samples (the same 5 % the reproduction summary reports).
CHATTER_FRAC = 0.05
#: Window of the envelope's min/max band and mean line (s).
ENVELOPE_WINDOW = 0.05
#: Length of the raw-sample zoom beside a torque panel (s).
_ZOOM_SPAN = 0.1

_COLORS = {"lqr-paper": "#1f77b4", "lqr": "#9467bd", "dsc": "#ff7f0e", "dscndo": "#2ca02c"}
# A user's controllers (extra rows of a study) get these, in the order they are first drawn.
_EXTRA_COLORS = ("#d62728", "#8c564b", "#e377c2", "#17becf", "#bcbd22", "#7f7f7f")
_extra_assigned: dict[str, str] = {}


def _color(name: str) -> str:
    if name in _COLORS:
        return _COLORS[name]
    if name not in _extra_assigned:
        _extra_assigned[name] = _EXTRA_COLORS[len(_extra_assigned) % len(_EXTRA_COLORS)]
    return _extra_assigned[name]


_WHEELS = (("right wheel u_r", "0.1", "-"), ("left wheel u_l", "#d62728", "--"))
_FIG_NUMBER = {"case0": 5, "case1": 6, "case2": 7}
_SHORT = {"lqr-paper": "LQR\n(paper's gains)", "lqr": "LQR\n(designed)"}
# Zoomed in the case figures: the controllers whose errors the LQR's scale hides.
_ZOOMED = ("dsc", "dscndo")
_PUSH_NOTE = "grey: pushes"


def _figure(
    figsize, *, layout: Literal["constrained", "compressed", "tight"] | None = "constrained"
):
    """Make a figure without pyplot.

    No global backend or figure state is touched, so plotting from mwip never changes a
    notebook's or GUI's backend.
    """
    try:
        from matplotlib.figure import Figure
    except ImportError as exc:  # pragma: no cover - matplotlib is a core dependency
        raise ImportError("plotting needs matplotlib: pip install matplotlib") from exc
    return Figure(figsize=figsize, layout=layout)


def _subplots(nrows: int, ncols: int, *, figsize, sharex: bool = False, layout="constrained"):
    fig = _figure(figsize, layout=layout)
    return fig, fig.subplots(nrows, ncols, sharex=sharex)


def _label(name: str) -> str:
    from mwip.control.catalog import controller_label

    return controller_label(name)


def _at_limit_frac(result) -> float:
    at = result.at_limit
    return float(np.mean(at)) if at.size else 0.0


def _chatters(result) -> bool:
    return _at_limit_frac(result) > CHATTER_FRAC


def _windows(result) -> int:
    """Return the samples per envelope window."""
    return max(1, int(round(ENVELOPE_WINDOW / result.scenario.sampling_period)))


def _envelope(t: np.ndarray, v: np.ndarray, n: int):
    """Window centres, minimum, maximum and mean of ``v`` over consecutive windows of n."""
    m = (v.size // n) * n
    if m == 0:
        return t, v, v, v
    blocks = v[:m].reshape(-1, n)
    centres = t[:m].reshape(-1, n).mean(axis=1)
    return centres, blocks.min(axis=1), blocks.max(axis=1), blocks.mean(axis=1)


def _trace(ax, t, v, *, chatter: bool, n: int, color, label=None, ls="-", lw=1.1, zorder=2):
    """Plot ``v(t)``, as an envelope when ``chatter``."""
    if not chatter:
        ax.plot(t, v, color=color, ls=ls, lw=lw, label=label, zorder=zorder)
        return
    tc, lo, hi, mean = _envelope(t, v, n)
    ax.fill_between(tc, lo, hi, color=color, alpha=0.2, lw=0, zorder=zorder - 0.5)
    ax.plot(tc, mean, color=color, ls=ls, lw=lw, label=label, zorder=zorder)


def _shade_pushes(ax, pushes) -> None:
    for p in pushes:
        ax.axvspan(p.start, p.stop, color="0.88", zorder=0, lw=0)


def _pulses(scenario) -> tuple:
    """Return the scenario's pushes when they are pulses (a callable disturbance has none)."""
    dist = scenario.disturbance
    if dist is None or callable(dist):
        return ()
    return tuple(dist)


def _envelope_note() -> str:
    n_ms = 1e3 * ENVELOPE_WINDOW
    return (
        f"Torques, and speeds of runs at the torque limit in > {100 * CHATTER_FRAC:.0f} % of "
        f"the samples: band = min-max over {n_ms:g} ms,\nline = {n_ms:g} ms mean; zooms: "
        "the raw samples"
    )


# --------------------------------------------------------------------------------------
# The reproduction study


def case_figure(results: dict, case, path: Path, *, pushes=()) -> Path:
    """Draw a case in the paper's layout.

    (a) tilt and (b) yaw vs time with the controllers overlaid, and beside them (c), (d)
    the same for DSC and DSCNDO alone on their own scale.

    Parameters
    ----------
    results : dict of controller name -> SimulationResult
    case : Case
        For the title.
    path : Path
        PNG file to write.
    pushes : sequence of Pulse
        Shaded in grey.
    """
    zoomed = [c for c in _ZOOMED if c in results]
    ncols = 2 if zoomed and len(zoomed) < len(results) else 1
    fig = _figure((12.5 if ncols == 2 else 8, 6.8))
    axes = np.atleast_2d(fig.subplots(2, ncols, sharex=True)).reshape(2, ncols)
    columns = [(axes[:, 0], list(results))]
    if ncols == 2:
        columns.append((axes[:, 1], zoomed))
    for col, names in columns:
        for name in names:
            res = results[name]
            kw: dict[str, Any] = {"color": _color(name), "lw": 1.1, "label": _label(name)}
            kw["zorder"] = 3 if name in _ZOOMED else 2
            if res.fell:
                kw["label"] += f" (fell at {res.time[-1]:.2f} s)"
            col[0].plot(res.time, np.degrees(res.state[:, 1]), **kw)
            col[1].plot(res.time, np.degrees(res.state[:, 2]), **kw)
        for ax in col:
            _shade_pushes(ax, pushes)
            ax.grid(alpha=0.3)
            ax.axhline(0.0, color="0.4", lw=0.6, zorder=1)
        col[0].set_ylabel("tilt angle theta (deg)")
        col[1].set_ylabel("yaw angle alpha (deg)")
        col[1].set_xlabel("time (s)")
    axes[0, 0].set_title("(a) Tilt angle", loc="left", fontsize=10)
    axes[1, 0].set_title("(b) Yaw angle", loc="left", fontsize=10)
    if ncols == 2:
        who = " and ".join(_label(c) for c in zoomed)
        axes[0, 1].set_title(f"(c) Tilt angle, {who} only (zoomed)", loc="left", fontsize=10)
        axes[1, 1].set_title(f"(d) Yaw angle, {who} only (zoomed)", loc="left", fontsize=10)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=len(labels), fontsize=9)
    n = _FIG_NUMBER.get(case.name)
    head = f"Fig. {n} (simulated). " if n else ""
    fig.suptitle(f"{head}{case.title}: balance with LQR, DSC and DSCNDO ({_PUSH_NOTE})")
    return save_with(path, lambda tmp: fig.savefig(tmp, dpi=110))


def _torque_panels(ax, zoom, result, *, title: str) -> None:
    """Both wheels' torques of one run on ``ax``, and a raw-sample stretch on ``zoom``."""
    t = result.time[:-1]
    u = result.torque
    lim = result.scenario.torque_limit
    n = _windows(result)
    for j, (label, color, ls) in enumerate(_WHEELS):
        _trace(ax, t, u[:, j], chatter=True, n=n, color=color, ls=ls, lw=1.4 - 0.5 * j,
               label=label)  # fmt: skip
    peak = float(np.max(np.abs(u))) if u.size else 0.0
    if math.isfinite(lim) and peak > 0.5 * lim:
        for sign in (1, -1):
            ax.axhline(sign * lim, color="k", lw=0.7, ls=":")
        ax.set_ylim(-1.2 * lim, 1.2 * lim)
        limit_text = f"dotted: limit \u00b1{lim:g} N m"
    else:
        limit_text = f"limit \u00b1{lim:g} N m off scale"
    frac = _at_limit_frac(result)
    if result.fell:
        title += f" (fell at {result.time[-1]:.2f} s)"
    ax.set_title(
        f"{title}: a wheel at the torque limit in {100 * frac:.1f} % of samples ({limit_text})",
        loc="left", fontsize=9,
    )  # fmt: skip
    ax.set_ylabel("torque (N m)")
    ax.grid(alpha=0.3)
    # The zoom: raw samples (zero-order hold) over a stretch in the middle of the run.
    if t.size:
        mid = t[t.size // 2]
        sel = (t >= mid) & (t <= mid + _ZOOM_SPAN)
        for j, (_, color, ls) in enumerate(_WHEELS):
            zoom.step(t[sel], u[sel, j], where="post", color=color, ls=ls, lw=1.6 - 0.7 * j)
        zoom.set_title(f"raw samples, {mid:.2f}-{mid + _ZOOM_SPAN:.2f} s", fontsize=8)
        zoom.tick_params(labelsize=7)
        zoom.set_xticks([mid, mid + _ZOOM_SPAN], [f"{mid:.2f}", f"{mid + _ZOOM_SPAN:.2f}"])
        zoom.grid(alpha=0.3)


def drive_figure(results: dict, case, path: Path) -> Path:
    """Draw the forward speed and both wheels' torques of every controller.

    With the time at the torque limit; runs that chatter at the limit are drawn as
    envelopes (module docstring).
    """
    names = list(results)
    fig = _figure((10, 3.2 + 1.75 * len(names)))
    grid = fig.add_gridspec(
        1 + len(names), 2, width_ratios=(5.0, 1.0), height_ratios=(1.5,) + (1.0,) * len(names)
    )
    speed = fig.add_subplot(grid[0, 0])
    key = fig.add_subplot(grid[0, 1])
    key.axis("off")
    for name, res in results.items():
        label = _label(name) + (f" (fell at {res.time[-1]:.2f} s)" if res.fell else "")
        _trace(speed, res.time, res.forward_speed, chatter=_chatters(res), n=_windows(res),
               color=_color(name), label=label)  # fmt: skip
    speed.set_ylabel("forward speed (m/s)")
    speed.grid(alpha=0.3)
    speed.set_title("forward speed of the axle midpoint", loc="left", fontsize=9)
    handles, labels = speed.get_legend_handles_labels()
    first = key.legend(handles, labels, loc="upper center", fontsize=7.5, frameon=False,
                       title="controllers", title_fontsize=8)  # fmt: skip
    key.add_artist(first)
    wheels = [key.plot([], [], color=c, ls=ls, lw=1.4 - 0.5 * j)[0]
              for j, (_, c, ls) in enumerate(_WHEELS)]  # fmt: skip
    key.legend(wheels, [label for label, _, _ in _WHEELS], loc="lower center", fontsize=7.5,
               frameon=False, title="torques", title_fontsize=8)  # fmt: skip
    torque_axes = []
    for row, (name, res) in enumerate(results.items(), start=1):
        ax = fig.add_subplot(grid[row, 0], sharex=speed)
        zoom = fig.add_subplot(grid[row, 1])
        _torque_panels(ax, zoom, res, title=_label(name))
        torque_axes.append(ax)
    for ax in [speed, *torque_axes[:-1]]:
        ax.tick_params(labelbottom=False)
    torque_axes[-1].set_xlabel("time (s)")
    fig.suptitle(f"{case.title}: forward speed and wheel torques", fontsize=11)
    fig.supxlabel(_envelope_note(), fontsize=8)
    return save_with(path, lambda tmp: fig.savefig(tmp, dpi=100))


def rms_figure(table, path: Path) -> Path:
    """Draw Table IV as grouped bars, each labelled with its value.

    A fallen run is hatched and marked with the time it fell.
    """
    fig = _figure((11, 4.4))
    axes = fig.subplots(1, 2)
    cases = table.cases
    ctrls = table.controllers
    width = 0.8 / len(ctrls)
    x = np.arange(len(cases))
    for ax, metric in zip(axes, ("rms_tilt", "rms_yaw"), strict=True):
        top = max(math.degrees(getattr(table.get(k, c), metric)) for k in cases for c in ctrls)
        for i, c in enumerate(ctrls):
            xs = x + (i - (len(ctrls) - 1) / 2) * width
            rows = [table.get(k, c) for k in cases]
            vals = [math.degrees(getattr(m, metric)) for m in rows]
            bars = ax.bar(xs, vals, width, label=_label(c), color=_color(c))
            for bar, xi, v, m in zip(bars, xs, vals, rows, strict=True):
                text, color = f"{v:.3g}", "k"
                if m.fell:
                    bar.set_hatch("///")
                    bar.set_edgecolor("k")
                    text, color = f"{v:.3g}, fell at {m.duration:.2f} s", "#b00000"
                ax.annotate(
                    text, (xi, v), xytext=(0, 2), textcoords="offset points", rotation=90,
                    ha="center", va="bottom", fontsize=7, color=color,
                )  # fmt: skip
        ax.set_ylim(0, 1.45 * top)
        ax.set_xticks(x, cases)
        ax.grid(axis="y", alpha=0.3)
    axes[0].set_title("RMS tilt error")
    axes[0].set_ylabel("RMS tilt (deg)")
    axes[1].set_title("RMS yaw error")
    axes[1].set_ylabel("RMS yaw (deg)")
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=len(labels), fontsize=9)
    fig.suptitle(
        "Table IV (simulated): RMS errors per case and controller "
        "(hatched: the robot fell; RMS over the run before the fall)",
        fontsize=11,
    )
    return save_with(path, lambda tmp: fig.savefig(tmp, dpi=100))


def study_figures(study, out_dir: Path) -> list[Path]:
    """All figures of a reproduction study."""
    files = []
    for case_name in study.table.cases:
        case = study.cases[case_name]
        res = {c: study.results[(case_name, c)] for c in study.table.controllers}
        n = _FIG_NUMBER.get(case_name)
        stem = f"fig{n}_{case_name}" if n else f"tilt_yaw_{case_name}"
        files.append(case_figure(res, case, out_dir / f"{stem}.png",
                                 pushes=study.protocol.pushes))  # fmt: skip
        files.append(drive_figure(res, case, out_dir / f"drive_{case_name}.png"))
    files.append(rms_figure(study.table, out_dir / "table4.png"))
    return files


# --------------------------------------------------------------------------------------
# One run


_OBSERVER_ROWS = (
    ("tau_hat_1", "psi row (wheels)", "#1f77b4", "-"),
    ("tau_hat_2", "theta row (tilt)", "#9467bd", "-"),
    ("tau_hat_3", "alpha row (yaw)", "#2ca02c", "-"),
)


def plot_result(result, path: str | Path) -> Path:
    """Plot one run: tilt, yaw, forward speed, wheel torques, pushes shaded.

    When the controller has an observer, its disturbance estimate too.

    Parameters
    ----------
    result : SimulationResult
    path : str or Path
        PNG file to write.

    Returns
    -------
    Path
    """
    path = Path(path)
    observer = all(name in result.signals for name, *_ in _OBSERVER_ROWS)
    n_rows = 5 if observer else 4
    fig = _figure((9, 1.9 * n_rows + 1.2))
    grid = fig.add_gridspec(n_rows, 2, width_ratios=(5.0, 1.0))
    t = result.time
    axes = [fig.add_subplot(grid[0, 0])]
    axes += [fig.add_subplot(grid[i, 0], sharex=axes[0]) for i in range(1, n_rows)]
    command = result.scenario.command
    axes[0].plot(t, np.degrees(result.state[:, 1]), color="k", lw=1.0)
    axes[0].set_ylabel("tilt theta (deg)")
    if command is None:
        axes[1].plot(t, np.degrees(result.state[:, 2]), color="k", lw=1.0)
        axes[1].set_ylabel("yaw alpha (deg)")
    else:  # a driving run: the yaw rate against its command
        axes[1].plot(t, np.degrees(result.state[:, 5]), color="k", lw=1.0, label="run")
        axes[1].set_ylabel("yaw rate (deg/s)")
    _trace(axes[2], t, result.forward_speed, chatter=_chatters(result), n=_windows(result),
           color="k", lw=1.0)  # fmt: skip
    axes[2].set_ylabel("forward speed (m/s)")
    if command is not None:
        sampled = command.sample(t)
        axes[1].plot(t, np.degrees(sampled[:, 1]), color="tab:red", ls="--", lw=1.2,
                     label="command")  # fmt: skip
        axes[2].plot(t, sampled[:, 0], color="tab:red", ls="--", lw=1.2, label="command")
        for ax in axes[1:3]:
            ax.legend(loc="upper right", fontsize=8, frameon=False)
    zoom = fig.add_subplot(grid[3, 1])
    _torque_panels(axes[3], zoom, result, title="wheel torques")
    key = fig.add_subplot(grid[2, 1])
    key.axis("off")
    handles = [key.plot([], [], color=c, ls=ls, lw=1.4 - 0.5 * j)[0]
               for j, (_, c, ls) in enumerate(_WHEELS)]  # fmt: skip
    key.legend(handles, [label for label, _, _ in _WHEELS], loc="lower center", fontsize=8,
               frameon=False, title="torques", title_fontsize=8)  # fmt: skip
    if observer:
        ax = axes[4]
        for name, label, color, ls in _OBSERVER_ROWS:
            ax.plot(t[:-1], result.signals[name], color=color, ls=ls, lw=0.9, label=label)
        ax.set_ylabel("disturbance\nestimate (N m)")
        ax.set_title(
            "NDO estimate of the lumped disturbance tau_d (model error, friction, pushes)",
            loc="left", fontsize=9,
        )  # fmt: skip
        obs_key = fig.add_subplot(grid[4, 1])
        obs_key.axis("off")
        handles, labels = ax.get_legend_handles_labels()
        obs_key.legend(handles, labels, loc="center", fontsize=8, frameon=False,
                       title="row of (1)", title_fontsize=8)  # fmt: skip
    pushes = _pulses(result.scenario)
    for ax in axes:
        _shade_pushes(ax, pushes)
        ax.grid(alpha=0.3)
    for ax in axes[:-1]:
        ax.tick_params(labelbottom=False)
    axes[-1].set_xlabel("time (s)")
    note = f"; {_PUSH_NOTE}" if pushes else ""
    fig.suptitle(
        f"{_label(result.controller)} on {result.scenario.name}: {result.message}{note}",
        fontsize=10,
    )
    fig.supxlabel(_envelope_note(), fontsize=8)
    return save_with(path, lambda tmp: fig.savefig(tmp, dpi=100))


# --------------------------------------------------------------------------------------
# Monte Carlo


def _log_ticks(ax, lo: float, hi: float) -> None:
    """Put decade ticks on a log axis, labelled as plain numbers (0.01, 2, 50).

    With 2 and 5 in between when the axis spans at most two decades.
    """
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

    subs = (1.0, 2.0, 5.0) if math.log10(hi / lo) <= 2.0 else (1.0,)
    ax.yaxis.set_major_locator(LogLocator(base=10.0, subs=subs))
    ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    ax.yaxis.set_minor_formatter(NullFormatter())


def distributions_figure(
    summaries: Sequence,
    values: Mapping[str, Mapping[str, np.ndarray]],
    path: str | Path,
    *,
    labels: Mapping[str, str] | None = None,
    title: str | None = None,
) -> Path:
    """Distributions of a Monte Carlo study's metrics per controller, and its failure rate.

    Each metric panel draws, per controller, a box from the quartiles with the median
    (a black line), whiskers from the 5th to the 95th percentile and dots at the minimum
    and maximum, over the runs that did not fail. The median and the 95th percentile are
    the summary's, so the figure and the table agree. The last panel is the failure rate
    with its 95 % Wilson interval. A fixed layout and a handful of artists per panel keep
    it cheap whatever the number of runs.

    Parameters
    ----------
    summaries : sequence of mwip.studies.montecarlo.ControllerSummary
        From :func:`mwip.studies.montecarlo.summarize`; sets the controllers and their order.
    values : mapping key -> (mapping controller -> 1-D array)
        Per-run values of each metric in the summary's printed unit, keyed as
        ``ControllerSummary.stats`` (``rms_tilt_deg``, ...), over the runs that did not
        fail; one panel per key, in this order (at most five).
    path : str or Path
        PNG file to write.
    labels : mapping key -> str, optional
        Panel titles (default: the keys).
    title : str, optional
        Figure title.

    Returns
    -------
    Path
    """
    path = Path(path)
    labels = dict(labels or {})
    names = [s.controller for s in summaries]
    ticks = [_SHORT.get(c, _label(c)) for c in names]
    colors = [_color(c) for c in names]
    fig, axes = _subplots(2, 3, figsize=(13, 7.5), layout=None)
    fig.subplots_adjust(left=0.05, right=0.99, bottom=0.08, top=0.88, wspace=0.22, hspace=0.38)
    columns = list(values)
    if len(columns) > 5:
        raise ParameterError(f"distributions_figure: at most 5 metric panels, got {len(columns)}")
    for ax, column in zip(axes.flat, columns, strict=False):
        stats: list[dict[str, Any]] = []
        positive = True
        for s in summaries:
            v = np.asarray(values[column].get(s.controller, ()), dtype=float)
            v = v[np.isfinite(v)]
            if v.size == 0:
                stats.append({"med": np.nan, "q1": np.nan, "q3": np.nan, "whislo": np.nan,
                              "whishi": np.nan, "fliers": []})  # fmt: skip
                continue
            med, p95 = s.stats[column]
            p5, q1, q3 = np.percentile(v, [5.0, 25.0, 75.0])
            stats.append({"med": med, "q1": q1, "q3": q3, "whislo": p5, "whishi": p95,
                          "fliers": [v.min(), v.max()]})  # fmt: skip
            positive &= bool(v.min() > 0)
        box = ax.bxp(
            stats, positions=range(1, len(names) + 1), patch_artist=True, widths=0.5,
            medianprops={"color": "k", "lw": 1.6},
            flierprops={"marker": "o", "markersize": 3, "markerfacecolor": "0.3", "lw": 0},
        )  # fmt: skip
        for patch, color in zip(box["boxes"], colors, strict=True):
            patch.set_facecolor(color)
            patch.set_alpha(0.55)
        ax.set_xticks(range(1, len(names) + 1), ticks, fontsize=8)
        finite = [d for st in stats for d in (st["whislo"], *st["fliers"]) if np.isfinite(d)]
        if positive and finite:
            lo, hi = min(finite), max(finite)
            if hi / lo > 10.0:
                ax.set_yscale("log")
                _log_ticks(ax, lo, hi)
        ax.set_title(labels.get(column, column), fontsize=10)
        ax.grid(axis="y", alpha=0.3)
    for ax in list(axes.flat)[len(columns) : 5]:
        ax.axis("off")
    ax = axes.flat[5]
    rates = [100 * s.failure_rate for s in summaries]
    lo = [max(0.0, 100 * (s.failure_rate - s.failure_interval[0])) for s in summaries]
    hi = [max(0.0, 100 * (s.failure_interval[1] - s.failure_rate)) for s in summaries]
    ax.bar(range(len(names)), rates, color=colors, alpha=0.8, yerr=[lo, hi], capsize=4)
    for i, s in enumerate(summaries):
        ax.annotate(f"{s.failed}/{s.runs}", (i, rates[i] + hi[i]), ha="center", va="bottom",
                    fontsize=8, xytext=(0, 3), textcoords="offset points")  # fmt: skip
    ax.set_xticks(range(len(names)), ticks, fontsize=8)
    ax.set_ylabel("failed runs (%)")
    ax.set_title("failure rate (fell or diverged), 95% CI", fontsize=10)
    ax.set_ylim(0, max(5.0, 1.25 * max((hi[i] + rates[i] for i in range(len(names))), default=0)))
    ax.grid(axis="y", alpha=0.3)
    note = (
        "box: quartiles, black line: median, whiskers: 5th-95th percentile, dots: min and "
        "max; over the runs that did not fail"
    )
    fig.suptitle(f"{title}\n{note}" if title else note, fontsize=10)
    return save_with(path, lambda tmp: fig.savefig(tmp, dpi=100))


def _mean_torque(ax, r, label, color):
    """Mean wheel torque: raw samples faint, their 0.1 s moving average on top."""
    u = r.torque.mean(axis=1)
    t = r.time[: len(u)]
    n = max(1, int(round(0.1 / r.scenario.sampling_period)))
    avg = np.convolve(u, np.ones(n) / n, mode="same")
    ax.plot(t, u, color=color, alpha=0.25, lw=0.5)
    ax.plot(t, avg, color=color, lw=1.5, label=f"{label} (0.1 s mean)")


def driving_figures(out: Path, hold_results: dict, track_results: dict, path_bundle, *,
                    command, hold_controllers: Sequence[str]) -> list[Path]:  # fmt: skip
    """Draw the driving study's three figures into ``out``; return their paths.

    Parameters
    ----------
    out : Path
        The study's folder.
    hold_results : dict
        The position-hold runs by ``(case, slope_deg, facing, controller)``.
    track_results : dict
        The speed and yaw-rate tracking runs by controller name.
    path_bundle : tuple
        ``(result, follower, path)`` of the square-path run (pure pursuit).
    command : CommandProfile
        The speed profile the tracking runs were commanded (drawn as the reference).
    hold_controllers : sequence of str
        The controllers of the position-hold panels, in the legend's order.
    """
    from mwip.control.catalog import controller_label

    files: list[Path] = []
    colors = {"dscndo": "C0", "dscndo-drive": "C1", "lqi": "C2"}

    # 1. tracking: speed, yaw rate, tilt, torques
    fig = _figure((10, 8))
    ax = fig.subplots(4, 1, sharex=True)
    t_cmd = np.linspace(0, 12, 1201)
    cmd = command.sample(t_cmd)
    ax[0].plot(t_cmd, cmd[:, 0], "k--", lw=1, label="command")
    ax[1].plot(t_cmd, cmd[:, 1], "k--", lw=1, label="command")
    for name, r in track_results.items():
        lab = controller_label(name)
        c = colors[name]
        ax[0].plot(r.time, r.forward_speed, color=c, lw=0.8, label=lab)
        ax[1].plot(r.time, r.alpha_dot, color=c, lw=0.8, label=lab)
        ax[2].plot(r.time, np.degrees(r.theta), color=c, label=lab)
        _mean_torque(ax[3], r, lab, c)
    ax[0].set_ylabel("forward speed (m/s)")
    ax[1].set_ylabel("yaw rate (rad/s)")
    ax[2].set_ylabel("tilt theta (deg)")
    ax[3].set_ylabel("mean wheel torque\n(u_r + u_l)/2 (N m)")
    ax[3].set_xlabel("time (s)")
    for a in ax:
        a.grid(alpha=0.3)
        a.legend(loc="upper left", fontsize=7, ncol=3)
    ax[0].set_title("Speed and yaw-rate tracking, reference robot, flat ground")
    files.append(save_with(out / "drive_tracking.png", lambda p: fig.savefig(p, dpi=120)))

    # 2. top view: square path and the tracking run
    r, follower, path = path_bundle
    fig = _figure((10, 5))
    ax = fig.subplots(1, 2)
    ax[0].plot(path[:, 0], path[:, 1], "k--", lw=1, label="reference path")
    ax[0].plot(r.x, r.y, label="actual (true position)")
    odo = np.array(follower.poses)
    ax[0].plot(odo[:, 0], odo[:, 1], ls=":", label="odometry (controller)")
    ax[0].set_title("2 m square, pure pursuit + DSCNDO drive")
    for name, tr in track_results.items():
        ax[1].plot(tr.x, tr.y, label=controller_label(name))
    # the ideal path of the speed profile (integrated command)
    dt = t_cmd[1] - t_cmd[0]
    heading = np.cumsum(cmd[:, 1]) * dt
    xr = np.cumsum(cmd[:, 0] * np.cos(heading)) * dt
    yr = np.cumsum(cmd[:, 0] * np.sin(heading)) * dt
    ax[1].plot(xr, yr, "k--", lw=1, label="commanded (integrated)")
    ax[1].set_title("Speed profile with a 1 rad/s turn")
    for a in ax:
        a.set_xlabel("x (m)")
        a.set_ylabel("y (m)")
        a.set_aspect("equal", adjustable="datalim")
        a.grid(alpha=0.3)
        a.legend(loc="best", fontsize=7)
    files.append(save_with(out / "drive_path.png", lambda p: fig.savefig(p, dpi=120)))

    # 3. slope hold: DSCNDO vs the tracking controllers, 5 and 10 deg uphill, case0
    fig = _figure((10, 7))
    ax = fig.subplots(3, 2, sharex=True)
    for j, slope in enumerate((5.0, 10.0)):
        for name in hold_controllers:
            r = hold_results[("case0", slope, "uphill", name)]
            lab = controller_label(name)
            c = colors[name]
            ax[0, j].plot(r.time, r.x - r.x[0], color=c, label=lab)
            ax[1, j].plot(r.time, np.degrees(r.theta), color=c, label=lab)
            _mean_torque(ax[2, j], r, lab, c)
        d = hold_results[("case0", slope, "uphill", "dscndo")]
        # The run's own pushes, shaded (a disturbance given as a function has none to show).
        pushes = d.scenario.disturbance if isinstance(d.scenario.disturbance, tuple) else ()
        ax[0, j].set_title(f"Hold on {slope:g} deg, facing uphill, reference robot")
        ax[0, j].set_ylim(-0.3, 0.3)
        ax[0, j].text(0.98, 0.04, f"DSCNDO rolls off the axes: {d.x[-1] - d.x[0]:.1f} m "
                      "at 10 s", transform=ax[0, j].transAxes, ha="right", fontsize=8)  # fmt: skip
        ax[0, j].set_ylabel("position x - x0 (m)")
        ax[1, j].set_ylabel("tilt theta (deg)")
        ax[2, j].set_ylabel("mean wheel torque (N m)")
        ax[2, j].set_xlabel("time (s)")
        for a in ax[:, j]:
            a.grid(alpha=0.3)
            for push in pushes:
                a.axvspan(push.start, push.stop, color="0.85")
        ax[0, j].legend(loc="upper left", fontsize=7)
        ax[2, j].legend(loc="upper right", fontsize=7)
    files.append(save_with(out / "drive_hold.png", lambda p: fig.savefig(p, dpi=120)))
    return files


def _field_colors(names) -> dict[str, Any]:
    """One distinct colour per controller of a benchmark, stable by position.

    tab10's hues, then black, then tab20's light shades, green left out (it is the region
    of attraction's fill, which would hide a green boundary): tab20's own order pairs each
    hue with its light shade, and a light blue beside a light purple cannot be told apart.
    """
    from matplotlib import colormaps

    tab10, tab20 = colormaps["tab10"], colormaps["tab20"]
    palette = (*(tab10(i) for i in range(10) if i != 2), "black",
               *(tab20(2 * i + 1) for i in range(10) if i != 2))  # fmt: skip
    return {n: palette[i % len(palette)] for i, n in enumerate(names)}


def roa_figure(recovers: Mapping[str, np.ndarray], tilts_deg, rates_deg_s, path: Path, *,
               title: str = "", field=None) -> Path:  # fmt: skip
    """Draw every controller's region of attraction: one panel each, boundaries overlaid.

    Parameters
    ----------
    recovers : mapping of str to ndarray of bool
        Per controller, ``[i, j]`` recovers from tilt rate ``rates_deg_s[i]`` and tilt
        ``tilts_deg[j]``.
    tilts_deg : array_like
        The grid's initial tilts (deg).
    rates_deg_s : array_like
        The grid's initial tilt rates (deg/s).
    path : Path
        The PNG.
    title : str
        What the figure shows, added to its title (``"tuned designs"``).
    field : sequence of str, optional
        The names the colours are assigned over (default ``recovers``' own), so that a
        figure of part of a field keeps each controller's colour.

    Returns
    -------
    Path
        ``path``.
    """
    names = list(recovers)
    colors = _field_colors(list(field) if field is not None else names)
    tilts, rates = np.asarray(tilts_deg), np.asarray(rates_deg_s)
    dx, dy = (tilts[1] - tilts[0]) / 2, (rates[1] - rates[0]) / 2
    extent = (tilts[0] - dx, tilts[-1] + dx, rates[0] - dy, rates[-1] + dy)
    ncols = 4
    nrows = math.ceil((len(names) + 1) / ncols)
    fig, axes = _subplots(nrows, ncols, figsize=(3.2 * ncols, 2.9 * nrows))
    axes = np.atleast_1d(axes).ravel()
    over = axes[0]
    for ax, name in zip(axes[1:], names, strict=False):
        ok = np.asarray(recovers[name], dtype=float)
        ax.imshow(ok, origin="lower", extent=extent, aspect="auto", cmap="Greens", vmin=0,
                  vmax=1.6, interpolation="nearest")  # fmt: skip
        if 0 < ok.sum() < ok.size:
            ax.contour(tilts, rates, ok, levels=[0.5], colors=[colors[name]], linewidths=1.5)
            over.contour(tilts, rates, ok, levels=[0.5], colors=[colors[name]], linewidths=1.4)
        ax.set_title(f"{_label(name)}\n{int(ok.sum())}/{ok.size} recover", fontsize=8.5)
        ax.plot(0, 0, "k+", ms=6)
    for name in names:
        over.plot([], [], color=colors[name], label=_label(name))
    over.set_xlim(extent[0], extent[1])
    over.set_ylim(extent[2], extent[3])
    over.set_title("every boundary (equal ones overlap:\nthe counts tell them apart)", fontsize=8.5)
    over.plot(0, 0, "k+", ms=6)
    for ax in axes[len(names) + 1 :]:
        ax.set_axis_off()
    for ax in axes[: len(names) + 1]:
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.25)
    for ax in axes[::ncols]:
        ax.set_ylabel("initial tilt rate (deg/s)", fontsize=8)
    for ax in axes[: len(names) + 1][-ncols:]:
        ax.set_xlabel("initial tilt (deg)", fontsize=8)
    handles, labels = over.get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=min(4, len(labels)),
               fontsize=8)  # fmt: skip
    what = f", {title}" if title else ""
    fig.suptitle(f"Region of attraction{what} (green: recovers; reference robot, flat, no "
                 "pushes)", fontsize=11)  # fmt: skip
    return save_with(path, lambda tmp: fig.savefig(tmp, dpi=100))


def robustness_figure(panels: Mapping[str, tuple], path: Path, *, title: str = "",
                      field=None) -> Path:  # fmt: skip
    """Draw the stresses as small multiples: RMS tilt against the level, falls marked.

    Parameters
    ----------
    panels : mapping
        ``{title: (levels, {controller: [(fell, rms_tilt_rad), ...]})}``, one panel each.
    path : Path
        The PNG.
    title : str
        What the figure shows, added to its title (``"tuned designs"``).
    field : sequence of str, optional
        The names the colours are assigned over (default the panels' own).

    Returns
    -------
    Path
        ``path``.
    """
    what = f", {title}" if title else ""
    titles = list(panels)
    fig, axes = _subplots(1, len(titles), figsize=(4.6 * len(titles), 4.4))
    axes = np.atleast_1d(axes)
    names = list(next(iter(panels.values()))[1]) if titles else []
    colors = _field_colors(list(field) if field is not None else names)
    for ax, panel in zip(axes, titles, strict=True):
        levels, runs = panels[panel]
        x = np.arange(len(levels))
        for name in names:
            fell = np.array([f for f, _ in runs[name]], dtype=bool)
            tilt = np.degrees([v for _, v in runs[name]])
            y = np.where(fell, np.nan, tilt)
            ax.plot(x, y, "-o", ms=3, lw=1.2, color=colors[name], label=_label(name))
        ax.set_yscale("log")
        ax.set_xticks(x, [f"{v:g}" for v in levels], fontsize=7)
        ax.set_xlabel(panel)
        ax.set_title(f"{panel.split(' ')[0]}: RMS tilt until it falls", fontsize=10)
        ax.grid(alpha=0.3, which="both")
    for ax, panel in zip(axes, titles, strict=True):
        levels, runs = panels[panel]
        lo, hi = ax.get_ylim()
        for k, name in enumerate(names):
            falls = [f for f, _ in runs[name]]
            if any(falls):
                first = falls.index(True)
                ax.plot(first, hi * 0.88**k, "x", color=colors[name], ms=7, mew=2)
        ax.set_ylim(lo, hi)
    axes[0].set_ylabel("RMS tilt (deg, log)")
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=min(6, len(labels)),
               fontsize=8)  # fmt: skip
    fig.suptitle(f"Robustness{what}, Case 0 with pushes: a line ends where the controller "
                 "falls (x: first fall)", fontsize=11)  # fmt: skip
    return save_with(path, lambda tmp: fig.savefig(tmp, dpi=100))
