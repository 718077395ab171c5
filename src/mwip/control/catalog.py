"""The built-in controllers by name, as the studies and the command line know them.

:func:`design_controller` designs each one on a NOMINAL robot for a sampling period and
torque limit, with the scenario file's gain settings where it has them;
:data:`CONTROLLER_LABELS` are the names printed in tables and figures. Designing one for
a case under a protocol is :func:`mwip.sim.protocol.make_controller`.
"""

from __future__ import annotations

from mwip.control.dsc import DSC, DSCNDO
from mwip.control.lqr import LQR
from mwip.control.tracking import LQI, DriveDSCNDO
from mwip.errors import ParameterError

__all__ = [
    "CONTROLLERS",
    "CONTROLLER_LABELS",
    "PAPER_CONTROLLERS",
    "DRIVE_CONTROLLERS",
    "ALL_CONTROLLERS",
    "design_controller",
    "controller_label",
]

#: The balancing controllers of the reproduction study.
CONTROLLERS = ("lqr-paper", "lqr", "dsc", "dscndo")
CONTROLLER_LABELS = {
    "lqr-paper": "LQR (paper's gains)",
    "lqr": "LQR (designed, Q=5I, R=25I)",
    "dsc": "DSC",
    "dscndo": "DSCNDO",
    "dscndo-drive": "DSCNDO + drive (tracking)",
    "lqi": "LQI (tracking baseline)",
}
#: The controllers that track the loop's command (docs/drive.md; ``mwip drive``).
DRIVE_CONTROLLERS = ("dscndo-drive", "lqi")
#: Every name :func:`design_controller` knows.
ALL_CONTROLLERS = CONTROLLERS + DRIVE_CONTROLLERS
#: The paper's three controllers; the designed LQR is an extra, clearly labelled row.
PAPER_CONTROLLERS = ("lqr-paper", "dsc", "dscndo")


def controller_label(name: str) -> str:
    """Return the printed label of controller ``name`` (the name itself when it has none)."""
    return CONTROLLER_LABELS.get(name, name)


def design_controller(name: str, nominal, *, sampling_period: float, torque_limit: float,
                      settings=None):  # fmt: skip
    """Design controller ``name`` on the robot ``nominal``.

    For ``sampling_period`` (s) and ``torque_limit`` (N m per wheel), with its
    scenario-file gain settings ``settings`` (an entry of
    :class:`mwip.control.gains.ControllerGains`) where given.
    """
    Ts, limit = sampling_period, torque_limit
    own = settings
    if name == "lqr-paper":
        return LQR.paper(sampling_period=Ts, torque_limit=limit)
    if name == "lqr":
        if own is not None and own.K is not None:
            return LQR(own.K, sampling_period=Ts, torque_limit=limit)
        # Designed for the sampling period (ZOH, exactly sampled cost): the continuous
        # gain's fast wheel mode (~140-240 rad/s) is not realisable at Ts = 5 ms.
        Q, R = (own.Q, own.R) if own is not None else (None, None)
        return LQR.design(nominal, Q, R, discrete=True, sampling_period=Ts, torque_limit=limit)
    if name in ("dsc", "dscndo"):
        cls = DSC if name == "dsc" else DSCNDO
        if own is not None:
            return cls(nominal, own.gains, x_inv=own.x_inv, sampling_period=Ts,
                       torque_limit=limit)  # fmt: skip
        return cls(nominal, sampling_period=Ts, torque_limit=limit)
    if name == "dscndo-drive":
        return DriveDSCNDO(nominal, sampling_period=Ts, torque_limit=limit)
    if name == "lqi":
        return LQI.design(nominal, sampling_period=Ts, torque_limit=limit)
    raise ParameterError(
        f"unknown controller {name!r}; choose one of: {', '.join(ALL_CONTROLLERS)}"
    )
