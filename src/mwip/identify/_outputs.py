"""Files of an identification: scenario TOML, report.md, figures, residuals."""

from __future__ import annotations

import math
import os
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from mwip._files import INCOMPLETE, mark_complete, mark_incomplete, save_with, write_file
from mwip.errors import LogError, OutputExistsError, ParameterError
from mwip.identify._result import IDENTIFIED, PARTIAL, IdentificationResult, Validation

__all__ = [
    "scenario_toml",
    "report_markdown",
    "write_outputs",
    "check_outputs",
    "scenario_problem",
    "plot_validation",
    "OUTPUT_FILES",
]

#: Every file an identification may write into its folder: one output set. A run
#: replaces the whole set (``overwrite``), so no file of an earlier run stays beside the
#: new ones; identified.toml is written only for a usable, validated result.
OUTPUT_FILES = ("identified.toml", "report.md", "residuals.csv", "validation.png", "residuals.png")


def scenario_toml(result: IdentificationResult) -> str:
    """Write a scenario file whose [robot] and [nominal] are the identified robot.

    The file carries the logs' sampling period, torque limit, encoder resolution and
    measured noise: ready for ``mwip design``, ``mwip simulate --case custom`` and
    ``mwip export-c``.

    Raises :class:`~mwip.errors.LogError` for a result that is not usable or has no
    robot.
    """
    problem = scenario_problem(result)
    if problem is not None:
        raise LogError(f"no scenario file: {problem}")
    robot = result.robot
    if robot is None:  # fit gives every identified result a robot; one built by hand may lack it
        raise LogError("no scenario file: the result has no robot")
    log = next((lg for lg in result.logs if lg.experiment == "balance"), result.logs[0])
    Ts = log.sampling_period
    n_sub = max(int(round(Ts / 0.001)), 1)
    noise = result.noise.get(log.name, {})
    lines = [
        "# Identified by mwip identify from: " + ", ".join(lg.name for lg in result.logs),
        "# [robot] and [nominal] are ONE rigid-body realisation of the identified m11, m12,",
        "# m22, m33, Ibl, Gb, Dw, Db (see report.md for the assumptions behind the split).",
        "",
        "[protocol]",
        f"sampling_period = {Ts!r}  # s",
        f"substep = {Ts / n_sub!r}  # s",
    ]
    if math.isfinite(log.torque_limit):
        lines.append(f"torque_limit = {log.torque_limit!r}  # N m per wheel")
    lines += ["", "[sensors]", f"encoder_cpr = {log.encoder_cpr}"]
    if log.experiment == "balance" and noise:
        tilt, gyro = list(noise.values())[:2]
        lines += [
            f"tilt_noise = {tilt!r}  # rad, measured in {log.name}",
            f"gyro_noise = {gyro!r}  # rad/s, measured in {log.name}",
        ]
    for table in ("robot", "nominal"):
        lines += ["", f"[{table}]"]
        lines += [f"{k} = {v!r}" for k, v in robot.as_dict().items()]
        if table == "robot":
            lines.append("slope_deg = 0.0")
    return "\n".join(lines) + "\n"


def report_markdown(
    result: IdentificationResult, validation: Validation | None, figures: list[str]
) -> str:
    """Write the identification report (markdown)."""
    raw = result._raw
    out = ["# Parameter identification", ""]
    problem = scenario_problem(result, validation)
    if problem is None:
        out += [f"Status: **{result.status}**; every check passed (see Checks).", ""]
    else:
        if result.status == PARTIAL:
            what = "**partial**: the estimates passed their checks but make no whole robot"
        elif result.status == IDENTIFIED:
            what = "**NOT USABLE**: the validation failed"
        else:
            what = "**NOT USABLE**: a check failed"
        out += [f"Status: {what}; no identified.toml was written.", "", f"> {problem}", ""]
    out.append("Logs fitted:")
    for lg in result.logs:
        out.append(
            f"- `{lg.name}`: {lg.experiment}, {lg.duration:.1f} s, Ts = "
            f"{1e3 * lg.sampling_period:g} ms, {lg.encoder_cpr} counts/rev"
        )
    out += [
        "",
        "## Parameters",
        "",
        "Estimates of the output-error fit; 95% intervals from its Gauss-Newton "
        "covariance (segment states eliminated), scaled by the residual variance. "
        "'from': share of each log in the parameter's Fisher information.",
        "",
        result.table_markdown(),
        "",
    ]
    ls = result.least_squares
    if ls:
        out += [
            "First stage (filtered linear least squares), for comparison:",
            "",
            "| parameter | least squares | output error |",
            "|---|---|---|",
        ]
        r, g = result.logs[0].r, result.logs[0].g
        for p, v in ls.items():
            shown = {"mbl": [("m12", r), ("Gb", g)]}.get(p, [(p, 1.0)])
            for name, f in shown:
                e = result.estimates.get(name)
                final = f"{e.value:.6g}" if e else "-"
                out.append(f"| {name} | {v * f:.6g} | {final} |")
        out.append("")
    out += ["## Identifiability", ""] + [f"- {line}" for line in result.identifiability]
    checks = list(result.checks) + (list(validation.checks) if validation is not None else [])
    out += [
        "",
        "## Checks",
        "",
        "The fit checks its own result (docs/identification.md, section 7): the logs "
        "against the equations of motion and against simple unit or setting mistakes, the "
        "residual against each log's noise level, the identified robot against plausible "
        "ranges, and the validation error against the fit's residual.",
        "",
        "| check | found | limit | result |",
        "|---|---|---|---|",
    ]
    for c in checks:
        verdict = "passed" if c.finding is None else f"FAILED: likely {c.finding.cause.what}"
        out.append(f"| {c.name} | {c.found} | {c.limit} | {verdict} |")
    out += [
        "",
        "## Sensor noise found in the logs",
        "",
        "Output-error residual RMS per channel (the weights of the fit):",
        "",
    ]
    for name, channels in result.noise.items():
        out.append(f"- `{name}`: " + ", ".join(f"{c} {v:.3g}" for c, v in channels.items()))
    out += [
        "",
        "## The robot written to identified.toml"
        if problem is None
        else "## The robot the estimates make (NOT written: see Status)",
        "",
        "One rigid body that reproduces the estimates exactly. Assumptions (the logs "
        "cannot check them; they do not change the model):",
        "",
    ]
    out += [f"- {a}" for a in result.assumptions] or ["- none"]
    if result.robot is not None:
        out += ["", "| field | value |", "|---|---|"]
        out += [f"| {k} | {v:.6g} |" for k, v in result.robot.as_dict().items()]
    out += ["", "## Validation", ""]
    if validation is None:
        out.append("No validation log (every log was fitted).")
    else:
        out += [
            f"Log `{validation.log.name}`, NOT used in the fit: the identified model "
            f"predicts each {result.options.segment_duration:g} s segment from an "
            "initial state estimated on that segment (the parameters are the fit's).",
            "",
            "| channel | RMS error, identified model |"
            + (" RMS error, reference model |" if validation.rms_reference else ""),
            "|---|---|" + ("---|" if validation.rms_reference else ""),
        ]
        for channel, v in validation.rms.items():
            ref = validation.rms_reference.get(channel)
            out.append(f"| {channel} | {v:.4g} |" + (f" {ref:.4g} |" if ref is not None else ""))
        out.append("")
        for figure in figures:
            out.append(f"![{figure}]({figure})")
    out += [
        "",
        "## Fit",
        "",
        f"{result.simulations} model simulations of the logs, {result.seconds:.2f} s "
        f"(least squares {raw['time_ls']:.2f} s). Options: segments "
        f"{result.options.segment_duration:g} s, filter {result.options.cutoff:g} Hz, "
        f"{result.options.substeps} RK4 steps per period.",
        "",
    ]
    return "\n".join(out)


def plot_validation(validation: Validation, path: Path, *, window: float = 6.0) -> None:
    """Measured vs simulated outputs over the first ``window`` s of the validation log."""
    from matplotlib.figure import Figure

    t = validation.time
    keep = t <= t[0] + window
    kind = validation.log.experiment
    meas, sim, ref = validation.measured, validation.simulated, validation.reference
    panels = []
    if kind == "balance":
        k = validation.log.r / (2 * validation.log.b)
        yaw = lambda a: k * (a[:, 2] - a[:, 3])  # noqa: E731
        wheel = lambda a: 0.5 * (a[:, 2] + a[:, 3])  # noqa: E731
        panels = [
            ("tilt (deg)", lambda a: np.degrees(a[:, 0])),
            ("pitch rate (rad/s)", lambda a: a[:, 1]),
            ("yaw from encoders (deg)", lambda a: np.degrees(yaw(a))),
            ("mean motor angle (rad)", wheel),
        ]
    elif kind == "swing":
        panels = [
            ("swing angle from down (deg)", lambda a: np.degrees(a[:, 0] - math.pi)),
            ("pitch rate (rad/s)", lambda a: a[:, 1]),
        ]
    else:
        panels = [
            ("right motor angle (rad)", lambda a: a[:, 0]),
            ("left motor angle (rad)", lambda a: a[:, 1]),
        ]
    fig = Figure(figsize=(9, 2.3 * len(panels)), layout="constrained")
    axes = fig.subplots(len(panels), 1, sharex=True)
    L = validation.segment_length
    for ax, (label, f) in zip(np.atleast_1d(axes), panels, strict=True):
        ax.plot(t[keep], f(meas)[keep], ".", ms=2, color="0.45", label="measured")
        ax.plot(
            *_gapped(t[keep], f(sim)[keep], L), "-", lw=1.1, color="C0", label="identified model"
        )
        if ref is not None:
            ax.plot(
                *_gapped(t[keep], f(ref)[keep], L),
                "--",
                lw=1.0,
                color="C3",
                label="reference model",
            )
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    np.atleast_1d(axes)[-1].set_xlabel("time (s)")
    fig.suptitle(
        f"Validation on {validation.log.name} (not fitted): segment predictions", fontsize=10
    )
    handles, labels = np.atleast_1d(axes)[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncols=3, fontsize=8, frameon=False)
    save_with(path, lambda tmp: fig.savefig(tmp, dpi=130))


def _gapped(t, y, length):
    """(t, y) with NaN between segments: the prediction restarts at each segment."""
    cut = np.arange(length, len(y), length)
    return np.insert(np.asarray(t, float), cut, np.nan), np.insert(
        np.asarray(y, float), cut, np.nan
    )


def plot_residuals(validation: Validation, path: Path) -> None:
    """Residuals (measured - model) of every channel over the whole validation log."""
    from matplotlib.figure import Figure

    n = len(validation.channels)
    fig = Figure(figsize=(9, 1.9 * n), layout="constrained")
    axes = np.atleast_1d(fig.subplots(n, 1, sharex=True))
    for i, (ax, c) in enumerate(zip(axes, validation.channels, strict=True)):
        r = validation.measured[:, i] - validation.simulated[:, i]
        ax.plot(validation.time, r, lw=0.5, color="C0")
        ax.set_ylabel(c.replace(" (", "\n("), fontsize=8)
        ax.set_title(f"RMS {np.sqrt(np.mean(r * r)):.3g}", fontsize=8, loc="right")
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("time (s)")
    fig.suptitle(f"Residuals, measured - identified model, on {validation.log.name}", fontsize=10)
    save_with(path, lambda tmp: fig.savefig(tmp, dpi=130))


def scenario_problem(result: IdentificationResult, validation: Validation | None = None):
    """Say why ``result`` (with ``validation``) gives no usable scenario file.

    Returns the reason in one line, None when it does give one.
    """
    if result.status != IDENTIFIED:
        return result.message
    if validation is not None and not validation.passed:
        return validation.message
    return None


def _same_file(a: Path, b: Path) -> bool:
    if a.resolve() == b.resolve():
        return True
    try:
        return os.path.samefile(a, b)
    except OSError:  # one of them does not exist
        return False


def check_outputs(out: str | Path, *, inputs: Iterable[str | Path] = (), overwrite: bool = False):
    """Check the output set of an identification in ``out`` before anything is written.

    ``out`` is a folder (or does not exist), empty unless ``overwrite``, and none of its
    outputs (:data:`OUTPUT_FILES`, the ``INCOMPLETE`` marker) is one of the ``inputs`` (the
    logs, their TOML files, a compared scenario). Returns the output paths.
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise OutputExistsError(f"{out} exists and is not a folder; choose another --out")
    if out.is_dir() and any(out.iterdir()) and not overwrite:
        raise OutputExistsError(f"{out}/ is not empty; choose another --out or use --force")
    targets = [out / name for name in (*OUTPUT_FILES, INCOMPLETE)]
    if len({t.name for t in targets}) != len(targets):  # one output per path
        raise ParameterError(f"two outputs share a name: {[t.name for t in targets]}")
    for path in inputs:
        path = Path(path)
        for target in targets:
            if _same_file(target, path):
                raise ParameterError(
                    f"{target} is an input of this identification ({path}); its output "
                    "would replace it: choose another --out"
                )
    return targets


def _inputs_of(result: IdentificationResult, validation: Validation | None) -> list[Path]:
    logs = list(result.logs) + ([validation.log] if validation is not None else [])
    found = []
    for log in logs:
        if log.source is not None:
            found += [log.source, log.source.with_suffix(".toml")]
    return found


def write_outputs(
    result: IdentificationResult,
    out: str | Path,
    *,
    validation: Validation | None = None,
    overwrite: bool = False,
    inputs: Iterable[str | Path] = (),
) -> list[Path]:
    """Write the outputs of an identification into ``out``.

    Writes report.md, and with a validation residuals.csv and the figures validation.png
    and residuals.png; identified.toml only when the result is identified and the
    validation (if any) passed (:func:`scenario_problem`). Returns the paths written.

    The folder holds one output set: ``overwrite`` replaces the whole set (files of an
    earlier identification that this one does not write are removed), and while the
    files are written an ``INCOMPLETE`` file says that the set is partial. No output
    replaces an input: the logs the result was read from, their TOML files, or any of
    ``inputs`` (:func:`check_outputs`).
    """
    out = Path(out)
    targets = check_outputs(
        out, inputs=[*_inputs_of(result, validation), *inputs], overwrite=overwrite
    )
    out.mkdir(parents=True, exist_ok=True)
    mark_incomplete(
        out,
        "This identification was interrupted or failed before all its files were written; "
        "they are partial.\nRun it again (mwip identify ... --out THIS_FOLDER --force).",
    )
    for path in targets[:-1]:  # the earlier run's set, the marker kept
        if path.is_symlink() or path.exists():
            path.unlink()
    written = []
    figures = []
    if validation is not None:
        plot_validation(validation, out / "validation.png")
        plot_residuals(validation, out / "residuals.png")
        figures = ["validation.png", "residuals.png"]
        written += [out / f for f in figures]
        names = ["t"] + [c.split(" (")[0].replace(" ", "_") for c in validation.channels]
        rows = [",".join(names)]
        r = validation.measured - validation.simulated
        for ti, ri in zip(validation.time, r, strict=True):
            rows.append(",".join([repr(float(ti))] + [f"{v:.6g}" for v in ri]))
        _write(out / "residuals.csv", "\n".join(rows) + "\n")
        written.append(out / "residuals.csv")
    if scenario_problem(result, validation) is None:
        _write(out / "identified.toml", scenario_toml(result))
        written.append(out / "identified.toml")
    _write(out / "report.md", report_markdown(result, validation, figures))
    written.append(out / "report.md")
    mark_complete(out)
    return written


def _write(path: Path, text: str) -> None:
    write_file(path, text)
