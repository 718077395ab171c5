"""Simulation speed: single runs, the python-control and solve_ivp baselines, batches.

Reference work: one 10 s closed-loop run of the reference robot under the paper's
protocol (Ts = 5 ms, RK4 substep 1 ms, sensor noise and quantised encoders, two pushes).
Every ratio below is measured in this one invocation, on this machine. Compilation is
measured separately (in fresh processes) and kept out of the timings.

Run: ``python benchmarks/bench_sim.py`` (needs the ``bench`` extra: python-control).
Takes about 1-2 minutes.
"""

from __future__ import annotations

import math
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import textwrap
import time
from dataclasses import replace

import numpy as np

import mwip
from _machine import cpuinfo, load_line, usable_cpus
from mwip import RobotParams, custom_case, paper_protocol, run_metrics, simulate
from mwip.control import LQR
from mwip.plant.model import (
    bias_vector,
    friction_vector,
    input_matrix,
    mass_matrix,
    state_derivative,
)
from mwip.sim.inputs import loop_inputs
from mwip.sim.protocol import make_controller
from mwip.studies import montecarlo

PROTOCOL = paper_protocol()
CASE = custom_case(RobotParams.reference())
SCENARIO = PROTOCOL.scenario(CASE)
N_SUB_PER_RUN = SCENARIO.n_steps * SCENARIO.n_substeps  # 10 000 RK4 substeps


def line(text: str = "") -> None:
    print(text, flush=True)


def timed(fn, repeat: int) -> list[float]:
    out = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


# --------------------------------------------------------------------------------------
# Machine


def machine() -> None:
    cpu, _ = cpuinfo()
    import numba
    import scipy

    try:
        import control

        ctl = control.__version__
    except ImportError:
        ctl = "not installed"
    line(f"machine: {cpu}; {os.cpu_count()} logical CPUs ({usable_cpus()} usable)")
    line(
        f"python {platform.python_version()}, numpy {np.__version__}, numba {numba.__version__}, "
        f"scipy {scipy.__version__}, python-control {ctl}, mwip {mwip.__version__}"
    )
    line(load_line())
    if os.getloadavg()[0] > 0.5:
        line(
            "WARNING: other processes are using the CPUs; timings are pessimistic and the "
            "parallel speed-up is not meaningful in this run"
        )


# --------------------------------------------------------------------------------------
# Compilation, in fresh processes


_FIRST_CALLS = textwrap.dedent(
    """
    import time
    t0 = time.perf_counter()
    from mwip import RobotParams, custom_case, paper_protocol, simulate
    from mwip.studies import montecarlo
    from mwip.sim.protocol import make_controller
    t1 = time.perf_counter()
    p = paper_protocol(); case = custom_case(RobotParams.reference())
    for name in ("lqr-paper", "dscndo"):
        simulate(make_controller(name, case, p), p.scenario(case, seed=1))
    t2 = time.perf_counter()
    montecarlo.run(montecarlo.MonteCarloSpec(n=1, controllers=("dscndo",)),
                   execution=montecarlo.Execution(workers=1))
    t3 = time.perf_counter()
    print(t1 - t0, t2 - t1, t3 - t2)
    """
)


def compile_times() -> None:
    line("\n## Compilation (paid once; fresh processes)")

    def child(env) -> tuple[float, float, float]:
        out = subprocess.run(
            [sys.executable, "-c", _FIRST_CALLS], env=env, capture_output=True, text=True,
            check=True,
        )  # fmt: skip
        return tuple(float(v) for v in out.stdout.split())

    with tempfile.TemporaryDirectory() as empty:
        cold = child(dict(os.environ, NUMBA_CACHE_DIR=empty))
    warm = child(dict(os.environ))
    line(
        f"cold (empty numba cache): import {cold[0]:.2f} s, compile + first runs "
        f"{cold[1]:.2f} s (simulate) + {cold[2]:.2f} s (batch kernel)"
    )
    line(
        f"warm (numba cache=True on disk, every later process): import {warm[0]:.2f} s, "
        f"first runs {warm[1]:.2f} s + {warm[2]:.2f} s"
    )


# --------------------------------------------------------------------------------------
# Single runs


def single_runs() -> dict[str, float]:
    line("\n## Single 10 s closed-loop run of the reference robot, warm (simulate())")
    out = {}
    for name in ("dscndo", "dsc", "lqr-paper"):
        controller = make_controller(name, CASE, PROTOCOL)
        timed(lambda c=controller: simulate(c, SCENARIO), 5)  # warm: caches, CPU clock
        times = timed(lambda c=controller: simulate(c, SCENARIO), 40)
        med, best = statistics.median(times), min(times)
        out[name] = med
        line(
            f"{name:>10}: median {1e3 * med:6.2f} ms, best {1e3 * best:6.2f} ms per run "
            f"= {SCENARIO.duration / med:6.0f}x real time, "
            f"{N_SUB_PER_RUN / med / 1e6:5.2f} M substeps/s"
        )
    return out


# --------------------------------------------------------------------------------------
# scipy.integrate.solve_ivp with an uncompiled right-hand side


def numpy_rhs(t, s, params, u, tau):
    """Flat-ground (1)-(4) in plain numpy: M q'' = Eu u + tau - N - F."""
    q_dot = s[3:6]
    theta = s[1]
    rhs = input_matrix(params) @ u + tau - bias_vector(params, theta, q_dot)
    rhs -= friction_vector(params, q_dot)
    q_dd = np.linalg.solve(mass_matrix(params, theta), rhs)
    v = params.r * s[3]
    return np.concatenate([q_dot, q_dd, [v * math.cos(s[2]), v * math.sin(s[2])]])


def solve_ivp_comparison(lqr_ms: float) -> None:
    from scipy.integrate import solve_ivp

    line("\n## LQR (paper's gains) 10 s run vs scipy.integrate.solve_ivp, same ZOH torques")
    controller = LQR.paper(sampling_period=PROTOCOL.sampling_period)
    result = simulate(controller, SCENARIO)
    params = SCENARIO.params
    Ts = SCENARIO.sampling_period
    D = loop_inputs(SCENARIO).D  # pushes start and end on sample instants
    n_sub = SCENARIO.n_substeps
    rtol, atol = 1e-6, 1e-9

    def replay():
        worst = 0.0
        nfev = 0
        for k in range(result.torque.shape[0]):
            tau = D[k * n_sub + n_sub // 2, 3:6]  # the push over this interval
            sol = solve_ivp(
                numpy_rhs, (k * Ts, (k + 1) * Ts), result.state[k], method="RK45",
                args=(params, result.torque[k], tau), rtol=rtol, atol=atol,
            )  # fmt: skip
            nfev += sol.nfev
            worst = max(worst, abs(sol.y[1, -1] - result.state[k + 1, 1]))
        return worst, nfev

    t0 = time.perf_counter()
    worst, nfev = replay()
    wall = time.perf_counter() - t0
    line(
        f"mwip simulate (compiled RK4, sensors and controller in the loop): "
        f"{1e3 * lqr_ms:.2f} ms per 10 s run"
    )
    line(
        f"solve_ivp RK45 (rtol {rtol:g}, atol {atol:g}), pure-numpy RHS, one call per "
        f"5 ms interval from the recorded state with its held torque: {wall:.2f} s "
        f"({nfev} RHS calls)"
    )
    line(
        f"ratio: {wall / lqr_ms:.0f}x faster; max |theta difference| at the interval ends "
        f"{worst:.1e} rad (status {result.status})"
    )


# --------------------------------------------------------------------------------------
# python-control: a discrete-time nlsys controller and plant, interconnect


def python_control_comparison(dscndo_ms: float) -> None:
    try:
        import control as ct
    except ImportError:
        line("\n## python-control comparison skipped: pip install 'mwip[bench]'")
        return
    from mwip.analysis.pycontrol import closed_loop

    scenario = SCENARIO
    line(
        f"\n## DSCNDO {scenario.duration:g} s run vs the same sampled-data loop in "
        "python-control (mwip.analysis.pycontrol: discrete-time nlsys plant and controller, "
        "interconnect, input_output_response)"
    )
    controller = make_controller("dscndo", CASE, PROTOCOL)
    params = scenario.params
    reference = simulate(controller, scenario)
    variants = (
        ("mwip.plant.model.state_derivative (compiled inside)",
         lambda s, u, tau: state_derivative(params, s, u, tau_ext=tau, slope=scenario.slope)),
        ("a pure-numpy right-hand side", lambda s, u, tau: numpy_rhs(0.0, s, params, u, tau)),
    )  # fmt: skip
    line(f"mwip simulate: {1e3 * dscndo_ms:.2f} ms per run")
    for label, deriv in variants:
        loop = closed_loop(controller, scenario, rhs=deriv)
        t0 = time.perf_counter()
        response = loop.simulate()
        wall = time.perf_counter() - t0
        diff = float(np.max(np.abs(response.states[1] - reference.state[:, 1])))
        line(
            f"python-control {ct.__version__}, plant RK4 in Python over {label}, controller "
            f"via its step(): {wall:.2f} s per run -> mwip {wall / dscndo_ms:.0f}x faster "
            f"(target >= 100x); max |theta difference| {diff:.1e} rad"
        )


# --------------------------------------------------------------------------------------
# Batches: the Monte Carlo fast path


def batch() -> None:
    line("\n## Batch: Monte Carlo runs (default study: p = 0.2, payload 0-0.8 kg, flat)")
    dscndo = montecarlo.MonteCarloSpec(n=1000, controllers=("dscndo",), seed=0)
    two = montecarlo.Execution(workers=2)
    montecarlo.run(replace(dscndo, n=4), execution=two)  # load the kernels in both threads
    configs = (
        ("1 worker", montecarlo.Execution(workers=1)),
        ("2 workers, threads", two),
        ("2 workers, processes", montecarlo.Execution(workers=2, executor="processes")),
    )
    walls: dict[str, list[float]] = {label: [] for label, _ in configs}
    cpu: dict[str, list[float]] = {label: [] for label, _ in configs}
    substeps = 0.0
    for _ in range(3):  # interleaved repeats, so that a busy moment hits every config
        for label, execution in configs:
            t0, c0 = time.perf_counter(), time.process_time()
            table = montecarlo.run(dscndo, execution=execution)
            walls[label].append(time.perf_counter() - t0)
            cpu[label].append(time.process_time() - c0)
            substeps = float(np.sum(table["duration_s"])) / SCENARIO.substep
    fell = int(np.sum(table["fell"]))
    line(f"1000 DSCNDO runs = {substeps:.4g} plant substeps ({fell} fell); 3 repeats each:")
    med = {}
    for label, values in walls.items():
        med[label] = statistics.median(values)
        busy = ""
        if "processes" not in label:  # this process's CPU time: the cores it really got
            busy = f", CPU/wall {statistics.median(cpu[label]) / med[label]:.2f}"
        line(
            f"  {label:<21}: median {med[label]:5.2f} s wall "
            f"({', '.join(f'{v:.2f}' for v in values)}), {substeps / med[label] / 1e6:5.2f} M "
            f"substeps/s{busy}"
        )
    line(
        f"speed-up 1 -> 2 workers (medians): {med['1 worker'] / med['2 workers, threads']:.2f}x "
        f"threads, {med['1 worker'] / med['2 workers, processes']:.2f}x processes (spawned "
        "per study: their start-up is included)"
    )
    t0 = time.perf_counter()
    table = montecarlo.run(replace(dscndo, controllers=("lqr-paper", "dsc", "dscndo")),
                           execution=two)  # fmt: skip
    wall = time.perf_counter() - t0
    substeps = float(np.sum(table["duration_s"])) / SCENARIO.substep
    line(
        f"1000 robots x 3 controllers (lqr-paper, dsc, dscndo) = 3000 runs, 2 threads: "
        f"{wall:.2f} s wall, {substeps / wall / 1e6:.2f} M substeps/s"
    )
    # The fast path and simulate() + run_metrics agree on a draw (tested in the suite).
    d = montecarlo.draw_run(0, seed=0)
    m = run_metrics(simulate(make_controller("dscndo", d.case(), PROTOCOL), d.scenario()))
    batch_tilt = table.for_controller("dscndo")["rms_tilt_rad"][0]
    line(
        f"check, run 0 DSCNDO: batch RMS tilt {batch_tilt:.15g} rad, "
        f"simulate() {m.rms_tilt:.15g} rad"
    )


def main() -> None:
    t_start = time.perf_counter()
    line("# mwip simulation benchmark")
    machine()
    compile_times()
    single = single_runs()
    solve_ivp_comparison(single["lqr-paper"])
    python_control_comparison(single["dscndo"])
    batch()
    load = os.getloadavg()
    line(f"\nload average at end: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}; benchmark took "
         f"{time.perf_counter() - t_start:.0f} s")  # fmt: skip


if __name__ == "__main__":
    main()
