"""``mwip benchmark``: every balance controller of the catalogue, compared fairly."""

from __future__ import annotations

import sys
import time
from pathlib import Path

from mwip.cli._common import CliError

__all__ = ["add_benchmark"]


def add_benchmark(sub) -> None:
    """Add ``mwip benchmark`` to the subparsers ``sub`` (:func:`mwip.cli.parser.build_parser`)."""
    s = sub.add_parser(
        "benchmark", help="compare every balance controller: population, as built, ROA, stresses",
        description="Every balance controller of the catalogue, with its automatic design and "
        "tuned (mwip tune's search of its declared values, the same budget for every "
        "controller, on training robots other than the benchmark's), on one Monte Carlo "
        "population (+-20 %% parameters, slopes +-5 deg, the paper's protocol), on the robot "
        "as built, over a grid of initial tilt and tilt rate, under growing delay, sensor "
        "noise and payload, and timed against DSCNDO; writes leaderboard.md/.csv, roa.png, "
        "robustness.png (and their _tuned twins), tuned.toml and summary.md "
        "(mwip.studies.benchmark).",
    )  # fmt: skip
    s.add_argument("--small", action="store_true",
                   help="CI's small version (20 robots, 11 x 11 grid, coarser grids, tuning 8 "
                   "candidates x 3 robots)")  # fmt: skip
    s.add_argument("--n", type=int, metavar="N", help="population robots (default 1000; small 20)")
    s.add_argument("--seed", type=int, default=0, metavar="S", help="population seed (default 0)")
    s.add_argument("--roa-points", type=int, metavar="K",
                   help="odd points per axis of the ROA grid (default 31; small 11)")  # fmt: skip
    s.add_argument("--tune-evals", type=int, metavar="E",
                   help="candidates each controller's tuning evaluates (default 40; small 8; "
                   "0: no tuned rows)")  # fmt: skip
    s.add_argument("--tune-n", type=int, metavar="N",
                   help="training robots of each candidate (default 10; small 3)")  # fmt: skip
    s.add_argument("--no-tune", action="store_true",
                   help="automatic designs only (as --tune-evals 0)")  # fmt: skip
    s.add_argument("--workers", type=int, metavar="W", help="local workers (default: CPUs)")
    s.add_argument("--out", metavar="DIR", help="output folder (default results/benchmark-<time>)")
    s.add_argument("--force", action="store_true", help="write into a non-empty --out folder")
    s.add_argument("--chips", action="store_true",
                   help="also the cost of a step on the chips: every controller exported to C "
                   "and run in the loop over the paper protocol on the emulated Cortex-M3 "
                   "(instructions) and ATmega328P (cycles), written to chips.md "
                   "(mwip.firmware.cost; needs the firmware toolchains)")  # fmt: skip
    s.set_defaults(func=_cmd_benchmark)


def _cmd_benchmark(args) -> int:
    from mwip.studies.benchmark import BenchmarkSpec, run_benchmark, write_benchmark
    from mwip.studies.reproduce import prepare_out_dir

    changes = {"seed": args.seed}
    if args.n is not None:
        changes["n"] = args.n
    if args.roa_points is not None:
        changes["roa_points"] = args.roa_points
    if args.no_tune and args.tune_evals not in (None, 0):
        raise CliError(f"--no-tune with --tune-evals {args.tune_evals}: give one of them")
    if args.tune_evals is not None:
        changes["tune_evals"] = args.tune_evals
    if args.no_tune:
        changes["tune_evals"] = 0
    if args.tune_n is not None:
        changes["tune_n"] = args.tune_n
    if args.workers is not None and args.workers < 1:
        raise CliError(f"--workers {args.workers}: must be >= 1")
    spec = BenchmarkSpec.small(**changes) if args.small else BenchmarkSpec(**changes)
    out = Path(args.out) if args.out else Path("results") / time.strftime("benchmark-%Y%m%d-%H%M%S")
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        prepare_out_dir(out, args.force)  # refuses a file, or a non-empty folder without --force
    if args.chips:  # the tools are checked before anything runs
        from mwip.firmware import TARGETS
        from mwip.firmware._targets import require_tools

        for target in TARGETS.values():
            require_tools(target, "run")
    t0 = time.perf_counter()
    try:
        bench = run_benchmark(
            spec, workers=args.workers, progress=lambda m: print(f"benchmark: {m}")
        )
        files = write_benchmark(bench, out, overwrite=args.force)
        if args.chips:
            files.append(_chips(spec.controllers, out))
    except KeyboardInterrupt:
        print("\nmwip benchmark: interrupted; a folder it started says so in its INCOMPLETE file",
              file=sys.stderr)  # fmt: skip
        return 130
    print(bench.leaderboard_markdown())
    if args.chips:
        print((out / "chips.md").read_text())
    print(f"wrote {len(files)} files to {out}/ in {time.perf_counter() - t0:.0f} s "
          f"(summary: {out}/summary.md)")  # fmt: skip
    return 0


def _chips(names, out: Path) -> Path:
    """Run the chips' cost measurement of ``names``; write ``out/chips.md``."""
    from mwip._files import write_file
    from mwip.firmware.cost import chip_costs, cost_table

    print(f"benchmark: cost of a step on the chips, {len(names)} controllers x 2 chips")
    rows = chip_costs(names)
    text = ("# Cost of a step on the chips\n\nThe paper protocol (10 s, case0) with the "
            "controller on the emulated chip (mwip.firmware.cost.chip_costs): Cortex-M3 "
            "executed instructions (double), ATmega328P CPU cycles (float), per step, the "
            "first step left out.\n\n" + cost_table(rows) + "\n")  # fmt: skip
    return write_file(out / "chips.md", text)
