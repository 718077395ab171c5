"""``mwip mjcf``: the robot as an MJCF file for MuJoCo's own viewer."""

from __future__ import annotations

from mwip.cli._common import CliError, Outputs, scenario_protocol

__all__ = ["add_mjcf"]


def add_mjcf(sub) -> None:
    """Add ``mwip mjcf`` to the subparsers ``sub`` (:func:`mwip.cli.parser.build_parser`)."""
    s = sub.add_parser(
        "mjcf",
        help="write the robot and its ground as MJCF (python -m mujoco.viewer --mjcf FILE)",
        description=(
            "Write the true robot of a case (as built under --scenario) standing upright on "
            "its slope as an MJCF document, the model that simulate(..., plant='mujoco') "
            "runs. Open it with: python -m mujoco.viewer --mjcf FILE"
        ),
    )
    s.add_argument("--case", default="case0", choices=["case0", "case1", "case2", "custom"],
                   help="whose true robot and slope (default case0; custom: the "
                        "--scenario file's [robot])")  # fmt: skip
    s.add_argument("--scenario", metavar="FILE", help="scenario TOML (robot preset, [robot])")
    s.add_argument("--out", required=True, metavar="FILE", help="the MJCF file (.xml)")
    s.add_argument("--force", action="store_true", help="replace an existing output file")
    s.set_defaults(func=_cmd_mjcf)


def _cmd_mjcf(args) -> int:
    from mwip._files import write_file
    from mwip.mujoco.plant import mjcf
    from mwip.plant.cases import get_case

    out = Outputs(args.force, {"--scenario": args.scenario}).file(args.out, "--out", (".xml",))
    protocol = scenario_protocol(args.scenario)
    if args.case == "custom":
        if protocol.robot is None:
            raise CliError("--case custom needs a --scenario file with a [robot] table")
        case = protocol.robot
    else:
        case = get_case(args.case)
    write_file(out, mjcf(protocol.as_built(case.plant), case.slope))
    print(f"wrote {out} ({case.name}, slope {case.slope_deg:g} deg); view it with: "
          f"python -m mujoco.viewer --mjcf {out}")  # fmt: skip
    return 0
