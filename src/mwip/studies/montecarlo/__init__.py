"""Monte Carlo robustness study: many robots that differ from the design model.

A study is a :class:`MonteCarloSpec` (validated, frozen): ``n`` robots drawn around the
reference robot or the protocol's ``[robot]`` (:mod:`~mwip.studies.montecarlo.draws`:
every parameter but g scaled by a factor in [1 - p, 1 + p), a payload, a slope, a noise
seed, each run from its own random stream; every range an argument, :data:`DRAW_RANGES`),
the controllers, the seed and the protocol.
:func:`run` runs every controller on every drawn plant (the same draws for all) under the
protocol (default :func:`mwip.paper_protocol`) with the run's own noise seed, and returns
a :class:`MonteCarloTable`, one row per run and controller
(:mod:`~mwip.studies.montecarlo.table`)::

    from mwip.studies import montecarlo as mc

    spec = mc.MonteCarloSpec(n=1000, controllers=("lqr-paper", "dsc", "dscndo"), seed=0)
    table = mc.run(spec, execution=mc.Execution(workers=4), out="mc_study")
    print(mc.summary_markdown(table))

Controllers are given as built-in names, designed on the NOMINAL robot
(:func:`mwip.sim.protocol.make_controller`), controller objects, or ``(name, factory)``
pairs called with each drawn robot's own parameters (:mod:`mwip.studies.entries`).
Built-in and compiled controllers (:class:`mwip.control.CompiledController`) run in the
compiled batch kernel (:mod:`mwip.sim.batch`), which runs the simulator's own loop and
returns only metrics; Python controllers run through :func:`mwip.simulate` and
:func:`mwip.run_metrics` in the same pool (:mod:`~mwip.studies.montecarlo.chunk`).

Chunks of runs go to this thread, a local thread pool (the kernel releases the GIL), a
local process pool, or a Dask cluster (:class:`Execution`,
:mod:`~mwip.studies.montecarlo.execute`); the table is the same bit for bit whichever.
With ``out``, finished chunks are written to the study folder as they arrive
(:mod:`~mwip.studies.montecarlo.store`), so an interrupted study loses no finished run and
``resume=True`` continues it; the folder ends with the whole table ``runs.<ext>``,
``summary.md`` (:mod:`~mwip.studies.montecarlo.summary`) and ``distributions.png``
(:func:`plot_distributions`, drawn by :mod:`mwip.viz.figures`).
"""

from mwip.studies.montecarlo.draws import (
    DRAW_RANGES,
    PAYLOAD_HEIGHT,
    PAYLOAD_MASS,
    PERTURBED,
    RunDraw,
    draw_run,
)
from mwip.studies.montecarlo.execute import Execution
from mwip.studies.montecarlo.spec import (
    DEFAULT_CONTROLLERS,
    MonteCarloSpec,
    read_manifest,
    stored_arguments,
    study_gains,
)
from mwip.studies.montecarlo.store import saved_run_count
from mwip.studies.montecarlo.study import plot_distributions, run
from mwip.studies.montecarlo.summary import (
    SUMMARY_METRICS,
    ControllerSummary,
    summarize,
    summary_markdown,
    summary_table_markdown,
)
from mwip.studies.montecarlo.table import SCHEMA, MonteCarloTable, read_table

__all__ = [
    "run", "MonteCarloSpec", "Execution",
    "draw_run", "RunDraw", "PERTURBED", "PAYLOAD_MASS", "PAYLOAD_HEIGHT", "DRAW_RANGES",
    "DEFAULT_CONTROLLERS",
    "MonteCarloTable", "SCHEMA", "read_table",
    "ControllerSummary", "SUMMARY_METRICS", "summarize", "summary_markdown",
    "summary_table_markdown", "plot_distributions",
    "read_manifest", "stored_arguments", "study_gains", "saved_run_count",
]  # fmt: skip
