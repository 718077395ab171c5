"""The table of a Monte Carlo study: one row per (run, controller), and its files.

Columns (:data:`SCHEMA`; SI units, radians):

====================  =========================================================
``run``               run index
``controller``        controller name
``noise_seed``        sensor-noise seed of the run
``slope_deg``         ground slope (deg), > 0 uphill
``payload_mass_kg``   payload (kg); ``payload_height_m``: its height (m)
``f_<field>``         factor of each perturbed parameter (chassis for body fields)
``plant_<field>``     the true plant's parameter (RobotParams, SI; body incl. payload)
``status``            ``completed``, ``fell`` or ``diverged``
``fell``              the robot fell; ``saturated``: a wheel reached the torque limit
``rms_tilt_rad``      the metrics of :func:`mwip.run_metrics`: ``rms_yaw_rad``,
                      ``peak_tilt_rad``, ``rms_torque_Nm``, ``final_speed_mps``,
                      ``distance_m``, ``saturation_frac`` (fraction of samples at the
                      limit), ``duration_s`` (simulated time before the end or the fall)
====================  =========================================================

A table is written as Parquet (with pyarrow) or CSV (floats with ``repr``, so reading it
back is exact either way).
"""

from __future__ import annotations

import csv
import io
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mwip._files import INCOMPLETE, is_incomplete, save_with, write_file
from mwip.errors import ParameterError, ResourceError
from mwip.sim.inputs import memory_limit
from mwip.studies.montecarlo.draws import PERTURBED
from mwip.studies.montecarlo.spec import MonteCarloSpec

__all__ = ["MonteCarloTable", "read_table", "concat_tables", "check_table_fits",
           "have_pyarrow", "SCHEMA", "METRIC_TO_COLUMN"]  # fmt: skip

_INT, _FLOAT, _BOOL, _STR = "int", "float", "bool", "str"
#: The columns, in order, with their kinds.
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
#: The table column of each metric of :data:`mwip.sim.batch.METRIC_COLUMNS` but status.
METRIC_TO_COLUMN = {
    "rms_tilt": "rms_tilt_rad",
    "rms_yaw": "rms_yaw_rad",
    "peak_tilt": "peak_tilt_rad",
    "rms_torque": "rms_torque_Nm",
    "final_speed": "final_speed_mps",
    "distance": "distance_m",
    "saturation": "saturation_frac",
    "duration": "duration_s",
}


def check_table_fits(spec: MonteCarloSpec) -> None:
    """Refuse a study whose table would not fit in memory (a ResourceError).

    The limit is :func:`mwip.sim.inputs.memory_limit`'s.
    """
    need, limit = spec.n * len(spec.controllers) * _ROW_BYTES, memory_limit()
    if need > limit:
        most = limit // (len(spec.controllers) * _ROW_BYTES)
        raise ResourceError(
            f"n = {spec.n}: {spec.n} runs x {len(spec.controllers)} controllers would need "
            f"about {need / 2**30:.3g} GiB for the table, more than the {limit / 2**30:.3g}"
            f" GiB allowed (half the memory, or MWIP_MAX_MEMORY); at most n = {most}"
        )


def _column(values, kind: str) -> np.ndarray:
    if kind == _STR:
        return np.asarray([str(v) for v in values], dtype=np.str_)
    return np.asarray(values, dtype=_NUMPY[kind])


@dataclass(frozen=True, eq=False)
class MonteCarloTable:
    """One row per (run, controller), sorted by run then by the study's controller order.

    ``table["rms_tilt_rad"]`` is a column; :meth:`where` selects rows.

    Parameters
    ----------
    columns : dict of str to array
        The columns of :data:`SCHEMA` (by name; converted to its numpy types), of one
        length; other keys are dropped.
    spec : MonteCarloSpec, optional
        The study the rows belong to.
    """

    columns: dict[str, np.ndarray]
    spec: MonteCarloSpec | None = None

    def __post_init__(self) -> None:
        missing = [n for n, _ in SCHEMA if n not in self.columns]
        if missing:
            raise ParameterError(f"MonteCarloTable: missing column(s) {', '.join(missing)}")
        cols = {n: _column(self.columns[n], kind) for n, kind in SCHEMA}
        lengths = {len(v) for v in cols.values()}
        if len(lengths) > 1:
            raise ParameterError(f"MonteCarloTable: columns of different lengths {sorted(lengths)}")
        object.__setattr__(self, "columns", cols)

    def __len__(self) -> int:
        return len(self.columns["run"])

    def __getitem__(self, name: str) -> np.ndarray:
        return self.columns[name]

    @property
    def names(self) -> tuple[str, ...]:
        """The column names, in :data:`SCHEMA` order."""
        return tuple(self.columns)

    @property
    def controllers(self) -> tuple[str, ...]:
        """The controllers: the study's, else those of the rows in order of appearance."""
        if self.spec is not None:
            return self.spec.controllers
        return tuple(dict.fromkeys(self.columns["controller"].tolist()))

    def where(self, mask) -> MonteCarloTable:
        """Return the rows that ``mask`` (a boolean array, one entry a row) selects."""
        mask = np.asarray(mask)
        return MonteCarloTable({n: v[mask] for n, v in self.columns.items()}, self.spec)

    def for_controller(self, name: str) -> MonteCarloTable:
        """Return the rows of controller ``name``."""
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
        """Return the rows as dicts of Python values."""
        lists = {n: v.tolist() for n, v in self.columns.items()}
        return [dict(zip(lists, vals, strict=True)) for vals in zip(*lists.values(), strict=True)]

    def to_pandas(self):
        """Return the table as a pandas DataFrame (needs pandas)."""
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
        """Return the table as CSV text; floats with ``repr`` so that reading it back is exact."""
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(self.names)
        lists = [v.tolist() for v in self.columns.values()]
        for vals in zip(*lists, strict=True):
            w.writerow([repr(v) if isinstance(v, float) else v for v in vals])
        return buf.getvalue()


def _parse_bool(text: str) -> bool:
    if text not in ("True", "False"):
        raise ParameterError(f"not a boolean: {text!r}")
    return text == "True"


def read_table(path: str | Path, spec: MonteCarloSpec | None = None) -> MonteCarloTable:
    """Read a table written by :meth:`MonteCarloTable.write` (or a study folder's).

    Parameters
    ----------
    path : path
        A ``.parquet`` or ``.csv`` file, or a study folder (its ``runs.parquet`` or
        ``runs.csv``); a folder whose ``INCOMPLETE`` file says its tables do not cover
        the study is refused (resume it first, or read the file by its name).
    spec : MonteCarloSpec, optional
        The study the rows belong to.

    Returns
    -------
    MonteCarloTable
        The table as written, bit for bit.
    """
    path = Path(path)
    if path.is_dir() and is_incomplete(path):
        raise ParameterError(
            f"{str(path)!r}: the study is not finished (its {INCOMPLETE} file says so), so "
            f"its tables do not cover it; continue it: mwip montecarlo --out {path} --resume"
        )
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
    parse: dict[str, Callable[[str], object]] = {
        _INT: int, _FLOAT: float, _BOOL: _parse_bool, _STR: str,
    }  # fmt: skip
    cols = {}
    for name, values in zip(header, raw, strict=True):
        kind = _KINDS.get(name)
        if kind is None:
            raise ParameterError(f"{path}: unknown column {name!r}")
        cols[name] = [parse[kind](v) for v in values]
    return MonteCarloTable(cols, spec)


def have_pyarrow() -> bool:
    """Whether pyarrow (and its Parquet module) can be imported."""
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


def concat_tables(
    tables: Sequence[MonteCarloTable], spec: MonteCarloSpec | None
) -> MonteCarloTable:
    """Return the rows of ``tables`` one after the other, as a table of ``spec``."""
    cols = {n: np.concatenate([t.columns[n] for t in tables]) for n, _ in SCHEMA}
    return MonteCarloTable(cols, spec)
