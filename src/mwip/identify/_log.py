"""Identification logs: one CSV of samples plus a small TOML of what was measured.

The format is the same for a real robot and a simulated one (``docs/identification.md``):

``FILE.csv``, a header line and one row per control period:

=========  =======  ====================================================================
column     unit     meaning
=========  =======  ====================================================================
``t``      s        sample time, uniform at the TOML's ``sampling_period``
``u_r``    N m      torque applied to the right wheel from t to the next sample
``u_l``    N m      the same, left wheel
``enc_r``  counts   cumulative encoder count of the right motor angle psi_r - theta
``enc_l``  counts   the same, left
``gyro``   rad/s    pitch rate read at t
``tilt``   rad      the tilt estimate the robot used at t
=========  =======  ====================================================================

Optional columns ``acc_x``, ``acc_z`` (m/s^2, body frame) and ``v_r``, ``v_l`` (V) are
read and kept but not used by the fit. Any other column is an error.

``FILE.toml`` beside it::

    [log]
    experiment = "balance"     # balance | spin | swing
    sampling_period = 0.005    # s
    encoder_cpr = 1024         # counts per wheel revolution relative to the body
    torque_limit = 1.5         # N m per wheel, optional: samples at it are saturated

    [measured]                 # what was measured directly, SI
    r = 0.05
    b = 0.09                   # HALF the track width
    g = 9.81
    mb = 1.85                  # optional: body mass
    mw = 0.15                  # optional: mass of one wheel
"""

from __future__ import annotations

import csv
import difflib
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mwip._files import write_file
from mwip._validate import is_real
from mwip.errors import LogError
from mwip.identify._diagnosis import MEASURED

__all__ = [
    "ExperimentLog",
    "read_log",
    "log_settings",
    "write_log",
    "log_from_result",
    "EXPERIMENTS",
    "REQUIRED_COLUMNS",
    "OPTIONAL_COLUMNS",
    "MIN_DURATION",
]

EXPERIMENTS = ("balance", "spin", "swing")
REQUIRED_COLUMNS = ("t", "u_r", "u_l", "enc_r", "enc_l", "gyro", "tilt")
OPTIONAL_COLUMNS = ("acc_x", "acc_z", "v_r", "v_l")
#: Shortest log accepted (s): a few periods of the slowest dynamics the fit resolves.
MIN_DURATION = 2.0
#: Largest allowed deviation of a time step from the sampling period (fraction).
TIME_TOLERANCE = 0.01
_LOG_KEYS = {"experiment", "sampling_period", "encoder_cpr", "torque_limit"}
_MEASURED_KEYS = {"r", "b", "g", "mb", "mw"}


@dataclass(frozen=True, eq=False)
class ExperimentLog:
    """One logged experiment (see the module docstring for the meaning of each field).

    ``torque`` is (N, 2) [u_r, u_l] in N m, ``counts`` (N, 2) integer encoder counts,
    ``gyro`` rad/s, ``tilt`` rad; ``mb``, ``mw`` are None when not measured.
    """

    name: str
    experiment: str
    time: np.ndarray
    torque: np.ndarray
    counts: np.ndarray
    gyro: np.ndarray
    tilt: np.ndarray
    sampling_period: float
    encoder_cpr: int
    r: float
    b: float
    g: float = 9.81
    mb: float | None = None
    mw: float | None = None
    torque_limit: float = math.inf
    extra: dict[str, np.ndarray] = field(default_factory=dict)
    #: The CSV the log was read from (None for a log made in Python): outputs never
    #: replace it.
    source: Path | None = None

    def __post_init__(self) -> None:
        where = f"log {self.name!r}"
        if self.experiment not in EXPERIMENTS:
            raise LogError(
                f"{where}: experiment = {self.experiment!r}; allowed: {', '.join(EXPERIMENTS)}"
            )
        for key in ("sampling_period", "r", "b", "g"):
            value = getattr(self, key)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise LogError(f"{where}: {key} = {value!r}; must be a finite number > 0")
        for key in ("mb", "mw"):
            value = getattr(self, key)
            if value is not None and not (math.isfinite(value) and value > 0):
                raise LogError(f"{where}: {key} = {value!r}; must be a finite number > 0")
        for key, plausible in MEASURED.items():
            value = getattr(self, key)
            if value is not None and not plausible.contains(value):
                raise LogError(
                    f"{where}: [measured] {key} = {value!r}: outside the plausible "
                    f"{plausible.text()} ({plausible.reason})"
                )
        if not (isinstance(self.torque_limit, (int, float)) and self.torque_limit > 0):
            raise LogError(f"{where}: torque_limit = {self.torque_limit!r}; must be > 0 N m")
        cpr = self.encoder_cpr
        if isinstance(cpr, bool) or not isinstance(cpr, (int, np.integer)) or cpr < 1:
            raise LogError(f"{where}: encoder_cpr = {cpr!r}; must be a whole number >= 1")
        n = len(self.time)
        if n == 0:
            raise LogError(f"{where}: no samples")
        shapes = {"torque": (n, 2), "counts": (n, 2), "gyro": (n,), "tilt": (n,)}
        for key, shape in shapes.items():
            if np.shape(getattr(self, key)) != shape:
                raise LogError(
                    f"{where}: {key} has shape {np.shape(getattr(self, key))}, expected {shape}"
                )
        for key in ("time", "torque", "gyro", "tilt"):
            values = np.asarray(getattr(self, key), dtype=np.float64)
            bad = np.flatnonzero(~np.isfinite(values.reshape(n, -1)).all(axis=1))
            if bad.size:
                raise LogError(
                    f"{where}: {key} is not finite in row {bad[0] + 2} "
                    f"(and {bad.size - 1} more rows)"
                )
        duration = n * self.sampling_period
        if duration < MIN_DURATION:
            raise LogError(
                f"{where}: too short: {n} samples = {duration:.3g} s; an identification log "
                f"needs at least {MIN_DURATION:g} s"
            )
        dt = np.diff(self.time)
        off = np.abs(dt - self.sampling_period) > TIME_TOLERANCE * self.sampling_period
        if np.any(off):
            i = int(np.flatnonzero(off)[0])
            raise LogError(
                f"{where}: time is not uniform: row {i + 3} (t = {self.time[i + 1]:.6g} s) "
                f"follows t = {self.time[i]:.6g} s, a step of {1e3 * dt[i]:.4g} ms; "
                f"sampling_period is {1e3 * self.sampling_period:.4g} ms "
                f"(allowed deviation {100 * TIME_TOLERANCE:g}%)"
            )

    @property
    def resolution(self) -> float:
        """Encoder resolution (rad per count)."""
        return 2.0 * math.pi / self.encoder_cpr

    @property
    def n_samples(self) -> int:
        """Number of samples (rows of the CSV)."""
        return len(self.time)

    @property
    def duration(self) -> float:
        """Length of the log, samples times the sampling period (s)."""
        return self.n_samples * self.sampling_period

    @property
    def encoder_angles(self) -> np.ndarray:
        """Motor angles psi_i - theta (rad), (N, 2), at the middle of each count's interval.

        A count ``n`` means the angle lies in ``[n res, (n + 1) res)``.
        """
        return (self.counts + 0.5) * self.resolution

    def part(self, start: float, stop: float, *, name: str | None = None) -> ExperimentLog:
        """Return the samples with ``start <= t - t[0] < stop`` (s) as a log of their own."""
        from dataclasses import replace

        rel = self.time - self.time[0]
        keep = (rel >= start - 1e-9) & (rel < stop - 1e-9)
        return replace(
            self,
            name=name or f"{self.name}[{start:g}-{min(stop, self.duration):g} s]",
            time=self.time[keep],
            torque=self.torque[keep],
            counts=self.counts[keep],
            gyro=self.gyro[keep],
            tilt=self.tilt[keep],
            extra={k: v[keep] for k, v in self.extra.items()},
        )

    def saturated(self) -> np.ndarray:
        """Per sample: whether a wheel's torque is at the logged torque limit."""
        from mwip.sim.scenario import AT_LIMIT

        return np.any(np.abs(self.torque) >= self.torque_limit * AT_LIMIT, axis=1)


# --------------------------------------------------------------------------------------
# Reading


def _fail(path, message: str) -> LogError:
    return LogError(f"{path}: {message}")


def _toml(path: Path) -> dict:
    if not path.exists():
        raise LogError(
            f"{path}: the log's TOML is missing; it must sit beside the CSV with "
            "[log] experiment, sampling_period, encoder_cpr and [measured] r, b, g"
        )
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise _fail(path, f"cannot read: {exc}") from None
    extra = sorted(set(data) - {"log", "measured"})
    if extra:
        raise _fail(path, f"unknown table(s) {extra}; allowed: [log], [measured]")
    for table, keys in (("log", _LOG_KEYS), ("measured", _MEASURED_KEYS)):
        if not isinstance(data.get(table, {}), dict):
            raise _fail(path, f"[{table}] must be a table")
        unknown = sorted(set(data.get(table, {})) - keys)
        if unknown:
            raise _fail(path, f"[{table}] unknown key(s) {unknown}; allowed: {sorted(keys)}")
    required = [
        ("log", "experiment"),
        ("log", "sampling_period"),
        ("log", "encoder_cpr"),
        ("measured", "r"),
        ("measured", "b"),
    ]
    for table, key in required:
        if key not in data.get(table, {}):
            raise _fail(path, f"[{table}] {key} is missing")
    for table, key in [("log", k) for k in _LOG_KEYS - {"experiment"}] + [
        ("measured", k) for k in _MEASURED_KEYS
    ]:
        value = data.get(table, {}).get(key)
        if value is not None and not is_real(value):
            raise _fail(path, f"[{table}] {key} = {value!r} must be a number")
    return data


def _column_error(path, header: list[str]) -> LogError | None:
    allowed = REQUIRED_COLUMNS + OPTIONAL_COLUMNS
    dupes = sorted({h for h in header if header.count(h) > 1})
    if dupes:
        return _fail(path, f"column(s) {dupes} appear more than once")
    for name in header:
        if name not in allowed:
            close = difflib.get_close_matches(name, allowed, n=1, cutoff=0.5)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            return _fail(path, f"unknown column {name!r}{hint} (columns: {', '.join(allowed)})")
    missing = [c for c in REQUIRED_COLUMNS if c not in header]
    if missing:
        return _fail(
            path, f"missing column(s) {', '.join(missing)}; the header is {','.join(header)}"
        )
    return None


def _rows(path: Path) -> tuple[list[str], list[list[str]], list[int]]:
    """Return the header, the non-empty rows and the line each row starts on."""
    rows, lines = [], []
    try:
        with path.open(newline="", encoding="utf-8") as f:
            reader = csv.reader(f)
            start = 1
            try:
                header = [h.strip() for h in next(reader, [])]
                start = reader.line_num + 1
                for row in reader:
                    if row:
                        rows.append(row)
                        lines.append(start)
                    start = reader.line_num + 1
            except csv.Error as exc:
                # A stray quote opens a field that runs on to the next quote (or the end
                # of the file) and grows past the reader's field limit.
                what = str(exc)
                if "field larger than field limit" in what:
                    what = (
                        f"a field longer than {csv.field_size_limit()} characters (a stray "
                        'quote " makes the lines after it one field)'
                    )
                raise _fail(path, f"line {start}: not a valid CSV row: {what}") from None
    except OSError as exc:
        raise _fail(path, f"cannot read: {exc.strerror}") from None
    except UnicodeDecodeError:
        raise _fail(path, "not a text CSV file") from None
    return header, rows, lines


def _short(value: str, limit: int = 40) -> str:
    return repr(value if len(value) <= limit else value[:limit] + "...")


def log_settings(path: str | Path) -> dict:
    """Read what the TOML beside the log CSV ``path`` says of the robot and its sensors.

    For a reader of the log's samples that is not an identification (an animation):
    the TOML is checked as :func:`read_log` checks it, the samples are not read.

    Parameters
    ----------
    path : str or Path
        The log's CSV (its TOML sits beside it).

    Returns
    -------
    dict
        ``encoder_cpr`` (counts per wheel revolution), ``torque_limit`` (N m; inf when not
        logged), ``sampling_period`` (s) and the measured ``r``, ``b``, ``g``, ``mb``,
        ``mw`` (SI; None when not measured).
    """
    path = Path(path)
    toml = path.with_suffix(".toml")
    data = _toml(toml)
    log_table, measured = data.get("log", {}), data.get("measured", {})
    cpr = log_table["encoder_cpr"]
    if isinstance(cpr, float) and cpr.is_integer():
        cpr = int(cpr)
    if isinstance(cpr, bool) or not isinstance(cpr, int) or cpr < 1:
        raise _fail(toml, f"[log] encoder_cpr = {cpr!r}; must be a whole number >= 1")
    out: dict[str, float | int | None] = {"encoder_cpr": cpr}
    for key, default in (("torque_limit", math.inf), ("sampling_period", None)):
        number = float(log_table.get(key, default))
        if not number > 0:
            raise _fail(toml, f"[log] {key} = {number!r}; must be > 0")
        out[key] = number
    for key in ("r", "b", "g", "mb", "mw"):
        value = measured.get(key, 9.81 if key == "g" else None)
        if value is not None and not (math.isfinite(value) and value > 0):
            raise _fail(toml, f"[measured] {key} = {value!r}; must be a finite number > 0")
        out[key] = None if value is None else float(value)
    return out


def read_log(path: str | Path) -> ExperimentLog:
    """Read ``FILE.csv`` and the ``FILE.toml`` beside it.

    A bad log raises :class:`~mwip.errors.LogError` naming the file, the column or row
    and the rule.
    """
    path = Path(path)
    if path.suffix == ".toml":
        raise _fail(path, "give the log's CSV; its TOML is read from beside it")
    if not path.exists():
        raise _fail(path, "no such log file (a CSV with its TOML beside it)")
    meta = _toml(path.with_suffix(".toml"))
    header, rows, lines = _rows(path)
    error = _column_error(path, header)
    if error is not None:
        raise error
    if not rows:
        raise _fail(path, "no samples: the file holds only its header line")
    data = np.empty((len(rows), len(header)))
    for i, row in enumerate(rows):
        hint = ""
        if any("\n" in value for value in row):
            hint = ' (a stray quote " joins the lines after it into one field)'
        if len(row) != len(header):
            raise _fail(
                path, f"row {lines[i]} has {len(row)} values, the header {len(header)}{hint}"
            )
        for j, value in enumerate(row):
            try:
                data[i, j] = float(value)
            except ValueError:
                raise _fail(
                    path,
                    f"row {lines[i]}, column {header[j]}: {_short(value)} is not a number{hint}",
                ) from None
    col = {name: data[:, j] for j, name in enumerate(header)}
    counts = np.stack([col["enc_r"], col["enc_l"]], axis=1)
    whole = np.isfinite(counts) & (counts == np.round(counts))
    if not np.all(whole):
        bad = int(np.flatnonzero(~np.all(whole, axis=1))[0])
        raise _fail(
            path,
            f"enc_r/enc_l must be whole encoder counts; row {lines[bad]} has "
            f"{counts[bad].tolist()}",
        )
    log_table = meta.get("log", {})
    measured = meta.get("measured", {})
    cpr = log_table["encoder_cpr"]
    if isinstance(cpr, float) and cpr.is_integer():
        cpr = int(cpr)
    try:
        return ExperimentLog(
            name=path.name,
            experiment=str(log_table["experiment"]),
            time=col["t"],
            torque=np.stack([col["u_r"], col["u_l"]], axis=1),
            counts=counts.astype(np.int64),
            gyro=col["gyro"],
            tilt=col["tilt"],
            sampling_period=float(log_table["sampling_period"]),
            encoder_cpr=cpr,
            r=float(measured["r"]),
            b=float(measured["b"]),
            g=float(measured.get("g", 9.81)),
            mb=None if "mb" not in measured else float(measured["mb"]),
            mw=None if "mw" not in measured else float(measured["mw"]),
            torque_limit=float(log_table.get("torque_limit", math.inf)),
            extra={k: col[k] for k in OPTIONAL_COLUMNS if k in col},
            source=path,
        )
    except LogError as exc:
        raise LogError(str(exc).replace(f"log {path.name!r}", str(path), 1)) from None


# --------------------------------------------------------------------------------------
# Writing


def _atomic_write(path: Path, text: str) -> None:
    try:
        write_file(path, text)
    except OSError as exc:
        raise LogError(f"cannot write {str(path)!r}: {exc.strerror}") from None


def write_log(log: ExperimentLog, path: str | Path) -> tuple[Path, Path]:
    """Write ``log`` as ``path`` (CSV) and the TOML beside it; returns both paths.

    Each file is written to a temporary name and renamed, so an existing log is never
    left half-written.
    """
    path = Path(path)
    names = list(REQUIRED_COLUMNS) + [k for k in OPTIONAL_COLUMNS if k in log.extra]
    cols = [
        log.time,
        log.torque[:, 0],
        log.torque[:, 1],
        log.counts[:, 0],
        log.counts[:, 1],
        log.gyro,
        log.tilt,
    ] + [log.extra[k] for k in names[len(REQUIRED_COLUMNS) :]]
    lines = [",".join(names)]
    for i in range(log.n_samples):
        values = []
        for j, c in enumerate(cols):
            values.append(str(int(c[i])) if j in (3, 4) else repr(float(c[i])))
        lines.append(",".join(values))
    meta = [
        "# mwip identification log: the CSV beside this file (docs/identification.md)",
        "[log]",
        f'experiment = "{log.experiment}"',
        f"sampling_period = {log.sampling_period!r}  # s",
        f"encoder_cpr = {log.encoder_cpr}  # counts per wheel revolution relative to the body",
    ]
    if math.isfinite(log.torque_limit):
        meta.append(f"torque_limit = {log.torque_limit!r}  # N m per wheel")
    meta += [
        "",
        "[measured]",
        f"r = {log.r!r}  # m",
        f"b = {log.b!r}  # m, half track",
        f"g = {log.g!r}  # m/s^2",
    ]
    for key in ("mb", "mw"):
        if getattr(log, key) is not None:
            meta.append(f"{key} = {getattr(log, key)!r}  # kg")
    toml_path = path.with_suffix(".toml")
    if toml_path == path:
        raise LogError(f"{path}: the log must be a .csv file (its TOML goes beside it)")
    _atomic_write(path, "\n".join(lines) + "\n")
    _atomic_write(toml_path, "\n".join(meta) + "\n")
    return path, toml_path


def log_from_result(result, *, name: str = "simulated", with_masses: bool = False) -> ExperimentLog:
    """Make the identification log of a closed-loop simulation (``experiment = "balance"``).

    The encoder counts are ``floor(angle / res)`` of the motor angles the simulated
    sensors saw (:func:`mwip.sim._kernels.encoder_angles` and the floor of ``measure``), so
    they reproduce the run's measured yaw and wheel speed; ``gyro`` and ``tilt`` are the
    measurement's, noise included; ``u`` the applied torques.
    """
    from mwip.sim._kernels import encoder_angles

    scenario = result.scenario
    cpr = scenario.sensors.encoder_cpr
    if cpr < 1:
        raise LogError(
            "a log needs quantised encoders: the scenario has encoder_cpr = 0 (ideal); "
            "set [sensors] encoder_cpr to the robot's counts per revolution"
        )
    if scenario.slope != 0.0:
        raise LogError(
            f"the identification assumes flat ground; the scenario has a slope of "
            f"{math.degrees(scenario.slope):g} deg"
        )
    n = result.torque.shape[0]
    P = scenario.params.to_array()
    res = 2.0 * math.pi / cpr
    counts = np.empty((n, 2), dtype=np.int64)
    for i in range(n):
        phi_r, phi_l = encoder_angles(P, result.state[i])
        counts[i] = (math.floor(phi_r / res), math.floor(phi_l / res))
    p = scenario.params
    return ExperimentLog(
        name=name,
        experiment="balance",
        time=result.time[:n].copy(),
        torque=result.torque.copy(),
        counts=counts,
        gyro=result.measurement[:, 1].copy(),
        tilt=result.measurement[:, 0].copy(),
        sampling_period=scenario.sampling_period,
        encoder_cpr=cpr,
        r=p.r,
        b=p.b,
        g=p.g,
        mb=p.mb if with_masses else None,
        mw=p.mw if with_masses else None,
        torque_limit=scenario.torque_limit,
    )
