"""A user's numba controller against the built-in ones: run time per 10 s run.

Reference: the built-in DSCNDO on the reference robot under the paper's protocol, measured
in this same invocation. A numba controller (here a state feedback written as an @njit
step function, mwip.control.numba_controller) should run within 1.5x of it; a plain
Python controller of the same law is shown for comparison. Compilation is excluded
(one warm-up run each). Also the Monte Carlo batch path (50 runs).

Run: ``python benchmarks/bench_numba_controller.py`` (about 30 s).
"""

from __future__ import annotations

import statistics
import time

import numpy as np
from numba import njit

from mwip import paper_protocol, simulate
from mwip.control import DSCNDO, LQR, StateFeedback
from mwip.control.numba_controller import NumbaController
from mwip.plant.cases import CASES
from mwip.studies import montecarlo


@njit(cache=True)
def linear_step(params, mem, y, mem_next):
    ur = 0.0
    ul = 0.0
    for i in range(5):
        ur += params[i] * y[i]
        ul += params[5 + i] * y[i]
    mem_next[0] = mem[0]
    return ur, ul


class PyLinear:
    def __init__(self, K):
        self.K = K
        self.sampling_period = 0.005

    def reset(self, y0):
        return None

    def step(self, memory, y):
        return self.K @ y, memory


def timed(fn, repeats: int) -> float:
    fn()  # warm-up (compilation)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    scenario = paper_protocol().scenario(CASES["case0"])
    K = LQR.design(CASES["case0"].nominal).K
    ctrls = {
        "DSCNDO (built-in, reference)": DSCNDO(),
        "StateFeedback (built-in)": StateFeedback(K),
        "state feedback, numba step": NumbaController(linear_step, K.ravel(), name="nb"),
        "state feedback, plain Python": PyLinear(K),
    }
    ref = None
    print("single 10 s run (median):")
    for label, c in ctrls.items():
        reps = 3 if isinstance(c, PyLinear) else 15
        t = timed(lambda c=c: simulate(c, scenario), reps)
        ref = ref or t
        print(f"  {label:<32} {1e3 * t:8.2f} ms  {t / ref:5.2f}x DSCNDO")
    print("Monte Carlo batch, 50 runs, 1 worker:")
    ref = None
    serial = montecarlo.Execution(workers=1)
    for label in ("DSCNDO (built-in, reference)", "state feedback, numba step"):
        c = ctrls[label]
        entry = "dscndo" if label.startswith("DSCNDO") else c
        spec = montecarlo.MonteCarloSpec(n=50, controllers=(entry,), seed=0)
        t = timed(lambda s=spec: montecarlo.run(s, execution=serial), 3)
        ref = ref or t
        print(f"  {label:<32} {1e3 * t:8.1f} ms  {t / ref:5.2f}x DSCNDO")
    print(f"(numpy {np.__version__})")


if __name__ == "__main__":
    main()
