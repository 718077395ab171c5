"""The studies on the command line.

``mwip reproduce``, ``mwip tune``, ``mwip drive`` and ``mwip montecarlo``.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from mwip.cli._common import (
    GAIN_HELP,
    CliError,
    Progress,
    controller_entries,
    controller_entry,
    controller_help,
    scenario_protocol,
)
from mwip.errors import ParameterError

__all__ = ["add_reproduce", "add_tune", "add_drive", "add_montecarlo"]

#: The MonteCarloSpec fields that ``mwip montecarlo`` takes as options of the same name
#: (besides the ranges of the draw, mwip.studies.montecarlo.draws.DRAW_RANGES); an option
#: not given comes from the study on disk (--resume), else the spec's default.
_MC_SPEC_OPTIONS = ("n", "controllers", "seed", "lanes")


def add_reproduce(sub) -> None:
    """Add ``mwip reproduce`` to the subparsers ``sub`` (:func:`mwip.cli.parser.build_parser`)."""
    s = sub.add_parser(
        "reproduce", help="run the paper's study: Figs. 5-7, Table IV, summary",
        description="Run Cases 0-2 x {LQR (paper), LQR (designed), DSC, DSCNDO} under the "
        "paper protocol and write figures, tables, summary and trajectories.",
    )  # fmt: skip
    s.add_argument("--out", metavar="DIR", help="output folder (default results/reproduce-<time>)")
    s.add_argument("--force", action="store_true", help="write into a non-empty --out folder")
    s.add_argument("--animate", action="store_true",
                   help="also write anim_<case>.gif of DSCNDO per case (~3 s each)")  # fmt: skip
    s.set_defaults(func=_cmd_reproduce)


def add_tune(sub) -> None:
    """Add ``mwip tune`` to the subparsers ``sub`` (:func:`mwip.cli.parser.build_parser`)."""
    from mwip.control.catalog import ALL_CONTROLLERS
    from mwip.control.gains import TUNABLE

    s = sub.add_parser(
        "tune", help="search a controller's gains over a Monte Carlo population",
        description="Nelder-Mead over the logarithms of the controller's searched values "
        "(DSC/DSCNDO: its gains; the others: their design values, bandwidths or weights; "
        "mwip.control.gains.SEARCHED_KEYS), from its automatic design or --start; each "
        "candidate runs on N drawn robots; objective J = weighted mean RMS tilt (deg), "
        "RMS yaw (deg), distance (m), RMS torque (N m); any fall makes a candidate "
        "infeasible (never the best). The best is compared on a held-out population "
        "(seed + 1) with the paper's gains (dsc, dscndo) or the automatic design (the "
        "others). See mwip.studies.tune.",
    )  # fmt: skip
    # No option has a parser default: one not given comes from the run in --out (--resume),
    # else TuneSpec's default, as mwip montecarlo's do.
    s.add_argument("--controller", metavar="{" + ",".join(TUNABLE) + "}",
                   help="the controller whose gains are searched (default dscndo): of the "
                   f"built-in controllers ({', '.join(ALL_CONTROLLERS)}), those with settable "
                   f"gains ({', '.join(TUNABLE)}); a MODULE:ATTR controller has "
                   "none")  # fmt: skip
    s.add_argument("--objective", metavar="tilt=W,yaw=W,drift=W,torque=W",
                   help="weights of the objective (default tilt=1)")  # fmt: skip
    s.add_argument("--n", type=int, help="training robots (default 20)")
    s.add_argument("--holdout", type=int, help="held-out robots (default 40)")
    s.add_argument("--evals", type=int,
                   help="candidates evaluated (default 60); --resume may raise it")  # fmt: skip
    s.add_argument("--seed", type=int, help="population seed (default 0)")
    _add_draw_options(s)
    s.add_argument("--scenario", metavar="FILE",
                   help="protocol, base robot, starting gains, [montecarlo] ranges")  # fmt: skip
    s.add_argument("--start", action="append", metavar="KEY=VALUE",
                   help="starting gain of --controller, e.g. k11_per_s=10 or "
                   "tilt_bandwidth_rad_per_s=30 (pid); repeatable; a key that is not "
                   "searched stays as given")  # fmt: skip
    s.add_argument("--gain", action="append", metavar="NAME.KEY=VALUE", help=GAIN_HELP)
    s.add_argument("--workers", type=int, metavar="W", help="local workers (default: CPUs)")
    s.add_argument("--out", metavar="DIR", help="output folder (default results/tune-<time>)")
    s.add_argument("--resume", action="store_true",
                   help="continue the run in --out; missing arguments come from it")  # fmt: skip
    s.add_argument("--design-limits", action="store_true", default=None,
                   help="keep Theorem 1's gamma > 0 and every rate x Ts <= 0.5 (dsc and "
                   "dscndo only)")  # fmt: skip
    s.set_defaults(func=_cmd_tune)


def _add_draw_options(s) -> None:
    """Add the options of the ranges of the draw (mwip.studies.montecarlo.draws.DRAW_RANGES)."""
    s.add_argument("--perturb", type=float, metavar="P",
                   help="parameter factors in [1-P, 1+P], 0 <= P < 1 (default 0.2)")  # fmt: skip
    s.add_argument("--slope-range", type=float, metavar="DEG",
                   help="slopes uniform in [-DEG, DEG] (default 0)")  # fmt: skip
    s.add_argument("--payload-mass", metavar="LO,HI",
                   help="payload mass uniform in [LO, HI] kg (default 0,0.8)")  # fmt: skip
    s.add_argument("--payload-height", metavar="LO,HI",
                   help="payload height above the axle uniform in [LO, HI] m "
                   "(default 0.1,0.2)")  # fmt: skip


def add_drive(sub) -> None:
    """Add ``mwip drive`` to the subparsers ``sub`` (:func:`mwip.cli.parser.build_parser`)."""
    s = sub.add_parser(
        "drive", help="the driving study: hold on slopes, speed/yaw tracking, path, Monte Carlo",
        description="Position hold on 0/5/10 deg slopes (Cases 0-2, with the pushes), speed "
        "and yaw-rate tracking, a square path with pure pursuit, and the hold-mode Monte "
        "Carlo study, for DSCNDO + drive and LQI (docs/drive.md).",
    )  # fmt: skip
    s.add_argument("--out", metavar="DIR", help="output folder (default results/drive-<time>)")
    s.add_argument("--force", action="store_true", help="write into a non-empty --out folder")
    s.add_argument("--scenario", metavar="FILE", help="TOML protocol file (default: the paper's)")
    s.add_argument("--n", type=int, default=1000, metavar="N",
                   help="Monte Carlo robots (default 1000; 0 skips it)")  # fmt: skip
    s.set_defaults(func=_cmd_drive)


def add_montecarlo(sub) -> None:
    """Add ``mwip montecarlo`` to the subparsers ``sub`` (:func:`mwip.cli.parser.build_parser`)."""
    from mwip.control.catalog import PAPER_CONTROLLERS

    s = sub.add_parser(
        "montecarlo",
        help="robustness study: many perturbed robots, per-controller statistics",
        description=(
            "Draw N robots around the reference robot or --scenario's [robot] (parameters "
            "scaled by factors in [1-p, 1+p], a payload, a slope: the ranges come from the "
            "options, else --scenario's [montecarlo] table, else the defaults), run every "
            "controller on each under the paper's protocol or --scenario's, and write the "
            "per-run table, summary.md and distributions.png to --out. Finished chunks "
            "are written as they arrive; "
            "--resume continues an interrupted study (or grows it: a larger --n); the "
            "folder holds an INCOMPLETE file until its tables cover study.json's runs."
        ),
    )
    s.add_argument("--n", type=int, metavar="N", help="number of robots (runs)")
    s.add_argument("--scenario", metavar="FILE",
                   help="TOML protocol; its [robot] is the robot the draws perturb around "
                   "(default: the paper's protocol and the reference robot)")  # fmt: skip
    s.add_argument("--controllers", metavar="LIST",
                   help=controller_help("comma-separated controllers, each")
                   + f"; default {','.join(PAPER_CONTROLLERS)}")  # fmt: skip
    _add_draw_options(s)
    s.add_argument("--seed", type=int, metavar="S", help="study seed (default 0)")
    s.add_argument("--workers", type=int, metavar="W", help="local workers (default: CPUs)")
    s.add_argument("--executor", choices=("threads", "processes"), default="threads",
                   help="local pool (default threads; the kernel releases the GIL)")  # fmt: skip
    s.add_argument("--scheduler", metavar="ADDRESS",
                   help="Dask scheduler, tcp://HOST:PORT (needs mwip[distributed])")  # fmt: skip
    s.add_argument("--chunk-size", type=int, metavar="K", help="runs per chunk")
    s.add_argument("--lanes", action="store_true", default=None,
                   help="the plant of every 4 runs in SIMD lanes (faster; a run's metrics "
                   "may differ in their last bits; flat runs with a torque source only, "
                   "the others run as without); part of the study: --resume continues "
                   "with the kernel the study began with")  # fmt: skip
    s.add_argument("--out", metavar="DIR",
                   help="study folder (default results/montecarlo-<time>)")  # fmt: skip
    s.add_argument("--resume", action="store_true",
                   help="continue the study in --out; missing arguments come from it")  # fmt: skip
    s.add_argument("--no-figure", action="store_true", help="skip distributions.png")
    s.add_argument("--gain", action="append", metavar="NAME.KEY=VALUE", help=GAIN_HELP)
    s.set_defaults(func=_cmd_montecarlo)


def _cmd_reproduce(args) -> int:
    from mwip.studies.reproduce import reproduce

    progress = Progress("reproduce")
    try:
        study = reproduce(args.out, overwrite=args.force, progress=progress,
                          animations=args.animate)  # fmt: skip
    except KeyboardInterrupt:
        where = f" {args.out}/" if args.out else ""
        print(f"\nmwip reproduce: interrupted; the study folder{where} is partial and says so "
              "in its INCOMPLETE file; run it again with --force", file=sys.stderr)  # fmt: skip
        return 130
    print(study.table.to_markdown())
    print(
        f"wrote {len(study.files)} files to {study.out_dir}/ (summary: {study.out_dir}/summary.md)"
    )
    return 0


def _draw_given(args, stored: dict | None) -> dict:
    """Return the study arguments of a resumable command that are given, over the stored.

    The ranges of the draw given as options (checked, named as typed), over --scenario's
    [montecarlo] table, over ``stored`` (the run on disk with --resume; None: none).
    """
    from mwip.studies._resume import given_over_stored
    from mwip.studies.montecarlo.draws import DRAW_RANGES, ranges_from_scenario

    given = {}
    for r in DRAW_RANGES:
        value = getattr(args, r.field)
        given[r.field] = None if value is None else _range_option(r, value)
    if args.scenario:
        stored = given_over_stored(ranges_from_scenario(args.scenario), stored)
    return given_over_stored(given, stored)


def _resumed_scenario(args, out: Path) -> str | None:
    """Return --scenario, else with --resume the protocol the run in ``out`` was started with."""
    if args.scenario is None and args.resume and (out / "protocol.toml").exists():
        return str(out / "protocol.toml")
    return args.scenario


def _check_tunable(controller: str) -> None:
    """Refuse a --controller whose gains tune cannot set (one line, the value named)."""
    from mwip.studies.entries import KIND_BUILTIN
    from mwip.studies.tune import TUNABLE_CONTROLLERS

    entry = controller_entry(controller)
    if entry.kind != KIND_BUILTIN or entry.name not in TUNABLE_CONTROLLERS:
        what = "a built-in without settable gains" if entry.kind == KIND_BUILTIN else (
            "a controller of your own, whose gains mwip cannot set"
        )  # fmt: skip
        raise CliError(
            f"--controller {controller}: {what}; tune searches the gains of "
            f"{', '.join(TUNABLE_CONTROLLERS)}"
        )


def _tune_spec(args, out: Path):
    """Return the search ``mwip tune`` was asked for.

    The options given, then --scenario's [montecarlo] ranges, then (with --resume) the
    run's in ``out``, then TuneSpec's defaults (:func:`mwip.studies._resume.given_over_stored`).
    """
    from mwip.studies._resume import given_over_stored
    from mwip.studies.tune import Objective, TuneSpec, stored_arguments

    stored = None
    if args.resume and (out / "tune.json").exists():
        stored = stored_arguments(out)
    given = _draw_given(args, stored)
    controller = args.controller or given.get("controller", "dscndo")
    _check_tunable(controller)
    protocol = scenario_protocol(_resumed_scenario(args, out), args.gain, controller)
    start = None
    if args.start:
        from mwip.control.gains import apply_gains

        start = apply_gains(protocol.controllers, args.start, controller, option="--start",
                            only=controller)  # fmt: skip
    objective = Objective.parse(args.objective) if args.objective is not None else None
    options = {"controller": args.controller, "objective": objective, "n": args.n,
               "n_holdout": args.holdout, "seed": args.seed, "start": start,
               "max_evals": args.evals, "design_limits": args.design_limits}  # fmt: skip
    return TuneSpec(**given_over_stored(options, given), protocol=protocol)


def _cmd_tune(args) -> int:
    from datetime import datetime

    from mwip.studies._resume import RESUME_NEEDS_OUT
    from mwip.studies.tune import tune

    if args.resume and not args.out:
        raise CliError(RESUME_NEEDS_OUT)
    out = Path(args.out) if args.out else (
        Path("results") / datetime.now().strftime("tune-%Y%m%d-%H%M%S")
    )  # fmt: skip
    spec = _tune_spec(args, out)
    try:
        result = tune(spec, workers=args.workers, out=out, resume=args.resume,
                      progress=Progress("tune"))  # fmt: skip
    except KeyboardInterrupt:
        if not (out / "INCOMPLETE").exists():
            print("\nmwip tune: interrupted before the search started", file=sys.stderr)
        else:
            print(f"\nmwip tune: interrupted; the evaluations so far are saved in {out}/, "
                  "which says it is unfinished in its INCOMPLETE file. Continue with: "
                  f"mwip tune --out {out} --resume", file=sys.stderr)  # fmt: skip
        return 130
    print(result.to_text(), end="")
    written = ["tune.json", "summary.txt", "evaluations.jsonl"]
    if result.best is not None:
        written.append("best.toml")
    print(f"wrote {', '.join(written)} to {out}/")
    return 0


def _cmd_drive(args) -> int:
    from mwip.studies.driving import run_drive_study

    if args.n < 0:
        raise CliError(f"--n {args.n}: must be >= 0 robots (0 skips the Monte Carlo study)")
    out = args.out or f"results/drive-{time.strftime('%Y%m%d-%H%M%S')}"
    study = run_drive_study(
        out, protocol=scenario_protocol(args.scenario), n_monte_carlo=args.n, overwrite=args.force,
        progress=lambda m: print(f"drive: {m}"),
    )  # fmt: skip
    print(study.summary)
    print(f"wrote {len(study.files)} files to {out}/ (summary: {out}/drive_summary.md)")
    return 0


def _range_option(r, text):
    """Return the draw-range option ``r`` as typed (a number, or ``LO,HI``), checked."""
    if isinstance(r.default, tuple):
        try:
            text = tuple(float(v) for v in text.split(","))
        except ValueError:
            raise ParameterError(f"{r.option} {text!r}: must be LO,HI (two numbers, e.g. "
                                 f"{','.join(f'{v:g}' for v in r.default)})") from None  # fmt: skip
    return r.check(text, r.option)


def _montecarlo_spec(args, out: Path):
    """Return the study ``mwip montecarlo`` was asked for.

    The options given, then --scenario's [montecarlo] ranges, then (with --resume) the
    study's in ``out``, then the spec's defaults (:func:`mwip.studies._resume.given_over_stored`).
    """
    from mwip.studies import montecarlo
    from mwip.studies._resume import given_over_stored

    stored = None
    if args.resume and (out / "study.json").exists():
        stored = montecarlo.stored_arguments(out)
    given = given_over_stored({k: getattr(args, k) for k in _MC_SPEC_OPTIONS},
                              _draw_given(args, stored))  # fmt: skip
    if "controllers" in given:  # given, or the stored names of the study resumed
        names = given["controllers"]
        option = "--controllers" if args.controllers is not None else f"{out}/study.json"
        given["controllers"] = controller_entries(
            names if isinstance(names, str) else ",".join(names), option
        )
    if "n" not in given:
        raise ParameterError("--n N is required (the number of robots to draw)")
    protocol = scenario_protocol(_resumed_scenario(args, out), args.gain)
    return montecarlo.MonteCarloSpec(**given, protocol=protocol)


def _cmd_montecarlo(args) -> int:
    from datetime import datetime

    from mwip.studies import montecarlo
    from mwip.studies._resume import RESUME_NEEDS_OUT

    if args.resume and not args.out:
        raise ParameterError(RESUME_NEEDS_OUT)
    out = (
        Path(args.out)
        if args.out
        else Path("results") / datetime.now().strftime("montecarlo-%Y%m%d-%H%M%S")
    )
    spec = _montecarlo_spec(args, out)
    execution = montecarlo.Execution(
        workers=args.workers, executor=args.executor, scheduler=args.scheduler,
        chunk_size=args.chunk_size,
    )  # fmt: skip
    progress = Progress("montecarlo")
    t0 = time.perf_counter()
    try:
        table = montecarlo.run(spec, execution=execution, out=out, resume=args.resume,
                               figure=not args.no_figure, progress=progress)  # fmt: skip
    except KeyboardInterrupt:
        saved = montecarlo.saved_run_count(out)
        if saved == 0:
            where = f"{out}/ holds no finished run" if out.exists() else f"{out}/ was not created"
            print(f"\nmwip montecarlo: interrupted before any run finished; {where}",
                  file=sys.stderr)  # fmt: skip
        else:
            print(
                f"\nmwip montecarlo: interrupted; {saved} finished runs are saved in {out}/, "
                f"which says it is unfinished in its INCOMPLETE file. Continue with: "
                f"mwip montecarlo --out {out} --resume",
                file=sys.stderr,
            )
        return 130
    elapsed = time.perf_counter() - t0
    print(montecarlo.summary_markdown(table))
    ext = "parquet" if (out / "runs.parquet").exists() else "csv"
    files = [f"runs.{ext}", "summary.md"] + ([] if args.no_figure else ["distributions.png"])
    print(f"{len(table)} rows ({spec.n} runs x {len(table.controllers)} controllers) "
          f"in {elapsed:.1f} s; wrote {', '.join(files)} to {out}/")  # fmt: skip
    return 0
