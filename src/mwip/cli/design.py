"""``mwip design``: the design checks of a robot and its gains.

DSC margins (Theorem 1), NDO rates (Lemma 1), the sampled loop's stability, the tracking
controllers' section, the verdicts, and gains that pass them.
"""

from __future__ import annotations

from pathlib import Path

from mwip.cli._common import GAIN_HELP, CliError, Outputs, scenario_protocol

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
                   help="write the scenario (its comments and layout kept) with gains that "
                   "pass every condition gains can pass; says which cannot, and why")  # fmt: skip
    s.add_argument("--force", action="store_true", help="replace an existing --write FILE")
    s.add_argument("--gain", action="append", metavar="NAME.KEY=VALUE", help=GAIN_HELP)
    s.set_defaults(func=_cmd_design)


def _cmd_design(args) -> int:

    from mwip.analysis.design import check_options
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

    # Every argument is checked before any work: the options, the output, the scenario, and
    # whether gains that pass exist at all (--write).
    check_options(args.max_tilt_rate, args.beta, ("--max-tilt-rate", "--beta"))
    write = args.write and Outputs(args.force, {"--scenario": args.scenario}).file(
        args.write, "--write", (".toml",)
    )
    protocol = scenario_protocol(args.scenario, args.gain)
    suggestion = _suggestion(args, protocol) if write else None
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
    return _design_verdicts(args, protocol, write, suggestion)


def _suggestion(args, protocol):
    """Return the gains --write will write, rounded, and the digits they are rounded to."""
    from mwip.analysis.design import round_gains, suggest_gains

    options = dict(max_tilt_rate=args.max_tilt_rate, target_beta=args.beta)
    try:
        gains = suggest_gains(protocol, **options)
    except ValueError as exc:
        raise CliError(f"--write {args.write}: no gains to write: {exc}") from None
    return round_gains(protocol, gains, **options)


def _design_verdicts(args, protocol, write: Path | None, suggestion) -> int:
    from mwip._files import write_file
    from mwip.analysis.design import WRITE_DIGITS, design_report, unfixable
    from mwip.sim.protocol import load_protocol, paper_protocol

    report = design_report(protocol, max_tilt_rate=args.max_tilt_rate, target_beta=args.beta)
    print("\nVerdicts (the protocol's gains; mwip.analysis.design):")
    print(report.to_text(), end="")
    if write:
        gains, digits = suggestion
        if args.scenario:
            source, before = Path(args.scenario).read_text(), load_protocol(args.scenario)
        else:
            source = (before := paper_protocol()).to_toml()
        more = "" if digits == WRITE_DIGITS else f" ({WRITE_DIGITS} would break a condition)"
        header = (f"{_HEADER} gains passing Theorem 1 and the sampling limits, X^-1 for beta >= "
                  f"{args.beta:g} 1/s, the designed LQR's weights where its sampled loop was "
                  f"unstable; the values it changed rounded to {digits} significant digits"
                  f"{more}\n")  # fmt: skip
        try:
            write_file(write, header + _with_gains(source, before.controllers, gains))
        except OSError as exc:
            raise CliError(f"cannot write {str(write)!r}: {exc.strerror}") from None
        # The re-check reads the file back: what `mwip design --scenario FILE` will say.
        again = design_report(load_protocol(write), max_tilt_rate=args.max_tilt_rate,
                              target_beta=args.beta)  # fmt: skip
        print(f"\nwrote {write}; its verdicts:")
        print(again.to_text(), end="")
        for line in unfixable(again):
            print(f"  {line}")
    return 0


_HEADER = "# Written by mwip design --write:"


def _with_gains(source: str, before, gains) -> str:
    """``source`` (a scenario file's text) with the ``[controller.*]`` tables of ``gains``.

    Only the controllers whose settings differ from ``before`` (the file's own) are
    written, and of them the keys the file has or whose values change; every other line,
    comment and blank of the file stays as it was (tomlkit).
    """
    import tomlkit

    from mwip.control.gains import TUNABLE, DSCSettings, LQRSettings

    lines = source.splitlines(keepends=True)
    if lines and lines[0].startswith(_HEADER):  # the file was written by --write before
        source = "".join(lines[1:])
    doc = tomlkit.parse(source)
    for name in TUNABLE:
        default = LQRSettings() if name == "lqr" else DSCSettings()
        new, old = gains.get(name) or default, before.get(name) or default
        if new == old:
            continue
        values = {k: _file_value(k, v) for k, v in new.as_dict().items()}
        kept = {k: _file_value(k, v) for k, v in old.as_dict().items()}
        if "controller" not in doc:
            doc.add(tomlkit.nl())
            doc.add("controller", tomlkit.table(is_super_table=True))
        tables = doc["controller"]
        if name not in tables:
            tables[name] = tomlkit.table()
        table = tables[name]
        for key in [k for k in table if k not in values]:
            del table[key]
        for key, value in values.items():  # a key the file has, or a value it changes
            if key in table or kept.get(key) != value:
                table[key] = value
    return tomlkit.dumps(doc)


def _file_value(key: str, value):
    """Return a settings value as the file writes it: a diagonal Q or R as its diagonal."""
    import numpy as np

    if key in ("Q", "R"):
        m = np.array(value)
        if np.array_equal(m, np.diag(np.diag(m))):
            return [float(v) for v in np.diag(m)]
    return value


def _radius(eig) -> float:
    """Largest |eigenvalue| apart from the structural integrators at exactly 1."""
    import numpy as np

    rest = eig[np.abs(eig - 1.0) > 1e-9]
    return float(np.max(np.abs(rest))) if rest.size else 0.0
