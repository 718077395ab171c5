"""The MuJoCo plant against the model: open-loop residuals and the closed-loop study.

Prints the tables of docs/mujoco.md (needs mwip[mujoco]):

    python benchmarks/mujoco_validation.py
"""

from __future__ import annotations

import math
import time
from dataclasses import replace

import mwip
from mwip.control.catalog import CONTROLLER_LABELS, CONTROLLERS
from mwip.mujoco.plant import MujocoOptions, open_loop_residual, simulate_mujoco
from mwip.sim.protocol import make_controller

D5 = math.radians(5.0)
# (label, state [psi, theta, alpha, psi', theta', alpha'], torque [u_r, u_l], slope)
OPEN_LOOP_SET = (
    ("flat, falling from 0.05 rad", (0, 0.05, 0, 0, -0.69, 0), (0.0, 0.0), 0.0),
    ("flat, driving at 0.15 m/s", (0, 0.02, 0, 3.0, -0.28, 0), (0.01, 0.01), 0.0),
    ("flat, turning at 2 rad/s", (0, 0.05, 0, 1.0, -0.69, 2.0), (0.03, -0.03), 0.0),
    ("flat, turning at -3 rad/s", (0, -0.03, 1.0, -1.0, 0.42, -3.0), (-0.01, 0.01), 0.0),
    ("5 deg slope, uphill", (0, 0.05, 0, 0, -0.69, 0), (0.04, 0.04), D5),
    ("5 deg slope, turning", (0, 0.05, 0.5, 1.0, -0.69, 2.0), (0.05, -0.01), D5),
    ("10 deg slope, across, turning", (0, 0.0, 1.5, 0.5, 0.0, -1.0), (0.0, 0.0), 2 * D5),
)


def open_loop_table(options: MujocoOptions | None = None) -> str:
    p = mwip.RobotParams.reference()
    lines = [
        "| start | horizon (s) | peak tilt (deg) | theta (rad) | psi (rad) | alpha (rad) "
        "| theta' (rad/s) | psi' (rad/s) | alpha' (rad/s) | x (m) | y (m) |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for label, state, torque, slope in OPEN_LOOP_SET:
        r = open_loop_residual(p, state, torque, slope=slope, options=options)
        e = r.error
        cells = [e[k] for k in ("theta", "psi", "alpha", "theta_dot", "psi_dot", "alpha_dot",
                                "x", "y")]  # fmt: skip
        lines.append(
            f"| {label} | {r.horizon:.3f} | {math.degrees(r.peak_tilt):.1f} | "
            + " | ".join(f"{v:.1e}" for v in cells)
            + " |"
        )
    return "\n".join(lines)


def closed_loop_table(protocol: mwip.Protocol, options: MujocoOptions | None = None) -> str:
    lines = [
        "| case | controller | RMS tilt (deg) mwip / MuJoCo | RMS yaw (deg) mwip / MuJoCo "
        "| distance (m) mwip / MuJoCo | at limit (%) mwip / MuJoCo | fell mwip / MuJoCo "
        "| max wheel slip (m/s) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for case in mwip.CASES.values():
        scenario = protocol.scenario(case)
        for name in CONTROLLERS:
            ctrl = make_controller(name, case, protocol)
            a = mwip.simulate(ctrl, scenario)
            b = simulate_mujoco(ctrl, scenario, options=options)
            ma, mb = mwip.run_metrics(a), mwip.run_metrics(b)
            slip = max(b.signals["wheel_slip_r"].max(), b.signals["wheel_slip_l"].max())

            def fell(m):
                return f"yes ({m.duration:.2f} s)" if m.fell else "no"

            lines.append(
                f"| {case.name} | {CONTROLLER_LABELS[name]} "
                f"| {math.degrees(ma.rms_tilt):.3f} / {math.degrees(mb.rms_tilt):.3f} "
                f"| {math.degrees(ma.rms_yaw):.3f} / {math.degrees(mb.rms_yaw):.3f} "
                f"| {ma.distance:.3f} / {mb.distance:.3f} "
                f"| {100 * ma.saturation:.1f} / {100 * mb.saturation:.1f} "
                f"| {fell(ma)} / {fell(mb)} | {slip:.3g} |"
            )
    return "\n".join(lines)


def main() -> None:
    t0 = time.perf_counter()
    print("## Open loop, 0.5 s (largest |MuJoCo - model|)\n")
    print(open_loop_table())
    t1 = time.perf_counter()
    protocol = mwip.paper_protocol()
    print("\n## Closed loop, the paper protocol\n")
    print(closed_loop_table(protocol))
    print("\n## Closed loop, the paper protocol, wheel-ground friction coefficient 10\n")
    print(closed_loop_table(protocol, MujocoOptions(friction=10.0)))
    lagfree = protocol.replace(sensors=replace(protocol.sensors, encoder_cpr=0))
    print("\n## Closed loop, lag-free variant (ideal encoders)\n")
    print(closed_loop_table(lagfree))
    t2 = time.perf_counter()
    print(f"\nopen loop {t1 - t0:.1f} s, closed loop (72 runs, both plants) {t2 - t1:.1f} s")


if __name__ == "__main__":
    main()
