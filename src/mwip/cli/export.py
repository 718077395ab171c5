"""``mwip export-c``: a controller as C99 code (NAME.h + NAME.c) for a microcontroller.

Optionally with the firmware's sensing and actuation (``--io``) and the identification
excitation (``--excitation``).
"""

from __future__ import annotations

from pathlib import Path

from mwip.cli._common import (
    GAIN_HELP,
    CliError,
    Outputs,
    build_controller,
    compiled_controller,
    controller_entry,
    controller_help,
    scenario_protocol,
)

__all__ = ["add_export_c"]


def add_export_c(sub) -> None:
    """Add ``mwip export-c`` to the subparsers ``sub`` (:func:`mwip.cli.parser.build_parser`)."""
    from mwip.control.catalog import EXPORTABLE_CONTROLLERS

    s = sub.add_parser(
        "export-c", help="write a controller as C99 code (.h + .c) for a microcontroller",
        description="Write the controller, designed on the [nominal] robot of --scenario "
        "(default: the reference robot of case0) for the scenario's sampling period and "
        "torque limit, as a dependency-free C99 module NAME.h + NAME.c.",
    )  # fmt: skip
    s.add_argument("--controller", required=True, metavar="NAME|MODULE:ATTR",
                   help=controller_help("the controller to export") + "; every "
                   f"built-in exports ({', '.join(EXPORTABLE_CONTROLLERS)}), a MODULE:ATTR "
                   "must be a mwip.control.CompiledController; dscndo-drive and lqi track "
                   "the command (v_d, omega_d) passed to their step, docs/drive.md; the "
                   "classic numba controllers (mwip.codegen.classic) have no --fast "
                   "form")  # fmt: skip
    s.add_argument("--scenario", metavar="FILE", help="TOML file with your [robot]/[nominal]")
    s.add_argument("--out", default=".", metavar="DIR", help="output folder (default: .)")
    s.add_argument("--name", default="mwip_ctrl", help="file name and C prefix (default mwip_ctrl)")
    s.add_argument("--float", action="store_true", help="single precision (default double)")
    s.add_argument("--fast", action="store_true",
                   help="the optimised step (docs/firmware.md; agrees with Python to 1e-12 in "
                   "double) instead of the exact one (bit for bit)")  # fmt: skip
    s.add_argument("--force", action="store_true", help="replace existing files")
    s.add_argument("--excitation", action="store_true",
                   help="also write mwip_excite.h/.c, the identification excitation")  # fmt: skip
    s.add_argument("--io", action="store_true",
                   help="also write mwip_io.h/.c, the firmware's sensing (tilt filter, wheel "
                   "speed, y from raw gyro/accelerometer/encoder counts) and torque-to-duty "
                   "conversion, from the robot as built of --scenario")  # fmt: skip
    s.add_argument("--gain", action="append", metavar="NAME.KEY=VALUE", help=GAIN_HELP)
    s.set_defaults(func=_cmd_export_c)


def _cmd_export_c(args) -> int:
    from mwip.codegen.exact import export_c
    from mwip.control.catalog import DRIVE_CONTROLLERS
    from mwip.plant.cases import CASES

    entry = controller_entry(args.controller)
    if args.fast and entry.name in DRIVE_CONTROLLERS:
        raise CliError(
            f"--fast --controller {args.controller}: the fast form knows the paper's "
            "controllers only; export the tracking controllers without --fast (exact form)"
        )
    if Path(args.out).suffix.lower() in (".h", ".c"):
        raise CliError(
            f"--out {args.out}: give a folder; the files are NAME.h and NAME.c, with NAME set "
            f"by --name (now {args.name!r})"
        )
    if Path(args.out).exists() and not Path(args.out).is_dir():
        raise CliError(f"--out {args.out}: exists and is not a folder")
    protocol = scenario_protocol(args.scenario, args.gain, args.controller)
    case = protocol.robot if protocol.robot is not None else CASES["case0"]
    controller = build_controller(entry, case, protocol)
    from mwip.control.motor_drive import VoltageDrive

    if isinstance(controller, VoltageDrive):  # the robot as built: export the torque law
        controller = controller.controller
    compiled_controller(controller, entry, "export-c writes C")
    precision = "float" if args.float else "double"
    # Every file of the command is claimed before anything is written: none replaces the
    # --scenario, none is written twice (--name mwip_io --io), none exists without --force.
    claimed = Outputs(args.force, {"--scenario": args.scenario})
    modules = [("--name", args.name, args.name)]
    if args.io:
        modules.append(("--io", "mwip_io", None))
    if args.excitation:
        modules.append(("--excitation", "mwip_excite", None))
    for option, module, value in modules:
        for ext in (".h", ".c"):
            fix = f"choose a --name other than {args.name!r}"
            claimed.add(Path(args.out) / f"{module}{ext}", option, value, fix=fix)
    try:
        if args.io:  # checked before anything is written
            from mwip.codegen.io import check_io, export_io

            scenario = protocol.scenario(case)
            check_io(scenario, protocol.motor)
        paths = export_c(controller, Path(args.out), name=args.name, precision=precision,
                         overwrite=args.force, form="fast" if args.fast else "exact")  # fmt: skip
        if args.io:
            paths += export_io(scenario, Path(args.out), motor_nominal=protocol.motor,
                               precision=precision, overwrite=args.force)  # fmt: skip
    except OSError as exc:
        raise CliError(f"cannot write into {args.out!r}: {exc.strerror or exc}") from None
    print(f"{controller.name} for {case.name}: Ts = {1e3 * controller.sampling_period:g} ms, "
          f"torque limit {controller.torque_limit:g} N m, {precision} precision")  # fmt: skip
    if args.excitation:
        from mwip.identify import export_excitation_c

        paths += export_excitation_c(args.out, overwrite=args.force)
    for path in paths:
        print(f"wrote {path}")
    return 0
