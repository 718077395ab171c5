"""Running a chunk of a Monte Carlo study: runs ``start..stop-1`` with every controller.

Built-in and compiled controllers (:class:`mwip.control.CompiledController`,
:class:`mwip.control.numba_controller.NumbaController`) run in the compiled batch kernel
(:mod:`mwip.sim.batch`), which runs the simulator's own loop and returns only metrics;
Python controllers run through :func:`mwip.simulate` and :func:`mwip.run_metrics`; a
factory that returns a compiled controller runs it in the batch kernel, one run at a
time. The result is the table's columns for the chunk's rows. With the spec's ``lanes``
the built-in controllers' batches run with the plant in SIMD lanes
(:func:`mwip.sim.batch.run_batch_lanes`).
"""

from __future__ import annotations

import math

import numpy as np

from mwip.control.base import CompiledController
from mwip.control.numba_controller import NumbaController
from mwip.errors import ParameterError
from mwip.sim import batch as _batch
from mwip.sim.inputs import act_config, batch_runs
from mwip.sim.loop import unwrap_drive
from mwip.sim.protocol import Protocol
from mwip.sim.scenario import Scenario
from mwip.sim.slots import STATUS_NAMES
from mwip.studies.montecarlo.draws import PERTURBED
from mwip.studies.montecarlo.spec import MonteCarloSpec
from mwip.studies.montecarlo.table import METRIC_TO_COLUMN, SCHEMA

__all__ = ["run_chunk"]


def run_chunk(spec: MonteCarloSpec, start: int, stop: int) -> dict[str, np.ndarray]:
    """Run runs ``start..stop-1`` of a study with every controller.

    Parameters
    ----------
    spec : MonteCarloSpec
        The study.
    start, stop : int
        The first run and one past the last.

    Returns
    -------
    dict of str to ndarray
        The table's columns (:data:`~mwip.studies.montecarlo.table.SCHEMA`) for those
        runs, run-major: run ``start`` with every controller, then ``start + 1``, ...
    """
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
            _batch_metrics(controller, scenarios[0], shared, runs, metrics[ci], lanes=spec.lanes)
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
    for metric, column in METRIC_TO_COLUMN.items():
        cols[column] = flat[:, _batch.METRIC_COLUMNS.index(metric)].copy()
    return {n: cols[n] for n, _ in SCHEMA}


def _batch_metrics(controller, scenario, shared, runs, out, *, name=None, protocol=None,
                   lanes=False) -> bool:  # fmt: skip
    """Write the metrics of ``runs`` with ``controller`` from the compiled batch into ``out``.

    Returns True; False, writing nothing, for a controller written in Python. A
    :class:`~mwip.control.motor_drive.VoltageDrive` runs its torque controller with its
    nominal motor in the loop, as :func:`mwip.simulate` does. With ``name``, the
    controller's sampling period is checked against ``protocol``'s first. With ``lanes``
    a built-in controller runs in :func:`mwip.sim.batch.run_batch_lanes`.
    """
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
    elif lanes:
        _batch.run_batch_lanes(runs, L, inner.config, out)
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
    """Run a Python controller once through :func:`mwip.simulate` and :func:`mwip.run_metrics`.

    The metrics are written into ``out`` in :data:`mwip.sim.batch.METRIC_COLUMNS` order.
    """
    from mwip.sim.loop import simulate
    from mwip.sim.metrics import run_metrics

    rm = run_metrics(simulate(controller, scenario))
    out[_batch.O_STATUS] = STATUS_NAMES.index(rm.status)
    for metric in _batch.METRIC_COLUMNS[1:]:
        out[_batch.METRIC_COLUMNS.index(metric)] = getattr(rm, metric)
