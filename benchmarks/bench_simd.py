"""SIMD across runs: the plant's RK4 in lanes (mwip.plant._lanes) against the scalar kernel.

Measured in one invocation, on one core (numba threads = 1), per CPU second of this
process (so that other processes on the machine distort the ratios less):

1. the scalar batch kernel (mwip.sim.batch, one run at a time) on a 1000-run DSCNDO
   Monte Carlo study (the default study's draws, the paper's protocol): substeps/s;
2. the plant's RK4 alone, scalar (mwip.plant._kernels.rk4_step, libm's sin and cos)
   and in a block of LANES lanes (polynomial sin and cos): substeps/s, the ratio, and
   the packed AVX instructions of the lane loop (numba's inspect_asm);
3. the fraction of the batch kernel's time that the plant's RK4 takes, and the batch
   speed-up that putting only the plant in lanes would give (Amdahl).

Run: ``python benchmarks/bench_simd.py`` (about a minute, most of it compiling).
"""

from __future__ import annotations

import os

os.environ["NUMBA_NUM_THREADS"] = "1"  # before numba is imported

import time  # noqa: E402

import numpy as np  # noqa: E402

from _asm import libm_calls, packed_and_scalar  # noqa: E402
from _machine import cpuinfo, load_line  # noqa: E402
from mwip import RobotParams  # noqa: E402
from mwip.plant import _kernels as pk  # noqa: E402
from mwip.plant import _lanes  # noqa: E402
from mwip.studies import montecarlo  # noqa: E402


def line(text: str = "") -> None:
    print(text, flush=True)


def machine() -> None:
    import llvmlite
    import llvmlite.binding as llb
    import numba

    cpu, flags = cpuinfo()
    isa = ", ".join(f"{f} {'yes' if f in flags else 'no'}" for f in ("fma", "avx2", "avx512f"))
    line(f"machine: {cpu}; {isa}; LLVM target CPU {llb.get_host_cpu_name()}")
    line(
        f"numba {numba.__version__} (threads {numba.config.NUMBA_NUM_THREADS}), llvmlite "
        f"{llvmlite.__version__} (LLVM {'.'.join(map(str, llb.llvm_version_info))}); "
        f"SVML in use: {numba.config.USING_SVML}; llvmlite built with SVML: "
        f"{llb.targets.has_svml()}"
    )
    line(load_line())


def cpu_seconds(fn) -> float:
    t0 = time.process_time()
    fn()
    return time.process_time() - t0


def batch_kernel() -> float:
    line("\n## Scalar batch kernel, 1000-run DSCNDO Monte Carlo (paper protocol), 1 worker")
    spec = montecarlo.MonteCarloSpec(n=1000, controllers=("dscndo",), seed=0)
    one = montecarlo.Execution(workers=1)
    montecarlo.run(montecarlo.MonteCarloSpec(n=2, controllers=("dscndo",), seed=0), execution=one)
    rates = []
    table = None
    for _ in range(2):
        holder = {}
        t = cpu_seconds(lambda h=holder: h.update(t=montecarlo.run(spec, execution=one)))
        table = holder["t"]
        substeps = float(np.sum(table["duration_s"])) / spec.protocol.substep
        rates.append(substeps / t)
    line(
        f"{substeps:.4g} substeps ({int(np.sum(table['fell']))} fell): "
        f"{', '.join(f'{r / 1e6:.2f}' for r in rates)} M substeps per CPU second"
    )
    return max(rates)


def _robots():
    rng = np.random.default_rng(0)
    p1 = RobotParams.reference().to_array()
    P = p1 * (1.0 + 0.2 * rng.uniform(-1.0, 1.0, (_lanes.LANES, p1.size)))
    s = np.zeros((_lanes.LANES, 8))
    s[:, 1] = rng.uniform(-0.1, 0.1, _lanes.LANES)
    s[:, 2] = rng.uniform(-4.0, 4.0, _lanes.LANES)
    s[:, 5] = rng.uniform(-1.0, 1.0, _lanes.LANES)
    return P, s, rng.uniform(-0.05, 0.05, (_lanes.LANES, 2))


def plant_rk4() -> tuple[float, float]:
    from numba import njit

    def one_at_a_time(rk4):
        @njit(error_model="numpy")
        def runs(P, S, U, taus, h, n):
            for r in range(S.shape[0]):
                x = (S[r, 0], S[r, 1], S[r, 2], S[r, 3], S[r, 4], S[r, 5], S[r, 6], S[r, 7])
                for _ in range(n):
                    x = rk4(P[r], 0.0, x, U[r, 0], U[r, 1], taus[0], taus[1], taus[2], h)
                for i in range(8):
                    S[r, i] = x[i]

        return runs

    scalar = one_at_a_time(pk.rk4_step)
    # The polynomial trigonometry without lanes: what the cheaper sin and cos give alone.
    poly_scalar = one_at_a_time(_lanes.lane_kernels(polynomial=True))

    line(f"\n## The plant's RK4 (flat ground, torques held), {_lanes.LANES} robots")
    P, s, u = _robots()
    taus = ((0.0, 0.01, 0.0), (0.0, 0.02, 0.0), (0.0, 0.03, 0.0))
    n = 100_000
    scalar(P, s.copy(), u, taus, 1e-3, 1)
    poly_scalar(P, s.copy(), u, taus, 1e-3, 1)
    _lanes.rk4_lanes(_lanes.pack(P, s, u), *taus, 1e-3, 1)
    best_s = best_l = best_p = 0.0
    for _ in range(3):  # interleaved, so that a busy moment hits both
        S = s.copy()
        t_s = cpu_seconds(lambda S=S: scalar(P, S, u, taus, 1e-3, n))
        B = _lanes.pack(P, s, u)
        t_l = cpu_seconds(lambda B=B: _lanes.rk4_lanes(B, *taus, 1e-3, n))
        t_p = cpu_seconds(lambda: poly_scalar(P, s.copy(), u, taus, 1e-3, n))
        best_s = max(best_s, _lanes.LANES * n / t_s)
        best_p = max(best_p, _lanes.LANES * n / t_p)
        best_l = max(best_l, _lanes.LANES * n / t_l)
    diff = np.max(np.abs(B[: 8 * _lanes.LANES].reshape(8, _lanes.LANES).T - S))
    packed, scalar_ops = packed_and_scalar(_lanes.rk4_lanes)
    libm = libm_calls(_lanes.rk4_lanes)
    libm_scalar = libm_calls(scalar)
    line(
        f"scalar rk4_step: {best_s / 1e6:.2f} M substeps/s; one run at a time with the "
        f"polynomial sin and cos: {best_p / 1e6:.2f} ({best_p / best_s:.2f}x); lanes: "
        f"{best_l / 1e6:.2f} M "
        f"substeps/s; ratio {best_l / best_s:.2f}x (best of 3, CPU time); after {n} substeps "
        f"max |state difference| {diff:.1e}"
    )
    line(
        f"lane loop assembly: {packed} packed ymm mul/add/sub/div, {scalar_ops} scalar ones, "
        f"libm calls in its LLVM IR: {', '.join(libm) if libm else 'none'} (the scalar "
        f"loop's: {', '.join(libm_scalar) if libm_scalar else 'none'})"
    )
    return best_s, best_l


def main() -> None:
    line("# SIMD across runs: lanes vs the scalar kernel")
    machine()
    batch_rate = batch_kernel()
    rk4_scalar, rk4_lanes = plant_rk4()
    fraction = batch_rate / rk4_scalar  # time per substep in RK4 / time per substep
    ratio = rk4_lanes / rk4_scalar
    line("\n## What lanes would give the batch kernel")
    line(
        f"the plant's RK4 is {100 * fraction:.0f}% of the scalar batch kernel's time; with it "
        f"in lanes ({ratio:.1f}x) and the rest scalar, the batch would run "
        f"{1.0 / ((1.0 - fraction) + fraction / ratio):.2f}x faster (target 3x, which needs "
        "the sensors, the controller and the metrics in lanes too)"
    )


if __name__ == "__main__":
    main()
