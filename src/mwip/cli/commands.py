"""Command line: ``mwip reproduce``, ``mwip simulate``, ``mwip cases``, ``mwip montecarlo``.

Errors in arguments or files are reported in one line on stderr with exit status 2,
without a traceback.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

__all__ = ["main"]

_EPILOG = """\
examples:
  mwip cases                                  list the cases and their parameters
  mwip design --scenario scenarios/my_robot.toml   check gains and sampling for a robot
  mwip reproduce                              the paper's study -> results/reproduce-<time>/
  mwip reproduce --out my_run                 ... into my_run/ (must be empty, or --force)
  mwip simulate --case case2 --controller dscndo --plot run.png --csv run.csv
  mwip simulate --case case0 --controller lqr --scenario scenarios/my_robot.toml
  mwip montecarlo --n 1000 --controllers lqr-paper,dsc,dscndo --out mc_study
  mwip export-c --controller dscndo --scenario scenarios/my_robot.toml --out firmware/
  mwip animate my_run/trajectories.npz --case case2 --controller dscndo --out run.gif
  mwip simulate --case case0 --controller dscndo --excite prbs --log bal.csv
  mwip identify bal.csv --out ident           fit the robot to a log

Angles print in degrees; everything inside is SI with radians.
"""


class CliError(Exception):
    """A user error: printed as one line, exit status 2."""


class _Progress:
    """A one-line progress display on stderr, shown only for runs longer than ~1 s."""

    def __init__(self, label: str, stream=None):
        self.label = label
        self.stream = stream or sys.stderr
        self.start = time.perf_counter()
        self.shown = False

    def __call__(self, done: int, total: int, message: str = "") -> None:
        elapsed = time.perf_counter() - self.start
        if elapsed < 1.0 and done < total:
            return
        if not self.shown and done == total and elapsed < 1.0:
            return
        self.shown = True
        width = 28
        filled = int(width * done / max(total, 1))
        bar = "#" * filled + "." * (width - filled)
        end = "\n" if done >= total else ""
        self.stream.write(
            f"\r{self.label} [{bar}] {done}/{total} {elapsed:5.1f} s {message[:40]:<40}{end}"
        )
        self.stream.flush()


_MC_DEFAULTS = {
    "n": None,
    "controllers": "lqr-paper,dsc,dscndo",  # catalog.PAPER_CONTROLLERS (checked by a test)
    "perturb": 0.2,
    "slope_range": 0.0,
    "seed": 0,
}


def _cmd_montecarlo(args) -> int:
    from datetime import datetime

    from mwip.studies import montecarlo

    if args.resume and not args.out:
        raise ValueError("--resume needs --out DIR, the folder of the study to continue")
    out = (
        Path(args.out)
        if args.out
        else Path("results") / datetime.now().strftime("montecarlo-%Y%m%d-%H%M%S")
    )
    values = {k: getattr(args, k) for k in _MC_DEFAULTS}
    if args.resume and (out / "study.json").exists():
        stored = montecarlo.read_manifest(out)
        from_disk = {
            "n": stored.get("n"),
            "controllers": ",".join(stored.get("controllers", [])),
            "perturb": stored.get("perturb"),
            "slope_range": stored.get("slope_range_deg"),
            "seed": stored.get("seed"),
        }
        values = {k: (v if v is not None else from_disk[k]) for k, v in values.items()}
    values = {k: (v if v is not None else _MC_DEFAULTS[k]) for k, v in values.items()}
    if values["n"] is None:
        raise ValueError("--n N is required (the number of robots to draw)")
    scenario = args.scenario
    if scenario is None and args.resume and (out / "protocol.toml").exists():
        scenario = str(out / "protocol.toml")  # the protocol the study was started with
    protocol = _protocol(scenario, args.gain)
    progress = _Progress("montecarlo")
    t0 = time.perf_counter()
    try:
        table = montecarlo.run(
            values["n"], values["controllers"], perturb=values["perturb"],
            slope_range=values["slope_range"], seed=values["seed"], protocol=protocol,
            workers=args.workers,
            executor=args.executor, scheduler=args.scheduler, out=out, resume=args.resume,
            chunk_size=args.chunk_size, figure=not args.no_figure, progress=progress,
        )  # fmt: skip
    except KeyboardInterrupt:
        saved = montecarlo.saved_run_count(out)
        if saved == 0:
            where = f"{out}/ holds no finished run" if out.exists() else f"{out}/ was not created"
            print(f"\nmwip montecarlo: interrupted before any run finished; {where}",
                  file=sys.stderr)  # fmt: skip
        else:
            print(
                f"\nmwip montecarlo: interrupted; {saved} finished runs are saved in {out}/. "
                f"Continue with: mwip montecarlo --out {out} --resume",
                file=sys.stderr,
            )
        return 130
    elapsed = time.perf_counter() - t0
    print(montecarlo.summary_markdown(table))
    ext = "parquet" if (out / "runs.parquet").exists() else "csv"
    files = [f"runs.{ext}", "summary.md"] + ([] if args.no_figure else ["distributions.png"])
    print(f"{len(table)} rows ({table.spec.n} runs x {len(table.controllers)} controllers) "
          f"in {elapsed:.1f} s; wrote {', '.join(files)} to {out}/")  # fmt: skip
    return 0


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
    print("Robots as built (mwip.plant.robots; motors, IMU, encoders; not yet simulated):")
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


def _output_file(value: str, force: bool, option: str, suffixes: tuple[str, ...] = ()) -> Path:
    """``value`` as a file to write, checked before any work: its folder exists, it is not
    a folder, it has an allowed suffix, and an existing file is replaced only with --force."""
    path = Path(value)
    if suffixes and path.suffix.lower() not in suffixes:
        raise CliError(f"{option} {value}: must end in {' or '.join(suffixes)}")
    if not path.parent.is_dir():
        raise CliError(f"{option} {value}: there is no folder {str(path.parent)!r}")
    if path.is_dir():
        raise CliError(f"{option} {value}: is a folder; give a file name")
    if (path.exists() or path.is_symlink()) and not force:
        raise CliError(f"{option} {value}: already exists; use --force to replace it")
    return path


def _protocol(path: str | None, gains=None, controller: str | None = None):
    """The scenario file's protocol (default the paper's) with the ``--gain`` settings
    ``gains`` applied (``controller``: the NAME of a ``--gain KEY=VALUE``)."""
    from mwip.sim.protocol import load_protocol, paper_protocol

    protocol = load_protocol(path) if path else paper_protocol()
    if gains:
        from mwip.control.gains import apply_gains

        default = controller if controller in ("dsc", "dscndo", "lqr") else None
        protocol = protocol.replace(controllers=apply_gains(protocol.controllers, gains, default))
    return protocol


_GAIN_HELP = (
    "set a gain, NAME.KEY=VALUE (e.g. dscndo.k11_per_s=40, dscndo.x_inv=0.05, "
    "lqr.Q=[1,1,1,1]); repeatable; overrides the --scenario's [controller.NAME]"
)


def _cmd_reproduce(args) -> int:
    from mwip.studies.reproduce import reproduce

    progress = _Progress("reproduce")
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


def _cmd_simulate(args) -> int:
    from mwip.plant.cases import get_case
    from mwip.sim.loop import simulate
    from mwip.sim.metrics import run_metrics
    from mwip.sim.protocol import make_controller

    protocol = _protocol(args.scenario, args.gain, args.controller)
    if args.case == "custom":
        if protocol.robot is None:
            raise CliError("--case custom needs a --scenario file with a [robot] table")
        case = protocol.robot
    else:
        case = get_case(args.case)
    if args.duration is not None:
        if not (args.duration > 0 and math.isfinite(args.duration)):
            raise CliError(f"--duration {args.duration!r}: must be a finite value > 0 s")
        protocol = protocol.replace(duration=args.duration)
    outputs = {
        "csv": args.csv and _output_file(args.csv, args.force, "--csv", (".csv",)),
        "plot": args.plot and _output_file(args.plot, args.force, "--plot", (".png",)),
        "log": args.log and _output_file(args.log, args.force, "--log", (".csv",)),
    }
    controller = make_controller(args.controller, case, protocol)
    if args.excite:
        from mwip.cli.identify import excitation
        from mwip.identify import Excited

        controller = Excited(controller, excitation(args.excite))
    scenario = protocol.scenario(case, seed=args.seed)
    result = simulate(controller, scenario, record_every=args.record_every)
    m = run_metrics(result)
    print(f"{controller.name} on {case.name}: {result.message}")
    print(f"  RMS tilt     {math.degrees(m.rms_tilt):9.4f} deg")
    print(f"  RMS yaw      {math.degrees(m.rms_yaw):9.4f} deg")
    print(f"  peak tilt    {math.degrees(m.peak_tilt):9.4f} deg")
    print(f"  RMS torque   {m.rms_torque:9.4f} N m")
    print(f"  final speed  {m.final_speed:+9.4f} m/s")
    print(f"  distance     {m.distance:9.4f} m")
    print(f"  at limit     {100 * m.saturation:9.1f} % of samples")
    if outputs["csv"]:
        _write_csv(result, outputs["csv"])
        print(f"wrote {args.csv}")
    if outputs["plot"]:
        from mwip.viz.figures import plot_result

        plot_result(result, outputs["plot"])
        print(f"wrote {args.plot}")
    if args.log:
        from mwip.identify import log_from_result, write_log

        written = write_log(log_from_result(result, name=Path(args.log).name), args.log)
        print(f"wrote {' and '.join(map(str, written))}")
    return 0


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
        _output_file(args.write, args.force, "--write", (".toml",))
    protocol = _protocol(args.scenario, args.gain)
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
    from mwip.studies.driving import design_report

    print(design_report(nominal, plant, Ts, protocol.torque_limit))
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


def _cmd_tune(args) -> int:
    from datetime import datetime

    from mwip.studies.tune import Objective, tune

    if args.resume and not args.out:
        raise CliError("--resume needs --out DIR, the folder of the run to continue")
    out = Path(args.out) if args.out else (
        Path("results") / datetime.now().strftime("tune-%Y%m%d-%H%M%S")
    )  # fmt: skip
    protocol = _protocol(args.scenario)
    start = None
    if args.start:
        from mwip.control.gains import apply_gains

        start = apply_gains(protocol.controllers, args.start, args.controller)
    result = tune(
        args.controller, Objective.parse(args.objective), n=args.n, n_holdout=args.holdout,
        seed=args.seed, perturb=args.perturb, slope_range=args.slope_range, protocol=protocol,
        start=start, max_evals=args.evals, design_limits=args.design_limits,
        workers=args.workers, out=out, resume=args.resume,
        progress=_Progress("tune"),
    )  # fmt: skip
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
        out, protocol=_protocol(args.scenario), n_monte_carlo=args.n, overwrite=args.force,
        progress=lambda m: print(f"drive: {m}"),
    )  # fmt: skip
    print(study.summary)
    print(f"wrote {len(study.files)} files to {out}/ (summary: {out}/drive_summary.md)")
    return 0


def _cmd_export_c(args) -> int:
    from mwip.codegen.exact import export_c
    from mwip.control.catalog import ALL_CONTROLLERS, DRIVE_CONTROLLERS
    from mwip.plant.cases import CASES
    from mwip.sim.protocol import make_controller

    if args.controller not in ALL_CONTROLLERS:
        raise CliError(
            f"unknown controller {args.controller!r}; choose one of: {', '.join(ALL_CONTROLLERS)}"
        )
    if args.fast and args.controller in DRIVE_CONTROLLERS:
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
    protocol = _protocol(args.scenario, args.gain, args.controller)
    case = protocol.robot if protocol.robot is not None else CASES["case0"]
    controller = make_controller(args.controller, case, protocol)
    from mwip.control.motor_drive import VoltageDrive

    if isinstance(controller, VoltageDrive):  # the robot as built: export the torque law
        controller = controller.controller
    precision = "float" if args.float else "double"
    names = [args.name] + (["mwip_io"] if args.io else [])
    for path in (Path(args.out) / f"{n}{ext}" for n in names for ext in (".h", ".c")):
        if path.exists() and not args.force:
            raise CliError(f"{path} already exists; use --force to replace it")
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


def _cmd_animate(args) -> int:
    from mwip.viz.animation import animate, gif_fps

    params = slope = None
    if args.scenario:
        robot = _protocol(args.scenario).robot
        if robot is None:
            raise CliError(f"--scenario {args.scenario}: needs a [robot] table")
        params, slope = robot.plant, robot.slope
    if args.slope_deg is not None:
        slope = math.radians(args.slope_deg)
    source = Path(args.source)
    out = Path(args.out) if args.out else source.with_suffix(".gif")
    if out.exists() and not args.force:
        raise CliError(f"{out} already exists; use --force to replace it")
    t0 = time.perf_counter()
    anim = animate(
        source, None, fps=gif_fps(args.fps) if out.suffix.lower() == ".gif" else args.fps,
        speed=args.speed, size=(args.width, args.height), start=args.start, stop=args.stop,
        case=args.case, controller=args.controller, params=params, slope=slope,
        counts_per_rev=args.cpr, torque_limit=args.torque_limit,
    )  # fmt: skip
    try:
        anim.save(out)
    except ImportError as exc:
        raise CliError(str(exc)) from None
    print(f"wrote {out}: {len(anim)} frames at {anim.fps:g} frames/s, {args.width} x "
          f"{args.height} px, {anim.traj.duration:g} s of run at {args.speed:g}x, "
          f"in {time.perf_counter() - t0:.1f} s")  # fmt: skip
    return 0


def _radius(eig) -> float:
    """Largest |eigenvalue| apart from the structural integrators at exactly 1."""
    import numpy as np

    rest = eig[np.abs(eig - 1.0) > 1e-9]
    return float(np.max(np.abs(rest))) if rest.size else 0.0


def _write_csv(result, path: Path) -> None:
    import csv
    import io

    from mwip._files import write_file

    cols = result.columns()
    units = result.column_units()
    names = list(cols)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow([_with_unit(n, units.get(n, "")) for n in names])
    for row in zip(*(cols[n] for n in names), strict=True):
        w.writerow([f"{v:.9g}" for v in row])
    try:
        write_file(path, buf.getvalue())
    except OSError as exc:
        raise CliError(f"cannot write {str(path)!r}: {exc.strerror or exc}") from None


#: How a unit is written into a column name (``theta_rad``, ``u_r_Nm``, ...).
_UNIT_SUFFIX = {"": "", "rad": "_rad", "rad/s": "_rad_s", "m": "_m", "m/s": "_mps",
                "s": "_s", "N m": "_Nm", "1": ""}  # fmt: skip


def _with_unit(name: str, unit: str) -> str:
    suffix = _UNIT_SUFFIX.get(unit)
    if suffix is None:
        suffix = "_" + unit.replace(" ", "").replace("/", "_per_")
    return name + suffix


def _parser() -> argparse.ArgumentParser:
    from mwip.control.catalog import ALL_CONTROLLERS, CONTROLLERS, PAPER_CONTROLLERS

    p = argparse.ArgumentParser(
        prog="mwip",
        description=(
            "Mobile wheeled inverted pendulum: the NDO-based dynamic surface controller of "
            "Huang et al. (IEEE TCST 2015), its LQR baseline, and a realistic sampled-data "
            "simulation of the paper's experiments."
        ),
        epilog=_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = p.add_subparsers(dest="command", metavar="COMMAND")

    s = sub.add_parser(
        "cases", help="list the cases with their true and nominal parameters, and the robots"
    )
    s.set_defaults(func=_cmd_cases)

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

    s = sub.add_parser("simulate", help="one closed-loop run, with metrics, plot and CSV")
    s.add_argument("--case", required=True, choices=["case0", "case1", "case2", "custom"],
                   help="the plant (custom: the [robot] of --scenario)")  # fmt: skip
    s.add_argument("--controller", required=True, choices=list(ALL_CONTROLLERS))
    s.add_argument("--scenario", metavar="FILE", help="TOML protocol file (default: the paper's)")
    s.add_argument("--duration", type=float, metavar="S", help="override the protocol duration")
    s.add_argument("--seed", type=int, help="override the sensor-noise seed")
    s.add_argument("--plot", metavar="FILE", help="write a PNG of the run")
    s.add_argument("--csv", metavar="FILE", help="write the samples as CSV (units in the header)")
    s.add_argument("--force", action="store_true", help="replace existing --csv/--plot/--log")
    s.add_argument("--record-every", type=int, default=1, metavar="K",
                   help="keep every K-th sample (long runs; default 1)")  # fmt: skip
    s.add_argument("--log", metavar="FILE.csv",
                   help="write an identification log (CSV + TOML beside it)")  # fmt: skip
    s.add_argument("--excite", choices=("prbs", "chirp"),
                   help="add an identification excitation to the controller's torque")  # fmt: skip
    s.add_argument("--gain", action="append", metavar="NAME.KEY=VALUE", help=_GAIN_HELP)
    s.set_defaults(func=_cmd_simulate)

    s = sub.add_parser("design", help="design checks: DSC margins, NDO rates, LQR stability")
    s.add_argument("--scenario", metavar="FILE", help="TOML file whose [nominal]/[robot] to check")
    s.add_argument("--max-tilt-rate", type=float, default=2.0, metavar="RAD_S",
                   help="assumed bound on |theta'| for Lemma 1 (default 2 rad/s)")  # fmt: skip
    s.add_argument("--beta", type=float, default=5.0, metavar="PER_S",
                   help="NDO rate (1/s) the advice and --write aim at (default 5)")  # fmt: skip
    s.add_argument("--write", metavar="FILE",
                   help="write the scenario with gains that pass the gain conditions")  # fmt: skip
    s.add_argument("--force", action="store_true", help="replace an existing --write FILE")
    s.add_argument("--gain", action="append", metavar="NAME.KEY=VALUE", help=_GAIN_HELP)
    s.set_defaults(func=_cmd_design)

    s = sub.add_parser(
        "tune", help="search DSC/DSCNDO gains over a Monte Carlo population",
        description="Nelder-Mead over the log-gains; each candidate runs on N drawn robots; "
        "objective J = weighted mean RMS tilt (deg), distance (m), RMS torque (N m); any fall "
        "makes a candidate infeasible (never the best). The best is compared with the "
        "paper's gains on a held-out population (seed + 1). See mwip.studies.tune.",
    )  # fmt: skip
    s.add_argument("--controller", choices=("dsc", "dscndo"), default="dscndo")
    s.add_argument("--objective", default="tilt=1", metavar="tilt=W,drift=W,torque=W",
                   help="weights of the objective (default tilt=1)")  # fmt: skip
    s.add_argument("--n", type=int, default=20, help="training robots (default 20)")
    s.add_argument("--holdout", type=int, default=40, help="held-out robots (default 40)")
    s.add_argument("--evals", type=int, default=60, help="candidates evaluated (default 60)")
    s.add_argument("--seed", type=int, default=0, help="population seed (default 0)")
    s.add_argument("--perturb", type=float, default=0.2, help="factors in [1-P, 1+P]")
    s.add_argument("--slope-range", type=float, default=0.0, metavar="DEG")
    s.add_argument("--scenario", metavar="FILE", help="protocol, base robot, starting gains")
    s.add_argument("--start", action="append", metavar="KEY=VALUE",
                   help="starting gain (e.g. k11_per_s=10); repeatable")  # fmt: skip
    s.add_argument("--workers", type=int, metavar="W", help="local workers (default: CPUs)")
    s.add_argument("--out", metavar="DIR", help="output folder (default results/tune-<time>)")
    s.add_argument("--resume", action="store_true", help="reuse the evaluations in --out")
    s.add_argument("--design-limits", action="store_true",
                   help="keep Theorem 1's gamma > 0 and every rate x Ts <= 0.5")  # fmt: skip
    s.set_defaults(func=_cmd_tune)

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

    s = sub.add_parser(
        "export-c", help="write a controller as C99 code (.h + .c) for a microcontroller",
        description="Write the controller, designed on the [nominal] robot of --scenario "
        "(default: the reference robot of case0) for the scenario's sampling period and "
        "torque limit, as a dependency-free C99 module NAME.h + NAME.c.",
    )  # fmt: skip
    s.add_argument("--controller", required=True,
                   metavar="{" + ",".join(ALL_CONTROLLERS) + "}",
                   help="the controller to export (dscndo-drive and lqi track the command "
                   "(v_d, omega_d) passed to their step, docs/drive.md)")  # fmt: skip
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
    s.add_argument("--gain", action="append", metavar="NAME.KEY=VALUE", help=_GAIN_HELP)
    s.set_defaults(func=_cmd_export_c)

    s = sub.add_parser(
        "animate", help="a GIF or MP4 of a run: side view, top view, tilt and speed",
        description="Animate a run from a trajectories.npz (mwip reproduce) or a robot log "
        "CSV (columns t, u_r, u_l, enc_r, enc_l, gyro, tilt). Real time by default.",
    )  # fmt: skip
    s.add_argument("source", help="trajectories.npz or log .csv")
    s.add_argument("--out", metavar="FILE", help="output .gif or .mp4 (default SOURCE.gif)")
    s.add_argument("--case", help="run to take from a .npz holding several (e.g. case2)")
    s.add_argument("--controller", help="controller of that run (e.g. dscndo)")
    s.add_argument("--fps", type=float, default=10.0, help="frames per second (default 10)")
    s.add_argument("--speed", type=float, default=1.0,
                   help="playback speed, 1 = real time (default 1)")  # fmt: skip
    s.add_argument("--width", type=int, default=640, help="frame width, px (default 640)")
    s.add_argument("--height", type=int, default=400, help="frame height, px (default 400)")
    s.add_argument("--start", type=float, metavar="S", help="first instant shown (s)")
    s.add_argument("--stop", type=float, metavar="S", help="last instant shown (s)")
    s.add_argument("--cpr", type=int, default=1024,
                   help="log: encoder counts per wheel revolution (default 1024)")  # fmt: skip
    s.add_argument("--scenario", metavar="FILE", help="TOML with the [robot] to draw")
    s.add_argument("--slope-deg", type=float, metavar="DEG", help="log: ground slope")
    s.add_argument("--torque-limit", type=float, default=1.5, metavar="NM",
                   help="log: torque of a full-length arrow (default 1.5 N m)")  # fmt: skip
    s.add_argument("--force", action="store_true", help="replace an existing output file")
    s.set_defaults(func=_cmd_animate)

    s = sub.add_parser(
        "montecarlo",
        help="robustness study: many perturbed robots, per-controller statistics",
        description=(
            "Draw N robots around the reference robot or --scenario's [robot] (parameters "
            "scaled by factors in [1-p, 1+p], a payload of 0-0.8 kg, a slope), run every "
            "controller on each under the paper's protocol or --scenario's, and write the "
            "per-run table, summary.md and distributions.png to --out. Finished chunks "
            "are written as they arrive; "
            "--resume continues an interrupted study."
        ),
    )
    s.add_argument("--n", type=int, metavar="N", help="number of robots (runs)")
    s.add_argument("--scenario", metavar="FILE",
                   help="TOML protocol; its [robot] is the robot the draws perturb around "
                   "(default: the paper's protocol and the reference robot)")  # fmt: skip
    s.add_argument("--controllers", metavar="LIST",
                   help=f"comma-separated, from {','.join(CONTROLLERS)} "
                   f"(default {','.join(PAPER_CONTROLLERS)})")  # fmt: skip
    s.add_argument("--perturb", type=float, metavar="P",
                   help="parameter factors in [1-P, 1+P], 0 <= P < 1 (default 0.2)")  # fmt: skip
    s.add_argument("--slope-range", type=float, metavar="DEG",
                   help="slopes uniform in [-DEG, DEG] (default 0)")  # fmt: skip
    s.add_argument("--seed", type=int, metavar="S", help="study seed (default 0)")
    s.add_argument("--workers", type=int, metavar="W", help="local workers (default: CPUs)")
    s.add_argument("--executor", choices=("threads", "processes"), default="threads",
                   help="local pool (default threads; the kernel releases the GIL)")  # fmt: skip
    s.add_argument("--scheduler", metavar="ADDRESS",
                   help="Dask scheduler, tcp://HOST:PORT (needs mwip[distributed])")  # fmt: skip
    s.add_argument("--chunk-size", type=int, metavar="K", help="runs per chunk")
    s.add_argument("--out", metavar="DIR",
                   help="study folder (default results/montecarlo-<time>)")  # fmt: skip
    s.add_argument("--resume", action="store_true",
                   help="continue the study in --out; missing arguments come from it")  # fmt: skip
    s.add_argument("--no-figure", action="store_true", help="skip distributions.png")
    s.add_argument("--gain", action="append", metavar="NAME.KEY=VALUE", help=_GAIN_HELP)
    s.set_defaults(func=_cmd_montecarlo)

    from mwip.cli.firmware import register_cli as _register_firmware

    _register_firmware(sub)
    from mwip.cli.identify import register as register_identify

    register_identify(sub)
    return p


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    from mwip.errors import MwipError

    try:
        return int(args.func(args) or 0)
    except (CliError, MwipError, ValueError, FileExistsError) as exc:
        print(f"mwip {args.command}: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except OSError as exc:
        where = f" {str(exc.filename)!r}" if exc.filename else ""
        print(f"mwip {args.command}: error: cannot use{where}: {exc.strerror or exc}",
              file=sys.stderr)  # fmt: skip
        return 2
    except KeyboardInterrupt:
        print(f"mwip {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
