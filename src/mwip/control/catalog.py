"""The built-in controllers by name, as the studies and the command line know them.

A registry: every controller registers its design function with :func:`register`
(name, printed label, whether it tracks the loop's command). :func:`design_controller`
designs one on a NOMINAL robot for a sampling period and torque limit, with the scenario
file's gain settings where it has them; :data:`CONTROLLER_LABELS` are the names printed
in tables and figures. Designing one for a case under a protocol is
:func:`mwip.sim.protocol.make_controller`.

The groups: :data:`CONTROLLERS` (the reproduction study's; unchanged),
:data:`DRIVE_CONTROLLERS` (trackers), :data:`CLASSIC_CONTROLLERS` (the classic balance
controllers beside the paper's, docs/controllers/); :data:`ALL_CONTROLLERS` is every name.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from mwip.control.dsc import DSC, DSCNDO
from mwip.control.lqr import LQR
from mwip.control.tracking import LQI, DriveDSCNDO
from mwip.errors import ParameterError

__all__ = [
    "CONTROLLERS",
    "CONTROLLER_LABELS",
    "PAPER_CONTROLLERS",
    "DRIVE_CONTROLLERS",
    "CLASSIC_CONTROLLERS",
    "ALL_CONTROLLERS",
    "EXPORTABLE_CONTROLLERS",
    "REGISTRY",
    "CatalogEntry",
    "register",
    "design_controller",
    "controller_label",
]


@dataclass(frozen=True)
class CatalogEntry:
    """One controller of the catalogue.

    Parameters
    ----------
    name : str
        Its name on the command line and in studies.
    label : str
        The name printed in tables and figures.
    design : callable
        ``design(nominal, Ts, limit, settings, sensors)`` -> controller: ``settings`` its
        scenario-file gain settings (or None), ``sensors`` the scenario's sensor model
        (or None: the reproduction protocol's).
    tracks : bool
        Whether it tracks the loop's command (v_d, omega_d).
    """

    name: str
    label: str
    design: Callable
    tracks: bool = False


#: Every controller :func:`design_controller` knows, by name, in registration order.
REGISTRY: dict[str, CatalogEntry] = {}


def register(name: str, label: str, *, tracks: bool = False):
    """Register the decorated design function as controller ``name`` (see CatalogEntry)."""

    def add(design: Callable) -> Callable:
        if name in REGISTRY:
            raise ParameterError(f"controller {name!r} is registered twice")
        REGISTRY[name] = CatalogEntry(name, label, design, tracks)
        return design

    return add


@register("lqr-paper", "LQR (paper's gains)")
def _lqr_paper(nominal, Ts, limit, own, sensors):
    return LQR.paper(sampling_period=Ts, torque_limit=limit)


@register("lqr", "LQR (designed, Q=5I, R=25I)")
def _lqr(nominal, Ts, limit, own, sensors):
    if own is not None and own.K is not None:
        return LQR(own.K, sampling_period=Ts, torque_limit=limit)
    # Designed for the sampling period (ZOH, exactly sampled cost): the continuous
    # gain's fast wheel mode (~140-240 rad/s) is not realisable at Ts = 5 ms.
    Q, R = (own.Q, own.R) if own is not None else (None, None)
    return LQR.design(nominal, Q, R, discrete=True, sampling_period=Ts, torque_limit=limit)


def _dsc_design(cls):
    def design(nominal, Ts, limit, own, sensors):
        if own is not None:
            return cls(nominal, own.gains, x_inv=own.x_inv, sampling_period=Ts,
                       torque_limit=limit)  # fmt: skip
        return cls(nominal, sampling_period=Ts, torque_limit=limit)

    return design


register("dsc", "DSC")(_dsc_design(DSC))
register("dscndo", "DSCNDO")(_dsc_design(DSCNDO))


@register("dscndo-drive", "DSCNDO + drive (tracking)", tracks=True)
def _dscndo_drive(nominal, Ts, limit, own, sensors):
    return DriveDSCNDO(nominal, sampling_period=Ts, torque_limit=limit)


@register("lqi", "LQI (tracking baseline)", tracks=True)
def _lqi(nominal, Ts, limit, own, sensors):
    return LQI.design(nominal, sampling_period=Ts, torque_limit=limit)


def _classic(module: str, function: str):
    """Return a classic controller's design, imported when first used (light imports)."""

    def design(nominal, Ts, limit, own, sensors):
        import importlib

        fn = getattr(importlib.import_module(f"mwip.control.{module}"), function)
        values = own.values if own is not None else None
        kwargs = {"sensors": sensors} if module == "lqg" else {}
        return fn(nominal, sampling_period=Ts, torque_limit=limit, settings=values, **kwargs)

    return design


for _name, _label, _module, _function in (
    ("pid", "Cascaded PID", "pid", "design_pid"),
    ("poleplace", "Pole placement (ZOH)", "poleplace", "design_pole_placement"),
    ("lqg", "LQG (LQR + Kalman filter)", "lqg", "design_lqg"),
    ("smc", "Sliding mode (boundary layer)", "smc", "design_smc"),
    ("adrc", "Linear ADRC", "adrc", "design_adrc"),
    ("mpc", "Constrained MPC", "mpc", "design_mpc"),
    ("backstepping", "Backstepping (DSC without filters)", "backstepping",
     "design_backstepping"),
):  # fmt: skip
    register(_name, _label)(_classic(_module, _function))

#: The balancing controllers of the reproduction study.
CONTROLLERS = ("lqr-paper", "lqr", "dsc", "dscndo")
#: The controllers that track the loop's command (docs/drive.md; ``mwip drive``).
DRIVE_CONTROLLERS = tuple(n for n, e in REGISTRY.items() if e.tracks)
#: The classic balance controllers beside the paper's (docs/controllers/).
CLASSIC_CONTROLLERS = ("pid", "poleplace", "lqg", "smc", "adrc", "mpc", "backstepping")
#: Every name :func:`design_controller` knows.
ALL_CONTROLLERS = tuple(REGISTRY)
#: The names whose design exports to C (:mod:`mwip.codegen`): every one. The compiled
#: controllers through the kernel's templates, the classic numba ones through their C
#: translations (:mod:`mwip.codegen.classic`; a test checks each registered design
#: exports).
EXPORTABLE_CONTROLLERS = ALL_CONTROLLERS
CONTROLLER_LABELS = {n: e.label for n, e in REGISTRY.items()}
#: The paper's three controllers; the designed LQR is an extra, clearly labelled row.
PAPER_CONTROLLERS = ("lqr-paper", "dsc", "dscndo")


def controller_label(name: str) -> str:
    """Return the printed label of controller ``name`` (the name itself when it has none)."""
    return CONTROLLER_LABELS.get(name, name)


def design_controller(name: str, nominal, *, sampling_period: float, torque_limit: float,
                      settings=None, sensors=None):  # fmt: skip
    """Design controller ``name`` on the robot ``nominal``.

    For ``sampling_period`` (s) and ``torque_limit`` (N m per wheel), with its
    scenario-file gain settings ``settings`` (an entry of
    :class:`mwip.control.gains.ControllerGains`) where given; ``sensors`` (the scenario's
    :class:`~mwip.sim.scenario.SensorModel`, or None for the reproduction protocol's)
    sets the noise a controller with a Kalman filter is designed for.
    """
    entry = REGISTRY.get(name)
    if entry is None:
        raise ParameterError(
            f"unknown controller {name!r}; choose one of: {', '.join(ALL_CONTROLLERS)}"
        )
    return entry.design(nominal, sampling_period, torque_limit, settings, sensors)
