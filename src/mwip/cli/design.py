"""``mwip design``: the design checks of a robot and its gains.

DSC margins (Theorem 1), NDO rates (Lemma 1), the sampled loop's stability, the tracking
controllers' section, the verdicts, and gains that pass them.
"""

from __future__ import annotations

from pathlib import Path

from mwip.cli._common import GAIN_HELP, CliError, output_file, scenario_protocol

__all__ = ["add_design"]


def add_design(sub) -> None:
    """Add ``mwip design`` to the subparsers ``sub`` (:func:`mwip.cli.parser.build_parser`)."""
    s = sub.add_parser("design", help="design checks: DSC margins, NDO rates, LQR stability")
    s.add_argument("--scenario", metavar="FILE", help="TOML file whose [nominal]/[robot] to check")
    s.add_argument("--max-tilt-rate", type=float, default=2.0, metavar="RAD_S",
                   help="assumed bound on |theta'| for Lemma 1 (default 2 rad/s)")  # fmt: skip
    s.add_argument("--beta", type=float, default=5.0, metavar="PER_S",
                   help="NDO rate (1/s) the advice and --write aim at (default 5)")  # fmt: skip
    s.add_argument("--write", metavar="FILE",
                   help="write the scenario with gains that pass the gain conditions")  # fmt: skip
    s.add_argument("--force", action="store_true", help="replace an existing --write FILE")
    s.add_argument("--gain", action="append", metavar="NAME.KEY=VALUE", help=GAIN_HELP)
    s.set_defaults(func=_cmd_design)


def _cmd_design(args) -> int:

    from mwip.control import (
        LQR,
        PAPER_X_INV,
        DSCGains,
        asbuilt_loop_eigenvalues,
        ndo_gain,
        ndo_rate,
        observer_rates,
        sampled_loop_eigenvalues,
        stability_margins,
    )
    from mwip.plant.params import RobotParams

    if args.write:  # checked before any work
        output_file(args.write, args.force, "--write", (".toml",))
    protocol = scenario_protocol(args.scenario, args.gain)
    nominal = protocol.robot.nominal if protocol.robot else RobotParams.reference()
    plant = protocol.as_built(protocol.robot.plant if protocol.robot else nominal)
    nominal = protocol.as_built(nominal)
    Ts = protocol.sampling_period
    where = "the [nominal] robot of " + args.scenario if protocol.robot else "the reference robot"
    print(
        f"Design checks for {where}, Ts = {1e3 * Ts:g} ms, "
        f"actuation delay {1e3 * protocol.actuation_delay:g} ms"
    )
    print(f"  m11 {nominal.m11:.6g}  m12 {nominal.m12:.6g}  m22 {nominal.m22:.6g}  "
          f"m33 {nominal.m33:.6g}  Ibl {nominal.Ibl:.6g}  Gb {nominal.Gb:.6g}")  # fmt: skip
    g = DSCGains()
    m = stability_margins(nominal, g)
    print("\nDSC, paper gains k = 35, T = 0.015 s: Theorem 1 conditions (35)-(36)")
    for i, a in enumerate(m.as_tuple(), start=1):
        print(f"  a{i} = {a:9.4f}")
    verdict = "satisfied" if m.satisfied else "NOT satisfied"
    print(f"  gamma = min(a_i) = {m.gamma:.4f}: {verdict}"
          f" (printed a6 = {m.a6_printed:.4f}, a typo)")  # fmt: skip
    print(f"\nNDO, X^-1 = {PAPER_X_INV} I3 (Lemma 1, |theta'|max = {args.max_tilt_rate} rad/s)")
    rates = observer_rates(nominal, PAPER_X_INV)
    print(f"  observer rates at theta = 0: {', '.join(f'{r:.3g}' for r in rates)} 1/s "
          f"(fastest x Ts = {rates[-1] * Ts:.3f}; 1/Ts = {1 / Ts:.0f} 1/s)")  # fmt: skip
    print(f"  guaranteed rate beta = {ndo_rate(nominal, PAPER_X_INV, args.max_tilt_rate):.4f} 1/s;"
          f" beta = 5 1/s would need X^-1 = "
          f"{ndo_gain(nominal, 5.0, args.max_tilt_rate):.4f}")  # fmt: skip
    print("\nLQR, u = +K x on x = [theta, psi_dot, theta_dot, alpha_dot]")
    ctrls = [("paper's gains", LQR.paper(sampling_period=Ts)),
             ("designed, continuous", LQR.design(nominal, discrete=False, sampling_period=Ts)),
             ("designed for Ts", LQR.design(nominal, sampling_period=Ts))]  # fmt: skip
    for label, c in ctrls:
        delay = protocol.actuation_delay
        diff = _radius(sampled_loop_eigenvalues(plant, c, actuation_delay=delay))
        exact = _radius(
            sampled_loop_eigenvalues(plant, c, differenced_encoders=False, actuation_delay=delay)
        )
        k = ", ".join(f"{v:.4f}" for v in c.gain[0])
        print(f"  {label:<22} K_r = [{k}]")
        print(f"  {'':<22} largest |eigenvalue| of the sampled loop: {diff:.4f} with "
              f"encoder-differenced speed, {exact:.4f} with exact speed")  # fmt: skip
        if protocol.motor is not None or protocol.imu is not None:
            kw = dict(motor=protocol.motor, imu=protocol.imu, estimator=protocol.estimator)
            built = _radius(asbuilt_loop_eigenvalues(plant, c, **kw))
            print(f"  {'':<22} as built (motors, tilt estimator, accelerometer): {built:.4f}")
            step = protocol.sensors.resolution(plant.gear_ratio) / Ts  # one count per Ts
            if (
                protocol.motor is not None
                and step * plant.gear_ratio > protocol.motor.coulomb_speed
            ):
                coarse = _radius(asbuilt_loop_eigenvalues(plant, c, rate_resolution=step, **kw))
                print(f"  {'':<22} with the encoder's rate step ({step:.3g} rad/s a count): "
                      f"{coarse:.4f} (the friction compensation acts as a relay)")  # fmt: skip
    print("  (> 1: unstable; the wheel-angle and yaw-angle integrators at exactly 1 are left out)")
    from mwip.analysis.design import tracking_report

    print(tracking_report(nominal, plant, Ts, protocol.torque_limit))
    return _design_verdicts(args, protocol)


def _design_verdicts(args, protocol) -> int:
    from mwip._files import write_file
    from mwip.analysis.design import design_report, suggest_gains

    report = design_report(protocol, max_tilt_rate=args.max_tilt_rate, target_beta=args.beta)
    print("\nVerdicts (the protocol's gains; mwip.analysis.design):")
    print(report.to_text(), end="")
    if args.write:
        path = Path(args.write)
        gains = suggest_gains(protocol, max_tilt_rate=args.max_tilt_rate, target_beta=args.beta)
        new = protocol.replace(controllers=gains)
        header = (f"# Written by mwip design: DSC/DSCNDO gains passing Theorem 1 and the sampling "
                  f"limits, X^-1 for beta >= {args.beta:g} 1/s\n")  # fmt: skip
        try:
            write_file(path, header + new.to_toml())
        except OSError as exc:
            raise CliError(f"cannot write {str(path)!r}: {exc.strerror}") from None
        again = design_report(new, max_tilt_rate=args.max_tilt_rate, target_beta=args.beta)
        print(f"\nwrote {path}; its verdicts:")
        print(again.to_text(), end="")
    return 0


def _radius(eig) -> float:
    """Largest |eigenvalue| apart from the structural integrators at exactly 1."""
    import numpy as np

    rest = eig[np.abs(eig - 1.0) > 1e-9]
    return float(np.max(np.abs(rest))) if rest.size else 0.0
