"""``mwip simulate`` and ``mwip animate``: one run, and its animation.

``mwip simulate`` makes one closed-loop run, with metrics, plot, CSV and identification
log; ``mwip animate`` a GIF or MP4 of a run.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

from mwip.cli._common import (
    GAIN_HELP,
    CliError,
    Outputs,
    build_controller,
    controller_entry,
    controller_help,
    scenario_protocol,
)

__all__ = ["add_simulate", "add_animate"]


def add_simulate(sub) -> None:
    """Add ``mwip simulate`` to the subparsers ``sub`` (:func:`mwip.cli.parser.build_parser`)."""
    s = sub.add_parser("simulate", help="one closed-loop run, with metrics, plot and CSV")
    s.add_argument("--case", required=True, choices=["case0", "case1", "case2", "custom"],
                   help="the plant (custom: the [robot] of --scenario)")  # fmt: skip
    s.add_argument("--controller", required=True, metavar="NAME|MODULE:ATTR",
                   help=controller_help("the controller to run"))  # fmt: skip
    s.add_argument("--scenario", metavar="FILE", help="TOML protocol file (default: the paper's)")
    s.add_argument("--duration", type=float, metavar="S", help="override the protocol duration")
    s.add_argument("--seed", type=int, help="override the sensor-noise seed")
    s.add_argument("--plot", metavar="FILE", help="write a PNG of the run")
    s.add_argument("--csv", metavar="FILE", help="write the samples as CSV (units in the header)")
    s.add_argument("--force", action="store_true",
                   help="replace existing --csv/--plot/--log/--animate")  # fmt: skip
    s.add_argument("--record-every", type=int, default=1, metavar="K",
                   help="keep every K-th sample in the CSV, plot and log (long runs; "
                   "default 1); the metrics are over every sample")  # fmt: skip
    s.add_argument("--log", metavar="FILE.csv",
                   help="write an identification log (CSV + TOML beside it)")  # fmt: skip
    s.add_argument("--excite", choices=("prbs", "chirp"),
                   help="add an identification excitation to the controller's torque")  # fmt: skip
    s.add_argument("--gain", action="append", metavar="NAME.KEY=VALUE", help=GAIN_HELP)
    s.add_argument("--animate", metavar="FILE",
                   help="write a GIF or MP4 of the run (side view, top view, traces)")  # fmt: skip
    s.set_defaults(func=_cmd_simulate)


def add_animate(sub) -> None:
    """Add ``mwip animate`` to the subparsers ``sub`` (:func:`mwip.cli.parser.build_parser`)."""
    s = sub.add_parser(
        "animate", help="a GIF or MP4 of a run: side view, top view, tilt and speed",
        description="Animate a run from a trajectories.npz (mwip reproduce), the CSV of "
        "mwip simulate --csv, or a robot log CSV (columns t, u_r, u_l, enc_r, enc_l, gyro, "
        "tilt; its TOML beside it gives the encoders and the robot). Real time by default.",
    )  # fmt: skip
    s.add_argument("source", help="trajectories.npz, a run's CSV or a log .csv")
    s.add_argument("--out", metavar="FILE", help="output .gif or .mp4 (default SOURCE.gif)")
    s.add_argument("--case", help="run to take from a .npz holding several (e.g. case2); "
                   "a run CSV: its robot")  # fmt: skip
    s.add_argument("--controller", help="controller of that run (e.g. dscndo)")
    s.add_argument("--fps", type=float, default=10.0, help="frames per second (default 10)")
    s.add_argument("--speed", type=float, default=1.0,
                   help="playback speed, 1 = real time (default 1)")  # fmt: skip
    s.add_argument("--width", type=int, default=640, help="frame width, px (default 640)")
    s.add_argument("--height", type=int, default=400, help="frame height, px (default 400)")
    s.add_argument("--start", type=float, metavar="S", help="first instant shown (s)")
    s.add_argument("--stop", type=float, metavar="S", help="last instant shown (s)")
    s.add_argument("--cpr", type=int,
                   help="log without its TOML: encoder counts per wheel revolution (a "
                   "log's TOML gives it, and the robot's measured r, b, mb, mw and torque "
                   "limit)")  # fmt: skip
    s.add_argument("--scenario", metavar="FILE", help="TOML with the [robot] to draw")
    s.add_argument("--slope-deg", type=float, metavar="DEG", help="log: ground slope")
    s.add_argument("--torque-limit", type=float, metavar="NM",
                   help="log or run CSV: torque of a full-length arrow (default the log's "
                   "torque limit, else 1.5 N m)")  # fmt: skip
    s.add_argument("--force", action="store_true", help="replace an existing output file")
    s.set_defaults(func=_cmd_animate)


def _cmd_simulate(args) -> int:
    from mwip.plant.cases import get_case
    from mwip.sim.loop import simulate
    from mwip.sim.metrics import run_metrics, tracking_errors

    entry = controller_entry(args.controller)
    protocol = scenario_protocol(args.scenario, args.gain, args.controller)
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
    claimed = Outputs(args.force, {"--scenario": args.scenario})
    outputs = {
        "csv": args.csv and claimed.file(args.csv, "--csv", (".csv",)),
        "plot": args.plot and claimed.file(args.plot, "--plot", (".png",)),
        "log": args.log and claimed.file(args.log, "--log", (".csv",)),
        "animate": args.animate and claimed.file(args.animate, "--animate", (".gif", ".mp4")),
    }
    if outputs["log"]:  # write_log puts the log's TOML beside it
        claimed.add(outputs["log"].with_suffix(".toml"), "--log", args.log)
    controller = build_controller(entry, case, protocol)
    if args.excite:
        from mwip.cli.identify import excitation
        from mwip.identify import Excited

        controller = Excited(controller, excitation(args.excite))
    scenario = protocol.scenario(case, seed=args.seed)
    result = simulate(controller, scenario, record_every=args.record_every)
    m = run_metrics(result)
    tracking = tracking_errors(result)
    print(f"{getattr(controller, 'name', entry.name)} on {case.name}: {result.message}")
    print(f"  RMS tilt     {math.degrees(m.rms_tilt):9.4f} deg")
    # RMS yaw about 0 is an error only when the robot is not commanded to turn.
    if scenario.command is None or not any(scenario.command.yaw_rate_rad_per_s):
        print(f"  RMS yaw      {math.degrees(m.rms_yaw):9.4f} deg")
    if tracking is not None:  # a driving run: how well it followed the command
        speed_error, yaw_rate_error = tracking
        print(f"  RMS speed error     {speed_error:9.4f} m/s (forward speed - v_d)")
        print(f"  RMS yaw-rate error  {yaw_rate_error:9.4f} rad/s = "
              f"{math.degrees(yaw_rate_error):.2f} deg/s (alpha_dot - omega_d)")  # fmt: skip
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
    if outputs["animate"]:
        from mwip.viz.animation import animate

        try:
            animate(result, outputs["animate"])
        except ImportError as exc:
            raise CliError(str(exc)) from None
        print(f"wrote {args.animate}")
    if args.log:
        from mwip.identify import log_from_result, write_log

        written = write_log(log_from_result(result, name=Path(args.log).name), args.log)
        print(f"wrote {' and '.join(map(str, written))}")
    return 0


def _write_csv(result, path: Path) -> None:
    import csv
    import io

    from mwip._files import write_file
    from mwip.sim.result import column_name

    cols = result.columns()
    units = result.column_units()
    names = list(cols)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow([column_name(n, units.get(n, "")) for n in names])
    for row in zip(*(cols[n] for n in names), strict=True):
        w.writerow([f"{v:.9g}" for v in row])
    try:
        write_file(path, buf.getvalue())
    except OSError as exc:
        raise CliError(f"cannot write {str(path)!r}: {exc.strerror or exc}") from None


def _cmd_animate(args) -> int:
    from mwip.viz.animation import animate, gif_fps

    params = slope = None
    if args.scenario:
        robot = scenario_protocol(args.scenario).robot
        if robot is None:
            raise CliError(f"--scenario {args.scenario}: needs a [robot] table")
        params, slope = robot.plant, robot.slope
    if args.slope_deg is not None:
        slope = math.radians(args.slope_deg)
    source = Path(args.source)
    inputs = {"source": args.source, "--scenario": args.scenario}
    if source.suffix.lower() == ".csv":  # a log's TOML is read too
        inputs["source's TOML"] = str(source.with_suffix(".toml"))
    out = Outputs(args.force, inputs).file(args.out or str(source.with_suffix(".gif")),
                                           "--out", (".gif", ".mp4"))  # fmt: skip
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
