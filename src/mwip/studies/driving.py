"""The driving study (``mwip drive``): hold, tracking, path and Monte Carlo runs.

Position hold on slopes, speed and yaw-rate tracking, a square path with pure pursuit,
and the Monte Carlo population in hold mode.

Every run uses the reproduction protocol (:func:`mwip.paper_protocol`: sensors, noise,
torque limit, initial tilt 0.05 rad, the two pushes) unless said otherwise below; the
controllers are designed on each case's NOMINAL robot (:func:`make_controller`).

1. Hold: ``v_d = omega_d = 0`` on 0, 5 and 10 degree slopes, facing uphill and across,
   Cases 0-2 (each case's own slope replaced by the study's), with the pushes. The
   position error is the axle midpoint's distance from where it started (m).
2. Tracking: 0 -> 0.5 m/s (ramp 1-3 s), cruise, a 1 rad/s turn for 2 s (6-8 s), ramp
   down to 0 (8-10 s), 12 s, reference robot, flat, no pushes (the tracking targets are
   for commanded motion; the pushes are in the hold study). Speed RMS error over 4-6 s
   (after the ramp settles), yaw-rate RMS error over 6.5-8 s (while turning).
3. Path: a 2 m square, pure pursuit on the controller's own odometry (lookahead 0.4 m,
   0.3 m/s), the commands go to the tracking controller; reference robot, no pushes.
4. Monte Carlo: :func:`mwip.studies.montecarlo.run`, 1000 robots, perturbation 20 %, slopes
   uniform in +-5 degrees, hold mode, with the pushes.

Outputs (folder): ``drive_hold.md``/``.csv`` (table), ``drive_summary.md`` (targets
measured, with the Monte Carlo results), ``drive_path.png``, ``drive_tracking.png``,
``drive_hold.png``.
"""

from __future__ import annotations

import csv
import io
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mwip._files import write_file
from mwip.control.catalog import controller_label
from mwip.plant.cases import CASES
from mwip.sim.loop import simulate
from mwip.sim.profiles import CommandProfile
from mwip.sim.protocol import Protocol, make_controller, paper_protocol
from mwip.sim.result import SimulationResult

__all__ = ["run_drive_study", "PurePursuit", "SPEED_PROFILE", "square_path", "TARGETS"]

#: The tracking study's command (section 2 of the module docstring).
SPEED_PROFILE = CommandProfile(
    (0.0, 1.0, 3.0, 6.0, 6.0, 8.0, 8.0, 10.0),
    (0.0, 0.0, 0.5, 0.5, 0.5, 0.5, 0.5, 0.0),
    (0.0, 0.0, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0),
)
HOLD_SLOPES_DEG = (0.0, 5.0, 10.0)
HEADINGS = {"uphill": 0.0, "across": math.pi / 2}
HOLD_CONTROLLERS = ("dscndo", "dscndo-drive", "lqi")
TRACK_CONTROLLERS = ("dscndo-drive", "lqi")
#: The issue's targets (m, m/s, rad/s, fraction).
TARGETS = {
    "hold5_err10_m": 0.02,
    "hold5_peak_m": 0.15,
    "hold10_err10_m": 0.05,
    "speed_rms_mps": 0.03,
    "yaw_rate_rms_radps": 0.05,
    "mc_p95_err10_m": 0.05,
    "flat_rms_ratio": 1.25,
}


def square_path(side: float = 2.0) -> np.ndarray:
    """Return the corners of a square, counter-clockwise from the origin, heading +x first.

    Parameters
    ----------
    side : float
        Side length (m).

    Returns
    -------
    (5, 2) array
        The corners (x, y) in m, the origin first and last (a closed polyline).
    """
    s = float(side)
    return np.array([[0, 0], [s, 0], [s, s], [0, s], [0, 0]], dtype=np.float64)


class PurePursuit:
    """Pure pursuit on the tracking controller's odometry, wrapping it.

    The pose is integrated from the measurement (x' = r psi_dot cos(alpha), y' = r psi_dot
    sin(alpha), alpha from the encoders); the goal is the point ``lookahead`` m ahead on
    the polyline; ``omega_d = 2 v sin(eta) / lookahead`` (eta: the goal's bearing from
    the heading), bounded to ``max_yaw_rate``; ``v_d`` = ``speed`` until the last corner is
    within ``lookahead``, then it ramps to 0. The wrapped controller gets (v_d, omega_d).
    ``commands`` and ``poses`` record each sample's (v_d, omega_d) and odometry (x, y).

    Parameters
    ----------
    inner : controller
        The tracking controller that gets the commands (one that accepts a command, as
        ``dscndo-drive``); its nominal wheel radius ``inner.nominal.r`` (m) turns the
        measured wheel rate into speed.
    path : (k, 2) array
        Polyline to follow, its corners (m) in the order driven (:func:`square_path`).
    speed : float
        Speed command v_d along the path (m/s).
    lookahead : float
        Distance of the goal point ahead along the path (m).
    max_yaw_rate : float
        Bound on the yaw-rate command omega_d (rad/s).
    """

    def __init__(self, inner, path: np.ndarray, *, speed: float = 0.3, lookahead: float = 0.4,
                 max_yaw_rate: float = 1.5):  # fmt: skip
        self.inner = inner
        self.path = np.asarray(path, dtype=np.float64)
        self.speed = float(speed)
        self.lookahead = float(lookahead)
        self.max_yaw_rate = float(max_yaw_rate)
        self.sampling_period = inner.sampling_period
        self.name = f"pure pursuit + {inner.name}"
        self.r = inner.nominal.r
        seg = np.diff(self.path, axis=0)
        self._len = np.hypot(seg[:, 0], seg[:, 1])
        self._cum = np.concatenate([[0.0], np.cumsum(self._len)])
        self.commands: list[tuple[float, float]] = []
        self.poses: list[tuple[float, float]] = []

    def _point(self, s: float) -> np.ndarray:
        s = min(max(s, 0.0), self._cum[-1])
        i = min(int(np.searchsorted(self._cum, s, side="right") - 1), len(self._len) - 1)
        f = (s - self._cum[i]) / self._len[i]
        return self.path[i] + f * (self.path[i + 1] - self.path[i])

    def reset(self, y0):
        """Start at the path's origin; return the wrapped controller's memory for ``y0``."""
        self.state = [0.0, 0.0, 0.0]  # x, y, progress along the path (m)
        return self.inner.reset(y0)

    def step(self, memory, y):
        """Run one sample: steer towards the goal point; return (torque (N m), next memory).

        The wrapped controller's step gets the command (v_d (m/s), omega_d (rad/s)); the
        odometry then advances by one sampling period.
        """
        x, yy, s = self.state
        heading = y[3]
        # progress: the nearest point ahead, searched within a lookahead of the last
        grid = np.linspace(s, min(s + self.lookahead, self._cum[-1]), 21)
        pts = np.array([self._point(g) for g in grid])
        s = float(grid[np.argmin(np.hypot(pts[:, 0] - x, pts[:, 1] - yy))])
        goal = self._point(s + self.lookahead)
        eta = math.atan2(goal[1] - yy, goal[0] - x) - heading
        eta = math.atan2(math.sin(eta), math.cos(eta))
        remaining = self._cum[-1] - s
        v = self.speed * min(1.0, remaining / self.lookahead)
        w = 2.0 * v * math.sin(eta) / self.lookahead
        w = min(max(w, -self.max_yaw_rate), self.max_yaw_rate)
        self.commands.append((v, w))
        torque, memory = self.inner.step(memory, y, (v, w))
        speed = self.r * y[2]
        Ts = self.sampling_period
        self.state = [x + speed * math.cos(heading) * Ts, yy + speed * math.sin(heading) * Ts, s]
        self.poses.append((x, yy))
        return torque, memory

    def applied(self, memory, torque):
        """Return ``memory`` told the torque (N m) actually applied (the wrapped controller's)."""
        return self.inner.applied(memory, torque)


@dataclass
class DriveStudy:
    """What :func:`run_drive_study` measured and wrote."""

    hold: list[dict]
    tracking: dict[str, dict]
    path: dict
    monte_carlo: dict | None
    summary: str
    files: list[Path]
    seconds: float


def _excursion(r: SimulationResult) -> np.ndarray:
    return np.hypot(r.x - r.x[0], r.y - r.y[0])


def _rms(a) -> float:
    a = np.asarray(a)
    return float(np.sqrt(np.mean(a * a))) if a.size else math.nan


def _entries(names, extra) -> tuple:
    """Return the study's built-in controllers by name, then the user's extra entries.

    As :func:`mwip.studies.entries.study_controllers` checks them: names unique.
    """
    from mwip.studies.entries import study_controllers

    return study_controllers([*names, *extra])


def _hold_runs(protocol: Protocol, extra=()):
    rows, results = [], {}
    entries = _entries(HOLD_CONTROLLERS, extra)
    for case_name, case in CASES.items():
        for slope_deg in HOLD_SLOPES_DEG:
            for head_name, heading in HEADINGS.items():
                if slope_deg == 0.0 and head_name == "across":
                    continue  # the same run on flat ground
                sc = protocol.scenario(case)
                s0 = list(sc.initial_state)
                s0[2] = heading
                sc = sc.replace(slope=math.radians(slope_deg), initial_state=tuple(s0))
                for entry in entries:
                    name = entry.name
                    r = simulate(entry.build(case, protocol), sc)
                    d = _excursion(r)
                    rows.append({
                        "case": case_name, "slope_deg": slope_deg, "facing": head_name,
                        "controller": name, "status": r.status,
                        "err10_m": float(d[-1]) if r.success else math.nan,
                        "peak_m": float(d.max()),
                        "rms_tilt_rad": _rms(r.theta), "rms_yaw_rad": _rms(r.alpha - heading),
                        "peak_torque_Nm": float(np.max(np.abs(r.torque))),
                    })  # fmt: skip
                    results[(case_name, slope_deg, head_name, name)] = r
    return rows, results


def _tracking_runs(protocol: Protocol, extra=()):
    out, results = {}, {}
    case = CASES["case0"]
    sc = protocol.scenario(case).replace(duration=12.0, command=SPEED_PROFILE, disturbance=())
    for entry in _entries(TRACK_CONTROLLERS, extra):
        name = entry.name
        r = simulate(entry.build(case, protocol), sc)
        t = r.time[:-1]
        cmd = SPEED_PROFILE.sample(t)
        v = r.forward_speed[:-1]
        cruise = (t > 4.0) & (t < 6.0)
        turn = (t > 6.5) & (t < 8.0)
        out[name] = {
            "status": r.status,
            "speed_rms_mps": _rms(v[cruise] - cmd[cruise, 0]),
            "yaw_rate_rms_radps": _rms(r.alpha_dot[:-1][turn] - cmd[turn, 1]),
            "rms_tilt_rad": _rms(r.theta),
        }
        results[name] = r
    return out, results


def _path_run(protocol: Protocol):
    case = CASES["case0"]
    path = square_path(2.0)
    follower = PurePursuit(make_controller("dscndo-drive", case, protocol), path)
    sc = protocol.scenario(case).replace(duration=36.0, disturbance=())
    r = simulate(follower, sc)
    pts = np.stack([r.x, r.y], axis=1)
    # cross-track error: distance of each true position from the square's edges
    dist = np.full(len(pts), np.inf)
    for a, b in zip(path[:-1], path[1:], strict=True):
        ab = b - a
        f = np.clip(((pts - a) @ ab) / (ab @ ab), 0.0, 1.0)
        dist = np.minimum(dist, np.hypot(*(pts - (a + f[:, None] * ab)).T))
    odo = np.array(follower.poses)
    n = min(len(odo), len(pts) - 1)
    drift = float(np.hypot(*(odo[n - 1] - pts[n - 1]))) if n else math.nan
    info = {"status": r.status, "max_cross_track_m": float(dist.max()),
            "rms_cross_track_m": _rms(dist), "final_gap_m": float(np.hypot(*pts[-1])),
            "odometry_drift_m": drift}  # fmt: skip
    return info, r, follower, path


def _ratio(value: float, reference: float) -> float:
    """Return ``value / reference``, NaN where the reference is 0 (nothing to compare)."""
    return value / reference if reference > 0.0 else math.nan


def _flat_ratio(hold_rows):
    base = {(r["controller"]): r for r in hold_rows
            if r["case"] == "case0" and r["slope_deg"] == 0.0}  # fmt: skip
    ref = base["dscndo"]
    return {name: (_ratio(base[name]["rms_tilt_rad"], ref["rms_tilt_rad"]),
                   _ratio(base[name]["rms_yaw_rad"], ref["rms_yaw_rad"]))
            for name in ("dscndo-drive", "lqi")}  # fmt: skip


def _flat_ratio_no_push(protocol: Protocol):
    """Return the RMS tilt ratio to plain DSCNDO's without the pushes, for the discussion.

    From the protocol's initial tilt, and from upright (sensor noise and quantisation the
    only excitation, which isolates what the outer loop does to the balance).
    """
    case = CASES["case0"]
    out: dict[str, dict[str, float]] = {}
    for start in ("tilted", "upright"):
        prot = protocol if start == "tilted" else protocol.replace(initial_tilt=0.0)
        sc = prot.scenario(case).replace(disturbance=())
        ref = _rms(simulate(make_controller("dscndo", case, prot), sc).theta)
        for name in ("dscndo-drive", "lqi"):
            r = simulate(make_controller(name, case, prot), sc)
            out.setdefault(name, {})[start] = _ratio(_rms(r.theta), ref)
    return out


def _monte_carlo(n: int, progress):
    from mwip.studies import montecarlo

    spec = montecarlo.MonteCarloSpec(n=n, controllers=("dscndo", "dscndo-drive", "lqi"),
                                     perturb=0.2, slope_range=5.0, seed=0)  # fmt: skip
    table = montecarlo.run(spec)
    out = {}
    names = np.asarray(table["controller"])
    for name in ("dscndo", "dscndo-drive", "lqi"):
        m = names == name
        fell = np.asarray(table["fell"])[m]
        dist = np.asarray(table["distance_m"])[m]
        ok = dist[~fell]
        out[name] = {"n": int(m.sum()), "falls": int(fell.sum()),
                     "median_err10_m": float(np.median(ok)) if ok.size else math.nan,
                     "p95_err10_m": float(np.percentile(ok, 95)) if ok.size else math.nan,
                     "max_err10_m": float(ok.max()) if ok.size else math.nan}  # fmt: skip
    return out


def _mark(ok: bool) -> str:
    return "met" if ok else "NOT met"


def _hold_table(rows) -> str:
    head = ("| case | slope (deg) | facing | controller | status | error at 10 s (m) | "
            "peak excursion (m) | RMS tilt (rad) | peak torque (N m) |")  # fmt: skip
    lines = [head, "|" + "---|" * 9]
    for r in rows:
        lines.append(
            f"| {r['case']} | {r['slope_deg']:g} | {r['facing']} | "
            f"{controller_label(r['controller'])} | {r['status']} | {r['err10_m']:.4f} | "
            f"{r['peak_m']:.4f} | {r['rms_tilt_rad']:.4f} | {r['peak_torque_Nm']:.3f} |"
        )
    return "\n".join(lines) + "\n"


def _hold_csv(rows) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(rows[0]))
    w.writeheader()
    for r in rows:
        w.writerow({k: (f"{v:.9g}" if isinstance(v, float) else v) for k, v in r.items()})
    return buf.getvalue()


def _summary(hold, tracking, path, mc, ratio, ratio_np, seconds) -> str:
    def get(case, slope, facing, name):
        key = (case, slope, facing, name)
        for r in hold:
            if (r["case"], r["slope_deg"], r["facing"], r["controller"]) == key:
                return r
        raise KeyError((case, slope, facing, name))

    T = TARGETS
    lines = ["# Driving study (mwip drive)", "",
             "Reproduction protocol (noise, encoders, torque limit 1.5 N m, pushes at 3 s and "
             "6 s); controllers designed on the nominal robot. See mwip/drive.py for the "
             "set-up and docs/drive.md for the design.", "",
             "## Targets, reference robot (case0), DSCNDO + drive", ""]  # fmt: skip
    for facing in HEADINGS:
        r5 = get("case0", 5.0, facing, "dscndo-drive")
        r10 = get("case0", 10.0, facing, "dscndo-drive")
        lines += [
            f"- 5 deg, facing {facing}: error at 10 s {r5['err10_m']:.4f} m (<= "
            f"{T['hold5_err10_m']}: {_mark(r5['err10_m'] <= T['hold5_err10_m'])}), peak "
            f"excursion {r5['peak_m']:.4f} m (<= {T['hold5_peak_m']}: "
            f"{_mark(r5['peak_m'] <= T['hold5_peak_m'])})",
            f"- 10 deg, facing {facing}: {r10['status']}, error at 10 s {r10['err10_m']:.4f} m "
            f"(<= {T['hold10_err10_m']}: "
            f"{_mark(r10['status'] == 'completed' and r10['err10_m'] <= T['hold10_err10_m'])})",
        ]
    d5 = get("case0", 5.0, "uphill", "dscndo")
    lines.append(f"- for comparison, plain DSCNDO on 5 deg uphill: {d5['err10_m']:.3f} m at 10 s")
    for name, tr in tracking.items():
        lines.append(
            f"- {controller_label(name)}: speed RMS error after the ramp {tr['speed_rms_mps']:.4f}"
            f" m/s (<= {T['speed_rms_mps']}: {_mark(tr['speed_rms_mps'] <= T['speed_rms_mps'])})"
            f", yaw-rate RMS error while turning {tr['yaw_rate_rms_radps']:.4f} rad/s (<= "
            f"{T['yaw_rate_rms_radps']}: "
            f"{_mark(tr['yaw_rate_rms_radps'] <= T['yaw_rate_rms_radps'])})"
        )
    for name, (rt, ry) in ratio.items():
        # Without a yaw push plain DSCNDO does not turn: there is no yaw ratio to judge.
        yaw = f"RMS yaw {ry:.2f} x" if math.isfinite(ry) else "(no yaw motion to compare)"
        ok = rt <= T["flat_rms_ratio"] and (ry <= T["flat_rms_ratio"] or not math.isfinite(ry))
        lines.append(
            f"- flat ground, no command, with the pushes: {controller_label(name)} RMS tilt "
            f"{rt:.2f} x and {yaw} plain DSCNDO's (<= {T['flat_rms_ratio']}: "
            f"{_mark(ok)}); without the "
            f"pushes the tilt ratio is {ratio_np[name]['tilted']:.2f} x from the initial tilt "
            f"({_mark(ratio_np[name]['tilted'] <= T['flat_rms_ratio'])}) and "
            f"{ratio_np[name]['upright']:.2f} x from upright, sensor noise only "
            f"({_mark(ratio_np[name]['upright'] <= T['flat_rms_ratio'])}; no yaw motion to "
            "compare without the yaw push)"
        )
    if mc is not None:
        for name, m in mc.items():
            ok = m["falls"] == 0 and m["p95_err10_m"] <= T["mc_p95_err10_m"]
            lines.append(
                f"- Monte Carlo hold ({m['n']} robots, +-20 %, slopes +-5 deg), "
                f"{controller_label(name)}: {m['falls']} falls, |position error| at 10 s "
                f"median {m['median_err10_m']:.4f} m, p95 {m['p95_err10_m']:.4f} m, max "
                f"{m['max_err10_m']:.4f} m" + ("" if name == "dscndo" else f" ({_mark(ok)})")
            )
    lines += ["", "## Path (2 m square, pure pursuit on odometry, 0.3 m/s)", "",
              f"- {path['status']}; cross-track error max {path['max_cross_track_m']:.3f} m, "
              f"RMS {path['rms_cross_track_m']:.3f} m; end {path['final_gap_m']:.3f} m from "
              f"the start; odometry vs true position at the end {path['odometry_drift_m']:.3f} m",
              "", "## Why the flat-ground tilt target is not met", "",
              "Plain DSCNDO does not regulate position: under the 0.3 N m pitch push it rolls "
              "away (0.7 m in 10 s) and keeps its tilt small. A controller that holds its "
              "position must lean against the push to stop and come back, and that lean is "
              "the tilt RMS. Without the pushes the ratios are the ones printed above.", "",
              f"Study time on this machine: {seconds:.1f} s.", ""]  # fmt: skip
    return "\n".join(lines)


def run_drive_study(out_dir: str | Path, *, protocol: Protocol | None = None,
                    n_monte_carlo: int = 1000, overwrite: bool = False,
                    progress: Callable[[str], None] | None = None,
                    extra_controllers=()) -> DriveStudy:  # fmt: skip
    """Run the driving study and write its files into ``out_dir``.

    Parameters
    ----------
    out_dir : path
        Output folder (created; must be empty unless ``overwrite``).
    protocol : Protocol, optional
        Default :func:`mwip.paper_protocol`.
    n_monte_carlo : int
        Robots of the hold-mode Monte Carlo study (0: skip it).
    overwrite : bool
        Write into a non-empty ``out_dir``.
    progress : callable(message), optional
        Called with the name of each stage of the study as it starts.
    extra_controllers : sequence, optional
        More rows for the hold and tracking runs, given as to
        :func:`mwip.studies.montecarlo.run` (catalogue names, controller objects, or
        ``(name, controller or factory)`` pairs; a factory is called with each case's
        nominal robot). A controller that takes no command (``accepts_command``) is
        handed none, so it shows how it drifts rather than how it tracks.

    Returns
    -------
    DriveStudy
        The measured rows and summary, and the files written.
    """
    from mwip.studies.reproduce import prepare_out_dir

    extra_controllers = tuple(extra_controllers)
    _entries(HOLD_CONTROLLERS, extra_controllers)  # check them before any work
    out = Path(out_dir)
    prepare_out_dir(out, overwrite)
    protocol = protocol or paper_protocol()
    say = progress or (lambda msg: None)
    t0 = time.perf_counter()
    say("hold on slopes")
    hold, hold_results = _hold_runs(protocol, extra_controllers)
    say("speed and yaw-rate tracking")
    tracking, track_results = _tracking_runs(protocol, extra_controllers)
    say("square path")
    path, r_path, follower, square = _path_run(protocol)
    ratio = _flat_ratio(hold)
    ratio_np = _flat_ratio_no_push(protocol)
    mc = None
    if n_monte_carlo:
        say(f"Monte Carlo, {n_monte_carlo} robots")
        mc = _monte_carlo(n_monte_carlo, progress)
    seconds = time.perf_counter() - t0
    files: list[Path] = []
    files.append(write_file(out / "drive_hold.md", _hold_table(hold)))
    files.append(write_file(out / "drive_hold.csv", _hold_csv(hold)))
    summary = _summary(hold, tracking, path, mc, ratio, ratio_np, seconds)
    files.append(write_file(out / "drive_summary.md", summary))
    say("figures")
    from mwip.viz.figures import driving_figures

    files += driving_figures(out, hold_results, track_results, (r_path, follower, square),
                             command=SPEED_PROFILE, hold_controllers=HOLD_CONTROLLERS)  # fmt: skip
    return DriveStudy(hold, tracking, path, mc, summary, files, seconds)
