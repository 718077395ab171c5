"""``mwip firmware build`` and ``mwip firmware pil`` (registered by :func:`add_firmware`).

Errors are mwip.errors exceptions, which the CLI prints as one line with exit status 2.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from mwip.errors import OutputExistsError, ParameterError

__all__ = ["add_firmware"]

_TARGET_NAMES = ("cortex-m3", "atmega328p")


def add_firmware(sub) -> None:
    """Add ``mwip firmware`` (``build``, ``pil``) to the subparsers ``sub`` (``build_parser``)."""
    from mwip.cli._common import controller_help
    from mwip.control.catalog import EXPORTABLE_CONTROLLERS

    fw = sub.add_parser(
        "firmware",
        help="build the controller into firmware; run it in the loop on an emulated chip",
        description="Build a firmware image around the exported controller for an emulated "
        "Cortex-M3 (QEMU lm3s6965evb, like the paper's LM3S2965) or ATmega328P (simavr, the "
        "Arduino Uno's chip), and run the paper's protocol with the firmware in the loop.",
    )  # fmt: skip
    fw_sub = fw.add_subparsers(dest="firmware_command", metavar="SUBCOMMAND", required=True)

    def common(s: argparse.ArgumentParser) -> None:
        s.add_argument("--target", required=True, choices=_TARGET_NAMES)
        s.add_argument("--controller", required=True, metavar="NAME|MODULE:ATTR",
                       help=controller_help("the controller to build in") + "; every "
                       f"built-in exports ({', '.join(EXPORTABLE_CONTROLLERS)}), a "
                       "MODULE:ATTR must be a mwip.control.CompiledController; "
                       "dscndo-drive and lqi read the scenario's [command]; they and the "
                       "classic numba controllers (mwip.codegen.classic) have the exact "
                       "form only")  # fmt: skip
        s.add_argument("--float", action="store_true",
                       help="single precision (default double; always float on "
                       "atmega328p)")  # fmt: skip
        s.add_argument("--fast", action="store_true",
                       help="the optimised step (default: the exact export, same operations "
                       "as the Python kernel)")  # fmt: skip
        s.add_argument(
            "--scenario", metavar="FILE", help="TOML protocol file (default: the paper's)"
        )
        s.add_argument("--io", action="store_true",
                       help="the whole firmware: also the sensing and torque-to-duty "
                       "conversion (mwip_io), raw gyro/accelerometer/encoder counts in, PWM "
                       "duties out; needs the robot as built in --scenario")  # fmt: skip

    s = fw_sub.add_parser("build", help="build a firmware image and report its size")
    common(s)
    s.add_argument("--out", metavar="DIR", help="output folder (default firmware-<target>)")
    s.add_argument("--force", action="store_true", help="replace an existing image")
    s.set_defaults(func=_cmd_build)

    s = fw_sub.add_parser(
        "pil", help="closed loop: plant in Python, controller on the emulated chip",
        description="Run the protocol with the plant and sensors in Python and the controller "
        "on the emulated chip, exchanging y and u every period over the emulated serial "
        "port; compare with the Python controller and report the cost of a step.",
    )  # fmt: skip
    common(s)
    s.add_argument("--case", default="case0", choices=["case0", "case1", "case2"],
                   help="the plant (default case0)")  # fmt: skip
    s.add_argument("--duration", type=float, metavar="S", help="override the protocol duration")
    s.add_argument("--count", action="store_true",
                   help="cortex-m3: count the instructions of every step (QEMU single-step "
                   "trace, about 30 times slower); atmega328p always counts cycles")  # fmt: skip
    s.add_argument("--out", metavar="DIR", help="keep the image in DIR (default: a temporary one)")
    s.set_defaults(func=_cmd_pil)


def _setup(args, stage: str):
    """Check the arguments and the tools of ``stage`` (``"build"`` or ``"run"``), then design.

    Everything is checked before anything is built: the controller argument, the target's
    tools for what the command does (``mwip firmware build`` needs the compiler only).
    """
    from mwip.cli._common import (
        build_controller,
        compiled_controller,
        controller_entry,
        scenario_protocol,
    )
    from mwip.control.motor_drive import VoltageDrive
    from mwip.firmware._targets import get_target, require_tools
    from mwip.plant.cases import get_case

    entry = controller_entry(args.controller)
    target = get_target(args.target)
    require_tools(target, stage)
    protocol = scenario_protocol(args.scenario)
    case = get_case(getattr(args, "case", None) or "case0")
    if getattr(args, "case", None) is None and protocol.robot is not None:
        case = protocol.robot
    duration = getattr(args, "duration", None)
    if duration is not None:
        if not (duration > 0 and math.isfinite(duration)):
            raise ParameterError(f"--duration {duration!r}: must be a finite value > 0 s")
        protocol = protocol.replace(duration=duration)
    controller = build_controller(entry, case, protocol)
    if isinstance(controller, VoltageDrive):  # the robot as built: the torque law
        if not args.io:
            raise ParameterError(
                "the scenario has DC motors: the firmware must convert torque to duty; "
                "add --io (sensing and actuation on the chip)"
            )
        controller = controller.controller
    compiled_controller(controller, entry, "the firmware is built")
    precision = "float" if (args.float or target.float_only) else "double"
    return protocol, case, controller, target, precision


def _io_options(args, protocol, case) -> dict:
    """build_firmware's io options for ``--io``: the scenario and nominal motor."""
    if not args.io:
        return {}
    return {"io": protocol.scenario(case), "motor_nominal": protocol.motor}


def _size_lines(fw, stack_bytes: int | None = None) -> list[str]:
    t = fw.target
    lines = [f"  flash  {fw.flash_bytes:7d} B of {t.flash_bytes // 1024} KiB "
             f"({100 * fw.flash_bytes / t.flash_bytes:.1f} %)"]  # fmt: skip
    if stack_bytes is None:
        lines.append(f"  RAM    {fw.static_ram_bytes:7d} B static (.data + .bss) of "
                     f"{t.ram_bytes // 1024} KiB, plus the stack")  # fmt: skip
    else:
        ram = fw.static_ram_bytes + stack_bytes
        pct = 100 * ram / t.ram_bytes
        lines.append(f"  RAM    {ram:7d} B of {t.ram_bytes // 1024} KiB ({pct:.1f} %):"
                     f" {fw.static_ram_bytes} static + {stack_bytes} peak stack")  # fmt: skip
    return lines


def _out_dir(args, target) -> Path:
    return Path(args.out) if args.out else Path(f"firmware-{target.name}")


def _cmd_build(args) -> int:
    from mwip.firmware._build import build_firmware

    protocol, case, controller, target, precision = _setup(args, "build")
    out = _out_dir(args, target)
    try:
        form = "fast" if args.fast else "exact"
        fw = build_firmware(controller, target, out, precision=precision, form=form,
                            overwrite=args.force, **_io_options(args, protocol, case))  # fmt: skip
    except OutputExistsError:
        raise
    except OSError as exc:
        raise ParameterError(f"cannot write into {str(out)!r}: {exc.strerror}") from None
    note = " (avr-gcc's double is 32-bit)" if target.float_only and not args.float else ""
    print(f"{controller.name} for {case.name} on {target.name}: {fw.precision} precision{note}, "
          f"{fw.form} form{', with sensing and actuation (mwip_io)' if fw.io else ''}, "
          f"Ts = {1e3 * controller.sampling_period:g} ms")  # fmt: skip
    print("\n".join(_size_lines(fw)))
    print(f"wrote {fw.elf}")
    return 0


def _cmd_pil(args) -> int:
    import tempfile

    from mwip.firmware._build import build_firmware
    from mwip.firmware.cost import step_costs
    from mwip.firmware.pil import agreement, run_pil
    from mwip.sim.metrics import run_metrics

    protocol, case, controller, target, precision = _setup(args, "run")
    form = "fast" if args.fast else "exact"
    if args.io:
        return _pil_io_report(args, protocol, case, controller, target, precision, form)
    with tempfile.TemporaryDirectory(prefix="mwip-fw-") as tmp:
        out = Path(args.out) if args.out else Path(tmp)
        fw = build_firmware(controller, target, out, precision=precision, form=form,
                            overwrite=True)  # fmt: skip
        scenario = protocol.scenario(case)
        run = run_pil(controller, scenario, fw, count_instructions=args.count)
    res = run.result
    agree = agreement(run, controller)
    m = run_metrics(res)
    n = len(res.measurement)
    print(f"{controller.name} on {target.name} ({fw.precision}, {form}) in the loop, "
          f"{case.name}: {res.message}")  # fmt: skip
    print(f"  {n} steps exchanged over the emulated UART in {run.wall_time_s:.1f} s "
          f"({1e3 * run.wall_time_s / max(n, 1):.2f} ms per step on this host)")  # fmt: skip
    print(f"  RMS tilt     {math.degrees(m.rms_tilt):9.4f} deg (Python controller: "
          f"{100 * agree.rms_tilt_rel:.2g} % apart)")  # fmt: skip
    print(f"  vs Python, same inputs: max torque difference {agree.torque_abs:.3g} N m "
          f"({agree.torque_rel:.3g} of the peak torque)")  # fmt: skip
    print(f"  vs Python, closed loop: max tilt difference {agree.tilt_abs_rad:.3g} rad; "
          f"{'same outcome' if agree.same_outcome else 'DIFFERENT outcome'}")  # fmt: skip
    if run.step_cost is not None and run.step_cost.size:
        budget = target.cycles_per_period(controller.sampling_period)
        cost = step_costs(run)  # step 0 left out: no NDO update after reset
        bound = " (at least; >= 1 cycle per instruction)" if target.counter_unit != "cycles" else ""
        print(f"  step cost    mean {cost.mean():,.0f}, max {cost.max():,} {target.counter_unit} "
              f"= {100 * cost.max() / budget:.1f} %{bound} of the {budget:,.0f} cycles of a "
              f"period at {target.clock_hz / 1e6:g} MHz")  # fmt: skip
    elif target.name == "cortex-m3":
        print("  step cost    not counted (add --count)")
    print("\n".join(_size_lines(fw, run.stack_bytes)))
    return 0


def _pil_io_report(args, protocol, case, controller, target, precision, form) -> int:
    """``mwip firmware pil --io``: build, run, compare and print (the CLI's command)."""
    import math
    import tempfile
    from pathlib import Path

    from mwip.firmware import build_firmware
    from mwip.firmware.pil_io import io_agreement, run_pil_io
    from mwip.sim.metrics import run_metrics

    scenario = protocol.scenario(case)
    with tempfile.TemporaryDirectory(prefix="mwip-fw-") as tmp:
        out = Path(args.out) if args.out else Path(tmp)
        fw = build_firmware(controller, target, out, precision=precision, form=form,
                            overwrite=True, io=scenario, motor_nominal=protocol.motor)  # fmt: skip
        run = run_pil_io(controller, scenario, fw, count_instructions=args.count)
    res = run.result
    agree = io_agreement(run, controller, protocol.motor)
    n = len(res.measurement)
    ys = ", ".join(f"{v:.2g}" for v in agree.y_abs)
    print(f"{controller.name} with sensing and actuation on {target.name} ({fw.precision}, "
          f"{form}) in the loop, {case.name}: {res.message}")  # fmt: skip
    print(f"  {n} steps, raw readings in and duties out over the emulated UART in "
          f"{run.wall_time_s:.1f} s")  # fmt: skip
    print(f"  RMS tilt     {math.degrees(run_metrics(res).rms_tilt):9.4f} deg (Python loop: "
          f"{100 * agree.rms_tilt_rel:.2g} % apart)")  # fmt: skip
    print(
        f"  vs Python, same readings: max |y difference| [{ys}] (rad, rad/s), max duty "
        f"difference {agree.duty_abs:.3g}, max torque difference {agree.torque_abs:.3g} N m"
    )
    print(f"  vs Python, closed loop: max tilt difference {agree.tilt_abs_rad:.3g} rad; "
          f"{'same outcome' if agree.same_outcome else 'DIFFERENT outcome'}")  # fmt: skip
    if run.cost is not None:
        budget = target.cycles_per_period(controller.sampling_period)
        unit = target.counter_unit
        parts = {k: v[1:] if v.size > 1 else v for k, v in run.cost.items()}  # step 0: resets
        io = parts["sense"] + parts["duty"]
        for label, v in (("io sense", parts["sense"]), ("controller", parts["controller"]),
                         ("io duty", parts["duty"]), ("io block", io)):  # fmt: skip
            print(
                f"  {label:<12} mean {v.mean():9,.0f}, max {v.max():9,} {unit} = "
                f"{100 * v.max() / budget:.1f} % of the {budget:,.0f} cycles of a period"
            )
    elif target.name == "cortex-m3":
        print("  step cost    not counted (add --count)")
    print("\n".join(_size_lines(fw, run.stack_bytes)))
    return 0
