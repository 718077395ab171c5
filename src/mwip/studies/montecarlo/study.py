"""The Monte Carlo study's driver, and the study's figure.

:func:`run` runs a :class:`MonteCarloSpec`, in memory or into a study folder;
:func:`plot_distributions` draws the figure.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

from mwip._files import mark_complete, write_file
from mwip.errors import ParameterError
from mwip.studies.montecarlo.execute import ChunkPool, Execution
from mwip.studies.montecarlo.spec import MonteCarloSpec
from mwip.studies.montecarlo.store import (
    check_format,
    chunk_name,
    finished_chunks,
    missing_tasks,
    prepare_folder,
    read_chunk,
)
from mwip.studies.montecarlo.summary import (
    SUMMARY_METRICS,
    distribution_values,
    distributions_title,
    summarize,
    summary_markdown,
)
from mwip.studies.montecarlo.table import MonteCarloTable, check_table_fits, concat_tables

__all__ = ["run", "plot_distributions"]

#: ``progress(done, total, message)``: finished runs of the study.
Progress = Callable[[int, int, str], None]


def run(
    spec: MonteCarloSpec,
    *,
    execution: Execution | None = None,
    out: str | Path | None = None,
    resume: bool = False,
    format: str = "auto",
    figure: bool = True,
    progress: Progress | None = None,
) -> MonteCarloTable:
    """Run a Monte Carlo robustness study (:mod:`mwip.studies.montecarlo`).

    Parameters
    ----------
    spec : MonteCarloSpec
        The study: runs, controllers, perturbation, slopes, seed and protocol.
    execution : Execution, optional
        Where the runs execute (default: a thread pool over the CPUs available); the
        table is the same bit for bit whatever it is.
    out : path, optional
        Study folder (:mod:`mwip.studies.montecarlo.store`): chunks are written as they
        finish, then the table ``runs.<ext>``, ``summary.md`` and ``distributions.png``;
        until the last is written the folder holds an ``INCOMPLETE`` file.
        Without it nothing is written.
    resume : bool
        Continue the study in ``out`` (same spec required, ``n`` may grow; finished
        chunks kept).
    format : {"auto", "parquet", "csv"}
        Chunk and table format; auto = Parquet if pyarrow is installed, else CSV.
    figure : bool
        Write ``distributions.png`` (with ``out``).
    progress : callable(done, total, message), optional
        Called with the number of finished runs after each chunk.

    Returns
    -------
    MonteCarloTable
        One row per (run, controller), sorted by run.
    """
    if not isinstance(spec, MonteCarloSpec):
        raise ParameterError(f"spec must be a MonteCarloSpec, got {type(spec).__name__}")
    check_table_fits(spec)
    check_format(format)
    if resume and out is None:
        raise ParameterError("resume needs out: the folder of the study to continue")
    with ChunkPool(execution if execution is not None else Execution()) as pool:
        if out is None:
            return _run_in_memory(spec, pool, progress)
        return _run_to_folder(spec, pool, Path(out), resume, format, figure, progress)


def _run_in_memory(spec: MonteCarloSpec, pool: ChunkPool, progress) -> MonteCarloTable:
    tasks = missing_tasks([], spec.n, pool.chunk_size(spec.n))
    parts: dict[int, MonteCarloTable] = {}
    done = 0

    def on_done(a, b, cols):
        nonlocal done
        parts[a] = MonteCarloTable(cols, spec)
        done += b - a
        if progress is not None:
            progress(done, spec.n, f"runs {a}-{b - 1}")

    pool.run(spec, tasks, on_done)
    return concat_tables([parts[a] for a in sorted(parts)], spec)


def _run_to_folder(spec, pool, out: Path, resume, fmt, figure, progress) -> MonteCarloTable:
    ext, lock = prepare_folder(out, spec, resume, fmt)
    try:
        return _fill_folder(spec, pool, out, ext, figure, progress)
    finally:
        os.close(lock)


def _fill_folder(spec, pool, out: Path, ext: str, figure, progress) -> MonteCarloTable:
    finished = finished_chunks(out, spec, ext)
    tasks = missing_tasks(finished, spec.n, pool.chunk_size(spec.n))
    done = sum(b - a for a, b, _ in finished)
    if progress is not None and done:
        progress(done, spec.n, f"{done} runs on disk")
    digest = spec.digest()

    def on_done(a, b, cols):
        nonlocal done
        MonteCarloTable(cols, spec).write(out / "chunks" / chunk_name(a, b, digest, ext))
        done += b - a
        if progress is not None:
            progress(done, spec.n, f"runs {a}-{b - 1}")

    if tasks:
        pool.run(spec, tasks, on_done)
    parts = [read_chunk(spec, a, b, path) for a, b, path in finished_chunks(out, spec, ext)]
    table = concat_tables(parts, spec)
    if len(table) != spec.n * len(spec.controllers):  # pragma: no cover - guarded above
        raise RuntimeError(f"{out}: the chunks do not cover the {spec.n} runs")
    table.write(out / f"runs.{ext}")
    write_file(out / "summary.md", summary_markdown(table))
    if figure:
        plot_distributions(table, out / "distributions.png")
    mark_complete(out)
    return table


def plot_distributions(table: MonteCarloTable, path: str | Path) -> Path:
    """Write the figure of the study's distributions and failure rates.

    The figure is :func:`mwip.viz.figures.distributions_figure`'s, from :func:`summarize`
    and the per-run values of the runs that did not fail (:func:`distribution_values`).

    Parameters
    ----------
    table : MonteCarloTable
        The study's table.
    path : path
        The PNG file to write.

    Returns
    -------
    Path
        The file written.
    """
    from mwip.viz.figures import distributions_figure

    labels = {m.key: m.label for m in SUMMARY_METRICS}
    return distributions_figure(summarize(table), distribution_values(table), path,
                                labels=labels, title=distributions_title(table.spec))  # fmt: skip
