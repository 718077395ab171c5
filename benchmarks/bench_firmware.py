"""Cost of a controller step on the emulated chips, and the time of a full PIL run.

    python benchmarks/bench_firmware.py [--steps N] [--controllers a,b] [--no-full]
                                        [--full-count-only] [--chip-costs]

Per controller, form and precision: instructions per step on the Cortex-M3 (QEMU
lm3s6965evb, single-step trace) and CPU cycles on the ATmega328P (simavr, Timer1), over
the first N steps (default 100, the first one without an NDO update left out) of the
paper protocol on case0 with the chip in the loop; % of a 5 ms period at 25 MHz /
16 MHz (the Cortex-M3 needs at least one cycle per instruction, so its % is a lower
bound); flash and RAM (static + measured peak stack). The tracking controllers
(dscndo-drive, lqi; exact form only) run the same steps with a command: a speed ramp
0 -> 0.5 m/s over the N steps with a 1 rad/s turn. Then the host time of the whole
10 s protocol (2000 steps) in the loop, and the cost of every step of it for DSCNDO's
fast form in float on both chips: max (and its step) and mean against the targets
(6,000 instructions, 20,000 cycles). The first N steps understate the cost: until the yaw
push at 6 s the yaw channel (measurement, observer state z3, filter state x5d) is exactly
0, and the soft-float routines return early for a zero operand; after it, the yaw states
decay but stay nonzero. ``--no-full`` skips the full-protocol runs, ``--full-count-only`` runs only
the counted ones. ``--chip-costs`` prints only the table of docs/benchmark.md ("Cost on the
chips"): every step of the full protocol counted for each controller of ``--controllers``
on both chips, double on the Cortex-M3 (mwip.firmware.cost.chip_costs).

The step costs are counts (QEMU's executed instructions, simavr's cycles), deterministic
for a given image and input: they do not depend on the machine's load. Only the host
times (the full runs' seconds) are timings.
"""

import argparse
import tempfile
import time

import numpy as np

import mwip
from mwip.control.catalog import ALL_CONTROLLERS, DRIVE_CONTROLLERS
from mwip.firmware import build_firmware
from mwip.firmware.cost import chip_costs, cost_table
from mwip.firmware.pil import agreement, run_pil
from mwip.sim.profiles import CommandProfile
from mwip.sim.protocol import make_controller


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--controllers", default=",".join(ALL_CONTROLLERS),
                    help="comma-separated names (default: all)")  # fmt: skip
    ap.add_argument("--no-full", action="store_true", help="skip the full-protocol runs")
    ap.add_argument("--full-count-only", action="store_true",
                    help="only the counted full-protocol runs of DSCNDO's fast form")  # fmt: skip
    ap.add_argument("--chip-costs", action="store_true",
                    help="only the cost table of docs/benchmark.md: every step of the full "
                    "protocol counted, per controller, on both chips")  # fmt: skip
    args = ap.parse_args()
    if args.chip_costs:
        print(cost_table(chip_costs(args.controllers.split(","))))
        return
    if args.full_count_only:
        with tempfile.TemporaryDirectory() as tmp:
            full_counts(tmp)
        return
    proto = mwip.paper_protocol()
    case = mwip.CASES["case0"]
    duration = args.steps * proto.sampling_period
    short = proto.replace(duration=duration).scenario(case)
    drive = CommandProfile((0.0, duration), (0.0, 0.5), (1.0, 1.0))
    print(
        "| controller | form | precision | Cortex-M3 instructions/step (mean, max) | % of 5 ms "
        "at 25 MHz | flash / RAM, B | ATmega328P cycles/step (mean, max) | % of 5 ms at "
        "16 MHz | flash / RAM, B |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.controllers.split(","):
            c = make_controller(name, case, proto)
            tracking = name in DRIVE_CONTROLLERS  # the fast form knows the paper's only
            scenario = short.replace(command=drive) if tracking else short
            for form in ("exact",) if tracking else ("exact", "fast"):
                for precision in ("double", "float"):
                    cells = []
                    for target in ("cortex-m3", "atmega328p"):
                        if target == "atmega328p" and precision == "double":
                            cells += ["(= float)", "", ""]
                            continue
                        fw = build_firmware(c, target, f"{tmp}/{name}{form}{precision}{target}",
                                            precision=precision, form=form)  # fmt: skip
                        run = run_pil(c, scenario, fw, count_instructions=True)
                        cost = run.step_cost[1:]
                        budget = fw.target.cycles_per_period(proto.sampling_period)
                        cells += [f"{cost.mean():,.0f}, {cost.max():,}",
                                  f"{100 * cost.max() / budget:.1f}",
                                  f"{fw.flash_bytes:,} / {run.ram_bytes:,}"]  # fmt: skip
                    print(f"| {name} | {form} | {precision} | " + " | ".join(cells) + " |",
                          flush=True)  # fmt: skip
        if args.no_full:
            return
        print()
        full = proto.scenario(case)
        c = make_controller("dscndo", case, proto)
        for target, precision, form in (("cortex-m3", "double", "exact"),
                                        ("cortex-m3", "float", "fast"),
                                        ("atmega328p", "float", "fast"),
                                        ("atmega328p", "float", "exact")):  # fmt: skip
            fw = build_firmware(c, target, f"{tmp}/full{target}{precision}{form}",
                                precision=precision, form=form)  # fmt: skip
            t0 = time.perf_counter()
            run = run_pil(c, full, fw)
            wall = time.perf_counter() - t0
            a = agreement(run, c)
            print(f"full protocol, dscndo on {target} ({precision}, {form}): "
                  f"{len(run.result.measurement)} steps, {run.result.status}, {wall:.1f} s "
                  f"({1e3 * wall / len(run.result.measurement):.2f} ms/step); vs Python: "
                  f"torque {a.torque_abs:.2e} N m ({a.torque_rel:.1e} rel.), "
                  f"tilt {a.tilt_abs_rad:.1e} rad, RMS tilt {100 * a.rms_tilt_rel:.2g} %",
                  flush=True)  # fmt: skip
        full_counts(tmp)


#: Our cost targets for DSCNDO's fast form in float, per step (counts, not timings).
TARGETS = {"cortex-m3": 6000, "atmega328p": 20000}


def full_counts(tmp: str) -> None:
    """Print max and mean step cost of DSCNDO (fast, float) over the whole 10 s protocol."""
    proto = mwip.paper_protocol()
    case = mwip.CASES["case0"]
    c = make_controller("dscndo", case, proto)
    print()
    print("| chip | unit | steps | max (step, t) | mean | % of 5 ms at max | target | met |")
    print("|---|---|---|---|---|---|---|---|")
    for target in ("cortex-m3", "atmega328p"):
        fw = build_firmware(c, target, f"{tmp}/count{target}", precision="float", form="fast")
        run = run_pil(c, proto.scenario(case), fw, count_instructions=True)
        cost = run.step_cost[1:]  # the first step has no observer update
        worst = int(np.argmax(cost)) + 1
        budget = fw.target.cycles_per_period(proto.sampling_period)
        print(f"| {target} | {fw.target.counter_unit} | {len(cost)} | {cost.max():,} "
              f"({worst}, {worst * proto.sampling_period:.3f} s) | {cost.mean():,.0f} | "
              f"{100 * cost.max() / budget:.1f} | {TARGETS[target]:,} | "
              f"{'yes' if cost.max() <= TARGETS[target] else 'NO'} |", flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
