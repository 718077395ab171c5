"""Moving pictures of a run: side view, top view and time-synced traces, as GIF or MP4.

Consumes results, never drives a computation. matplotlib is imported only when frames
are drawn (``matplotlib.figure.Figure`` on an Agg canvas, never pyplot, so a notebook's
or GUI's backend is left alone); GIFs are written with Pillow, MP4 through
``imageio-ffmpeg`` (extra ``mwip[video]``).

Sources (:func:`trajectory`):

- a :class:`~mwip.SimulationResult`;
- a ``trajectories.npz`` written by :func:`mwip.studies.reproduce.save_trajectories` (keys
  ``<case>/<controller>/<column>``), with ``case`` and ``controller`` chosen;
- a robot log CSV (columns ``t``, ``u_r``, ``u_l``, ``enc_r``, ``enc_l``, ``gyro``,
  ``tilt``; encoder counts of the motor angle ``psi_i - theta``). From it: tilt as
  logged, wheel angles ``psi_i = 2 pi enc_i / counts_per_rev + tilt``, yaw from the
  encoders' difference ``alpha = r (phi_r - phi_l) / (2 b)``, speed from the wheel angle,
  and the path by dead reckoning (flat ground unless ``slope`` is given).

The side view is drawn in the robot's pitch plane, gravity up: the ground at its
apparent slope ``delta(alpha)`` (:func:`mwip.plant.model.slope_angles`), the body at
``theta`` from the vertical, a wheel spoke at ``psi``, the mean wheel torque as an arc
arrow (length proportional to torque over the limit). The top view shows the path, the
heading and each wheel's torque as an arrow along the heading (the robot drawn enlarged
when the path is long). Playback is real time by default; ``speed`` multiplies it.
"""

from __future__ import annotations

import csv
import math
import zipfile
import zlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mwip._files import save_with
from mwip._validate import real_number, whole_number
from mwip.errors import ParameterError, ResourceError
from mwip.plant.params import RobotParams
from mwip.sim.inputs import memory_limit
from mwip.sim.result import column_name

__all__ = [
    "SideView",
    "Trajectory",
    "trajectory",
    "RobotAnimation",
    "animate",
    "frame_times",
    "frame_count",
    "MAX_FRAMES",
    "GIF_BYTES_PER_PIXEL",
    "gif_fps",
]

BODY_COLOR = "#1f4e99"
TORQUE_COLOR = "#d62728"
GROUND_COLOR = "#8c6d46"
LOG_COLUMNS = ("t", "u_r", "u_l", "enc_r", "enc_l", "gyro", "tilt")


@dataclass(frozen=True, eq=False)
class Trajectory:
    """What the animation draws, sampled at ``time`` (s). Angles in rad, SI units.

    ``torque`` (N m, shape (n, 2), [u_r, u_l]) may hold NaN where unknown; ``speed`` is
    the axle's forward speed over the ground (m/s).
    """

    time: np.ndarray
    theta: np.ndarray
    psi: np.ndarray
    alpha: np.ndarray
    x: np.ndarray
    y: np.ndarray
    speed: np.ndarray
    torque: np.ndarray
    params: RobotParams
    slope: float = 0.0
    torque_limit: float = 1.5
    title: str = ""

    def __post_init__(self) -> None:
        n = len(self.time)
        if n < 1:
            raise ParameterError("trajectory: no samples to animate")
        for name in ("theta", "psi", "alpha", "x", "y", "speed"):
            if len(getattr(self, name)) != n:
                raise ParameterError(f"trajectory: {name} has {len(getattr(self, name))} "
                                     f"samples, time has {n}")  # fmt: skip
        if np.any(np.diff(self.time) <= 0):
            raise ParameterError("trajectory: time must increase strictly")

    @property
    def duration(self) -> float:
        """Time from the first to the last sample (s)."""
        return float(self.time[-1] - self.time[0])


def _forward_speed(params: RobotParams, slope: float, alpha, psi_dot, alpha_dot) -> np.ndarray:
    """R psi_n' = r (psi' + delta'(alpha) alpha'), by the model's own helper."""
    from mwip.plant._kernels import forward_speeds

    states = np.zeros((len(alpha), 8))
    states[:, 2], states[:, 3], states[:, 5] = alpha, psi_dot, alpha_dot
    return forward_speeds(params.to_array(), float(slope), states)


def _from_result(result) -> Trajectory:
    sc = result.scenario
    n = len(result.time)
    torque = np.full((n, 2), np.nan)
    # The torque applied over [t_k, t_k+1) is shown from t_k; the final instant repeats it.
    torque[: len(result.torque)] = result.torque
    if len(result.torque):
        torque[len(result.torque) :] = result.torque[-1]
    return Trajectory(
        time=np.asarray(result.time, dtype=float),
        theta=result.state[:, 1], psi=result.state[:, 0], alpha=result.state[:, 2],
        x=result.state[:, 6], y=result.state[:, 7], speed=result.forward_speed,
        torque=torque, params=sc.params, slope=sc.slope, torque_limit=sc.torque_limit,
        title=_title(result.controller, sc.name, sc.slope),
    )  # fmt: skip


def _title(controller: str, case: str, slope: float) -> str:
    from mwip.control.catalog import controller_label

    label = controller_label(controller)
    ground = f", {math.degrees(slope):g} deg slope" if slope else ", flat ground"
    return f"{label} on {case}{ground}"


_NPZ_COLUMNS = ("time", "theta", "psi", "alpha", "psi_dot", "alpha_dot", "x", "y", "u_r", "u_l")


def _check_npz_run(path: Path, run: str, col: dict) -> None:
    """Refuse a run of a trajectories file that is incomplete, truncated or not finite."""
    missing = [c for c in _NPZ_COLUMNS if c not in col]
    if missing:
        raise ParameterError(f"{path}: run {run} lacks the column(s) {', '.join(missing)}")
    n = len(col["time"])
    for name in _NPZ_COLUMNS:
        values = np.asarray(col[name])
        if values.ndim != 1 or len(values) not in (n - 1, n):
            raise ParameterError(
                f"{path}: {run}/{name} has shape {values.shape}, the run has {n} samples "
                "(a truncated or mixed file?)"
            )
        bad = ~np.isfinite(values)
        if bad.any():
            i = int(np.argmax(bad))
            raise ParameterError(
                f"{path}: {run}/{name} is not finite at sample {i} "
                f"(value {float(values[i])!r}); nothing to draw there"
            )
    final = col.get("final_state")
    if final is not None and (np.shape(final) != (8,) or not np.all(np.isfinite(final))):
        raise ParameterError(f"{path}: {run}/final_state must be 8 finite numbers, got shape "
                             f"{np.shape(final)}")  # fmt: skip


def _from_npz(path: Path, case: str | None, controller: str | None, params, slope) -> Trajectory:
    try:
        return _read_npz(path, case, controller, params, slope)
    except (zipfile.BadZipFile, EOFError, OSError, ValueError, zlib.error) as exc:
        if isinstance(exc, ParameterError):
            raise
        raise ParameterError(
            f"{path}: not a complete .npz of trajectories (truncated or damaged? {exc})"
        ) from None


def _read_npz(path: Path, case: str | None, controller: str | None, params, slope) -> Trajectory:
    from mwip.plant.cases import CASES

    with np.load(path) as data:
        keys = list(data.keys())
        runs = sorted({tuple(k.split("/")[:2]) for k in keys if k.count("/") == 2})
        if not runs:
            raise ParameterError(f"{path}: no <case>/<controller>/<column> arrays in it")
        if case is None or controller is None:
            if len(runs) != 1 and (case is None or controller is None):
                listing = ", ".join(f"{c}/{k}" for c, k in runs)
                raise ParameterError(
                    f"{path} holds {len(runs)} runs; choose one with case and controller "
                    f"(--case, --controller): {listing}"
                )
            case, controller = runs[0] if len(runs) == 1 else (case, controller)
        if (case, controller) not in runs:
            listing = ", ".join(f"{c}/{k}" for c, k in runs)
            raise ParameterError(f"{path}: no run {case}/{controller}; it holds: {listing}")
        col = {k.split("/")[2]: data[k] for k in keys if k.startswith(f"{case}/{controller}/")}
    _check_npz_run(path, f"{case}/{controller}", col)
    known = CASES.get(case)
    params = params or (known.plant if known else RobotParams.reference())
    slope = slope if slope is not None else (known.slope if known else 0.0)
    time = (
        np.append(col["time"], col["time"][-1] + (col["time"][-1] - col["time"][-2]))
        if len(col["time"]) > 1
        else col["time"]
    )
    final = col.get("final_state")

    def with_final(name, index):
        values = col[name]
        return (
            np.append(values, final[index])
            if final is not None and len(time) > len(values)
            else values
        )

    theta, psi, alpha = with_final("theta", 1), with_final("psi", 0), with_final("alpha", 2)
    psi_dot, alpha_dot = with_final("psi_dot", 3), with_final("alpha_dot", 5)
    torque = np.column_stack([col["u_r"], col["u_l"]])
    if len(time) > len(torque):
        torque = np.vstack([torque, torque[-1:]])
    from mwip.sim.protocol import paper_protocol

    return Trajectory(
        time=time, theta=theta, psi=psi, alpha=alpha,
        x=with_final("x", 6), y=with_final("y", 7),
        speed=_forward_speed(params, slope, alpha, psi_dot, alpha_dot),
        torque=torque, params=params, slope=slope,
        torque_limit=paper_protocol().torque_limit, title=_title(controller, case, slope),
    )  # fmt: skip


def _csv_columns(path: Path, wanted: tuple[str, ...], kind: str) -> np.ndarray:
    """Read the columns ``wanted`` of the CSV ``path``: finite numbers, time increasing."""
    try:
        with path.open(newline="", encoding="utf-8") as f:
            reader = csv.DictReader(f)
            header = reader.fieldnames or []
            missing = [c for c in wanted if c not in header]
            if missing:
                raise ParameterError(
                    f"{path}: missing {kind} column(s) {', '.join(missing)}; a {kind} has "
                    f"{', '.join(wanted)} (header: {', '.join(header) or 'none'})"
                )
            rows = [[float(r[c]) for c in wanted] for r in reader]
    except OSError as exc:
        raise ParameterError(f"cannot read {kind} {str(path)!r}: {exc.strerror}") from None
    except (ValueError, TypeError) as exc:  # TypeError: a short row (a truncated file)
        if isinstance(exc, ParameterError):
            raise
        raise ParameterError(f"{path}: a value is missing or not a number ({exc})") from None
    if len(rows) < 2:
        raise ParameterError(f"{path}: a {kind} needs at least 2 rows, has {len(rows)}")
    a = np.array(rows)
    bad = ~np.isfinite(a)
    if bad.any():
        i, j = (int(k[0]) for k in np.nonzero(bad))
        raise ParameterError(
            f"{path}: {wanted[j]} is not finite in row {i + 1} (value {a[i, j]!r}); nothing "
            "to draw there"
        )
    if np.any(np.diff(a[:, 0]) <= 0):
        raise ParameterError(f"{path}: column {wanted[0]} must increase strictly")
    return a


def _is_run_csv(path: Path) -> bool:
    """Whether ``path`` is a CSV of a run (``mwip simulate --csv``) rather than a log."""
    try:
        with path.open(newline="", encoding="utf-8") as f:
            header = next(csv.reader(f), [])
    except (OSError, UnicodeDecodeError):
        return False
    return RUN_COLUMNS[0] in header and "t" not in header


#: What the animation reads from a run's CSV (``mwip simulate --csv``): the columns of
#: :meth:`mwip.SimulationResult.columns` named with their units.
RUN_COLUMNS = tuple(
    column_name(n, u) for n, u in (
        ("time", "s"), ("psi", "rad"), ("theta", "rad"), ("alpha", "rad"),
        ("psi_dot", "rad/s"), ("alpha_dot", "rad/s"), ("x", "m"), ("y", "m"),
        ("u_r", "N m"), ("u_l", "N m"),
    )
)  # fmt: skip


def _from_run_csv(path: Path, case, params, slope, torque_limit) -> Trajectory:
    from mwip.plant.cases import CASES

    a = _csv_columns(path, RUN_COLUMNS, "run CSV")
    time, psi, theta, alpha, psi_dot, alpha_dot, x, y, u_r, u_l = a.T
    if case is not None and case not in CASES:
        raise ParameterError(
            f"case = {case!r}: the robot of a run's CSV is one of {', '.join(CASES)} "
            "(--case), or a --scenario's [robot]"
        )
    known = CASES.get(case) if case is not None else None
    params = params or (known.plant if known else RobotParams.reference())
    slope = slope if slope is not None else (known.slope if known else 0.0)
    return Trajectory(
        time=time, theta=theta, psi=psi, alpha=alpha, x=x, y=y,
        speed=_forward_speed(params, slope, alpha, psi_dot, alpha_dot),
        torque=np.column_stack([u_r, u_l]), params=params, slope=slope,
        torque_limit=1.5 if torque_limit is None else torque_limit, title=f"run {path.name}",
    )  # fmt: skip


def _from_log(path: Path, params, slope, counts_per_rev, torque_limit) -> Trajectory:
    slope = 0.0 if slope is None else slope
    toml = path.with_suffix(".toml")
    if toml.is_file():  # the log's own record of the robot and its sensors
        from mwip.identify import log_settings

        log = log_settings(path)
        if counts_per_rev is not None and counts_per_rev != log["encoder_cpr"]:
            raise ParameterError(
                f"counts_per_rev = {counts_per_rev!r} (--cpr): the log's {toml.name} says "
                f"encoder_cpr = {log['encoder_cpr']}; leave it out to use the log's"
            )
        counts_per_rev = log["encoder_cpr"]
        if torque_limit is None and math.isfinite(log["torque_limit"]):
            torque_limit = log["torque_limit"]
        measured = {k: log[k] for k in ("r", "b", "g", "mb", "mw")}
        params = (params or RobotParams.reference()).replace(
            **{k: v for k, v in measured.items() if v is not None}
        )
    params = params or RobotParams.reference()
    torque_limit = 1.5 if torque_limit is None else torque_limit
    if counts_per_rev is None or counts_per_rev <= 0:
        raise ParameterError(
            f"counts_per_rev = {counts_per_rev!r}: a log without its TOML needs the encoder "
            "counts per wheel revolution (> 0; --cpr)"
        )
    a = _csv_columns(path, LOG_COLUMNS, "log")
    t, u_r, u_l, enc_r, enc_l, _, tilt = a.T
    res = 2.0 * math.pi / counts_per_rev
    phi_r, phi_l = enc_r * res, enc_l * res
    psi = 0.5 * (phi_r + phi_l) + tilt
    alpha = params.r * (phi_r - phi_l) / (2.0 * params.b)
    psi_dot = np.gradient(psi, t)
    alpha_dot = np.gradient(alpha, t)
    speed = _forward_speed(params, slope, alpha, psi_dot, alpha_dot)
    # Dead reckoning of the axle midpoint (trapezoidal), as x' = v cos(alpha), y' = v sin(alpha).
    dt = np.diff(t)
    vx, vy = speed * np.cos(alpha), speed * np.sin(alpha)
    x = np.concatenate([[0.0], np.cumsum(0.5 * (vx[1:] + vx[:-1]) * dt)])
    y = np.concatenate([[0.0], np.cumsum(0.5 * (vy[1:] + vy[:-1]) * dt)])
    return Trajectory(
        time=t - t[0], theta=tilt, psi=psi, alpha=alpha, x=x, y=y, speed=speed,
        torque=np.column_stack([u_r, u_l]), params=params, slope=slope,
        torque_limit=torque_limit, title=f"log {path.name}",
    )  # fmt: skip


def trajectory(
    source,
    *,
    case: str | None = None,
    controller: str | None = None,
    params: RobotParams | None = None,
    slope: float | None = None,
    counts_per_rev: int | None = None,
    torque_limit: float | None = None,
) -> Trajectory:
    """Read a :class:`Trajectory` from a SimulationResult, a ``.npz`` or a log ``.csv``.

    Parameters
    ----------
    source : SimulationResult, Trajectory, str or Path
    case, controller : str, optional
        The run to take from a ``trajectories.npz`` (needed when it holds several); for a
        run's CSV, ``case`` names its robot (a paper case; default the reference robot).
    params : RobotParams, optional
        Robot geometry for drawing and for a log's reconstruction (default: the case's
        plant for a known case, else the reference robot).
    slope : float, optional
        Ground inclination (rad) for a log or an unknown case (default 0).
    counts_per_rev : int, optional
        Encoder counts per wheel revolution, for a log without its TOML (a log's
        ``FILE.toml`` gives it, and the robot's measured r, b, g, mb, mw and torque
        limit, which are then used).
    torque_limit : float, optional
        Scale of the torque arrows for a log or a run's CSV (N m; default the log's, else
        1.5).

    Returns
    -------
    Trajectory
        What the animation draws. A run's CSV (``mwip simulate --csv``) is read by its
        column names; a source with a non-finite value or a truncated file is refused.
    """
    if isinstance(source, Trajectory):
        return source
    if hasattr(source, "state") and hasattr(source, "scenario"):
        return _from_result(source)
    if not isinstance(source, (str, Path)):
        raise ParameterError(
            f"cannot animate a {type(source).__name__}: give a SimulationResult, a .npz of "
            "trajectories or a log .csv"
        )
    path = Path(source)
    if not path.is_file():
        raise ParameterError(f"no such file: {str(path)!r}")
    if path.suffix == ".npz":
        return _from_npz(path, case, controller, params, slope)
    if path.suffix == ".csv":
        if _is_run_csv(path):
            return _from_run_csv(path, case, params, slope, torque_limit)
        return _from_log(path, params, slope, counts_per_rev, torque_limit)
    raise ParameterError(f"{str(path)!r}: unknown kind of file; use a .npz or a log .csv")


def _check_fps(fps: object) -> float:
    return real_number("", "fps", fps, lo=0.0, lo_open=True, hi=100.0, unit="frames/s")


#: Most frames an animation may have: drawing one takes about 50 ms (640 x 400 px, on the
#: 2-core machine that measured it), so 10000 frames take some 8 minutes; at 10 frames/s
#: they are over 16 minutes of video.
MAX_FRAMES = 10_000
#: Memory a GIF takes per pixel of each frame while it is written (bytes): every frame is
#: kept as an RGB image and as its palette image until the file is encoded (measured 6.1).
GIF_BYTES_PER_PIXEL = 8


def frame_count(duration: float, fps: float, speed: float = 1.0) -> int:
    """Return how many frames :func:`frame_times` gives, without making them."""
    return int(math.floor(duration * fps / speed + 1e-9)) + 1


def frame_times(duration: float, fps: float, speed: float = 1.0) -> np.ndarray:
    """Return the run times (s, from the start) shown by the frames.

    One every ``speed / fps`` s of the run, from 0 to the end inclusive when it falls on
    a frame.
    """
    return np.arange(frame_count(duration, fps, speed)) * (speed / fps)


def _sig3(x: float, up: bool) -> str:
    """``x`` to 3 significant digits, rounded up or down (a bound that stays allowed)."""
    if x <= 0.0 or not math.isfinite(x):
        return f"{x:g}"
    scale = 10.0 ** (math.floor(math.log10(x)) - 2)
    return f"{(math.ceil if up else math.floor)(x / scale) * scale:.3g}"


def _check_frames(duration: float, fps: float, speed: float, most: int, why: str) -> None:
    """Refuse ``duration`` s of run at ``fps`` and ``speed`` if it is over ``most`` frames."""
    n = frame_count(duration, fps, speed)
    if n <= most:
        return
    span = max(most - 1, 0) * (1.0 - 1e-9)  # run time per frame step that still fits
    fixes = (
        f"use speed >= {_sig3(duration * fps / span, up=True)}, "
        f"fps <= {_sig3(span * speed / duration, up=False)} or a run of at most "
        f"{_sig3(span * speed / fps, up=False)} s (start/stop)"
        if span > 0
        else "the limit leaves no room for a frame"
    )
    raise ResourceError(
        f"speed = {speed:g}, fps = {fps:g}: {duration:g} s of run would be {n} frames, more "
        f"than the {most} allowed ({why}); {fixes}"
    )


class SideView:
    """The robot in its pitch plane, robot-fixed (axle at the origin, gravity vertical up).

    Ground at its apparent slope with marks that move as the wheels roll, the wheel with
    a spoke, the body at its tilt, and the mean wheel torque as an arc arrow.

    Built once on an axes; :meth:`update` moves its (animated) artists to a state. The
    animation's side panel and the environments' ``render()`` are this class.
    """

    def __init__(self, ax, params: RobotParams, slope: float, torque_limit: float,
                 *, psi0: float = 0.0, label_size: float = 7) -> None:  # fmt: skip
        from matplotlib.patches import Circle, Polygon

        self.ax, self.params, self.slope = ax, params, float(slope)
        self.torque_limit, self.psi0 = float(torque_limit), float(psi0)
        p = params
        self.body_len = 2.0 * p.l
        half = max(1.6 * self.body_len, 5.0 * p.r)
        ax.set_xlim(-half, half)
        ax.set_ylim(-1.6 * p.r, 1.25 * self.body_len + 0.3 * p.r)
        ax.set_aspect("equal", adjustable="box")
        ax.set_xticks([])
        ax.set_yticks([])
        self._ground_fill = Polygon(np.zeros((4, 2)), closed=True, color="#e8dcc8",
                                    animated=True, zorder=1)  # fmt: skip
        ax.add_patch(self._ground_fill)
        (self._ground,) = ax.plot([], [], color=GROUND_COLOR, lw=1.5, animated=True, zorder=2)
        (self._marks,) = ax.plot([], [], color=GROUND_COLOR, lw=1.0, animated=True, zorder=2)
        ax.add_patch(Circle((0, 0), p.r, facecolor="#444444", edgecolor="black", zorder=3))
        (self._spoke,) = ax.plot([], [], color="#dddddd", lw=2.0, animated=True, zorder=4)
        (self._body,) = ax.plot([], [], color=BODY_COLOR, lw=7.0, solid_capstyle="butt",
                                animated=True, zorder=5)  # fmt: skip
        (self._com,) = ax.plot([], [], "o", color="white", ms=3, animated=True, zorder=6)
        (self._arc,) = ax.plot([], [], color=TORQUE_COLOR, lw=2.0, animated=True, zorder=6)
        (self._arc_head,) = ax.plot([], [], color=TORQUE_COLOR, ms=6, animated=True, zorder=6)
        self._text = ax.text(0.02, 0.97, "", transform=ax.transAxes, va="top", ha="left",
                             fontsize=label_size, animated=True)  # fmt: skip
        ax.plot([0, 0], [0, self.body_len * 1.15], color="0.6", lw=0.6, ls=":", zorder=2)

    def body_line(self, theta: float) -> np.ndarray:
        """Body segment at tilt ``theta``: [[x0, z0], [x1, z1]] (m)."""
        top = self.body_len * np.array([math.sin(theta), math.cos(theta)])
        return np.array([[0.0, 0.0], top])

    def update(self, theta: float, psi: float, alpha: float, u, text: str) -> None:
        """Move the artists to tilt ``theta``, wheel angle ``psi``, heading ``alpha`` (rad).

        ``u = [u_r, u_l]``: the wheel torques (N m; NaN if unknown).
        """
        from mwip.plant.model import slope_angles

        p = self.params
        gamma = slope_angles(self.slope, alpha)[0]  # ground's apparent slope
        along = np.array([math.cos(gamma), math.sin(gamma)])
        normal = np.array([-math.sin(gamma), math.cos(gamma)])
        contact = -p.r * normal
        far = 10.0 * self.body_len
        a, b = contact - far * along, contact + far * along
        self._ground.set_data([a[0], b[0]], [a[1], b[1]])
        self._ground_fill.set_xy([a, b, b - far * normal, a - far * normal])
        # Marks every 2r along the ground, moving back as the robot rolls forward.
        spacing = 2.0 * p.r
        travelled = p.r * (psi - self.psi0)
        offsets = np.arange(-20, 21) * spacing - (travelled % spacing)
        pts = contact[None, :] + offsets[:, None] * along[None, :]
        ends = pts - 0.35 * p.r * (normal + 0.6 * along)[None, :]
        xs = np.column_stack([pts[:, 0], ends[:, 0], np.full(len(pts), np.nan)]).ravel()
        zs = np.column_stack([pts[:, 1], ends[:, 1], np.full(len(pts), np.nan)]).ravel()
        self._marks.set_data(xs, zs)
        body = self.body_line(theta)
        self._body.set_data(body[:, 0], body[:, 1])
        self._com.set_data([0.5 * body[1, 0]], [0.5 * body[1, 1]])
        spoke = 0.9 * p.r * np.array([math.sin(psi), math.cos(psi)])
        self._spoke.set_data([-spoke[0], spoke[0]], [-spoke[1], spoke[1]])
        mean_u = 0.5 * (u[0] + u[1]) if np.all(np.isfinite(u)) else 0.0
        frac = float(np.clip(mean_u / self.torque_limit, -1.0, 1.0))
        if abs(frac) > 0.05:  # below 5 % of the limit the arc would be a dot
            # Positive torque rolls the wheel forward: clockwise in this view.
            ang = math.pi / 2 - np.linspace(0.0, frac * math.pi, 24)
            rad = 1.4 * p.r
            self._arc.set_data(rad * np.cos(ang), rad * np.sin(ang))
            tangent = math.degrees(ang[-1]) - 90.0 * np.sign(frac)
            self._arc_head.set_data([rad * math.cos(ang[-1])], [rad * math.sin(ang[-1])])
            self._arc_head.set_marker((3, 0, tangent - 90.0))
        else:
            self._arc.set_data([], [])
            self._arc_head.set_data([], [])
        self._text.set_text(text)


class RobotAnimation:
    """The figure of an animation and its frames.

    Parameters
    ----------
    traj : Trajectory
    fps : float
        Frames per second of the video.
    speed : float
        Playback speed: 1 is real time, 2 twice as fast.
    size : (int, int)
        Frame width and height in pixels (even numbers, for MP4).
    dpi : int
    """

    def __init__(
        self,
        traj: Trajectory,
        *,
        fps: float = 15.0,
        speed: float = 1.0,
        size: tuple[int, int] = (640, 400),
        dpi: int = 80,
    ):
        try:
            from matplotlib.backends.backend_agg import FigureCanvasAgg
            from matplotlib.figure import Figure
        except ImportError as exc:  # pragma: no cover - matplotlib is a core dependency
            raise ImportError("animation needs matplotlib: pip install matplotlib") from exc
        self.traj = traj
        self.fps = _check_fps(fps)
        self.speed = real_number("", "speed", speed, lo=0.0, lo_open=True, why="1 = real time")
        w, h = size
        for name, v in (("width", w), ("height", h)):
            whole_number("", f"frame {name}", v, minimum=64, maximum=4096, why="pixels")
        self.size = (int(w), int(h))
        _check_frames(traj.duration, self.fps, self.speed, MAX_FRAMES, "MAX_FRAMES")
        self.times = traj.time[0] + frame_times(traj.duration, self.fps, self.speed)
        fig = Figure(figsize=(w / dpi, h / dpi), dpi=dpi)
        self.canvas = FigureCanvasAgg(fig)
        self.fig = fig
        self._build()

    def __len__(self) -> int:
        return len(self.times)

    # --- layout -------------------------------------------------------------------------
    def _build(self) -> None:
        tr = self.traj
        p = tr.params
        fig = self.fig
        gs = fig.add_gridspec(2, 2, height_ratios=(2.2, 1.0), width_ratios=(1.15, 1.0),
                              left=0.09, right=0.98, top=0.9, bottom=0.1,
                              hspace=0.45, wspace=0.28)  # fmt: skip
        side = fig.add_subplot(gs[0, 0])
        top = fig.add_subplot(gs[0, 1])
        tilt_ax = fig.add_subplot(gs[1, 0])
        speed_ax = fig.add_subplot(gs[1, 1])
        self.side_ax, self.top_ax = side, top
        fig.suptitle(tr.title, fontsize=9)
        small = 7  # fontsize of the panel titles

        # Side view, robot-fixed: axle at the origin, gravity vertical up.
        self._side = SideView(side, p, tr.slope, tr.torque_limit, psi0=float(tr.psi[0]))
        side.set_title("side view (pitch plane)", fontsize=small)

        # Top view: path and heading (plane coordinates; x uphill on a slope).
        x, y = tr.x, tr.y
        span = max(np.ptp(x), np.ptp(y), 6 * p.b)
        self._glyph = max(1.0, 0.07 * span / p.b)  # robot drawn this many times enlarged
        pad = 0.15 * span + 3 * p.b * self._glyph
        cx, cy = 0.5 * (x.min() + x.max()), 0.5 * (y.min() + y.max())
        top.set_xlim(cx - 0.5 * span - pad, cx + 0.5 * span + pad)
        top.set_ylim(cy - 0.5 * span - pad, cy + 0.5 * span + pad)
        top.set_aspect("equal", adjustable="box")
        top.plot(x, y, color="0.8", lw=1.0)
        (self._trail,) = top.plot([], [], color="0.35", lw=1.2, animated=True)
        (self._axle,) = top.plot([], [], color="black", lw=1.5, animated=True)
        (self._wheels_top,) = top.plot([], [], color="black", lw=4.0, solid_capstyle="butt",
                                       animated=True)  # fmt: skip
        (self._heading,) = top.plot([], [], color=BODY_COLOR, lw=2.0, animated=True)
        (self._torque_top,) = top.plot([], [], color=TORQUE_COLOR, lw=1.8, animated=True)
        enlarged = f", robot x{self._glyph:.0f}" if self._glyph > 1.5 else ""
        top.set_title(f"top view (m{enlarged})", fontsize=small)
        top.tick_params(labelsize=6)
        if tr.slope != 0.0:
            top.annotate("uphill", xy=(0.95, 0.06), xytext=(0.62, 0.06),
                         xycoords="axes fraction", fontsize=6, va="center",
                         arrowprops={"arrowstyle": "->", "lw": 0.8})  # fmt: skip

        # Traces with a moving cursor.
        t = tr.time
        self._traces = []
        for ax, values, label in (
            (tilt_ax, np.degrees(tr.theta), "tilt (deg)"),
            (speed_ax, tr.speed, "speed (m/s)"),
        ):
            ax.plot(t, values, color=BODY_COLOR, lw=0.9)
            ax.set_xlim(t[0], t[-1] if t[-1] > t[0] else t[0] + 1)
            ax.set_ylabel(label, fontsize=7)
            ax.set_xlabel("time (s)", fontsize=7)
            ax.tick_params(labelsize=6)
            ax.grid(alpha=0.3)
            cursor = ax.axvline(t[0], color=TORQUE_COLOR, lw=0.8, animated=True)
            (dot,) = ax.plot([], [], "o", color=TORQUE_COLOR, ms=3, animated=True)
            self._traces.append((values, cursor, dot))
        self.canvas.draw()
        self._background = self.canvas.copy_from_bbox(fig.bbox)
        self._animated = [(ax, a) for ax in fig.axes for a in ax.get_children()
                          if getattr(a, "get_animated", lambda: False)()]  # fmt: skip

    # --- one frame ----------------------------------------------------------------------
    def _at(self, t: float) -> dict:
        tr = self.traj
        s = {k: float(np.interp(t, tr.time, getattr(tr, k)))
             for k in ("theta", "psi", "alpha", "x", "y", "speed")}  # fmt: skip
        i = int(np.clip(np.searchsorted(tr.time, t, side="right") - 1, 0, len(tr.time) - 1))
        s["u"] = tr.torque[i]
        return s

    def body_line(self, t: float) -> np.ndarray:
        """Side-view body segment at run time ``t``: [[x0, z0], [x1, z1]] (m)."""
        return self._side.body_line(self._at(t)["theta"])

    def _update(self, t: float) -> None:
        tr = self.traj
        p = tr.params
        s = self._at(t)
        u = s["u"]
        mean_u = 0.5 * (u[0] + u[1]) if np.all(np.isfinite(u)) else 0.0
        self._side.update(s["theta"], s["psi"], s["alpha"], u,
                          f"t = {t:5.2f} s   tilt {math.degrees(s['theta']):+5.1f} deg   "
                          f"torque {mean_u:+.2f} N m")  # fmt: skip

        # Top view.
        k = np.searchsorted(tr.time, t, side="right")
        self._trail.set_data(np.append(tr.x[:k], s["x"]), np.append(tr.y[:k], s["y"]))
        c, sn = math.cos(s["alpha"]), math.sin(s["alpha"])
        head, left = np.array([c, sn]), np.array([-sn, c])
        g = self._glyph
        mid = np.array([s["x"], s["y"]])
        wr, wl = mid - g * p.b * left, mid + g * p.b * left
        self._axle.set_data([wr[0], wl[0]], [wr[1], wl[1]])
        ends = []
        for w in (wr, wl):
            ends += [w - g * p.r * head, w + g * p.r * head, [np.nan, np.nan]]
        wheels = np.array(ends)
        self._wheels_top.set_data(wheels[:, 0], wheels[:, 1])
        nose = mid + 2.5 * g * p.b * head
        self._heading.set_data([mid[0], nose[0]], [mid[1], nose[1]])
        points = []
        for w, ui in ((wr, u[0]), (wl, u[1])):
            if np.isfinite(ui) and abs(ui) > 1e-6:
                end = w + 2.0 * g * p.b * float(np.clip(ui / tr.torque_limit, -1, 1)) * head
                points += [w, end, [np.nan, np.nan]]
        arrows = np.array(points) if points else np.empty((0, 2))
        self._torque_top.set_data(arrows[:, 0], arrows[:, 1])
        for values, cursor, dot in self._traces:
            cursor.set_xdata([t, t])
            dot.set_data([t], [float(np.interp(t, tr.time, values))])

    def frame(self, index: int) -> np.ndarray:
        """Frame ``index`` as an RGB array, shape (height, width, 3), uint8."""
        if not 0 <= index < len(self.times):
            raise IndexError(f"frame {index} of {len(self.times)}")
        self._update(float(self.times[index]))
        self.canvas.restore_region(self._background)
        for ax, artist in self._animated:
            ax.draw_artist(artist)
        rgba = np.asarray(self.canvas.buffer_rgba())
        return rgba[..., :3].copy()

    def frames(self) -> Iterator[np.ndarray]:
        """Yield every frame as an RGB array (rows, columns, 3)."""
        for i in range(len(self.times)):
            yield self.frame(i)

    def data_to_pixel(self, ax, xy) -> np.ndarray:
        """Pixel (column, row from the top) of data point(s) ``xy`` in axes ``ax``."""
        disp = ax.transData.transform(np.atleast_2d(xy))
        return np.column_stack([disp[:, 0], self.size[1] - disp[:, 1]])

    # --- files --------------------------------------------------------------------------
    def save(self, path: str | Path) -> Path:
        """Write a ``.gif`` (Pillow) or ``.mp4`` (imageio-ffmpeg).

        Nothing half-written is left at ``path`` if drawing or encoding fails.
        """
        path = Path(path)
        suffix = path.suffix.lower()
        if suffix not in (".gif", ".mp4"):
            raise ParameterError(f"{str(path)!r}: write a .gif or an .mp4")
        if not path.parent.is_dir():
            raise ParameterError(f"cannot write {str(path)!r}: no folder {str(path.parent)!r}")
        return save_with(path, self._save_gif if suffix == ".gif" else self._save_mp4)

    def _save_gif(self, path: Path) -> None:
        from PIL import Image

        w, h = self.size
        per_frame, limit = w * h * GIF_BYTES_PER_PIXEL, memory_limit()
        _check_frames(self.traj.duration, self.fps, self.speed, limit // per_frame,
                      f"a GIF of {w} x {h} px takes about {per_frame / 2**20:.3g} MiB a frame "
                      f"and at most {limit / 2**30:.3g} GiB is allowed: half the memory, or "
                      "MWIP_MAX_MEMORY")  # fmt: skip
        frames = [Image.fromarray(f) for f in self.frames()]
        # One palette for all frames, from a strip of three of them (colours that appear
        # later, such as the torque arrows, get palette entries too).
        picks = [frames[0], frames[len(frames) // 2], frames[-1]]
        w, h = picks[0].size
        strip = Image.new("RGB", (w, 3 * h))
        for i, im in enumerate(picks):
            strip.paste(im, (0, i * h))
        palette = strip.quantize(colors=128, method=Image.Quantize.MEDIANCUT)
        quantised = [f.quantize(palette=palette, dither=Image.Dither.NONE) for f in frames]
        quantised[0].save(
            path, format="GIF", save_all=True, append_images=quantised[1:], loop=0,
            duration=self.frame_duration_ms, disposal=1,
        )  # fmt: skip

    @property
    def frame_duration_ms(self) -> int:
        """How long each frame is shown (ms)."""
        return int(round(1000.0 / self.fps))

    @property
    def playback_speed(self) -> float:
        """Run seconds per second of the GIF as stored (1 = real time)."""
        step = self.speed / self.fps
        return step / (round(self.frame_duration_ms / 10.0) / 100.0)

    def _save_mp4(self, path: Path) -> None:
        try:
            import imageio_ffmpeg
        except ImportError as exc:
            raise ImportError(
                "MP4 needs imageio-ffmpeg: pip install 'mwip[video]' (or: pip install "
                "imageio-ffmpeg); or write a .gif"
            ) from exc
        w, h = self.size
        if w % 2 or h % 2:
            raise ParameterError(f"MP4 needs an even frame size, got {w} x {h}")
        writer = imageio_ffmpeg.write_frames(
            str(path), (w, h), fps=self.fps, codec="libx264", pix_fmt_out="yuv420p",
            macro_block_size=2, output_params=["-f", "mp4"],
        )  # fmt: skip
        writer.send(None)
        try:
            for frame in self.frames():
                writer.send(np.ascontiguousarray(frame))
        finally:
            writer.close()


def animate(
    source,
    path: str | Path | None = None,
    *,
    fps: float = 10.0,
    speed: float = 1.0,
    size: tuple[int, int] = (640, 400),
    start: float | None = None,
    stop: float | None = None,
    **source_options,
):
    """Animate a run: side view, top view and traces of tilt and speed.

    Parameters
    ----------
    source : SimulationResult, Trajectory, or path of a ``.npz`` / log ``.csv``
    path : str or Path, optional
        ``.gif`` or ``.mp4`` to write; None returns the :class:`RobotAnimation` (its
        ``frames()`` yield RGB arrays).
    fps : float
        Frames per second (for a GIF rounded by :func:`gif_fps` so that playback stays
        real time).
    speed : float
        Playback speed (1 = real time).
    size : (int, int)
        Frame size in pixels.
    start, stop : float, optional
        Part of the run to show (s).
    **source_options
        ``case``, ``controller``, ``params``, ``slope``, ``counts_per_rev``,
        ``torque_limit`` (see :func:`trajectory`).

    Returns
    -------
    Path or RobotAnimation

    Raises
    ------
    ResourceError
        Before drawing, when the frames would be more than :data:`MAX_FRAMES` or, for a
        GIF, more than fit in :func:`mwip.sim.inputs.memory_limit`
        (:data:`GIF_BYTES_PER_PIXEL`); the message says which speed, fps or run length fits.
    """
    traj = trajectory(source, **source_options)
    if start is not None or stop is not None:
        traj = _window(traj, start, stop)
    if path is not None and Path(path).suffix.lower() == ".gif":
        fps = gif_fps(fps)
    anim = RobotAnimation(traj, fps=fps, speed=speed, size=size)
    return anim if path is None else anim.save(path)


def gif_fps(fps: float) -> float:
    """Return the frame rate a GIF can play exactly.

    Its frame delays are whole hundredths of a second, so ``fps`` becomes
    ``100 / round(100 / fps)`` (10, 12.5, 14.3, 16.7, 20, 25...).
    """
    fps = _check_fps(fps)
    return 100.0 / max(1, round(100.0 / fps))


def _window(tr: Trajectory, start, stop) -> Trajectory:
    t0 = tr.time[0] if start is None else float(start)
    t1 = tr.time[-1] if stop is None else float(stop)
    keep = (tr.time >= t0 - 1e-12) & (tr.time <= t1 + 1e-12)
    if keep.sum() < 2:
        raise ParameterError(
            f"start/stop = {start!r}/{stop!r}: keeps fewer than 2 samples of the run "
            f"({tr.time[0]:g}-{tr.time[-1]:g} s)"
        )
    from dataclasses import replace

    arrays = {k: getattr(tr, k)[keep] for k in ("time", "theta", "psi", "alpha", "x", "y",
                                                "speed", "torque")}  # fmt: skip
    return replace(tr, **arrays)
