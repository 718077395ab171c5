"""Figures. Consumes results; never drives a computation. matplotlib is imported here
only, so ``import mwip`` stays light."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .animation import animate  # noqa: F401  (mwip.plots.animate; matplotlib loaded lazily)

__all__ = ["plot_result", "case_figure", "drive_figure", "study_figures", "animate"]

_COLORS = {"lqr-paper": "#1f77b4", "lqr": "#9467bd", "dsc": "#ff7f0e", "dscndo": "#2ca02c"}
_FIG_NUMBER = {"case0": 5, "case1": 6, "case2": 7}


def _subplots(nrows: int, ncols: int, *, figsize, sharex: bool = False):
    """A figure and its axes, without pyplot: no global backend or figure state is
    touched, so plotting from mwip never changes a notebook's or GUI's backend."""
    try:
        from matplotlib.figure import Figure
    except ImportError as exc:  # pragma: no cover - matplotlib is a core dependency
        raise ImportError("plotting needs matplotlib: pip install matplotlib") from exc
    fig = Figure(figsize=figsize, layout="constrained")
    return fig, fig.subplots(nrows, ncols, sharex=sharex)


def _label(name: str) -> str:
    from .control.catalog import controller_label

    return controller_label(name)


def case_figure(results: dict, case, path: Path, *, pushes=()) -> Path:
    """The paper's layout: (a) tilt angle, (b) yaw angle vs time, controllers overlaid."""
    fig, axes = _subplots(2, 1, figsize=(8, 6.5), sharex=True)
    for name, res in results.items():
        kw = {"color": _COLORS.get(name), "lw": 1.1, "label": _label(name)}
        if res.fell:
            kw["label"] += f" (fell at {res.time[-1]:.2f} s)"
        axes[0].plot(res.time, np.degrees(res.state[:, 1]), **kw)
        axes[1].plot(res.time, np.degrees(res.state[:, 2]), **kw)
    for ax in axes:
        for p in pushes:
            ax.axvspan(p.start, p.stop, color="0.85", zorder=0)
        ax.grid(alpha=0.3)
        ax.axhline(0.0, color="0.4", lw=0.6)
    axes[0].set_ylabel("tilt angle theta (deg)")
    axes[1].set_ylabel("yaw angle alpha (deg)")
    axes[1].set_xlabel("time (s)")
    axes[0].set_title("(a) Tilt angle", loc="left", fontsize=10)
    axes[1].set_title("(b) Yaw angle", loc="left", fontsize=10)
    axes[0].legend(fontsize=8, loc="upper right")
    n = _FIG_NUMBER.get(case.name)
    head = f"Fig. {n} (simulated). " if n else ""
    fig.suptitle(f"{head}{case.title}: balance with LQR, DSC and DSCNDO (grey: pushes)")
    fig.savefig(path, dpi=110)
    return path


def drive_figure(results: dict, case, path: Path) -> Path:
    """Forward speed and wheel torques, to show drift and saturation."""
    names = list(results)
    fig, axes = _subplots(1 + len(names), 1, figsize=(8, 2.0 + 1.6 * len(names)), sharex=True)
    for name, res in results.items():
        axes[0].plot(res.time, res.forward_speed, color=_COLORS.get(name), lw=1.1,
                     label=_label(name))  # fmt: skip
    axes[0].set_ylabel("forward speed (m/s)")
    axes[0].legend(fontsize=7, loc="upper center", ncol=4, bbox_to_anchor=(0.5, 1.0))
    axes[0].grid(alpha=0.3)
    for ax, (name, res) in zip(axes[1:], results.items(), strict=True):
        t = res.time[:-1]
        ax.plot(t, res.torque[:, 0], lw=0.8, label="u_r")
        ax.plot(t, res.torque[:, 1], lw=0.8, label="u_l", alpha=0.8)
        lim = res.scenario.torque_limit
        ax.axhline(lim, color="r", lw=0.6, ls="--")
        ax.axhline(-lim, color="r", lw=0.6, ls="--")
        ax.set_ylabel("torque (N m)")
        ax.set_title(_label(name), loc="left", fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper right", ncol=2)
    axes[-1].set_xlabel("time (s)")
    fig.suptitle(f"{case.title}: forward speed and wheel torques (red: torque limit)")
    fig.savefig(path, dpi=100)
    return path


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


def rms_figure(table, path: Path) -> Path:
    """Table IV as grouped bars."""
    fig, axes = _subplots(1, 2, figsize=(10, 3.8))
    cases = table.cases
    ctrls = table.controllers
    width = 0.8 / len(ctrls)
    x = np.arange(len(cases))
    for i, c in enumerate(ctrls):
        for ax, metric in zip(axes, ("rms_tilt", "rms_yaw"), strict=True):
            vals = [math.degrees(getattr(table.get(k, c), metric)) for k in cases]
            ax.bar(x + (i - (len(ctrls) - 1) / 2) * width, vals, width, label=_label(c),
                   color=_COLORS.get(c))  # fmt: skip
    for ax, title in zip(axes, ("RMS tilt (deg)", "RMS yaw (deg)"), strict=True):
        ax.set_xticks(x, cases)
        ax.set_title(title)
        ax.grid(axis="y", alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle("Table IV (simulated): RMS errors per case and controller")
    fig.savefig(path, dpi=100)
    return path


def plot_result(result, path: str | Path) -> Path:
    """One run: tilt, yaw, forward speed and torques."""
    path = Path(path)
    fig, axes = _subplots(4, 1, figsize=(8, 8), sharex=True)
    t = result.time
    axes[0].plot(t, np.degrees(result.state[:, 1]))
    axes[0].set_ylabel("tilt (deg)")
    axes[1].plot(t, np.degrees(result.state[:, 2]))
    axes[1].set_ylabel("yaw (deg)")
    axes[2].plot(t, result.forward_speed)
    axes[2].set_ylabel("speed (m/s)")
    axes[3].plot(t[:-1], result.torque[:, 0], lw=0.8, label="u_r")
    axes[3].plot(t[:-1], result.torque[:, 1], lw=0.8, label="u_l")
    axes[3].set_ylabel("torque (N m)")
    axes[3].legend(fontsize=8)
    axes[3].set_xlabel("time (s)")
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.suptitle(f"{result.controller} on {result.scenario.name}: {result.message}")
    fig.savefig(path, dpi=100)
    return path
