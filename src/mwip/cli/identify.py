"""``mwip identify``: the command-line face of :mod:`mwip.identify`.

Exit status: 0 when the fit passed its checks and ``identified.toml`` was written; 2 for
bad input, refused before anything is written (an argument, a log, an output folder that
is not empty or whose outputs would replace an input); :data:`NOT_USABLE_EXIT` (3) when
the fit ran but its result is not usable (it failed its own checks, its validation
failed, or the logs do not determine a whole robot): ``report.md`` says why and no
``identified.toml`` is written. Every error is one line on stderr.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

__all__ = ["add_identify", "EXCITATIONS", "excitation", "NOT_USABLE_EXIT"]

EXCITATIONS = ("prbs", "chirp")
#: Exit status of an identification whose result is not usable (2 is bad input).
NOT_USABLE_EXIT = 3


def excitation(name: str):
    """Return the excitation ``mwip simulate --excite NAME`` adds to the controller's torque.

    Parameters
    ----------
    name : {"prbs", "chirp"}
        ``prbs``: :meth:`mwip.identify.Excitation.identification`; ``chirp``: a
        common-mode chirp of 0.06 N m, 0.2-5 Hz over 20 s, and a differential one of
        0.2 N m, 0.1-2 Hz over 30 s.

    Returns
    -------
    mwip.identify.Excitation
        The torque excitation.
    """
    from mwip.identify._excitation import Chirp, Excitation

    if name == "prbs":
        return Excitation.identification()
    # Chirps: common mode 0.2-5 Hz over 20 s, differential 0.1-2 Hz over 30 s.
    return Excitation(common=Chirp(0.06, 0.2, 5.0, 20.0), differential=Chirp(0.2, 0.1, 2.0, 30.0))


def add_identify(sub) -> None:
    """Add ``mwip identify`` to the subparsers ``sub`` (:func:`mwip.cli.parser.build_parser`)."""
    s = sub.add_parser(
        "identify",
        help="fit the robot's parameters to logged experiments (docs/identification.md)",
        description="Fit m11, m12, m22, m33, Ibl, Gb, Dw, Db to one or more logs (CSV + "
        "TOML beside it) of one robot; write identified.toml (a scenario for mwip design, "
        "simulate --case custom, export-c), report.md, residuals.csv and validation "
        "figures into --out. The fit checks its own result; exit status 0: identified, "
        "2: bad input (nothing written), 3: fit not usable (report.md says why, no "
        "identified.toml).",
    )
    s.add_argument("logs", nargs="+", metavar="LOG.csv", help="logs to fit together")
    s.add_argument("--out", required=True, metavar="DIR", help="output folder")
    s.add_argument(
        "--validate",
        metavar="LOG.csv",
        help="a log NOT fitted, for the validation (default: hold out the end "
        "of the first log, see --holdout)",
    )
    s.add_argument(
        "--holdout",
        type=float,
        default=0.25,
        metavar="F",
        help="without --validate: the last fraction F of the first log is "
        "held out for validation (default 0.25; 0: no validation)",
    )
    s.add_argument(
        "--compare",
        metavar="FILE.toml",
        help="also predict the validation log with this scenario's [nominal]",
    )
    s.add_argument(
        "--segment",
        type=float,
        default=0.25,
        metavar="S",
        help="multiple-shooting segment length, s (default 0.25)",
    )
    s.add_argument(
        "--drop-saturated",
        action="store_true",
        help="leave out saturated segments instead of refusing the log",
    )
    s.add_argument("--force", action="store_true", help="write into a non-empty --out")
    s.set_defaults(func=_cmd_identify)


def _inputs(args) -> list[Path]:
    """Every file the command reads: the logs with their TOML files, --validate, --compare."""
    logs = [*args.logs, *([args.validate] if args.validate else [])]
    paths = [Path(p) for log in logs for p in (log, Path(log).with_suffix(".toml"))]
    return paths + ([Path(args.compare)] if args.compare else [])


def _cmd_identify(args) -> int:
    from mwip.errors import ParameterError
    from mwip.identify import (
        IDENTIFIED,
        MIN_DURATION,
        FitOptions,
        check_outputs,
        fit,
        read_log,
        scenario_problem,
        validate,
        write_outputs,
    )
    from mwip.sim.protocol import load_protocol

    out = args.out
    if not (math.isfinite(args.holdout) and 0 <= args.holdout < 1):
        raise ParameterError(f"--holdout {args.holdout!r}: must lie in [0, 1)")
    inputs = _inputs(args)
    check_outputs(out, inputs=inputs, overwrite=args.force)
    reference = None
    if args.compare:
        proto = load_protocol(args.compare)
        if proto.robot is None:
            raise ParameterError(f"--compare {args.compare}: needs a [robot] or [nominal] table")
        reference = proto.robot.nominal
    logs = [read_log(p) for p in args.logs]
    held = None
    if args.validate:
        held = read_log(args.validate)
    elif args.holdout > 0:
        first = logs[0]
        cut = first.duration * (1 - args.holdout)
        if min(cut, first.duration - cut) < MIN_DURATION:
            raise ParameterError(
                f"--holdout {args.holdout:g} of the {first.duration:g} s log {first.name} "
                f"leaves {first.duration - cut:.3g} s to validate on and {cut:.3g} s to fit "
                f"(each needs {MIN_DURATION:g} s): give a longer log, --validate LOG, or "
                "--holdout 0"
            )
        held = first.part(cut, first.duration + 1, name=f"{first.name} (last {args.holdout:g})")
        logs[0] = first.part(0, cut, name=f"{first.name} (first {1 - args.holdout:g})")
    options = FitOptions(segment_duration=args.segment, drop_saturated=args.drop_saturated)
    result = fit(logs, options=options)
    validation = None
    if held is not None and result.usable:
        validation = validate(result, held, reference=reference)
    files = write_outputs(result, out, validation=validation, overwrite=args.force, inputs=inputs)
    problem = scenario_problem(result, validation)
    if problem is not None:
        verdict = "partial" if result.usable and result.status != IDENTIFIED else "not usable"
        print(
            f"mwip identify: fit {verdict}, no identified.toml (report in {out}/report.md): "
            f"{' '.join(problem.split())}",
            file=sys.stderr,
        )
        return NOT_USABLE_EXIT
    print(result.table_markdown())
    for line in result.identifiability[1:]:
        print(f"- {line}")
    if validation is not None:
        print(
            f"validation on {validation.log.name}: RMS error "
            + ", ".join(f"{c} {v:.3g}" for c, v in validation.rms.items())
        )
    print(f"fit {result.seconds:.2f} s; wrote {', '.join(f.name for f in files)} to {out}/")
    return 0
