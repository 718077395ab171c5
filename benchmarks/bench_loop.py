"""The single run and the first run: cold and warm start, and what the loop costs.

1. Cold start: ``mwip simulate --case case0 --controller dscndo`` in a fresh process with
   an empty numba cache (``NUMBA_CACHE_DIR`` a new temporary folder), wall and CPU time,
   and whether it said it was compiling; then warm (the same cache, now filled), and the
   cost of ``import mwip`` alone.
2. Pay only for what you use: the compiled loop of a run with commands, motors, IMU,
   estimators and sampling jitter all off, as :func:`mwip.simulate` runs it (the variant
   compiled without them, :func:`mwip.sim._kernels.variant`), against a reference loop
   written here for that run alone (the tilt sensor, the controller, the clip, the RK4
   period, the status; its arrays borrowed as the loop's are,
   :func:`mwip.sim._kernels.borrowed`, so that it is the fastest such loop) and against
   the general loop (everything compiled, decided at run time). The reference computes
   neither the metric sums nor the tracking errors that the loop adds up for every run.
   Target: <= 1.1x the reference.
3. One DSCNDO 10 s run (``simulate()``, everything it does) against the bare RK4
   integration of the plant over the same 10,000 substeps (mwip's own ``rk4_step``,
   constant torque, no external-torque table). Target: <= 1.2x. What ``simulate()``
   spends beyond its loop is split into the loop's inputs (the noise and the external
   torques at every RK4 stage, :func:`mwip.sim.inputs.windows`) and the rest (the
   arrays, the record, the result).

Times are the best of interleaved repeats of this thread's CPU time (``thread_time``), so
that other processes on a shared machine slow every variant alike; every ratio is
measured in this one invocation. Run: ``python benchmarks/bench_loop.py`` (a
few minutes on a first run: the general loop compiles everything once, then is cached).
"""

from __future__ import annotations

import os
import resource
import subprocess
import sys
import tempfile
import time

import numpy as np
from numba import njit

from bench_sim import line, machine
from mwip import paper_protocol, simulate
from mwip.control import _kernels as ctrl
from mwip.plant._kernels import rk4_step
from mwip.plant.cases import get_case
from mwip.sim._kernels import (
    advance,
    borrowed,
    clip_torque,
    loop_start,
    measure,
    run_loop,
    status_of,
    variant,
)
from mwip.sim.inputs import loop_inputs, windows
from mwip.sim.protocol import make_controller
from mwip.sim.slots import CODE_COMPLETED, K_PREV_L, K_PREV_R, K_S, K_SIZE, K_UL, K_UR

COMMAND = ["simulate", "--case", "case0", "--controller", "dscndo"]


# --------------------------------------------------------------------------------------
# 1. Cold and warm start, in fresh processes


def _child(argv: list[str], env: dict[str, str]) -> tuple[float, float, str]:
    """Run ``argv``; return its wall time, its CPU time (user + system) and its stderr."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    out = subprocess.run(argv, env=env, capture_output=True, text=True, check=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu, out.stderr


def start_times() -> None:
    line("\n## Start: `mwip " + " ".join(COMMAND) + "` in a fresh process")
    mwip_cli = [sys.executable, "-c", "import sys; from mwip.cli import main; sys.exit(main())"]
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        wall, cpu, err = _child(mwip_cli + COMMAND, env)
        said = [row for row in err.splitlines() if "compiling" in row]
        line(f"cold (empty numba cache): {wall:5.2f} s wall, {cpu:5.2f} s CPU (target <= 10 s)")
        line(f"  it said: {said[0] if said else '(nothing about compiling)'}")
        files = sum(len(f) for _, _, f in os.walk(cache))
        line(f"  cache written: {files} files")
        warm = [_child(mwip_cli + COMMAND, env) for _ in range(3)]
        wall, cpu, err = min(warm)
        line(
            f"warm (cache filled): {wall:5.2f} s wall, {cpu:5.2f} s CPU, best of 3 "
            f"(target <= 1 s); said compiling: {'compiling' in err}"
        )
    imports = min(_child([sys.executable, "-c", "import mwip"], dict(os.environ))[:2]
                  for _ in range(3))  # fmt: skip
    bare = min(_child([sys.executable, "-c", "pass"], dict(os.environ))[:2] for _ in range(3))
    line(
        f"of which: python itself {bare[0]:.2f} s wall; `import mwip` {imports[0]:.2f} s wall, "
        f"{imports[1]:.2f} s CPU (numpy, numba, the kernels' dispatchers)"
    )
    if sys.flags.dont_write_bytecode:
        line("  (PYTHONDONTWRITEBYTECODE is set: modules without a .pyc compile at every start)")


# --------------------------------------------------------------------------------------
# 2. The reference loop: the run with everything off, compiled for that run alone


@njit(cache=True, nogil=True)
def reference_loop(L, C, carry, mem, states, ys, us, sigs):
    """The tilt sensor, DSCNDO, the clip, the RK4 period and the status: nothing else."""
    L, C, c = borrowed(L), borrowed(C), borrowed(carry)
    mem, states, ys, us, sigs = borrowed((mem, states, ys, us, sigs))
    s = (c[K_S], c[K_S + 1], c[K_S + 2], c[K_S + 3], c[K_S + 4], c[K_S + 5], c[K_S + 6],
         c[K_S + 7])  # fmt: skip
    for i in range(8):
        states[0, i] = s[i]
    mem_next = np.empty(mem.shape[0])
    for j in range(L.n_steps):
        y = ys[j]
        c[K_PREV_R], c[K_PREV_L] = measure(L.P, L.slope, s, L.enc_res, L.Ts, L.noise[j, 0],
                                           L.noise[j, 1], c[K_PREV_R], c[K_PREV_L], y)  # fmt: skip
        if j == 0:
            ctrl.ctrl_reset(C, y, mem, None)
        ur, ul = ctrl.ctrl_step(C, mem, y, mem_next, sigs[j], 0.0, 0.0, None)
        ur, ul = clip_torque(L.torque_limit, ur, ul)
        s = advance(L.P, L.slope, s, c[K_UR], c[K_UL], ur, ul, L.n_delay, L.D, j * L.n_sub,
                    L.n_sub, L.h)  # fmt: skip
        c[K_UR] = ur
        c[K_UL] = ul
        ctrl.ctrl_applied(mem_next, ur, ul)
        for i in range(mem.shape[0]):
            mem[i] = mem_next[i]
        us[j, 0] = ur
        us[j, 1] = ul
        for i in range(8):
            states[j + 1, i] = s[i]
        status = status_of(L, s)
        if status != CODE_COMPLETED:
            return j + 1, status
    return L.n_steps, CODE_COMPLETED


@njit(cache=True, nogil=True)
def bare_plant(P, s0, n, h, u):
    """``n`` RK4 steps of the plant with the torque ``u`` held on both wheels."""
    s = (s0[0], s0[1], s0[2], s0[3], s0[4], s0[5], s0[6], s0[7])
    z = (0.0, 0.0, 0.0)
    for _ in range(n):
        s = rk4_step(P, 0.0, s, u, u, z, z, z, h)
    return s


def best(fns: dict[str, object], rounds: int = 7, inner: int = 10) -> dict[str, float]:
    """The best CPU time (s) of each function over interleaved rounds."""
    out = dict.fromkeys(fns, np.inf)
    for _ in range(rounds):
        for name, fn in fns.items():
            for _ in range(inner):
                t0 = time.thread_time()
                fn()
                out[name] = min(out[name], time.thread_time() - t0)
    return out


def loop_costs() -> None:
    protocol = paper_protocol()
    case = get_case("case0")
    controller = make_controller("dscndo", case, protocol)
    scenario = protocol.scenario(case)
    L = loop_inputs(scenario)
    C = controller.config
    flags = variant(L, C)
    assert flags == (None, None, None, None), flags  # the paper's run uses none of them
    n = L.n_steps
    carry = np.empty(K_SIZE)
    mem = np.zeros(ctrl.M_SIZE_TRACK)
    states, ys = np.empty((n + 1, 8)), np.empty((n, 5))
    us, sigs = np.empty((n, 2)), np.empty((n, ctrl.N_SIGNALS_ALL))

    def window(run):
        def go():
            loop_start(L, carry)
            run()
            return states.copy()

        return go

    runs = {
        "reference": window(lambda: reference_loop(L, C, carry, mem, states, ys, us, sigs)),
        "specialised": window(
            lambda: run_loop(L, C, None, None, carry, mem, states, ys, us, sigs, *flags)
        ),
        "general": window(lambda: run_loop(L, C, None, None, carry, mem, states, ys, us, sigs)),
    }
    trajectories = {name: go() for name, go in runs.items()}  # compiles (or loads) each
    same = all(np.array_equal(trajectories["reference"], t) for t in trajectories.values())
    n_sub = n * L.n_sub
    runs["simulate"] = lambda: simulate(controller, scenario)
    runs["inputs"] = lambda: list(windows(scenario))
    runs["bare plant"] = lambda: bare_plant(L.P, L.s0, n_sub, L.h, 0.01)
    runs["simulate"]()
    runs["bare plant"]()
    t = best(runs)
    line(
        f"\n## Pay for what you use: DSCNDO, {scenario.duration:g} s, commands, motors, IMU, "
        "estimators and jitter off"
    )
    line(f"the three loops give the same trajectory bit for bit: {same}")
    for name in ("reference", "specialised", "general"):
        line(f"{name:>12}: {1e3 * t[name]:6.3f} ms per run, {t[name] / t['reference']:5.3f}x "
             "the reference")  # fmt: skip
    ratio = t["specialised"] / t["reference"]
    line(f"simulate()'s loop (specialised) / reference: {ratio:.3f}x (target <= 1.1x)")
    line(f"\n## One DSCNDO {scenario.duration:g} s run against the bare plant ({n_sub} substeps)")
    line(f"  bare RK4 of the plant (rk4_step, torque held): {1e3 * t['bare plant']:6.3f} ms")
    line(f"  run_loop alone (sensors, DSCNDO, RK4):        {1e3 * t['specialised']:6.3f} ms "
         f"= {t['specialised'] / t['bare plant']:.3f}x")  # fmt: skip
    line(f"  simulate() (inputs, loop, result):            {1e3 * t['simulate']:6.3f} ms "
         f"= {t['simulate'] / t['bare plant']:.3f}x (target <= 1.2x)")  # fmt: skip
    rest = t["simulate"] - t["specialised"] - t["inputs"]
    line(f"    of which the loop's inputs (noise, torque table): {1e3 * t['inputs']:6.3f} ms "
         f"= {t['inputs'] / t['bare plant']:.3f}x")  # fmt: skip
    line(f"    and the rest (arrays, record, result):           {1e3 * rest:6.3f} ms "
         f"= {rest / t['bare plant']:.3f}x")  # fmt: skip


def main() -> None:
    t_start = time.perf_counter()
    line("# mwip loop benchmark: start-up and the cost of one run")
    machine()
    start_times()
    loop_costs()
    load = os.getloadavg()
    line(f"\nload average at end: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}; benchmark took "
         f"{time.perf_counter() - t_start:.0f} s")  # fmt: skip


if __name__ == "__main__":
    main()
