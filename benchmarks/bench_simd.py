"""SIMD across runs: the plant's RK4 and the Monte Carlo batch kernel in lanes vs scalar.

Measured in one invocation, on one core (numba threads = 1), per CPU second of this
process (so that other processes on the machine distort the ratios less):

1. the scalar batch kernel (mwip.sim.batch, one run at a time) on a 1000-run DSCNDO
   Monte Carlo study (the default study's draws, the paper's protocol): substeps/s of
   the whole study (draws and noise included);
2. the plant's RK4 alone, scalar (mwip.plant._kernels.rk4_step, libm's sin and cos)
   and in a block of LANES lanes (polynomial sin and cos): substeps/s, the ratio, and
   the packed AVX instructions of the lane loop (numba's inspect_asm);
3. the fraction of the batch kernel's time that the plant's RK4 takes, and the batch
   speed-up that putting only the plant in lanes would give (Amdahl);
4. the lane batch kernel (mwip.sim.batch.run_batch_lanes) against the scalar one
   (run_batch) on the same 1000 DSCNDO runs, the kernels alone, interleaved: substeps
   per CPU second and the ratio; where a lane run-sample's time goes (the period in
   lanes, the DSCNDO step, the rest);
5. the 1000-run study of the paper's three controllers with ``MonteCarloSpec(lanes=True)``
   against the scalar kernel: whether summary.md and the per-run table are identical,
   and how far the per-run metrics differ where they do.

Run: ``python benchmarks/bench_simd.py`` (about three minutes, a third of it compiling).
"""

from __future__ import annotations

import os

os.environ["NUMBA_NUM_THREADS"] = "1"  # before numba is imported

import time  # noqa: E402
from dataclasses import replace  # noqa: E402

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


def _kernel_inputs(n: int, controller: str):
    """The batch kernel's inputs for runs 0..n-1 of the default study with ``controller``."""
    from mwip.sim.inputs import act_config, batch_runs
    from mwip.sim.loop import unwrap_drive

    spec = montecarlo.MonteCarloSpec(n=n, controllers=(controller,), seed=0)
    draws = [spec.draw(i) for i in range(n)]
    scenarios = [d.scenario(spec.protocol) for d in draws]
    shared, runs = batch_runs(scenarios)
    inner, motor_nominal = unwrap_drive(
        spec.entries[0].build(draws[0].case(), spec.protocol), scenarios[0]
    )
    return shared._replace(act=act_config(scenarios[0], motor_nominal)), runs, inner.config


def lane_batch(rk4_scalar: float, rk4_lanes: float) -> None:
    from mwip.sim import batch

    n = 1000
    line(f"\n## The batch kernel with the plant in lanes, {n} DSCNDO runs, kernels alone")
    L, R, C = _kernel_inputs(n, "dscndo")
    scalar = np.empty((n, len(batch.METRIC_COLUMNS)))
    lanes = np.empty_like(scalar)
    small = R._replace(**{f: getattr(R, f)[:4] for f in R._fields if f != "D"})
    batch.run_batch(small, L, C, scalar[:4])  # compiled or loaded before the timing
    batch.run_batch_lanes(small, L, C, lanes[:4])
    t_s, t_l = [], []
    for _ in range(3):  # interleaved, so that a busy moment hits both
        t_s.append(cpu_seconds(lambda: batch.run_batch(R, L, C, scalar)))
        t_l.append(cpu_seconds(lambda: batch.run_batch_lanes(R, L, C, lanes)))
    substeps = float(np.sum(scalar[:, batch.O_DURATION])) / L.h
    rate_s, rate_l = substeps / min(t_s), substeps / min(t_l)
    ratios = ", ".join(f"{a / b:.2f}" for a, b in zip(t_s, t_l, strict=True))
    line(
        f"scalar run_batch: {rate_s / 1e6:.2f} M substeps per CPU second; run_batch_lanes: "
        f"{rate_l / 1e6:.2f} M; ratio {rate_l / rate_s:.2f}x (best of 3; round by "
        f"round {ratios}) (target 3x)"
    )
    same_status = np.array_equal(scalar[:, batch.O_STATUS], lanes[:, batch.O_STATUS])
    err = np.abs(lanes - scalar)
    scale = np.max(np.abs(scalar), axis=0)
    worst = int(np.argmax(np.max(err, axis=0) / np.where(scale > 0, scale, 1.0)))
    line(
        f"statuses identical: {same_status}; runs with a metric not bit for bit the scalar "
        f"kernel's: {int(np.sum(np.any(err > 0, axis=1)))} of {n}; largest difference "
        f"{np.max(err[:, worst]):.1e} in {batch.METRIC_COLUMNS[worst]} "
        f"({np.max(err[:, worst]) / scale[worst]:.1e} of its largest value)"
    )
    # Where a run-sample's time goes in the lane kernel.
    n_samples = substeps / L.n_sub
    per_sample = min(t_l) / n_samples
    period = _period_lanes_time(R, L) / _lanes.LANES
    control = _ctrl_step_time(C)
    line(
        f"a run-sample in the lane kernel: {1e9 * per_sample:.0f} ns (scalar kernel: "
        f"{1e9 * min(t_s) / n_samples:.0f} ns; the scalar RK4 timed alone "
        f"{1e9 * L.n_sub / rk4_scalar:.0f} ns): the period in lanes {1e9 * period:.0f} ns, the "
        f"DSCNDO step (ctrl_step alone; its exp, cosh, sinh, sin and cos) {1e9 * control:.0f} "
        f"ns, the rest (sensors, metric sums, packing the lanes, the loop's bookkeeping) "
        f"{1e9 * (per_sample - period - control):.0f} ns"
    )
    fraction = rate_s / rk4_scalar  # the RK4's share of a scalar kernel substep
    ratio = rk4_lanes / rk4_scalar
    if fraction >= 1.0:
        # The RK4 inlined in the kernel runs faster than the RK4 timed alone: the share
        # is not measurable this way, and a projection from it would mean nothing.
        line(
            f"Amdahl on the kernel: not projected (the RK4 timed alone, "
            f"{1e9 * L.n_sub / rk4_scalar:.0f} ns a sample, is no less than the scalar "
            f"kernel's whole run-sample, {1e9 * min(t_s) / n_samples:.0f} ns)"
        )
        return
    projected = 1.0 / ((1.0 - fraction) + fraction / ratio)
    line(
        f"Amdahl on the kernel: the RK4 timed alone is {100 * fraction:.0f}% of the scalar "
        f"kernel's time; with it {ratio:.1f}x faster and the rest as in the scalar kernel, "
        f"{projected:.2f}x; measured {rate_l / rate_s:.2f}x"
        + (": the lane kernel's rest costs more than the scalar one's"
           if rate_l / rate_s < projected else "")
    )  # fmt: skip


def _period_lanes_time(R, L) -> float:
    """CPU seconds of one period of a block in lanes (the paper's substeps)."""
    from numba import njit

    B = np.zeros(_lanes.period_rows(L.n_sub) * _lanes.LANES)
    for lane in range(_lanes.LANES):
        B[_lanes.B_P * _lanes.LANES + lane :: _lanes.LANES][: R.P.shape[1]] = R.P[lane]
    period = _lanes.period_lanes

    @njit
    def periods(B, h, n_sub, count):
        for _ in range(count):
            for lane in range(4):  # a small tilt, put back each period
                B[(_lanes.B_S + 1) * 4 + lane] = 0.05
            period(B, h, n_sub)

    periods(B, L.h, L.n_sub, 1)
    count = 50_000
    return cpu_seconds(lambda: periods(B, L.h, L.n_sub, count)) / count


def _ctrl_step_time(C) -> float:
    """CPU seconds of one sample of the built-in controller ``C`` alone."""
    from numba import njit

    from mwip.control import _kernels as ctrl

    @njit
    def steps(C, count):
        mem = np.zeros(ctrl.M_SIZE_TRACK)
        nxt = np.empty(ctrl.M_SIZE_TRACK)
        sig = np.empty(ctrl.N_SIGNALS_ALL)
        y = np.array([0.01, 0.02, 0.1, 0.0, 0.0])
        ctrl.ctrl_reset(C, y, mem)
        acc = 0.0
        for k in range(count):
            y[0] = 0.01 + 1e-9 * k
            ur, ul = ctrl.ctrl_step(C, mem, y, nxt, sig, 0.0, 0.0)
            acc += ur
            for i in range(mem.shape[0]):
                mem[i] = nxt[i]
        return acc

    steps(C, 1)
    count = 200_000
    return cpu_seconds(lambda: steps(C, count)) / count


def lane_study() -> None:
    n = 1000
    line(f"\n## A {n}-run study of the paper's three controllers, lanes vs the scalar kernel")
    spec = montecarlo.MonteCarloSpec(n=n, seed=0)
    holder = {}
    t_s = cpu_seconds(lambda: holder.update(s=montecarlo.run(
        spec, execution=montecarlo.Execution(workers=1))))  # fmt: skip
    t_l = cpu_seconds(lambda: holder.update(l=montecarlo.run(
        replace(spec, lanes=True), execution=montecarlo.Execution(workers=1))))  # fmt: skip
    scalar, lanes = holder["s"], holder["l"]
    same_md = montecarlo.summary_markdown(scalar) == montecarlo.summary_markdown(lanes)
    same_csv = scalar.to_csv() == lanes.to_csv()
    line(
        f"whole study, CPU seconds: scalar {t_s:.1f}, lanes {t_l:.1f} ({t_s / t_l:.2f}x; draws, "
        f"noise and tables included); summary.md identical: {same_md}; runs.csv identical: "
        f"{same_csv}"
    )
    line(montecarlo.summary_table_markdown(montecarlo.summarize(lanes)))
    rows_s = montecarlo.summary_table_markdown(montecarlo.summarize(scalar)).splitlines()[2:]
    rows_l = montecarlo.summary_table_markdown(montecarlo.summarize(lanes)).splitlines()[2:]
    metrics = ("rms_tilt_rad", "rms_yaw_rad", "peak_tilt_rad", "rms_torque_Nm",
               "final_speed_mps", "distance_m", "saturation_frac")  # fmt: skip
    for name, row_s, row_l in zip(spec.controllers, rows_s, rows_l, strict=True):
        a, b = scalar.for_controller(name), lanes.for_controller(name)
        differ = np.zeros(len(a), dtype=bool)
        worst = 0.0
        for m in metrics:
            err = np.abs(b[m] - a[m])
            differ |= err > 0
            worst = max(worst, float(np.max(err) / max(np.max(np.abs(a[m])), 1e-300)))
        failed_s = int(np.sum(a["status"] != "completed"))
        failed_l = int(np.sum(b["status"] != "completed"))
        line(
            f"{name}: summary row identical {row_s == row_l}; failed {failed_s} scalar, "
            f"{failed_l} lanes; statuses identical "
            f"{np.array_equal(a['status'], b['status'])}; runs not bit for bit "
            f"{int(np.sum(differ))} of {len(a)}; largest difference {worst:.1e} of the "
            f"metric's largest value (median time at the torque limit "
            f"{100 * np.median(a['saturation_frac']):.0f}%)"
        )


def main() -> None:
    line("# SIMD across runs: lanes vs the scalar kernel")
    machine()
    batch_rate = batch_kernel()
    rk4_scalar, rk4_lanes = plant_rk4()
    fraction = batch_rate / rk4_scalar  # time per substep in RK4 / time per substep
    ratio = rk4_lanes / rk4_scalar
    line("\n## What lanes would give the batch kernel")
    line(
        f"the plant's RK4 is {100 * fraction:.0f}% of the scalar batch study's time; with it "
        f"in lanes ({ratio:.1f}x) and the rest scalar, the study would run "
        f"{1.0 / ((1.0 - fraction) + fraction / ratio):.2f}x faster (Amdahl)"
    )
    lane_batch(rk4_scalar, rk4_lanes)
    lane_study()


if __name__ == "__main__":
    main()
