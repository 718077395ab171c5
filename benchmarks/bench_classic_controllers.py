"""The classic balance controllers against DSCNDO: RMS tilt/yaw/torque and host time.

Every controller of ``mwip.control.catalog.CLASSIC_CONTROLLERS`` (and the paper's DSC,
DSCNDO and the designed LQR for reference) is designed automatically on the nominal
robot (``mwip.sim.protocol.make_controller``) and run on Cases 0-2 under the
reproduction protocol (``paper_protocol()``). Time per 10 s run: the median of
``--repeats`` runs after one warm-up (compilation excluded), interleaved with DSCNDO's
on the same case, printed as a ratio to DSCNDO's (target: within 1.5x). The machine is
printed; timings are noisy when the machine is shared.

Run: ``python benchmarks/bench_classic_controllers.py [--repeats 7]`` (about a minute).
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import statistics
import time

import numpy as np

from mwip import paper_protocol, simulate
from mwip.control.catalog import CLASSIC_CONTROLLERS
from mwip.plant.cases import CASES
from mwip.sim.protocol import make_controller


def _rms_deg(x) -> float:
    return math.degrees(float(np.sqrt(np.mean(np.square(x)))))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args()
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
          f"python {platform.python_version()}")  # fmt: skip
    protocol = paper_protocol()
    names = ("dscndo", "dsc", "lqr") + CLASSIC_CONTROLLERS
    print(f"{'controller':14s} {'case':6s} {'status':10s} {'tilt deg':>9s} {'yaw deg':>8s} "
          f"{'torque Nm':>9s} {'time ms':>8s} {'x DSCNDO':>9s}")  # fmt: skip
    for case in ("case0", "case1", "case2"):
        scenario = protocol.scenario(CASES[case])
        ref = make_controller("dscndo", CASES[case], protocol)
        simulate(ref, scenario)
        for name in names:
            ctrl = make_controller(name, CASES[case], protocol)
            result = simulate(ctrl, scenario)  # warm-up: compiles
            mine, theirs = [], []
            for _ in range(args.repeats):
                t0 = time.perf_counter()
                simulate(ctrl, scenario)
                t1 = time.perf_counter()
                simulate(ref, scenario)
                t2 = time.perf_counter()
                mine.append(t1 - t0)
                theirs.append(t2 - t1)
            t_me, t_ref = statistics.median(mine), statistics.median(theirs)
            rms_u = float(np.sqrt(np.mean(np.square(result.torque))))
            print(f"{name:14s} {case:6s} {result.status:10s} {_rms_deg(result.state[:, 1]):9.3f} "
                  f"{_rms_deg(result.state[:, 2]):8.3f} {rms_u:9.4f} {1e3 * t_me:8.2f} "
                  f"{t_me / t_ref:9.2f}")  # fmt: skip


if __name__ == "__main__":
    main()
