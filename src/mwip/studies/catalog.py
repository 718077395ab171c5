"""The built-in controllers by name, as the studies and the command line know them.

:func:`make_controller` designs each one on a case's NOMINAL robot for a protocol's
sampling period and torque limit; :data:`CONTROLLER_LABELS` are the names printed in
tables and figures.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from mwip.control.dsc import DSC, DSCNDO
from mwip.control.lqr import LQR
from mwip.control.tracking import LQI, DriveDSCNDO
from mwip.errors import ParameterError

if TYPE_CHECKING:  # pragma: no cover
    from mwip.plant.cases import Case
    from mwip.sim.protocol import Protocol

__all__ = [
    "CONTROLLERS",
    "CONTROLLER_LABELS",
    "PAPER_CONTROLLERS",
    "DRIVE_CONTROLLERS",
    "ALL_CONTROLLERS",
    "make_controller",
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
#: Every name :func:`make_controller` knows.
ALL_CONTROLLERS = CONTROLLERS + DRIVE_CONTROLLERS
#: The paper's three controllers; the designed LQR is an extra, clearly labelled row.
PAPER_CONTROLLERS = ("lqr-paper", "dsc", "dscndo")


def controller_label(name: str) -> str:
    """The printed label of controller ``name`` (the name itself when it has none)."""
    return CONTROLLER_LABELS.get(name, name)


def make_controller(name: str, case: Case, protocol: Protocol):
    """Controller ``name`` designed on ``case.nominal`` for the protocol's Ts and limit,
    with the protocol's gain settings (:attr:`mwip.Protocol.controllers`, the scenario
    file's ``[controller.*]``; :mod:`mwip.control.gains`) where it has them.

    Under a protocol of the robot as built (rotor inertia, motors) the nominal robot gets
    the protocol's rotor inertia and gear ratio, and the controller drives the motors
    through the firmware's torque-to-duty conversion (:meth:`Protocol.drive`).
    """
    return protocol.drive(_design(name, protocol.as_built(case.nominal), protocol))


def _design(name: str, nominal, protocol: Protocol):
    kw = {"sampling_period": protocol.sampling_period, "torque_limit": protocol.torque_limit}
    settings = getattr(protocol, "controllers", None)
    own = settings.get(name) if settings is not None else None
    if name == "lqr-paper":
        return LQR.paper(**kw)
    if name == "lqr":
        if own is not None and own.K is not None:
            return LQR(own.K, **kw)
        # Designed for the sampling period (ZOH, exactly sampled cost): the continuous
        # gain's fast wheel mode (~140-240 rad/s) is not realisable at Ts = 5 ms.
        Q, R = (own.Q, own.R) if own is not None else (None, None)
        return LQR.design(nominal, Q, R, discrete=True, **kw)
    if name in ("dsc", "dscndo"):
        cls = DSC if name == "dsc" else DSCNDO
        if own is not None:
            return cls(nominal, own.gains, x_inv=own.x_inv, **kw)
        return cls(nominal, **kw)
    if name == "dscndo-drive":
        return DriveDSCNDO(nominal, **kw)
    if name == "lqi":
        return LQI.design(nominal, **kw)
    raise ParameterError(
        f"unknown controller {name!r}; choose one of: {', '.join(ALL_CONTROLLERS)}"
    )
