"""Set-up shared by the identification tests: the robot the logs are simulated on, a
closed-loop log of it, and the command line in a subprocess."""

from __future__ import annotations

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
