"""Set-up shared by the identification tests: the robot the logs are simulated on, a
closed-loop log of it, and the command line in a subprocess."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import mwip
from mwip.control import DSCNDO
from mwip.identify import Excitation, Excited

PLANT = mwip.RobotParams.reference().replace(Dw=0.003, Db=0.0015, Izz=4.0e-3)


def closed_loop(plant, duration, *, sensors=None, excitation=None, seed=1, pushes=()):
    """A DSCNDO log (designed on the reference robot) with the identification excitation."""
    protocol = mwip.paper_protocol().replace(duration=duration, pushes=pushes)
    if sensors is not None:
        protocol = protocol.replace(sensors=sensors)
    case = mwip.custom_case(plant, mwip.RobotParams.reference())
    ctrl = Excited(DSCNDO(case.nominal), excitation or Excitation.identification())
    return mwip.simulate(ctrl, protocol.scenario(case, seed=seed))


def mwip_cli(*args, cwd):
    """``python -m mwip ARGS`` in ``cwd``."""
    return subprocess.run(
        [sys.executable, "-m", "mwip", *map(str, args)],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=300,
        check=False,
    )


def snapshot(folder: Path) -> dict:
    """Every path under ``folder`` with its bytes (or link target)."""
    out = {}
    for p in sorted(folder.rglob("*")):
        rel = str(p.relative_to(folder))
        if p.is_symlink():
            out[rel] = ("link", str(p.readlink()))
        elif p.is_file():
            out[rel] = p.read_bytes()
        else:
            out[rel] = "dir"
    return out
