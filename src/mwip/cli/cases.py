"""``mwip cases``: the cases with their true and nominal parameters, and the robots."""

from __future__ import annotations

import math

__all__ = ["add_cases"]


def add_cases(sub) -> None:
    """Add ``mwip cases`` to the subparsers ``sub`` (:func:`mwip.cli.parser.build_parser`)."""
    s = sub.add_parser(
        "cases", help="list the cases with their true and nominal parameters, and the robots"
    )
    s.set_defaults(func=_cmd_cases)


def _cmd_cases(args) -> int:
    from mwip.plant.cases import CASES
    from mwip.plant.params import PARAM_UNITS, RobotParams

    fields = list(RobotParams.reference().as_dict())
    derived = ["m11", "m12", "m12c", "m22", "m33", "Ibl", "Gb"]
    for case in CASES.values():
        print(f"{case.name}: {case.title}")
        print(f"  {case.description}")
        print(f"  slope: {case.slope_deg:g} deg (facing uphill)")
        print(f"  {'parameter':<14} {'unit':<8} {'true':>12} {'nominal':>12}")
        for name in fields + derived:
            t = getattr(case.plant, name)
            n = getattr(case.nominal, name)
            mark = "  *" if not math.isclose(t, n, rel_tol=1e-12) else ""
            print(f"  {name:<14} {PARAM_UNITS[name] or '-':<8} {t:12.6g} {n:12.6g}{mark}")
        print()
    print("* true value differs from what the controllers assume (nominal).")
    _print_robots()
    return 0


def _print_robots() -> None:
    from mwip.plant.robots import ROBOTS

    print()
    print(
        "Robots as built (mwip.plant.robots; motors, IMU, encoders; simulate one with "
        "[protocol] robot = NAME in a scenario file, e.g. scenarios/reference_gearmotor.toml):"
    )
    for preset in ROBOTS.values():
        print(f"{preset.name}: {preset.title}")
        p = preset.params
        print("  robot: " + ", ".join(f"{k} {v:.6g}" for k, v in p.as_dict().items()))
        print("  motor: " + ", ".join(f"{k} {v:.6g}" for k, v in preset.motor.as_dict().items()))
        print(f"  stall torque per wheel {preset.stall_torque:.4g} N m; encoder "
              f"{preset.encoder_cpr} counts/rev on the "
              f"{'motor shaft' if preset.encoder_on_motor_shaft else 'wheel'} = "
              f"{preset.counts_per_wheel_rev:.6g} per wheel revolution; "
              f"{'accelerometer and gyro' if preset.accelerometer else 'gyro only'}")  # fmt: skip
        for source in preset.sources:
            print(f"  source: {source}")
        print()
