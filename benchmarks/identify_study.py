"""Identification study: 20 simulated robots the fit has never seen (docs/identification.md).

Each robot is drawn as in the Monte Carlo study (``mwip.studies.montecarlo.draw_run``, seed 0,
flat ground). It balances for 60 s under DSCNDO designed on the REFERENCE robot (what a
builder starts from) with ``Excitation.identification()`` added, with the reproduction
protocol's sensors (IMU noise 0.002 rad, 0.01 rad/s; 1024 counts/rev) and no pushes.
The log is fitted; then DSCNDO designed on the identified robot and DSCNDO designed on
the true parameters run on the true robot under the reproduction protocol (10 s, pushes,
noise), and their RMS tilts are compared.

    python benchmarks/identify_study.py [--n 20] [--out docs/identification_study.md]
"""

from __future__ import annotations

import argparse
import math
import sys
import time

import numpy as np

import mwip
from mwip.control import DSCNDO
from mwip.identify import Excitation, Excited, fit, log_from_result
from mwip.studies.montecarlo import draw_run

PARAMS = ("m11", "m12", "m22", "m33", "Ibl", "Gb", "Dw", "Db")
TARGET = {"m11": 3.0, "m12": 3.0, "m22": 2.0, "m33": 3.0, "Gb": 2.0, "Dw": 20.0, "Db": 20.0}


def run(index: int, duration: float = 60.0, pushes: bool = False) -> dict:
    draw = draw_run(index)
    plant = draw.plant
    protocol = mwip.paper_protocol()
    ident = protocol.replace(duration=duration, pushes=protocol.pushes if pushes else ())
    case = mwip.custom_case(plant, mwip.RobotParams.reference())
    controller = Excited(DSCNDO(case.nominal), Excitation.identification())
    sim = mwip.simulate(controller, ident.scenario(case, seed=draw.noise_seed % 2**31))
    if not sim.success:
        return {"index": index, "failed": sim.message}
    t0 = time.perf_counter()
    result = fit(log_from_result(sim, name=f"robot{index}.csv"))
    seconds = time.perf_counter() - t0
    row = {"index": index, "seconds": seconds}
    for p in PARAMS:
        e = result.estimates[p]
        true = getattr(plant, p)
        row[p] = 100.0 * (e.value / true - 1.0)
        row[p + "_hw"] = 100.0 * e.relative_halfwidth
        lo, hi = e.interval
        row[p + "_in"] = bool(lo <= true <= hi)
        row[p + "_status"] = e.status
    true_case = mwip.custom_case(plant, plant)
    scenario = protocol.scenario(true_case, seed=draw.noise_seed % 2**31)
    kw = {"sampling_period": protocol.sampling_period, "torque_limit": protocol.torque_limit}
    on_true = mwip.simulate(DSCNDO(plant, **kw), scenario)
    on_ident = mwip.simulate(DSCNDO(result.robot, **kw), scenario)
    row["rms_true"] = math.degrees(mwip.run_metrics(on_true).rms_tilt)
    row["rms_ident"] = math.degrees(mwip.run_metrics(on_ident).rms_tilt)
    on_reference = mwip.simulate(DSCNDO(mwip.RobotParams.reference(), **kw), scenario)
    row["rms_reference"] = math.degrees(mwip.run_metrics(on_reference).rms_tilt)
    row["fell"] = on_true.fell or on_ident.fell
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=20)
    ap.add_argument("--out", help="also write the markdown here")
    ap.add_argument(
        "--pushes",
        action="store_true",
        help="keep the protocol's two pushes in the logs (unlogged torques)",
    )
    args = ap.parse_args(argv)
    rows = []
    for i in range(args.n):
        row = run(i, pushes=args.pushes)
        rows.append(row)
        if "failed" in row:
            print(f"robot {i}: identification run failed: {row['failed']}", file=sys.stderr)
            continue
        errs = " ".join(f"{p} {row[p]:+.2f}%" for p in PARAMS)
        print(
            f"robot {i:2d} ({row['seconds']:.1f} s): {errs}; RMS tilt "
            f"{row['rms_ident']:.4f} vs {row['rms_true']:.4f} deg",
            file=sys.stderr,
        )
    ok = [r for r in rows if "failed" not in r]
    pushed = " with the protocol's two pushes (not in the log)" if args.pushes else ""
    lines = [
        f"{len(ok)} of {len(rows)} robots (mwip.studies.montecarlo.draw_run(0..{args.n - 1})), "
        f"60 s closed-loop logs each{pushed}; errors of the output-error estimates in % of the "
        "true value.",
        "",
        "| parameter | target | max abs error | median abs error | robots within target "
        "| median 95% half-width | true value inside the 95% interval |",
        "|---|---|---|---|---|---|---|",
    ]
    for p in PARAMS:
        err = np.abs([r[p] for r in ok])
        hw = np.median([r[p + "_hw"] for r in ok])
        inside = sum(r[p + "_in"] for r in ok)
        target = TARGET.get(p)
        within = f"{int(np.sum(err <= target))}/{len(ok)}" if target else "-"
        lines.append(
            f"| {p} | {f'{target:g}%' if target else 'report'} | {err.max():.2f}% | "
            f"{np.median(err):.2f}% | {within} | {hw:.2f}% | {inside}/{len(ok)} |"
        )
    ratio = np.array([r["rms_ident"] / r["rms_true"] for r in ok])
    ratio_ref = np.array([r["rms_reference"] / r["rms_true"] for r in ok])
    secs = np.array([r["seconds"] for r in ok])
    lines += [
        "",
        f"DSCNDO designed on the identified robot vs on the true parameters, on the true "
        f"robot (reproduction protocol, 10 s, pushes): RMS tilt ratio median "
        f"{np.median(ratio):.4f}, range {ratio.min():.4f}-{ratio.max():.4f} "
        f"(target <= 1.10); falls: {sum(r['fell'] for r in ok)}. For scale, DSCNDO "
        f"designed on the reference robot (no identification): ratio median "
        f"{np.median(ratio_ref):.4f}, range {ratio_ref.min():.4f}-{ratio_ref.max():.4f}.",
        f"Fit time per 60 s log: median {np.median(secs):.1f} s, max {secs.max():.1f} s "
        "(this machine, shared).",
    ]
    text = "\n".join(lines)
    print(text)
    if args.out:
        with open(args.out, "w", encoding="utf-8") as f:
            f.write(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
