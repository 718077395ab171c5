"""Identification speed: fitting a 60 s closed-loop log (target: under 10 s).

Reference work, measured in the same run: one simulation of the same 60 s log by the
compiled loop (DSCNDO with the identification excitation), i.e. what producing the log
costs. The fit's time is printed in seconds, as a multiple of that reference and as a
fraction of the log's duration. Numba kernels are warmed first (compilation is paid once
per machine, ``cache=True``).

Run: ``python benchmarks/bench_identify.py`` (about a minute).
"""

from __future__ import annotations

import os
import platform
import statistics
import time

import numpy as np

import mwip
from mwip.control import DSCNDO
from mwip.identify import Excitation, Excited, fit, log_from_result
from mwip.studies.montecarlo import draw_run

REPEATS = 3


def main() -> None:
    print(f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
          f"load {os.getloadavg()[0]:.2f}; numpy {np.__version__}")  # fmt: skip
    plant = draw_run(0).plant
    protocol = mwip.paper_protocol().replace(duration=60.0, pushes=())
    case = mwip.custom_case(plant, mwip.RobotParams.reference())
    controller = Excited(DSCNDO(case.nominal), Excitation.identification())
    scenario = protocol.scenario(case, seed=5)
    fit(log_from_result(mwip.simulate(controller, scenario.replace(duration=5.0))))  # warm
    sims, fits = [], []
    for _ in range(REPEATS):
        t0 = time.perf_counter()
        result = mwip.simulate(controller, scenario)
        sims.append(time.perf_counter() - t0)
        log = log_from_result(result)
        t0 = time.perf_counter()
        ident = fit(log)
        fits.append(time.perf_counter() - t0)
    sim, fitted = statistics.median(sims), statistics.median(fits)
    print(f"simulating the 60 s log (reference): median {sim:.2f} s of {REPEATS}")
    print(f"fitting it: median {fitted:.2f} s (runs {', '.join(f'{t:.2f}' for t in fits)}), "
          f"{fitted / sim:.1f}x the reference, {fitted / 60.0:.3f} of the log's duration; "
          f"{ident.simulations} model simulations of the log; target < 10 s: "
          f"{'met' if fitted < 10.0 else 'NOT met'}")  # fmt: skip


if __name__ == "__main__":
    main()
