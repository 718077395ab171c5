"""The files a page exports: scenario TOML, CSV, npz and GIF, into the export folder only.

The page names no path: it asks for a kind of file (``toml``, ``csv``, ``npz``, ``gif``)
and the server names it ``run-<time>-<robot>-<controller>.<ext>`` inside its export
folder, never replacing a file that is there (:mod:`mwip._files` writes each one whole
or not at all).

- ``toml``: each robot's run as a scenario file (:meth:`mwip.app.session.Session.scenario_files`)
  that ``mwip simulate --case custom --controller NAME --scenario FILE`` replays to the
  same trajectory;
- ``csv``: the samples of each robot, units in the header (the columns of
  :meth:`mwip.sim.result.SimulationResult.columns`, then the command, the pushes and the
  true lumped disturbance);
- ``npz``: the same arrays, the timeline of what was done, and the scenario file's text
  where the run has one;
- ``gif``: the last ``seconds`` of each robot (:mod:`mwip.viz.animation`).
"""

from __future__ import annotations

import csv
import io
import json
import re
import time
from pathlib import Path
from typing import Any

import numpy as np

from mwip._files import save_with, write_file
from mwip._validate import real_number
from mwip.errors import ParameterError

__all__ = ["export_run", "EXPORT_KINDS", "GIF_MAX_SECONDS"]

EXPORT_KINDS = ("toml", "csv", "npz", "gif")
#: Longest GIF a page may ask for (s of run).
GIF_MAX_SECONDS = 30.0
_UNIT_SUFFIX = {"": "", "rad": "_rad", "rad/s": "_rad_s", "m": "_m", "m/s": "_mps",
                "s": "_s", "N m": "_Nm"}  # fmt: skip


def _free(folder: Path, stem: str, ext: str) -> Path:
    """Return a path in ``folder`` for ``stem.ext`` that names no existing file."""
    path = folder / f"{stem}.{ext}"
    n = 2
    while path.exists():
        path = folder / f"{stem}-{n}.{ext}"
        n += 1
    return path


def _stem(index: int, name: str) -> str:
    safe = re.sub(r"[^A-Za-z0-9_-]+", "_", name)[:40]
    return f"run-{time.strftime('%Y%m%d-%H%M%S')}-{index + 1}-{safe}"


def export_run(session, message: dict, folder: Path) -> list[Path]:
    """Write the files of ``message`` (``what``, and ``seconds`` for a GIF) into ``folder``.

    Parameters
    ----------
    session : Session
        The page's run.
    message : dict
        ``{"type": "export", "what": "toml" | "csv" | "npz" | "gif", "seconds": N}``.
    folder : Path
        The export folder (created if missing).

    Returns
    -------
    list of Path
        The files written, one per robot.
    """
    what = message.get("what")
    if what not in EXPORT_KINDS:
        raise ParameterError(f"app.what = {what!r}: choose one of {', '.join(EXPORT_KINDS)}")
    seconds = 5.0
    if what == "gif":
        seconds = real_number("app", "seconds", message.get("seconds", 5.0), lo=0.5,
                              hi=GIF_MAX_SECONDS, unit="s")  # fmt: skip
    if session.step == 0:
        raise ParameterError("export: nothing has run yet")
    if folder.is_symlink():
        raise ParameterError(f"export folder {str(folder)!r} is a symbolic link; not written")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ParameterError(
            f"cannot create export folder {str(folder)!r}: {exc.strerror}"
        ) from None
    if what == "toml":
        files = session.scenario_files()
        return [write_file(_free(folder, _stem(i, r.name), "toml"), text)
                for i, (r, text) in enumerate(files)]  # fmt: skip
    out = []
    for i, robot in enumerate(session.robots):
        path = _free(folder, _stem(i, robot.name), what)
        if what == "csv":
            out.append(write_file(path, _csv(robot.run)))
        elif what == "npz":
            arrays = _arrays(session, robot)

            def write(tmp: Path, arrays: dict[str, Any] = arrays) -> None:
                np.savez_compressed(tmp, **arrays)

            out.append(save_with(path, write))
        else:
            out.append(_gif(robot.run, path, seconds))
    return out


def _columns(run) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    result = run.result()
    cols = result.columns()
    units = result.column_units()
    rec = run.record()
    extra = {
        "v_d": (rec["command"][:, 0], "m/s"), "omega_d": (rec["command"][:, 1], "rad/s"),
        "forward_speed": (rec["v"], "m/s"),
        "tau_ext_psi": (rec["tau_ext"][:, 0], "N m"),
        "tau_ext_theta": (rec["tau_ext"][:, 1], "N m"),
        "tau_ext_alpha": (rec["tau_ext"][:, 2], "N m"),
        "tau_d_1": (rec["tau_true"][:, 0], "N m"), "tau_d_2": (rec["tau_true"][:, 1], "N m"),
        "tau_d_3": (rec["tau_true"][:, 2], "N m"),
    }  # fmt: skip
    for name, (values, unit) in extra.items():
        cols[name] = values
        units[name] = unit
    return cols, units


def _csv(run) -> str:
    cols, units = _columns(run)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow([n + _UNIT_SUFFIX.get(units.get(n, ""), "_" + units.get(n, "").replace(" ", ""))
                for n in cols])  # fmt: skip
    for row in zip(*cols.values(), strict=True):
        w.writerow([f"{v:.17g}" for v in row])
    return buf.getvalue()


def _arrays(session, robot) -> dict[str, Any]:
    run = robot.run
    cols, units = _columns(run)
    out = {k: np.asarray(v) for k, v in cols.items()}
    out["final_state"] = run.state.copy()
    out["final_time"] = np.array(run.time)
    out["units"] = np.array(json.dumps(units))
    out["events"] = np.array(json.dumps(session.events))
    out["controller"] = np.array(robot.name)
    try:
        texts = dict((r.name, t) for r, t in session.scenario_files())
        out["scenario_toml"] = np.array(texts.get(robot.name, ""))
    except ParameterError as exc:
        out["scenario_toml"] = np.array("")
        out["no_scenario_file"] = np.array(str(exc))
    return out


def _gif(run, path: Path, seconds: float) -> Path:
    from mwip.viz.animation import animate

    result = run.result()
    t_end = float(result.time[-1])
    start = max(float(result.time[0]), t_end - seconds)
    if t_end - start < 2 * run.scenario.sampling_period:
        raise ParameterError("export: the run is too short for a GIF")
    anim = animate(result, None, fps=20.0, start=start, stop=t_end, size=(640, 400),
                   torque_limit=run.scenario.torque_limit)  # fmt: skip
    return anim.save(path)
