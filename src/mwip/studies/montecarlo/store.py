"""The study folder: chunks written as they finish, so that a study can be resumed.

::

    study.json                 the study (:meth:`MonteCarloSpec.manifest`; checked on resume)
    protocol.toml              the protocol and base robot, as a scenario file
    gains.json                 each controller's gains as designed on the nominal robot
    chunks/runs-<a>-<b>-<digest>.<ext>
                               runs a..b-1 (Parquet with pyarrow, else CSV); the digest
                               is the study's (:meth:`MonteCarloSpec.digest`)
    .lock                      held while a study runs on the folder
    INCOMPLETE                 present while the tables do not cover study.json's runs
    runs.<ext>, summary.md, distributions.png
                               the tables of the whole study, written last

A folder is created for one study; resuming it follows the rule of every resumable study
(:mod:`mwip.studies._resume`: the same identity, and a study can grow its number of runs,
never shrink), and every chunk read back is checked against the study's draws. The folder
always says whether its tables are complete: ``INCOMPLETE`` is written before
``study.json`` is (so before a study grows) and removed only after the last table is
written, and ``summary.md`` states the number of runs it covers. Files are written
atomically and links planted in the folder are replaced, not followed (:mod:`mwip._files`).
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import numpy as np

from mwip._files import check_subfolder, is_incomplete, mark_incomplete, write_file
from mwip.errors import OutputExistsError, ParameterError
from mwip.studies._resume import check_continues, holds_a_study
from mwip.studies.montecarlo.draws import DRAW_RANGES
from mwip.studies.montecarlo.spec import FORMATS, MonteCarloSpec, load_manifest, study_gains
from mwip.studies.montecarlo.table import MonteCarloTable, have_pyarrow, read_table

__all__ = ["check_format", "prepare_folder", "finished_chunks", "missing_tasks", "read_chunk",
           "chunk_name", "saved_run_count", "LOCK", "RESUME_OPTIONS"]  # fmt: skip

_CHUNK_RE = re.compile(r"^runs-(\d{7,})-(\d{7,})-([0-9a-f]{12})\.(parquet|csv)$")
#: The folder's lock file.
LOCK = ".lock"
#: The ``mwip montecarlo`` option of each key of the study's identity, named when a resume
#: is refused.
RESUME_OPTIONS = {"n": "--n", "controllers": "--controllers", "seed": "--seed",
                  "protocol": "--scenario", "gains": "--gain", "controller_defs": "--controllers",
                  "lanes": "--lanes",
                  **{r.key: r.option for r in DRAW_RANGES}}  # fmt: skip


def check_format(fmt: str) -> None:
    """Refuse a table format other than auto, parquet (with pyarrow installed) or csv."""
    if fmt not in ("auto", *FORMATS):
        raise ParameterError(f"format = {fmt!r}: choose auto, parquet or csv")
    if fmt == "parquet" and not have_pyarrow():
        raise ParameterError("format = 'parquet' needs pyarrow: pip install 'mwip[parquet]'")


def chunk_name(a: int, b: int, digest: str, ext: str) -> str:
    """Return the file name of the chunk of runs ``a..b-1`` of the study ``digest``, in ``ext``."""
    return f"runs-{a:07d}-{b:07d}-{digest}.{ext}"


def finished_chunks(out: Path, spec: MonteCarloSpec, ext: str) -> list[tuple[int, int, Path]]:
    """List the chunks of this study in ``out/chunks``.

    Parameters
    ----------
    out : Path
        The study folder.
    spec : MonteCarloSpec
        The study; a chunk of another study (another digest), a chunk outside its runs or
        two chunks that overlap are errors (:class:`~mwip.errors.ParameterError`).
    ext : {"parquet", "csv"}
        The study's chunk format; files of the other are ignored.

    Returns
    -------
    list of (int, int, Path)
        ``(a, b, path)`` of each chunk of runs ``a..b-1``, sorted by ``a``.
    """
    found: list[tuple[int, int, Path]] = []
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


def read_chunk(spec: MonteCarloSpec, a: int, b: int, path: Path) -> MonteCarloTable:
    """Read a chunk back and check that its runs, controllers and draws are this study's.

    Parameters
    ----------
    spec : MonteCarloSpec
        The study.
    a, b : int
        The runs ``a..b-1`` the chunk must hold.
    path : Path
        The chunk file.

    Returns
    -------
    MonteCarloTable
        The chunk's rows; an unreadable or foreign chunk raises
        :class:`~mwip.errors.ParameterError`.
    """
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


def missing_tasks(
    done: list[tuple[int, int, Path]], n: int, chunk_size: int
) -> list[tuple[int, int]]:
    """Return the chunks still to run: those that cover the runs outside ``done``.

    Parameters
    ----------
    done : list of (int, int, Path)
        The finished chunks (:func:`finished_chunks`), sorted.
    n : int
        Runs of the study: ``0..n-1``.
    chunk_size : int
        Largest number of runs in a chunk.

    Returns
    -------
    list of (int, int)
        The ``(start, stop)`` of each chunk, in order.
    """
    tasks = []
    pos = 0
    for a, b, _ in done + [(n, n, None)]:
        for s in range(pos, a, chunk_size):
            tasks.append((s, min(s + chunk_size, a)))
        pos = max(pos, b)
    return tasks


def _lock(out: Path) -> int:
    """Hold the study folder's lock file; a second study on the same folder is refused."""
    import fcntl

    path = out / LOCK
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_NOFOLLOW, 0o644)
    except OSError as exc:
        raise ParameterError(f"cannot lock {str(out)!r} ({exc.strerror})") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        raise ParameterError(
            f"{str(out)!r} is in use by another Monte Carlo study (its lock {LOCK} is held); "
            "wait for it to finish"
        ) from None
    return fd


def prepare_folder(out: Path, spec: MonteCarloSpec, resume: bool, fmt: str) -> tuple[str, int]:
    """Create or check the study folder and take its lock.

    Writes ``study.json``, ``protocol.toml`` and ``gains.json``.

    Parameters
    ----------
    out : Path
        The study folder: new or empty, or (with ``resume``) one that holds this study.
    spec : MonteCarloSpec
        The study; resuming needs the same identity and no fewer runs.
    resume : bool
        Continue the study in ``out``.
    fmt : {"auto", "parquet", "csv"}
        Chunk format of a new study (auto: Parquet with pyarrow, else CSV); a resumed
        study keeps its own (another is refused).

    Returns
    -------
    fmt : str
        The chunk format, ``parquet`` or ``csv``.
    lock : int
        The lock's file descriptor; close it to release the lock.
    """
    manifest_path = out / "study.json"
    if out.is_symlink() and not out.is_dir():
        raise OutputExistsError(f"output path {str(out)!r} is a link to no folder")
    if out.exists() and not out.is_dir():
        raise OutputExistsError(f"output path {str(out)!r} exists and is not a folder")
    entries = [p.name for p in out.iterdir()] if out.is_dir() else []
    has_files = any(name != LOCK for name in entries)
    if has_files and not manifest_path.exists():
        raise OutputExistsError(
            f"output folder {str(out)!r} is not empty and holds no study.json; choose another --out"
        )
    if has_files and not resume:
        raise holds_a_study(out)
    if not has_files:
        if fmt == "auto":
            fmt = "parquet" if have_pyarrow() else "csv"
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ParameterError(f"cannot create {str(out)!r}: {exc.strerror}") from None
    lock = _lock(out)
    try:
        stored_fmt = _check_stored(out, manifest_path, spec, fmt) if has_files else fmt
        check_subfolder(out, "chunks")
        mark_incomplete(out, _incomplete_text(out, spec, stored_fmt))
        write_file(manifest_path, json.dumps(spec.manifest(stored_fmt), indent=2) + "\n")
        write_file(out / "protocol.toml", spec.protocol.to_toml())
        write_file(out / "gains.json", json.dumps(study_gains(spec), indent=2) + "\n")
    except BaseException:
        os.close(lock)
        raise
    return stored_fmt, lock


def _check_stored(out: Path, manifest_path: Path, spec: MonteCarloSpec, fmt: str) -> str:
    """Return the format of the study on disk, after checking that ``spec`` continues it."""
    manifest = load_manifest(manifest_path)
    check_continues(out, manifest["study"] | {"n": manifest["n"]},
                    spec.identity() | {"n": spec.n}, budget="n",
                    options=RESUME_OPTIONS)  # fmt: skip
    stored_fmt = manifest["format"]
    if fmt not in ("auto", stored_fmt):
        raise ParameterError(f"cannot resume {str(out)!r} as {fmt}: its chunks are {stored_fmt}")
    if stored_fmt == "parquet" and not have_pyarrow():
        raise ParameterError(
            f"{str(out)!r} is a Parquet study and pyarrow is not installed: "
            "pip install 'mwip[parquet]'"
        )
    return stored_fmt


def _incomplete_text(out: Path, spec: MonteCarloSpec, ext: str) -> str:
    """Return what ``INCOMPLETE`` says while the study ``spec`` is written into ``out``."""
    tables = [name for name in (f"runs.{ext}", "summary.md", "distributions.png")
              if (out / name).exists()]  # fmt: skip
    if not tables:
        held = "Its tables are not written yet."
    elif is_incomplete(out):  # an interrupted run left them: they are already stale
        held = f"{', '.join(tables)} are left from an earlier state of the study."
    else:
        held = (f"{', '.join(tables)} cover the {load_manifest(out / 'study.json')['n']} runs "
                "the study had before it was resumed.")  # fmt: skip
    return (
        f"This Monte Carlo study of {spec.n} runs (study.json) is not finished: its "
        f"finished runs are saved in chunks/. {held}\n"
        f"Continue it: mwip montecarlo --out {out} --resume"
    )


def saved_run_count(out: str | Path) -> int:
    """Count the finished runs saved in the chunks of the study folder ``out``."""
    chunks = Path(out) / "chunks"
    if not chunks.is_dir():
        return 0
    ranges = [m.groups()[:2] for m in map(_CHUNK_RE.match, (p.name for p in chunks.iterdir())) if m]
    return sum(int(b) - int(a) for a, b in ranges)
