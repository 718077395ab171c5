"""Where a Monte Carlo study's chunks run: this thread, a local pool, or a Dask cluster.

:class:`Execution` says how (validated on construction); :class:`ChunkPool` opens it (a
Dask client is connected, and checked, before any work) and runs a list of chunks,
handing each finished one back in the calling thread. The executor never changes a
number: every run draws from its own seed (:mod:`mwip.studies.montecarlo.draws`).
Threads suit the compiled kernel, which releases the GIL; processes are spawned and load
the kernels from numba's cache.
"""

from __future__ import annotations

import math
import os
import socket
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from urllib.parse import urlsplit

import numpy as np

from mwip._validate import real_number, whole_number
from mwip.errors import ParameterError, SchedulerError
from mwip.studies.montecarlo.chunk import run_chunk
from mwip.studies.montecarlo.spec import MonteCarloSpec

__all__ = ["Execution", "ChunkPool", "CHUNK_MAX", "EXECUTORS"]

#: Local pools.
EXECUTORS = ("threads", "processes")
#: Largest default chunk (runs).
CHUNK_MAX = 50

#: ``on_done(start, stop, columns)``: a finished chunk, called in the study's thread.
OnDone = Callable[[int, int, dict[str, np.ndarray]], None]


@dataclass(frozen=True)
class Execution:
    """How a study's runs execute: none of it changes a number of the table.

    Parameters
    ----------
    workers : int, optional
        Local workers (default: the CPUs available); 1 runs in this thread.
    executor : {"threads", "processes"}
        Local pool: threads (the compiled kernel releases the GIL; no start-up cost) or
        processes (spawned; each loads the compiled kernels from numba's cache).
    scheduler : str, optional
        Address of a Dask scheduler (``tcp://HOST:PORT``); chunks go to its workers,
        which need mwip installed. Checked before any work. Not with ``workers``.
    chunk_size : int, optional
        Runs per chunk (default: up to 50, at least 4 chunks per worker).
    scheduler_timeout : float
        Seconds to wait for the Dask scheduler to answer and to have a worker.
    lost_worker_timeout : float
        A Dask cluster left without workers this long (s) stops the study (the finished
        chunks stay saved; resume later).
    """

    workers: int | None = None
    executor: str = "threads"
    scheduler: str | None = None
    chunk_size: int | None = None
    scheduler_timeout: float = 5.0  # s
    lost_worker_timeout: float = 30.0  # s

    def __post_init__(self) -> None:
        if self.executor not in EXECUTORS:
            raise ParameterError(f"executor = {self.executor!r}: choose threads or processes")
        if self.workers is not None and self.scheduler is not None:
            raise ParameterError(
                "give workers or scheduler, not both (the cluster sets the workers)"
            )
        for name in ("workers", "chunk_size"):
            if getattr(self, name) is not None:
                count = whole_number("", name, getattr(self, name), minimum=1)
                object.__setattr__(self, name, count)
        for name in ("scheduler_timeout", "lost_worker_timeout"):
            seconds = real_number("", name, getattr(self, name), lo=0.0, lo_open=True, unit="s")
            object.__setattr__(self, name, seconds)


def _default_workers() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not on Linux
        return os.cpu_count() or 1


class ChunkPool:
    """An open :class:`Execution`, ready to run chunks: the workers known.

    A Dask client is connected for a scheduler. Use it as a context manager; closing it
    closes the client.

    Parameters
    ----------
    execution : Execution
        How the chunks run; a Dask scheduler is connected to (and checked) here.
    """

    def __init__(self, execution: Execution):
        if not isinstance(execution, Execution):
            raise ParameterError(f"execution must be an Execution, got {type(execution).__name__}")
        self.execution = execution
        self.client = None
        if execution.scheduler is not None:
            self.client = _connect(execution.scheduler, execution.scheduler_timeout)
            self.workers = _dask_threads(self.client)
        else:
            self.workers = execution.workers or _default_workers()

    def __enter__(self) -> ChunkPool:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Close the Dask client, if any (a local pool lives only while :meth:`run` runs)."""
        if self.client is not None:
            self.client.close()
            self.client = None

    def chunk_size(self, n: int) -> int:
        """Return the runs per chunk for a study of ``n`` runs.

        The execution's chunk size, else up to :data:`CHUNK_MAX` with at least 4 chunks
        per worker.
        """
        if self.execution.chunk_size is not None:
            return self.execution.chunk_size
        return max(1, min(CHUNK_MAX, math.ceil(n / (4 * self.workers))))

    def run(self, spec: MonteCarloSpec, tasks: Sequence[tuple[int, int]], on_done: OnDone) -> None:
        """Run ``tasks`` ((start, stop) pairs); call ``on_done`` in this thread as each ends."""
        if self.client is not None:
            _run_on_dask(spec, tasks, self.client, on_done, self.execution.lost_worker_timeout)
            return
        if self.workers == 1:
            for a, b in tasks:
                on_done(a, b, run_chunk(spec, a, b))
            return
        import concurrent.futures as cf

        pool: cf.Executor
        if self.execution.executor == "threads":
            pool = cf.ThreadPoolExecutor(max_workers=self.workers, thread_name_prefix="mwip-mc")
        else:
            import multiprocessing

            pool = cf.ProcessPoolExecutor(
                max_workers=self.workers, mp_context=multiprocessing.get_context("spawn")
            )
        try:
            futures = {pool.submit(run_chunk, spec, a, b): (a, b) for a, b in tasks}
            for future in cf.as_completed(futures):
                a, b = futures[future]
                on_done(a, b, future.result())
        finally:
            pool.shutdown(wait=False, cancel_futures=True)


# --------------------------------------------------------------------------------------
# Dask


def _connect(address: str, timeout: float):
    """Connect a Dask client to ``address``, or raise a SchedulerError that says why not."""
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
        error = box["error"]
        raise SchedulerError(
            f"scheduler {address!r}: no Dask scheduler answered within {timeout:g} s "
            f"({type(error).__name__}: {error})"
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


def _run_on_dask(spec, tasks, client, on_done: OnDone, lost_timeout: float) -> None:
    """Run the tasks on a Dask cluster.

    A cluster that has had no worker for ``lost_timeout`` seconds, or a task whose
    workers keep dying, stops the study with a SchedulerError (the chunks already
    finished are saved by ``on_done``).

    A finished task's result lives on its worker until it is fetched, so a worker that
    dies can take a "done" result with it and the task becomes pending again: every wait,
    fetching included, is bounded and followed by a look at the workers.
    """
    import distributed

    futures = {client.submit(run_chunk, spec, a, b, pure=False): (a, b) for a, b in tasks}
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
