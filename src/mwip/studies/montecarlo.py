"""Monte Carlo robustness study: many robots that differ from the design model.

Each run ``i`` of a study with seed ``S`` draws a TRUE plant around the reference robot
from ``numpy.random.default_rng([S, i])`` alone, so a run's draw, and hence its result,
never depends on how the study was split into chunks, on the number of workers or on the
executor. The draw, in this order:

1. the sensor-noise seed of the run (an integer in [0, 2**63 - 1));
2. a payload, a point mass of ``PAYLOAD_MASS`` kg (uniform) at ``PAYLOAD_HEIGHT`` m
   above the axle (uniform);
3. the ground slope, uniform in [-slope_range, +slope_range] degrees, the robot facing
   uphill (a negative slope is downhill);
4. a factor ``f = 1 + p (2 u - 1)`` in [1 - p, 1 + p), independent uniform ``u``, for each
   of the 12 primary parameters but ``g`` (``PERTURBED``). The body factors (``mb``, ``l``,
   ``Ixx``, ``Iyy``, ``Izz``) scale the chassis (:data:`mwip.plant.cases.CHASSIS`, the reference
   body without its 0.35 kg test load); the payload is then added to it
   (:func:`mwip.body_from_parts`). Factors that give an impossible rigid body are
   **redrawn** (all 12, from the same stream, so deterministically): the chassis inertias
   must satisfy the triangle inequalities, and the wheel ``Iwa <= 2 Iwd`` (axisymmetric
   body) and ``Iwa <= mw r^2`` (no mass outside the radius). The reference wheel is a thin
   solid disc (``Iwa = 2 Iwd``), so about half the first draws are redrawn; the accepted
   factors are uniform over the physically valid part of the box, and every factor stays
   in [1 - p, 1 + p).

The base robot is the reference robot, or the ``[robot]`` of the protocol's scenario file
(:attr:`mwip.Protocol.robot`): the draws then perturb around it, its whole body playing
the chassis (no test load is known to take off), its slope added to the drawn one, its
motor fields kept, and its ``[nominal]`` (default: the robot) is the controllers' model.

Every controller runs on every drawn plant (the same draws for all) under the protocol
(default :func:`mwip.paper_protocol`) with the run's own noise seed. Controllers are given
as built-in names, designed on the NOMINAL robot (:func:`mwip.control.catalog.make_controller`),
controller objects, or ``(name, factory)`` pairs called with each drawn robot's own
parameters (:mod:`mwip.studies.entries`). Built-in and compiled controllers
(:class:`mwip.control.CompiledController`) run in the compiled batch kernel; Python
controllers run through :func:`mwip.simulate` and :func:`mwip.run_metrics` in the same
pool (threads, or processes when they can be pickled); a factory that returns a compiled
controller runs it in the batch kernel, one run at a time.

The runs go through a compiled batch kernel (:mod:`mwip.sim.batch`) that runs the
simulator's own loop and returns only metrics. Chunks of runs go to a local thread pool
(the kernel releases the GIL), a local process pool, or a Dask cluster (``scheduler=``);
finished chunks are written to the output folder as they arrive, so an interrupted study
loses no finished run and ``resume=True`` continues it.

Output folder::

    study.json                 the study's arguments (checked on resume)
    protocol.toml              the protocol and base robot, as a scenario file
    gains.json                 each controller's gains as designed on the nominal robot
    chunks/runs-<a>-<b>.<ext>  runs a..b-1 (Parquet with pyarrow, else CSV)
    runs.<ext>                 the whole table, sorted by run and controller
    summary.md                 per controller: failure rate, median and 95th percentile
    distributions.png          metric distributions and failure rates

Table columns (one row per run and controller; SI units, radians):

==================  =========================================================
``run``             run index
``controller``      controller name
``noise_seed``      sensor-noise seed of the run
``slope_deg``       ground slope (deg), > 0 uphill
``payload_mass_kg`` payload (kg); ``payload_height_m``: its height (m)
``f_<field>``       factor of each perturbed parameter (chassis for body fields)
``plant_<field>``   the true plant's parameter (RobotParams, SI; body incl. payload)
``status``          ``completed``, ``fell`` or ``diverged``
``fell``            the robot fell; ``saturated``: a wheel reached the torque limit
``rms_tilt_rad``    the metrics of :func:`mwip.run_metrics`: ``rms_yaw_rad``,
                    ``peak_tilt_rad``, ``rms_torque_Nm``, ``final_speed_mps``,
                    ``distance_m``, ``saturation_frac`` (fraction of samples at the
                    limit), ``duration_s`` (simulated time before the end or the fall)
==================  =========================================================
"""

from __future__ import annotations

import csv
import functools
import hashlib
import io
import json
import math
import os
import re
import socket
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple
from urllib.parse import urlsplit

import numpy as np

from mwip._files import check_subfolder, save_with, write_file
from mwip._validate import real_number, whole_number
from mwip.control.base import CompiledController
from mwip.control.catalog import CONTROLLER_LABELS, PAPER_CONTROLLERS
from mwip.control.numba_controller import NumbaController
from mwip.errors import OutputExistsError, ParameterError, ResourceError, SchedulerError
from mwip.plant.cases import CHASSIS, Case, custom_case
from mwip.plant.params import BodyPart, RobotParams, body_from_parts
from mwip.sim import batch as _batch
from mwip.sim.inputs import act_config, batch_runs, memory_limit
from mwip.sim.loop import unwrap_drive
from mwip.sim.protocol import Protocol, paper_protocol
from mwip.sim.scenario import Scenario
from mwip.sim.slots import STATUS_COMPLETED, STATUS_NAMES
from mwip.studies.entries import StudyController, study_controllers

__all__ = [
    "run",
    "draw_run",
    "RunDraw",
    "StudySpec",
    "MonteCarloTable",
    "ControllerSummary",
    "summarize",
    "summary_markdown",
    "plot_distributions",
    "read_table",
    "DEFAULT_CONTROLLERS",
    "PERTURBED",
    "PAYLOAD_MASS",
    "PAYLOAD_HEIGHT",
    "saved_run_count",
]

#: The paper's three controllers.
DEFAULT_CONTROLLERS = PAPER_CONTROLLERS
#: Primary parameters scaled by the perturbation (all but g).
PERTURBED = ("mb", "mw", "r", "b", "l", "Ixx", "Iyy", "Izz", "Iwa", "Iwd", "Dw", "Db")
_BODY_FIELDS = ("mb", "l", "Ixx", "Iyy", "Izz")
#: Payload mass range (kg) and height range above the axle (m), uniform.
PAYLOAD_MASS = (0.0, 0.8)
PAYLOAD_HEIGHT = (0.10, 0.20)
_DRAW_SCHEME = 1  # bump when the draw changes: resume refuses older studies
_MAX_DRAWS = 10_000
_RTOL = 1e-12  # slack on the inertia inequalities, as RobotParams allows
_CHUNK_MAX = 50


# --------------------------------------------------------------------------------------
# The draw


@dataclass(frozen=True)
class RunDraw:
    """What run ``index`` of a study draws: the true plant, slope and noise seed."""

    index: int
    factors: dict[str, float]
    payload_mass: float  # kg
    payload_height: float  # m
    slope_deg: float
    noise_seed: int
    plant: RobotParams
    nominal: RobotParams | None = None  # the controllers' model; None: the reference

    @property
    def slope(self) -> float:
        """Ground slope (rad)."""
        return math.radians(self.slope_deg)

    def case(self):
        """This run as a :class:`mwip.Case`: the drawn plant, the base robot's nominal
        model (the reference robot's by default) as nominal."""
        return custom_case(
            self.plant, nominal=self.nominal or RobotParams.reference(), slope=self.slope,
            name=f"run{self.index}", title=f"Monte Carlo run {self.index}",
        )  # fmt: skip

    def scenario(self, protocol: Protocol | None = None) -> Scenario:
        """The run's scenario under ``protocol`` (default: the paper's), own noise seed."""
        return (protocol or paper_protocol()).scenario(self.case(), seed=self.noise_seed)


def _uniform(rng, lo: float, hi: float) -> float:
    return lo + (hi - lo) * float(rng.random())


def _valid(chassis: BodyPart, mw: float, r: float, Iwa: float, Iwd: float) -> bool:
    a, b, c = chassis.Ixx, chassis.Iyy, chassis.Izz
    slack = 1.0 + _RTOL
    if a > (b + c) * slack or b > (a + c) * slack or c > (a + b) * slack:
        return False
    return Iwa <= 2.0 * Iwd * slack and Iwa <= mw * r * r * slack


def draw_run(
    index: int,
    *,
    seed: int = 0,
    perturb: float = 0.2,
    slope_range: float = 0.0,
    base: Case | None = None,
) -> RunDraw:
    """The draw of run ``index`` of a study (see the module docstring).

    Parameters
    ----------
    index : int
        Run index, >= 0.
    seed : int
        Study seed, >= 0.
    perturb : float
        p: each parameter is scaled by a factor in [1 - p, 1 + p), 0 <= p < 1.
    slope_range : float
        Slopes are uniform in [-slope_range, slope_range] degrees.
    base : Case, optional
        The robot the draws perturb around (a scenario file's ``[robot]``,
        :attr:`mwip.Protocol.robot`); default the reference robot. For a user robot the
        body factors scale its whole body (no test load is known to take off), the
        payload is added to it, the drawn slope is added to its slope, and its motor
        fields (rotor inertia, gear ratio) are kept.
    """
    _check_int("index", index, 0)
    _check_int("seed", seed, 0)
    _check_perturb(perturb)
    _check_slope_range(slope_range)
    rng = np.random.default_rng([seed, index])
    noise_seed = int(rng.integers(0, np.iinfo(np.int64).max))
    payload_mass = _uniform(rng, *PAYLOAD_MASS)
    payload_height = _uniform(rng, *PAYLOAD_HEIGHT)
    u_slope = float(rng.random())
    slope_deg = slope_range * (2.0 * u_slope - 1.0) if slope_range > 0.0 else 0.0
    ref = RobotParams.reference() if base is None else base.plant
    body0 = CHASSIS if base is None else base.plant.body
    for _ in range(_MAX_DRAWS):
        u = rng.random(len(PERTURBED))
        f = {
            name: 1.0 + perturb * (2.0 * float(ui) - 1.0)
            for name, ui in zip(PERTURBED, u, strict=True)
        }
        chassis = BodyPart(
            mass=body0.mass * f["mb"], height=body0.height * f["l"],
            Ixx=body0.Ixx * f["Ixx"], Iyy=body0.Iyy * f["Iyy"], Izz=body0.Izz * f["Izz"],
        )  # fmt: skip
        wheel = {n: getattr(ref, n) * f[n] for n in PERTURBED if n not in _BODY_FIELDS}
        if _valid(chassis, wheel["mw"], wheel["r"], wheel["Iwa"], wheel["Iwd"]):
            break
    else:  # pragma: no cover - the valid region has a large share of the box for p < 1
        raise RuntimeError(f"no physically valid plant in {_MAX_DRAWS} draws (perturb={perturb})")
    if payload_mass > 0.0:
        body = body_from_parts(chassis, BodyPart(payload_mass, payload_height))
    else:
        body = chassis
    plant = ref.replace(
        mb=body.mass, l=body.height, Ixx=body.Ixx, Iyy=body.Iyy, Izz=body.Izz, **wheel
    )
    if base is None:
        return RunDraw(index, f, payload_mass, payload_height, slope_deg, noise_seed, plant)
    return RunDraw(
        index, f, payload_mass, payload_height, base.slope_deg + slope_deg, noise_seed, plant,
        base.nominal,
    )  # fmt: skip


# --------------------------------------------------------------------------------------
# Study arguments


def _check_int(name: str, value, minimum: int) -> int:
    return whole_number("", name, value, minimum=minimum)


def _check_perturb(value) -> float:
    return real_number(
        "", "perturb", value, lo=0.0, hi=1.0, hi_open=True,
        why="each parameter is scaled by a factor in [1 - p, 1 + p], which must stay positive",
    )  # fmt: skip


def _check_slope_range(value) -> float:
    return real_number("", "slope_range", value, lo=0.0, hi=90.0, hi_open=True, unit="deg")


def _check_controllers(controllers) -> tuple[StudyController, ...]:
    return study_controllers(controllers, DEFAULT_CONTROLLERS)


@dataclass(frozen=True)
class StudySpec:
    """The arguments that define a study's results (validated on construction)."""

    n: int
    #: Names, controller objects, (name, controller or factory) pairs or
    #: :class:`~mwip.studies.entries.StudyController` (see that module); stored as the
    #: entries, :attr:`controllers` holds their names.
    controllers: tuple = DEFAULT_CONTROLLERS
    perturb: float = 0.2
    slope_range: float = 0.0  # deg
    seed: int = 0
    protocol: Protocol = field(default_factory=paper_protocol)

    def __post_init__(self) -> None:
        object.__setattr__(self, "n", _check_int("n (number of runs)", self.n, 1))
        object.__setattr__(self, "entries", _check_controllers(self.controllers))
        object.__setattr__(self, "controllers", tuple(e.name for e in self.entries))
        object.__setattr__(self, "perturb", _check_perturb(self.perturb))
        object.__setattr__(self, "slope_range", _check_slope_range(self.slope_range))
        object.__setattr__(self, "seed", _check_int("seed", self.seed, 0))
        if not isinstance(self.protocol, Protocol):
            raise ParameterError(f"protocol must be a Protocol, got {type(self.protocol).__name__}")

    @property
    def base(self) -> Case | None:
        """The robot the draws perturb around: the protocol's ``[robot]`` (None: the
        reference robot)."""
        return self.protocol.robot

    def memory_estimate(self) -> int:
        """Bytes the finished table of this study holds in memory."""
        return self.n * len(self.controllers) * _ROW_BYTES

    def check_memory(self) -> None:
        """Refuse a study whose table would not fit (:func:`mwip.sim.inputs.memory_limit`)."""
        need, limit = self.memory_estimate(), memory_limit()
        if need > limit:
            most = limit // (len(self.controllers) * _ROW_BYTES)
            raise ResourceError(
                f"n = {self.n}: {self.n} runs x {len(self.controllers)} controllers would need "
                f"about {need / 2**30:.3g} GiB for the table, more than the {limit / 2**30:.3g}"
                f" GiB allowed (half the memory, or MWIP_MAX_MEMORY); at most n = {most}"
            )

    def draw(self, index: int) -> RunDraw:
        return draw_run(
            index, seed=self.seed, perturb=self.perturb, slope_range=self.slope_range,
            base=self.base,
        )  # fmt: skip

    def identity(self) -> dict:
        """What must match for a study on disk to be resumed or grown (JSON-ready). The
        number of runs is not part of it: run ``i`` is the same whatever ``n`` is.

        Built-in controllers are identified by their names (and gains); a compiled
        controller object by a hash of its configuration; a Python controller or factory
        by its name alone (resume trusts that the same name computes the same thing)."""
        ident = {
            "controllers": list(self.controllers),
            "perturb": self.perturb,
            "slope_range_deg": self.slope_range,
            "seed": self.seed,
            "protocol": repr(self.protocol),
            "draw_scheme": _DRAW_SCHEME,
        }
        gains = self.protocol.controllers.as_dict()
        if gains:  # absent without settings, as studies written before it
            ident["gains"] = gains
        defs = {e.name: e.identity() for e in self.entries if e.kind != "builtin"}
        if defs:  # absent for built-in names only, as studies written before it
            ident["controller_defs"] = defs
        return ident

    def digest(self) -> str:
        """A short hash of :meth:`identity`, carried in the study's chunk file names."""
        text = json.dumps(self.identity(), sort_keys=True)
        return hashlib.sha256(text.encode("utf-8")).hexdigest()[:12]


# --------------------------------------------------------------------------------------
# The table

_INT, _FLOAT, _BOOL, _STR = "int", "float", "bool", "str"
SCHEMA: tuple[tuple[str, str], ...] = (
    ("run", _INT),
    ("controller", _STR),
    ("noise_seed", _INT),
    ("slope_deg", _FLOAT),
    ("payload_mass_kg", _FLOAT),
    ("payload_height_m", _FLOAT),
    *((f"f_{n}", _FLOAT) for n in PERTURBED),
    *((f"plant_{n}", _FLOAT) for n in PERTURBED),
    ("status", _STR),
    ("fell", _BOOL),
    ("saturated", _BOOL),
    ("rms_tilt_rad", _FLOAT),
    ("rms_yaw_rad", _FLOAT),
    ("peak_tilt_rad", _FLOAT),
    ("rms_torque_Nm", _FLOAT),
    ("final_speed_mps", _FLOAT),
    ("distance_m", _FLOAT),
    ("saturation_frac", _FLOAT),
    ("duration_s", _FLOAT),
)
_KINDS = dict(SCHEMA)
# Bytes of one table row in memory: 8 per number, and the status and controller strings
# as numpy unicode (4 bytes a character).
_ROW_BYTES = 8 * len(SCHEMA) + 4 * (9 + 32)
_NUMPY = {_INT: np.int64, _FLOAT: np.float64, _BOOL: np.bool_, _STR: np.str_}
_METRIC_TO_COLUMN = {
    "rms_tilt": "rms_tilt_rad",
    "rms_yaw": "rms_yaw_rad",
    "peak_tilt": "peak_tilt_rad",
    "rms_torque": "rms_torque_Nm",
    "final_speed": "final_speed_mps",
    "distance": "distance_m",
    "saturation": "saturation_frac",
    "duration": "duration_s",
}


def _column(values, kind: str) -> np.ndarray:
    if kind == _STR:
        return np.asarray([str(v) for v in values], dtype=np.str_)
    return np.asarray(values, dtype=_NUMPY[kind])


@dataclass(frozen=True, eq=False)
class MonteCarloTable:
    """One row per (run, controller), sorted by run then by the study's controller order.

    ``columns`` maps the names of :data:`SCHEMA` to numpy arrays; ``spec`` is the study.
    ``table["rms_tilt_rad"]`` is a column; :meth:`where` selects rows.
    """

    columns: dict[str, np.ndarray]
    spec: StudySpec | None = None

    def __post_init__(self) -> None:
        missing = [n for n, _ in SCHEMA if n not in self.columns]
        if missing:
            raise ValueError(f"MonteCarloTable: missing column(s) {', '.join(missing)}")
        cols = {n: _column(self.columns[n], kind) for n, kind in SCHEMA}
        lengths = {len(v) for v in cols.values()}
        if len(lengths) > 1:
            raise ValueError(f"MonteCarloTable: columns of different lengths {sorted(lengths)}")
        object.__setattr__(self, "columns", cols)

    def __len__(self) -> int:
        return len(self.columns["run"])

    def __getitem__(self, name: str) -> np.ndarray:
        return self.columns[name]

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self.columns)

    @property
    def controllers(self) -> tuple[str, ...]:
        if self.spec is not None:
            return self.spec.controllers
        return tuple(dict.fromkeys(self.columns["controller"].tolist()))

    def where(self, mask) -> MonteCarloTable:
        mask = np.asarray(mask)
        return MonteCarloTable({n: v[mask] for n, v in self.columns.items()}, self.spec)

    def for_controller(self, name: str) -> MonteCarloTable:
        return self.where(self.columns["controller"] == name)

    def equals(self, other: MonteCarloTable) -> bool:
        """Bit-for-bit equality of every column (NaNs equal when their bits are)."""
        if self.names != other.names or len(self) != len(other):
            return False
        for name, kind in SCHEMA:
            a, b = self.columns[name], other.columns[name]
            if kind == _STR:
                if a.tolist() != b.tolist():
                    return False
            elif kind == _FLOAT:
                if not np.array_equal(a.view(np.int64), b.view(np.int64)):
                    return False
            elif not np.array_equal(a, b):
                return False
        return True

    def rows(self) -> list[dict]:
        """The rows as dicts of Python values."""
        lists = {n: v.tolist() for n, v in self.columns.items()}
        return [dict(zip(lists, vals, strict=True)) for vals in zip(*lists.values(), strict=True)]

    def to_pandas(self):
        """A pandas DataFrame (needs pandas)."""
        try:
            import pandas as pd
        except ImportError as exc:
            raise ImportError("to_pandas() needs pandas: pip install pandas") from exc
        return pd.DataFrame(self.columns)

    # --- files -------------------------------------------------------------------------
    def write(self, path: str | Path) -> Path:
        """Write as Parquet (``.parquet``, needs pyarrow) or CSV (``.csv``), atomically."""
        path = Path(path)
        if path.suffix == ".parquet":
            pa, pq = _pyarrow()
            return save_with(path, lambda tmp: pq.write_table(pa.table(self.columns), tmp))
        if path.suffix == ".csv":
            return write_file(path, self.to_csv())
        raise ParameterError(f"{str(path)!r}: the table is written as .parquet or .csv")

    def to_csv(self) -> str:
        """CSV text; floats with ``repr`` so that reading it back is exact."""
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(self.names)
        lists = [v.tolist() for v in self.columns.values()]
        for vals in zip(*lists, strict=True):
            w.writerow([repr(v) if isinstance(v, float) else v for v in vals])
        return buf.getvalue()


def _parse_bool(text: str) -> bool:
    if text not in ("True", "False"):
        raise ValueError(f"not a boolean: {text!r}")
    return text == "True"


def read_table(path: str | Path, spec: StudySpec | None = None) -> MonteCarloTable:
    """Read a table written by :meth:`MonteCarloTable.write` (or a study folder's)."""
    path = Path(path)
    if path.is_dir():
        for ext in ("parquet", "csv"):
            if (path / f"runs.{ext}").exists():
                return read_table(path / f"runs.{ext}", spec)
        raise FileNotFoundError(f"{str(path)!r} holds no runs.parquet or runs.csv")
    if path.suffix == ".parquet":
        _, pq = _pyarrow()
        t = pq.read_table(path)
        cols = {n: t.column(n).to_numpy() for n in t.column_names}
        return MonteCarloTable(cols, spec)
    with path.open(newline="", encoding="utf-8") as f:
        reader = csv.reader(f)
        header = next(reader)
        raw = list(zip(*reader, strict=True)) or [() for _ in header]
    parse = {_INT: int, _FLOAT: float, _BOOL: _parse_bool, _STR: str}
    cols = {}
    for name, values in zip(header, raw, strict=True):
        kind = _KINDS.get(name)
        if kind is None:
            raise ValueError(f"{path}: unknown column {name!r}")
        cols[name] = [parse[kind](v) for v in values]
    return MonteCarloTable(cols, spec)


def _have_pyarrow() -> bool:
    try:
        import pyarrow  # noqa: F401
        import pyarrow.parquet  # noqa: F401
    except ImportError:
        return False
    return True


def _pyarrow():
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError as exc:
        raise ImportError(
            "Parquet files need pyarrow: pip install 'mwip[parquet]' (or use CSV)"
        ) from exc
    return pa, pq


def _concat(tables: Sequence[MonteCarloTable], spec: StudySpec | None) -> MonteCarloTable:
    cols = {n: np.concatenate([t.columns[n] for t in tables]) for n, _ in SCHEMA}
    return MonteCarloTable(cols, spec)


# --------------------------------------------------------------------------------------
# Running a chunk of runs


def _run_chunk(spec: StudySpec, start: int, stop: int) -> dict[str, np.ndarray]:
    """Runs ``start..stop-1`` with every controller: the table's columns for them."""
    protocol = spec.protocol
    draws = [spec.draw(i) for i in range(start, stop)]
    scenarios = [d.scenario(protocol) for d in draws]
    m = len(draws)
    # The protocol's pushes, initial state, sensors and motors are the same for every
    # run; the plant, slope and noise (and jitter) are the run's own.
    shared, runs = batch_runs(scenarios)
    # make_controller designs on case.nominal, the base robot's for every run, so one
    # design per controller serves the whole chunk (the LQR design costs more than a run).
    nominal_case = draws[0].case()
    n_ctrl = len(spec.controllers)
    metrics = np.empty((n_ctrl, m, len(_batch.METRIC_COLUMNS)))
    for ci, entry in enumerate(spec.entries):
        if entry.compiled:
            controller = entry.build(nominal_case, protocol)
            _check_period(entry.name, controller, protocol)
            _batch_metrics(controller, scenarios[0], shared, runs, metrics[ci])
            continue
        for j, (d, sc) in enumerate(zip(draws, scenarios, strict=True)):
            # A factory designs on the drawn robot's own parameters.
            controller = entry.build(d.case(), protocol, params=d.plant)
            if not _batch_metrics(controller, sc, shared, runs.take(j), metrics[ci, j : j + 1],
                                  name=entry.name, protocol=protocol):  # fmt: skip
                _python_metrics(controller, sc, metrics[ci, j])
    # Rows run-major: run start with every controller, then run start + 1, ...
    flat = metrics.transpose(1, 0, 2).reshape(m * n_ctrl, -1)
    cols: dict[str, np.ndarray] = {}

    def per_run(values) -> np.ndarray:
        return np.repeat(np.asarray(values), n_ctrl)

    cols["run"] = per_run([d.index for d in draws]).astype(np.int64)
    cols["controller"] = np.array(list(spec.controllers) * m, dtype=np.str_)
    cols["noise_seed"] = per_run([d.noise_seed for d in draws]).astype(np.int64)
    cols["slope_deg"] = per_run([d.slope_deg for d in draws])
    cols["payload_mass_kg"] = per_run([d.payload_mass for d in draws])
    cols["payload_height_m"] = per_run([d.payload_height for d in draws])
    for n in PERTURBED:
        cols[f"f_{n}"] = per_run([d.factors[n] for d in draws])
    for n in PERTURBED:
        cols[f"plant_{n}"] = per_run([getattr(d.plant, n) for d in draws])
    status = flat[:, _batch.O_STATUS].astype(np.int64)
    cols["status"] = np.array([STATUS_NAMES[s] for s in status], dtype=np.str_)
    cols["fell"] = status == 1
    cols["saturated"] = flat[:, _batch.O_SATURATION] > 0.0
    for metric, column in _METRIC_TO_COLUMN.items():
        cols[column] = flat[:, _batch.METRIC_COLUMNS.index(metric)].copy()
    return {n: cols[n] for n, _ in SCHEMA}


def study_gains(spec: StudySpec) -> dict:
    """Each controller's gains in ``spec`` (:func:`mwip.control.gains.controller_gains`),
    as designed on the nominal robot; a factory's vary per run and are not listed."""
    from mwip.control.gains import controller_gains

    nominal_case = spec.draw(0).case()
    out = {}
    for e in spec.entries:
        if e.kind == "factory":
            out[e.name] = {"designed per drawn robot": True}
        else:
            out[e.name] = controller_gains(e.build(nominal_case, spec.protocol))
    return out


def _batch_metrics(controller, scenario, shared, runs, out, *, name=None, protocol=None) -> bool:
    """The metrics of ``runs`` with ``controller`` from the compiled batch, True; False
    for a controller written in Python. A :class:`~mwip.control.motor_drive.VoltageDrive` runs
    its torque controller with its nominal motor in the loop, as :func:`mwip.simulate`
    does. With ``name``, the controller's sampling period is checked against
    ``protocol``'s first."""
    inner, motor_nominal = unwrap_drive(controller, scenario)
    if not isinstance(inner, (CompiledController, NumbaController)):
        return False
    if name is not None:
        _check_period(name, inner, protocol)
    L = shared._replace(act=act_config(scenario, motor_nominal))
    if isinstance(inner, NumbaController):
        from mwip.sim.batch import run_batch_numba

        run_batch_numba(runs, L, inner.step_fn, inner.reset_fn, inner.params,
                        inner.memory_size, out)  # fmt: skip
    else:
        _batch.run_batch(runs, L, inner.config, out)
    return True


def _check_period(name: str, controller, protocol: Protocol) -> None:
    ts = controller.sampling_period
    if not math.isclose(ts, protocol.sampling_period, rel_tol=1e-9):
        raise ParameterError(
            f"controller {name!r} was built for a sampling period of {ts!r} s but the "
            f"study samples every {protocol.sampling_period!r} s; build it with "
            "sampling_period equal to the protocol's"
        )


def _python_metrics(controller, scenario: Scenario, out: np.ndarray) -> None:
    """One run of a Python controller through :func:`mwip.simulate` and
    :func:`mwip.run_metrics`, written in :data:`mwip.sim.batch.METRIC_COLUMNS` order."""
    from mwip.sim.loop import simulate
    from mwip.sim.metrics import run_metrics

    rm = run_metrics(simulate(controller, scenario))
    out[_batch.O_STATUS] = STATUS_NAMES.index(rm.status)
    for metric in _batch.METRIC_COLUMNS[1:]:
        out[_batch.METRIC_COLUMNS.index(metric)] = getattr(rm, metric)


# --------------------------------------------------------------------------------------
# Executors


def _connect(address: str, timeout: float):
    """A Dask client on ``address``, or a SchedulerError that says why not."""
    try:
        import distributed
    except ImportError:
        raise SchedulerError(
            f"scheduler {address!r}: Dask distributed is not installed; "
            "pip install 'mwip[distributed]'"
        ) from None
    if not isinstance(address, str) or not address:
        raise SchedulerError(f"scheduler {address!r}: must be an address like tcp://HOST:PORT")
    parts = urlsplit(address if "://" in address else f"tcp://{address}")
    if parts.scheme != "tcp":
        raise SchedulerError(
            f"scheduler {address!r}: only tcp://HOST:PORT addresses are supported "
            f"(not {parts.scheme}://)"
        )
    try:
        host, port = parts.hostname, parts.port
    except ValueError:
        host = port = None
    if not host or not port:
        raise SchedulerError(f"scheduler {address!r}: must be an address like tcp://HOST:PORT")
    try:  # fail fast on a closed port; the client would retry until its timeout
        socket.create_connection((host, port), timeout=timeout).close()
    except OSError as exc:
        raise SchedulerError(
            f"scheduler {address!r} is unreachable ({exc.strerror or exc}); start one "
            "(dask scheduler) or omit --scheduler to run on this machine"
        ) from None
    # Something listens there; whether it speaks Dask's protocol only the handshake shows,
    # and a server that never answers would hold the client far beyond its timeout, so
    # the whole connection gets one deadline.
    import threading

    # A daemon thread, so an abandoned attempt never holds up the interpreter's exit.
    box: dict = {}

    def attempt() -> None:
        try:
            box["client"] = distributed.Client(address, timeout=timeout, set_as_default=False)
        except BaseException as exc:  # noqa: BLE001 - reported below
            box["error"] = exc
        if box.get("abandoned") and "client" in box:
            box["client"].close()

    thread = threading.Thread(target=attempt, name="mwip-dask-connect", daemon=True)
    thread.start()
    thread.join(timeout + 1.0)
    if thread.is_alive():
        box["abandoned"] = True
        raise SchedulerError(
            f"scheduler {address!r}: no Dask scheduler answered within {timeout:g} s "
            "(is it a Dask scheduler?)"
        )
    if "error" in box:
        exc = box["error"]
        raise SchedulerError(
            f"scheduler {address!r}: no Dask scheduler answered within {timeout:g} s "
            f"({type(exc).__name__}: {exc})"
        ) from None
    client = box["client"]
    try:
        client.wait_for_workers(1, timeout=timeout)
    except (OSError, TimeoutError):
        client.close()
        raise SchedulerError(
            f"scheduler {address!r} has no workers (waited {timeout:g} s); start some "
            "(dask worker ADDRESS)"
        ) from None
    return client


def _dask_threads(client) -> int:
    workers = client.scheduler_info().get("workers", {})
    return max(1, sum(int(w.get("nthreads", 1)) for w in workers.values()))


def _execute(spec, tasks, *, workers, executor, client, on_done, lost_timeout=30.0) -> None:
    """Run ``tasks`` ((start, stop) pairs); call ``on_done`` in this thread as each ends."""
    if client is not None:
        _execute_dask(spec, tasks, client, on_done, lost_timeout)
        return
    if workers == 1:
        for a, b in tasks:
            on_done(a, b, _run_chunk(spec, a, b))
        return
    import concurrent.futures as cf

    if executor == "threads":
        pool = cf.ThreadPoolExecutor(max_workers=workers, thread_name_prefix="mwip-mc")
    else:
        import multiprocessing

        pool = cf.ProcessPoolExecutor(
            max_workers=workers, mp_context=multiprocessing.get_context("spawn")
        )
    try:
        futures = {pool.submit(_run_chunk, spec, a, b): (a, b) for a, b in tasks}
        for future in cf.as_completed(futures):
            a, b = futures[future]
            on_done(a, b, future.result())
    finally:
        pool.shutdown(wait=False, cancel_futures=True)


def _execute_dask(spec, tasks, client, on_done, lost_timeout: float) -> None:
    """The tasks on a Dask cluster. A cluster that has had no worker for ``lost_timeout``
    seconds, or a task whose workers keep dying, stops the study with a SchedulerError
    (the chunks already finished are saved by ``on_done``).

    A finished task's result lives on its worker until it is fetched, so a worker that
    dies can take a "done" result with it and the task becomes pending again: every wait,
    fetching included, is bounded and followed by a look at the workers.
    """
    import distributed

    futures = {client.submit(_run_chunk, spec, a, b, pure=False): (a, b) for a, b in tasks}
    pending = list(futures)
    watch = _WorkerWatch(client, lost_timeout)
    try:
        while pending:
            done = [f for f in pending if f.done()]
            if not done:
                time.sleep(0.02)
            for future in done:
                a, b = futures[future]
                try:
                    result = future.result(timeout=1.0)
                except distributed.TimeoutError:
                    continue  # its result went with its worker: pending again
                except distributed.client.FutureCancelledError:
                    raise SchedulerError(f"the cluster cancelled runs {a}..{b - 1}") from None
                except Exception as exc:
                    if type(exc).__name__ != "KilledWorker":
                        raise
                    raise SchedulerError(
                        f"runs {a}..{b - 1}: the workers running them died ({exc})"
                    ) from None
                pending.remove(future)
                on_done(a, b, result)
            if pending:
                watch.check(len(pending))
    except BaseException:
        client.cancel(list(futures))
        raise


class _WorkerWatch:
    """Stops a study whose Dask cluster has had no workers for ``timeout`` seconds."""

    def __init__(self, client, timeout: float):
        self.client = client
        self.timeout = timeout
        self.last = time.monotonic()
        self.empty_since: float | None = None

    def check(self, unfinished: int) -> None:
        now = time.monotonic()
        if now - self.last < 0.5:
            return
        self.last = now
        if self.client.scheduler_info().get("workers", {}):
            self.empty_since = None
        elif self.empty_since is None:
            self.empty_since = now
        elif now - self.empty_since > self.timeout:
            raise SchedulerError(
                f"the cluster has had no workers for {self.timeout:g} s; {unfinished} "
                "chunks were left unfinished"
            )


# --------------------------------------------------------------------------------------
# Study folder

_CHUNK_RE = re.compile(r"^runs-(\d{7,})-(\d{7,})-([0-9a-f]{12})\.(parquet|csv)$")
_FORMATS = ("parquet", "csv")
_LOCK = ".lock"


def _chunk_name(a: int, b: int, digest: str, ext: str) -> str:
    return f"runs-{a:07d}-{b:07d}-{digest}.{ext}"


def _finished_chunks(out: Path, spec: StudySpec, ext: str) -> list[tuple[int, int, Path]]:
    """The chunks of this study in ``out/chunks``; a chunk of another study is an error."""
    found = []
    chunk_dir = out / "chunks"
    if not chunk_dir.is_dir():
        return found
    digest = spec.digest()
    for p in chunk_dir.iterdir():
        match = _CHUNK_RE.match(p.name)
        if not match or match.group(4) != ext:
            continue
        if match.group(3) != digest:
            raise ParameterError(
                f"{p}: a chunk of another study (identity {match.group(3)}, this study "
                f"{digest}); remove it from {chunk_dir}/"
            )
        if p.is_symlink() or not p.is_file():
            raise ParameterError(f"{p}: not a regular file; remove it from {chunk_dir}/")
        a, b = int(match.group(1)), int(match.group(2))
        if not (0 <= a < b <= spec.n):
            raise ParameterError(f"{p}: runs {a}..{b - 1} are outside this study of {spec.n} runs")
        found.append((a, b, p))
    found.sort()
    for (_, b0, p0), (a1, _, p1) in zip(found, found[1:], strict=False):
        if a1 < b0:
            raise ParameterError(f"{p0.name} and {p1.name} overlap; remove one of them")
    return found


def _read_chunk(spec: StudySpec, a: int, b: int, path: Path) -> MonteCarloTable:
    """A chunk read back and checked: its runs, controllers and draws are this study's."""
    try:
        part = read_table(path, spec)
    except (OSError, ValueError, KeyError) as exc:
        raise ParameterError(f"{path}: not a readable chunk ({exc}); remove it") from None
    expected = np.repeat(np.arange(a, b), len(spec.controllers))
    ok = np.array_equal(part["run"], expected) and part.controllers == spec.controllers
    if ok:
        seeds = np.repeat([spec.draw(i).noise_seed for i in range(a, b)], len(spec.controllers))
        ok = np.array_equal(part["noise_seed"], seeds)
    if not ok:
        raise ParameterError(f"{path}: does not hold runs {a}..{b - 1} of this study; remove it")
    return part


def _missing(done: list[tuple[int, int, Path]], n: int, chunk_size: int) -> list[tuple[int, int]]:
    tasks = []
    pos = 0
    for a, b, _ in done + [(n, n, None)]:
        for s in range(pos, a, chunk_size):
            tasks.append((s, min(s + chunk_size, a)))
        pos = max(pos, b)
    return tasks


def _load_manifest(path: Path) -> dict:
    """``study.json`` read and checked field by field (it is input like any other)."""
    try:
        manifest = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise ParameterError(f"{path}: not a Monte Carlo study manifest ({exc})") from None

    def bad(what: str) -> ParameterError:
        return ParameterError(f"{path}: not a Monte Carlo study manifest: {what}")

    if not isinstance(manifest, dict) or not isinstance(manifest.get("study"), dict):
        raise bad("it must be a JSON object with a 'study' object")
    study = manifest["study"]
    if manifest.get("format") not in _FORMATS:
        raise bad(f"'format' = {manifest.get('format')!r}, must be one of {', '.join(_FORMATS)}")
    n = manifest.get("n")
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise bad(f"'n' = {n!r}, must be a whole number >= 1")
    ctrls = study.get("controllers")
    if not isinstance(ctrls, list) or not ctrls or not all(isinstance(c, str) for c in ctrls):
        raise bad(f"'controllers' = {ctrls!r}, must be a list of controller names")
    for key in ("perturb", "slope_range_deg"):
        v = study.get(key)
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise bad(f"{key!r} = {v!r}, must be a number")
    seed = study.get("seed")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise bad(f"'seed' = {seed!r}, must be a whole number >= 0")
    return manifest


def _lock(out: Path):
    """Hold the study folder's lock file; a second study on the same folder is refused."""
    import fcntl

    path = out / _LOCK
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_NOFOLLOW, 0o644)
    except OSError as exc:
        raise ParameterError(f"cannot lock {str(out)!r} ({exc.strerror})") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        raise ParameterError(
            f"{str(out)!r} is in use by another Monte Carlo study (its lock {_LOCK} is held); "
            "wait for it to finish"
        ) from None
    return fd


def _prepare(out: Path, spec: StudySpec, resume: bool, fmt: str) -> tuple[str, int]:
    """Create or check the study folder and take its lock; returns the chunk format
    (``parquet``/``csv``) and the lock's file descriptor."""
    manifest_path = out / "study.json"
    if out.is_symlink() and not out.is_dir():
        raise OutputExistsError(f"output path {str(out)!r} is a link to no folder")
    if out.exists() and not out.is_dir():
        raise OutputExistsError(f"output path {str(out)!r} exists and is not a folder")
    entries = [p.name for p in out.iterdir()] if out.is_dir() else []
    has_files = any(name != _LOCK for name in entries)
    if has_files and not manifest_path.exists():
        raise OutputExistsError(
            f"output folder {str(out)!r} is not empty and holds no study.json; choose another --out"
        )
    if has_files and not resume:
        raise OutputExistsError(
            f"output folder {str(out)!r} holds a study; pass --resume (resume=True) to "
            "continue it, or choose another --out"
        )
    if not has_files:
        if fmt == "auto":
            fmt = "parquet" if _have_pyarrow() else "csv"
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ParameterError(f"cannot create {str(out)!r}: {exc.strerror}") from None
    lock = _lock(out)
    try:
        stored_fmt = _check_stored(out, manifest_path, spec, fmt) if has_files else fmt
        check_subfolder(out, "chunks")
        from mwip._version import VERSION as __version__

        manifest = {"study": spec.identity(), "n": spec.n, "format": stored_fmt,
                    "mwip_version": __version__}  # fmt: skip
        write_file(manifest_path, json.dumps(manifest, indent=2) + "\n")
        write_file(out / "protocol.toml", spec.protocol.to_toml())
        write_file(out / "gains.json", json.dumps(study_gains(spec), indent=2) + "\n")
    except BaseException:
        os.close(lock)
        raise
    return stored_fmt, lock


def _check_stored(out: Path, manifest_path: Path, spec: StudySpec, fmt: str) -> str:
    """The format of the study on disk, after checking that ``spec`` continues it."""
    manifest = _load_manifest(manifest_path)
    stored = manifest["study"]
    wanted = spec.identity()
    diff = [k for k in sorted(set(stored) | set(wanted)) if stored.get(k) != wanted.get(k)]
    if diff:
        details = "; ".join(
            f"{k}: on disk {stored.get(k)!r}, given {wanted.get(k)!r}" for k in diff
        )
        raise ParameterError(
            f"cannot resume {str(out)!r}: the arguments differ from the study on disk "
            f"({details}); give the same arguments or choose another --out"
        )
    if spec.n < manifest["n"]:
        raise ParameterError(
            f"cannot resume {str(out)!r} with n = {spec.n}: it holds a study of "
            f"{manifest['n']} runs, and a study can grow but not shrink"
        )
    stored_fmt = manifest["format"]
    if fmt not in ("auto", stored_fmt):
        raise ParameterError(f"cannot resume {str(out)!r} as {fmt}: its chunks are {stored_fmt}")
    if stored_fmt == "parquet" and not _have_pyarrow():
        raise ParameterError(
            f"{str(out)!r} is a Parquet study and pyarrow is not installed: "
            "pip install 'mwip[parquet]'"
        )
    return stored_fmt


def read_manifest(out: str | Path) -> dict:
    """The arguments of the study in folder ``out``: its ``study.json``'s ``study``
    entries and ``n``, checked."""
    manifest = _load_manifest(Path(out) / "study.json")
    return dict(manifest["study"], n=manifest["n"])


# --------------------------------------------------------------------------------------
# Entry point


def _default_workers() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not on Linux
        return os.cpu_count() or 1


def run(
    n: int,
    controllers: Iterable[str] | str = DEFAULT_CONTROLLERS,
    *,
    perturb: float = 0.2,
    slope_range: float = 0.0,
    seed: int = 0,
    protocol: Protocol | None = None,
    workers: int | None = None,
    executor: str = "threads",
    scheduler: str | None = None,
    out: str | Path | None = None,
    resume: bool = False,
    chunk_size: int | None = None,
    format: str = "auto",
    figure: bool = True,
    progress: Callable[[int, int, str], None] | None = None,
    scheduler_timeout: float = 5.0,
    lost_worker_timeout: float = 30.0,
) -> MonteCarloTable:
    """Run a Monte Carlo robustness study (see the module docstring for the draw).

    Parameters
    ----------
    n : int
        Number of drawn robots; every controller runs on each.
    controllers : names or comma-separated string
        From :data:`mwip.control.catalog.CONTROLLERS`; default the paper's three.
    perturb : float
        p in [0, 1): every parameter scaled by an independent factor in [1 - p, 1 + p).
    slope_range : float
        Slopes uniform in [-slope_range, slope_range] degrees (default 0: flat).
    seed : int
        Study seed, >= 0. The same seed gives the same table bit for bit, whatever the
        workers, chunk size or executor (on machines with the same CPU and libraries).
    protocol : Protocol, optional
        Default :func:`mwip.paper_protocol`; each run uses its own noise seed.
    workers : int, optional
        Local workers (default: the CPUs available); 1 runs in this thread.
    executor : {"threads", "processes"}
        Local pool: threads (the compiled kernel releases the GIL; no start-up cost) or
        processes (spawned; each loads the compiled kernels from numba's cache).
    scheduler : str, optional
        Address of a Dask scheduler (``tcp://HOST:PORT``); chunks go to its workers,
        which need mwip installed. Checked before any work.
    out : path, optional
        Study folder: chunks are written as they finish, then the table, ``summary.md``
        and ``distributions.png``. Without it nothing is written.
    resume : bool
        Continue the study in ``out`` (same arguments required; finished chunks kept).
    chunk_size : int, optional
        Runs per chunk (default: up to 50, at least 4 chunks per worker).
    format : {"auto", "parquet", "csv"}
        Chunk and table format; auto = Parquet if pyarrow is installed, else CSV.
    figure : bool
        Write ``distributions.png`` (with ``out``).
    progress : callable(done, total, message), optional
        Called with the number of finished runs after each chunk.
    scheduler_timeout : float
        Seconds to wait for the Dask scheduler to answer and to have a worker.
    lost_worker_timeout : float
        A Dask cluster left without workers this long stops the study (the finished
        chunks stay saved; resume later).

    Returns
    -------
    MonteCarloTable
        One row per (run, controller), sorted by run.
    """
    spec = StudySpec(
        n=n, controllers=_check_controllers(controllers), perturb=perturb,
        slope_range=slope_range, seed=seed, protocol=protocol or paper_protocol(),
    )  # fmt: skip
    spec.check_memory()
    if executor not in ("threads", "processes"):
        raise ParameterError(f"executor = {executor!r}: choose threads or processes")
    if format not in ("auto", "parquet", "csv"):
        raise ParameterError(f"format = {format!r}: choose auto, parquet or csv")
    if format == "parquet" and not _have_pyarrow():
        raise ParameterError("format = 'parquet' needs pyarrow: pip install 'mwip[parquet]'")
    if workers is not None:
        if scheduler is not None:
            raise ParameterError(
                "give workers or scheduler, not both (the cluster sets the workers)"
            )
        workers = _check_int("workers", workers, 1)
    if chunk_size is not None:
        chunk_size = _check_int("chunk_size", chunk_size, 1)
    if resume and out is None:
        raise ParameterError("resume needs out: the folder of the study to continue")
    client = _connect(scheduler, scheduler_timeout) if scheduler is not None else None
    try:
        if client is not None:
            workers = _dask_threads(client)
        elif workers is None:
            workers = _default_workers()
        if chunk_size is None:
            chunk_size = max(1, min(_CHUNK_MAX, math.ceil(spec.n / (4 * workers))))
        run_tasks = functools.partial(
            _execute, workers=workers, executor=executor, client=client,
            lost_timeout=lost_worker_timeout,
        )  # fmt: skip
        if out is None:
            return _run_in_memory(spec, run_tasks, chunk_size, progress)
        return _run_to_folder(
            spec, Path(out), resume, format, run_tasks, chunk_size, progress, figure
        )
    finally:
        if client is not None:
            client.close()


def _run_in_memory(spec, run_tasks, chunk_size, progress) -> MonteCarloTable:
    tasks = _missing([], spec.n, chunk_size)
    parts: dict[int, MonteCarloTable] = {}
    done = 0

    def on_done(a, b, cols):
        nonlocal done
        parts[a] = MonteCarloTable(cols, spec)
        done += b - a
        if progress is not None:
            progress(done, spec.n, f"runs {a}-{b - 1}")

    run_tasks(spec, tasks, on_done=on_done)
    return _concat([parts[a] for a in sorted(parts)], spec)


def _run_to_folder(
    spec, out, resume, fmt, run_tasks, chunk_size, progress, figure
) -> MonteCarloTable:
    ext, lock = _prepare(out, spec, resume, fmt)
    try:
        return _fill_folder(spec, out, ext, run_tasks, chunk_size, progress, figure)
    finally:
        os.close(lock)


def _fill_folder(spec, out, ext, run_tasks, chunk_size, progress, figure):
    finished = _finished_chunks(out, spec, ext)
    tasks = _missing(finished, spec.n, chunk_size)
    done = sum(b - a for a, b, _ in finished)
    if progress is not None and done:
        progress(done, spec.n, f"{done} runs on disk")
    digest = spec.digest()

    def on_done(a, b, cols):
        nonlocal done
        MonteCarloTable(cols, spec).write(out / "chunks" / _chunk_name(a, b, digest, ext))
        done += b - a
        if progress is not None:
            progress(done, spec.n, f"runs {a}-{b - 1}")

    if tasks:
        run_tasks(spec, tasks, on_done=on_done)
    parts = [_read_chunk(spec, a, b, path) for a, b, path in _finished_chunks(out, spec, ext)]
    table = _concat(parts, spec)
    if len(table) != spec.n * len(spec.controllers):  # pragma: no cover - guarded above
        raise RuntimeError(f"{out}: the chunks do not cover the {spec.n} runs")
    table.write(out / f"runs.{ext}")
    write_file(out / "summary.md", summary_markdown(table))
    if figure:
        plot_distributions(table, out / "distributions.png")
    return table


# --------------------------------------------------------------------------------------
# Summary


class SummaryMetric(NamedTuple):
    """A metric of the summary: its table ``column`` (SI), the ``key`` of its statistics
    in the printed unit (the unit in the name), the printed ``label``, the ``scale`` from
    the column's unit to the printed one, and whether its absolute value is taken."""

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
    """One controller over a study. ``stats[key] = (median, p95)`` in the printed unit
    that the key names (``rms_tilt_deg``, ``saturation_pct``, ...; see
    :data:`SUMMARY_METRICS`), over the runs that did not fail."""

    controller: str
    runs: int
    failed: int  # fell or diverged
    fell: int
    saturated: int  # runs with a wheel at the torque limit at least once
    stats: dict[str, tuple[float, float]]

    @property
    def failure_rate(self) -> float:
        return self.failed / self.runs if self.runs else math.nan

    @property
    def failure_interval(self) -> tuple[float, float]:
        """95% Wilson interval of the failure rate."""
        return _wilson(self.failed, self.runs)


def summarize(table: MonteCarloTable) -> list[ControllerSummary]:
    """Per controller: failure rate, and median and 95th percentile of each metric."""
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
    """The per-controller table alone (Markdown)."""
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


def _base_words(spec: StudySpec) -> str:
    if spec.base is None:
        return "the reference robot"
    return (f"the scenario's robot ({spec.base.plant.total_mass:g} kg, r = "
            f"{spec.base.plant.r:g} m; its whole body scaled)")  # fmt: skip


def _nominal_words(spec: StudySpec) -> str:
    return "the nominal reference robot" if spec.base is None else "the scenario's nominal robot"


def _factory_words(spec: StudySpec) -> str:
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
        words = (f"IMU ({pr.estimator.tilt} tilt estimate), {sens.encoder_cpr} counts/rev "
                 f"encoders on the {shaft}")  # fmt: skip
    if pr.motor is not None:
        words += (f", DC gearmotors (N = {pr.as_built(RobotParams.reference()).gear_ratio:g}) "
                  "driven by voltage through the firmware's torque-to-duty conversion")  # fmt: skip
    if sens.sampling_jitter > 0.0:
        words += (f", sampling jitter {1e6 * sens.sampling_jitter:g} us std "
                  f"({sens.jitter_distribution})")  # fmt: skip
    return words


def summary_markdown(table: MonteCarloTable) -> str:
    """The study summary as Markdown: what was drawn, and the per-controller table."""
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
            f"{PAYLOAD_MASS[0]:g}-{PAYLOAD_MASS[1]:g} kg at {PAYLOAD_HEIGHT[0]:g}-"
            f"{PAYLOAD_HEIGHT[1]:g} m above the axle, slope uniform in {slope}, facing uphill. "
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


# --------------------------------------------------------------------------------------
# Figure


def plot_distributions(table: MonteCarloTable, path: str | Path) -> Path:
    """Write the figure of the study's distributions and failure rates
    (:func:`mwip.viz.figures.distributions_figure`, from :func:`summarize` and the per-run values
    of the runs that did not fail)."""
    from mwip.viz import figures as plots

    ok = table["status"] == STATUS_COMPLETED
    values = {}
    for m in SUMMARY_METRICS[:5]:
        per = {}
        for name in table.controllers:
            v = table[m.column][ok & (table["controller"] == name)] * m.scale
            per[name] = np.abs(v) if m.absolute else v
        values[m.key] = per
    title = None
    spec = table.spec
    if spec is not None:
        slope = f"slope \u00b1{spec.slope_range:g} deg" if spec.slope_range > 0 else "flat"
        title = (
            f"Monte Carlo: {spec.n} robots, parameters x [{1 - spec.perturb:g}, "
            f"{1 + spec.perturb:g}], payload {PAYLOAD_MASS[0]:g}-{PAYLOAD_MASS[1]:g} kg, "
            f"{slope}, seed {spec.seed}"
        )
    labels = {m.key: m.label for m in SUMMARY_METRICS}
    return plots.distributions_figure(summarize(table), values, path, labels=labels, title=title)


def saved_run_count(out: str | Path) -> int:
    """Number of finished runs saved in the chunks of the study folder ``out``."""
    chunks = Path(out) / "chunks"
    if not chunks.is_dir():
        return 0
    ranges = [m.groups()[:2] for m in map(_CHUNK_RE.match, (p.name for p in chunks.iterdir())) if m]
    return sum(int(b) - int(a) for a, b in ranges)
