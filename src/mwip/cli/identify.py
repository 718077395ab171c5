"""``mwip identify``: the command-line face of :mod:`mwip.identify`."""

from __future__ import annotations

import math

__all__ = ["add_identify", "EXCITATIONS", "excitation"]

EXCITATIONS = ("prbs", "chirp")


def excitation(name: str):
    """The excitation ``mwip simulate --excite NAME`` adds to the controller."""
    from mwip.identify._excitation import Chirp, Excitation

    if name == "prbs":
        return Excitation.identification()
    # Chirps: common mode 0.2-5 Hz over 20 s, differential 0.1-2 Hz over 30 s.
    return Excitation(common=Chirp(0.06, 0.2, 5.0, 20.0), differential=Chirp(0.2, 0.1, 2.0, 30.0))


def add_identify(sub) -> None:
    """Add the ``identify`` command to the CLI's subparsers."""
    s = sub.add_parser(
        "identify",
        help="fit the robot's parameters to logged experiments (docs/identification.md)",
        description="Fit m11, m12, m22, m33, Ibl, Gb, Dw, Db to one or more logs (CSV + "
        "TOML beside it) of one robot; write identified.toml (a scenario for mwip design, "
        "simulate --case custom, export-c), report.md, residuals.csv and validation "
        "figures into --out.",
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


def _cmd_identify(args) -> int:
    from mwip.errors import OutputExistsError, ParameterError
    from mwip.identify import FitOptions, fit, read_log, validate, write_outputs
    from mwip.sim.protocol import load_protocol

    out = args.out
    from pathlib import Path

    if Path(out).exists() and any(Path(out).iterdir()) and not args.force:
        raise OutputExistsError(f"{out}/ is not empty; choose another --out or use --force")
    if not (math.isfinite(args.holdout) and 0 <= args.holdout < 1):
        raise ParameterError(f"--holdout {args.holdout!r}: must lie in [0, 1)")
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
        held = first.part(cut, first.duration + 1, name=f"{first.name} (last {args.holdout:g})")
        logs[0] = first.part(0, cut, name=f"{first.name} (first {1 - args.holdout:g})")
    options = FitOptions(segment_duration=args.segment, drop_saturated=args.drop_saturated)
    result = fit(logs, options=options)
    validation = validate(result, held, reference=reference) if held is not None else None
    files = write_outputs(result, out, validation=validation, overwrite=args.force)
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
