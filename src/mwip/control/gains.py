"""The built-in controllers' gains as settings: scenario files, the command line, studies.

A scenario file may hold, next to its protocol::

    [controller.dscndo]      # and/or [controller.dsc]: DSCGains and X^-1
    k11_per_s = 35.0         # surface gains k11, k12, k21, k22 (1/s)
    k12_per_s = 35.0
    k21_per_s = 35.0
    k22_per_s = 35.0
    T11_s = 0.015            # filter time constants T11, T12 (s)
    T12_s = 0.015
    x_inv = 0.0345           # X^-1 of the NDO (22): one value (x I3) or three (diagonal)

    [controller.lqr]         # the designed LQR ("lqr"): weights or a gain
    Q = [5.0, 5.0, 5.0, 5.0] # a number (x I4), the diagonal, or a 4x4 array, on the LQR
                             # state x = [theta, psi_dot, theta_dot, alpha_dot] (not the
                             # measurement's y = [theta, theta_dot, psi_dot, alpha, alpha_dot])
    R = [25.0, 25.0]         # a number (x I2), the diagonal, or a 2x2 array, on [u_r, u_l]
    # K = [[...4...], [...4...]]  # or the (2, 4) gain u = K x itself (then no Q, R)

Every key is optional (missing ones keep the defaults: the paper's k = 35 1/s, T = 0.015 s,
X^-1 = 0.0345; LQR Q = 5 I4, R = 25 I2); keys with a unit carry it in their name; Q, R
and K mix the units of x's entries and carry none. ``lqr-paper`` keeps the paper's printed
gain. :func:`mwip.sim.protocol.make_controller` takes the settings from the protocol
(:attr:`mwip.Protocol.controllers`).

The classic controllers (:data:`mwip.control.catalog.CLASSIC_CONTROLLERS`,
docs/controllers/) take the keys of :data:`CLASSIC_KEYS` in ``[controller.pid]``,
``[controller.mpc]``, ...; each key replaces one value of the automatic design (a
bandwidth, a weight, a gain) and the rest stays designed::

    [controller.pid]
    tilt_bandwidth_rad_per_s = 30.0
    [controller.mpc]
    horizon = 20

On the command line: ``--gain dscndo.k11_per_s=40`` (``NAME.KEY=VALUE``; for a command with
one ``--controller`` the ``NAME.`` may be left out), repeated as needed.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, fields, replace
from dataclasses import field as dataclass_field
from typing import Any, Literal, overload

import numpy as np

from mwip._validate import real_number
from mwip.control._classic import check_settings
from mwip.control.dsc import DSCGains
from mwip.control.lqr import SharedDiagonal, weight_matrix
from mwip.control.ndo import PAPER_X_INV, check_x_inv
from mwip.errors import ParameterError

__all__ = ["DSCSettings", "LQRSettings", "ClassicSettings", "CLASSIC_KEYS",
           "ControllerGains", "gains_from_dict",
           "settings_from_dict", "parse_gain", "apply_gains", "controller_gains", "DSC_KEYS",
           "LQR_KEYS", "TUNABLE", "SEARCHED_KEYS", "DSC_SEARCHED", "DSCNDO_SEARCHED",
           "LQR_SEARCHED"]  # fmt: skip

#: Scenario-file keys of the DSC settings and the DSCGains field each sets.
DSC_KEYS = {
    "k11_per_s": "k11", "k12_per_s": "k12", "k21_per_s": "k21", "k22_per_s": "k22",
    "T11_s": "T11", "T12_s": "T12",
}  # fmt: skip
LQR_KEYS = ("Q", "R", "K")
#: The keys ``mwip tune`` searches for DSC: the six gains (X^-1 has no effect without the
#: NDO and is kept).
DSC_SEARCHED = tuple(DSC_KEYS)
#: ... for DSCNDO: the six gains and the scalar of X^-1 = x I3.
DSCNDO_SEARCHED = (*DSC_KEYS, "x_inv")
#: ... for the designed LQR: the diagonal of Q and one value of R = r I2 (the wheels are
#: symmetric; the Riccati equation then sets the gain; the gain K is never searched).
LQR_SEARCHED = ("Q", SharedDiagonal("R"))


def _classic_keys() -> tuple[dict[str, dict[str, str]], dict[str, tuple[str, ...]]]:
    from mwip.control import adrc, backstepping, lqg, mpc, pid, poleplace, smc

    keys = {"pid": pid.PID_KEYS, "poleplace": poleplace.POLEPLACE_KEYS, "lqg": lqg.LQG_KEYS,
            "smc": smc.SMC_KEYS, "adrc": adrc.ADRC_KEYS, "mpc": mpc.MPC_KEYS,
            "backstepping": backstepping.BACKSTEPPING_KEYS}  # fmt: skip
    searched = {"pid": pid.PID_SEARCHED, "poleplace": poleplace.POLEPLACE_SEARCHED,
                "lqg": lqg.LQG_SEARCHED, "smc": smc.SMC_SEARCHED, "adrc": adrc.ADRC_SEARCHED,
                "mpc": mpc.MPC_SEARCHED,
                "backstepping": backstepping.BACKSTEPPING_SEARCHED}  # fmt: skip
    return keys, searched


_CLASSIC_KEYS, _CLASSIC_SEARCHED = _classic_keys()
#: Scenario-file keys of each classic controller and the kind of value each takes.
CLASSIC_KEYS = _CLASSIC_KEYS
#: The controllers whose gains can be set.
TUNABLE = ("dsc", "dscndo", "lqr") + tuple(CLASSIC_KEYS)
#: The scenario-file keys ``mwip tune`` searches, per controller of :data:`TUNABLE`, each
#: declared beside the controller's keys (``PID_SEARCHED`` next to ``PID_KEYS``, ...): a
#: positive number is one coordinate, a weight (Q) its diagonal, a
#: :class:`~mwip.control.lqr.SharedDiagonal` (R on the two wheels) one value for its whole
#: diagonal; design values
#: (bandwidths, weights) rather than raw gains where the controller has them.
SEARCHED_KEYS: dict[str, tuple[str, ...]] = {
    "dsc": DSC_SEARCHED, "dscndo": DSCNDO_SEARCHED, "lqr": LQR_SEARCHED, **_CLASSIC_SEARCHED,
}  # fmt: skip


@dataclass(frozen=True)
class DSCSettings:
    """DSC/DSCNDO settings: the gains (1/s, s) and X^-1 (three diagonal entries)."""

    gains: DSCGains = DSCGains()
    x_inv: tuple[float, float, float] = (PAPER_X_INV,) * 3

    def __post_init__(self) -> None:
        if not isinstance(self.gains, DSCGains):
            raise ParameterError(f"gains must be a DSCGains, got {type(self.gains).__name__}")
        object.__setattr__(self, "x_inv", check_x_inv(self.x_inv))

    def as_dict(self) -> dict:
        """Return the scenario-file keys and values."""
        out = {key: getattr(self.gains, f) for key, f in DSC_KEYS.items()}
        x = self.x_inv
        out["x_inv"] = x[0] if x[0] == x[1] == x[2] else list(x)
        return out


def _matrix(owner: str, name: str, value, n: int, m: int, *, diagonal: bool) -> tuple:
    """Return ``value`` as an (n, m) tuple of tuples, every entry finite.

    A list of n numbers is a diagonal when ``diagonal``.
    """
    try:
        arr = np.asarray(value, dtype=object)
    except (TypeError, ValueError):
        arr = None
    shape = f"a ({n}, {m}) array" + (f" or {n} diagonal entries" if diagonal else "")
    if arr is None or arr.dtype == object and arr.ndim not in (1, 2):
        raise ParameterError(f"{owner}.{name} = {value!r}: must be {shape}")
    if diagonal and arr.shape == (n,):
        entries = [real_number(owner, name, v) for v in arr]
        full = np.diag(entries)
    elif arr.shape == (n, m):
        full = np.array([[real_number(owner, name, v) for v in row] for row in arr])
    else:
        raise ParameterError(f"{owner}.{name} = {value!r}: must be {shape}, got shape "
                             f"{arr.shape}")  # fmt: skip
    return tuple(tuple(float(v) for v in row) for row in full)


@dataclass(frozen=True)
class LQRSettings:
    """The designed LQR's weights, or its gain.

    Q on the LQR state x = [theta, psi_dot, theta_dot, alpha_dot] (not the measurement's
    order y = [theta, theta_dot, psi_dot, alpha, alpha_dot]) and R on [u_r, u_l], each a
    number, its diagonal or the matrix (read by :func:`mwip.control.lqr.weight_matrix`,
    as ``LQR.design`` reads them); or K (2x4 on x, ``u = K x``). None keeps the default
    (Q = 5 I4, R = 25 I2).
    """

    Q: tuple | None = None
    R: tuple | None = None
    K: tuple | None = None

    def __post_init__(self) -> None:
        if self.K is not None and (self.Q is not None or self.R is not None):
            raise ParameterError("controller.lqr: give the gain K or the weights Q, R, not both")
        for name in ("Q", "R"):
            v = getattr(self, name)
            if v is not None:
                M = weight_matrix(v, name, "controller.lqr")
                object.__setattr__(self, name, tuple(tuple(float(x) for x in r) for r in M))
        if self.K is not None:
            object.__setattr__(self, "K", _matrix("controller.lqr", "K", self.K, 2, 4,
                                                  diagonal=False))  # fmt: skip

    def as_dict(self) -> dict:
        """Return the scenario-file keys and values (the matrices as nested lists)."""
        return {n: [list(r) for r in getattr(self, n)] for n in LQR_KEYS
                if getattr(self, n) is not None}  # fmt: skip


@dataclass(frozen=True)
class ClassicSettings:
    """A classic controller's settings: the design values its scenario file replaces.

    ``name`` is the controller (a key of :data:`CLASSIC_KEYS`), ``values`` its
    ``(key, value)`` pairs, checked against the controller's keys.
    """

    name: str
    values: dict = dataclass_field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.name not in CLASSIC_KEYS:
            raise ParameterError(f"ClassicSettings.name = {self.name!r}: choose one of "
                                 f"{', '.join(CLASSIC_KEYS)}")  # fmt: skip
        checked = check_settings(f"controller.{self.name}", dict(self.values),
                                 CLASSIC_KEYS[self.name])  # fmt: skip
        object.__setattr__(self, "values", checked)

    def as_dict(self) -> dict:
        """Return the scenario-file keys and values (matrices as nested lists)."""
        return {k: [list(r) for r in v] if isinstance(v, tuple) else v
                for k, v in self.values.items()}  # fmt: skip

    def __hash__(self) -> int:
        # The values are numbers and tuples of tuples: hash them as sorted pairs.
        return hash((self.name, tuple(sorted(self.values.items()))))


@dataclass(frozen=True)
class ControllerGains:
    """Gain settings per built-in controller (None: the defaults)."""

    dsc: DSCSettings | None = None
    dscndo: DSCSettings | None = None
    lqr: LQRSettings | None = None
    pid: ClassicSettings | None = None
    poleplace: ClassicSettings | None = None
    lqg: ClassicSettings | None = None
    smc: ClassicSettings | None = None
    adrc: ClassicSettings | None = None
    mpc: ClassicSettings | None = None
    backstepping: ClassicSettings | None = None

    def __bool__(self) -> bool:
        return any(getattr(self, f.name) is not None for f in fields(self))

    def get(self, name: str):
        """Return the settings of controller ``name`` (None: the defaults, or no settings)."""
        return getattr(self, name, None) if name in TUNABLE else None

    def as_dict(self) -> dict:
        """Return ``{controller: {key: value}}`` of the controllers with settings (JSON)."""
        return {f.name: getattr(self, f.name).as_dict() for f in fields(self)
                if getattr(self, f.name) is not None}  # fmt: skip

    def to_toml(self) -> str:
        """Write the ``[controller.*]`` tables of a scenario file (empty without settings)."""
        lines = []
        for name, table in self.as_dict().items():
            lines += ["", f"[controller.{name}]"]
            lines += [f"{k} = {json.dumps(v)}" for k, v in table.items()]
        return "\n".join(lines) + ("\n" if lines else "")

    def with_values(self, name: str, values: dict) -> ControllerGains:
        """Return a copy with scenario-file ``values`` set on controller ``name``, validated.

        The controller's other keys are kept.
        """
        merged = dict(self.as_dict().get(name, {}))
        if name == "lqr" and "K" in values:
            merged.pop("Q", None)
            merged.pop("R", None)
        elif name == "lqr" and ("Q" in values or "R" in values):
            merged.pop("K", None)
        merged.update(values)
        changes: dict[str, Any] = {name: settings_from_dict(name, merged, f"controller.{name}")}
        return replace(self, **changes)


@overload
def settings_from_dict(
    name: Literal["dsc", "dscndo"], table: dict, where: str = ...
) -> DSCSettings: ...
@overload
def settings_from_dict(name: Literal["lqr"], table: dict, where: str = ...) -> LQRSettings: ...
@overload
def settings_from_dict(
    name: str, table: dict, where: str = ...
) -> DSCSettings | LQRSettings | ClassicSettings: ...
def settings_from_dict(
    name: str, table: dict, where: str = "controller"
) -> DSCSettings | LQRSettings | ClassicSettings:
    """Read the settings of controller ``name`` from its scenario-file table, validated.

    Parameters
    ----------
    name : str
        One of :data:`TUNABLE` (``"dsc"``, ``"dscndo"``, ``"lqr"``, the classic ones).
    table : dict
        The table's keys and values (``{"k11_per_s": 40.0, "x_inv": 0.03}``, ``{"Q": ...}``).
    where : str
        Where the table comes from, for the error messages (``"controller.dscndo"``).

    Returns
    -------
    DSCSettings, LQRSettings or ClassicSettings
        Missing keys keep the defaults.
    """
    if name in ("dsc", "dscndo"):
        allowed = set(DSC_KEYS) | {"x_inv"}
        _unknown_keys(where, table, allowed)
        base = DSCGains()
        gains = {DSC_KEYS[k]: v for k, v in table.items() if k in DSC_KEYS}
        try:
            g = replace(base, **gains)
        except ParameterError as exc:
            # DSCGains names its field (k11); name the file's key (k11_per_s).
            for key, field in DSC_KEYS.items():
                if f"DSCGains.{field} " in str(exc):
                    raise ParameterError(
                        str(exc).replace(f"DSCGains.{field} ", f"{where}.{key} ")
                    ) from None
            raise
        x = table.get("x_inv", PAPER_X_INV)
        return DSCSettings(g, check_x_inv(x, owner=where))
    if name == "lqr":
        _unknown_keys(where, table, set(LQR_KEYS))
        return LQRSettings(**{k: table[k] for k in LQR_KEYS if k in table})
    if name in CLASSIC_KEYS:
        check_settings(where, table, CLASSIC_KEYS[name])  # errors name the file's table
        return ClassicSettings(name, dict(table))
    raise ParameterError(
        f"[controller.{name}]: no settable gains; choose from: {', '.join(TUNABLE)}"
    )


def _unknown_keys(where: str, table: dict, allowed: set) -> None:
    extra = sorted(set(table) - allowed)
    if extra:
        raise ParameterError(f"{where}: unknown key(s) {', '.join(map(repr, extra))}; "
                             f"allowed: {', '.join(sorted(allowed))}")  # fmt: skip


def gains_from_dict(data: dict, where: str = "controller") -> ControllerGains:
    """Read the ``[controller]`` table of a scenario file (parsed TOML), validated."""
    if not isinstance(data, dict):
        raise ParameterError(f"{where}: [controller] must hold tables [controller.NAME]")
    out = ControllerGains()
    for name, table in data.items():
        if name not in TUNABLE:
            raise ParameterError(
                f"{where}: [controller.{name}] has no settable gains; choose from: "
                f"{', '.join(TUNABLE)}"
            )
        if not isinstance(table, dict):
            raise ParameterError(f"{where}: controller.{name} must be a table")
        changes: dict[str, Any] = {name: settings_from_dict(name, table, f"{where}.{name}")}
        out = replace(out, **changes)
    return out


def parse_gain(
    text: str, default_controller: str | None = None, *, option: str = "--gain"
) -> tuple[str, str, object]:
    """Parse ``NAME.KEY=VALUE`` (or ``KEY=VALUE`` with a default controller).

    Returns (name, key, value); VALUE is a number or a JSON array. Errors name the
    command-line ``option`` the text was given to.
    """
    if not isinstance(text, str) or "=" not in text:
        short = f" (or KEY=VALUE for {default_controller})" if default_controller else ""
        raise ParameterError(
            f"{option} {text!r}: must be NAME.KEY=VALUE{short}, e.g. dscndo.k11_per_s=40"
        )
    lhs, rhs = text.split("=", 1)
    if "." in lhs:
        name, key = lhs.split(".", 1)
    elif default_controller is not None:
        name, key = default_controller, lhs
    else:
        raise ParameterError(
            f"{option} {text!r}: name the controller, NAME.KEY=VALUE with NAME one of "
            f"{', '.join(TUNABLE)}"
        )
    name, key = name.strip(), key.strip()
    if name not in TUNABLE:
        raise ParameterError(
            f"{option} {text!r}: controller {name!r} has no settable gains; choose from: "
            f"{', '.join(TUNABLE)}"
        )
    try:
        value = json.loads(rhs)
    except ValueError:
        raise ParameterError(
            f"{option} {text!r}: value {rhs!r} must be a number or a JSON array like [1, 2]"
        ) from None
    return name, key, value


def apply_gains(
    gains: ControllerGains,
    texts,
    default_controller: str | None = None,
    *,
    option: str = "--gain",
    only: str | None = None,
):
    """``gains`` with every ``--gain`` assignment of ``texts`` applied, in order.

    Errors name the command-line ``option`` and the text as typed. With ``only``, an
    assignment to another controller than ``only`` is refused (``mwip tune --start`` sets
    the tuned controller's gains alone).
    """
    for text in texts or ():
        name, key, value = parse_gain(text, default_controller, option=option)
        if only is not None and name != only:
            raise ParameterError(
                f"{option} {text!r}: sets {name}'s gains, but {option} sets {only}'s alone "
                f"(give KEY=VALUE or {only}.KEY=VALUE)"
            )
        try:
            gains = gains.with_values(name, {key: value})
        except ParameterError as exc:
            raise ParameterError(f"{option} {text!r}: {exc}") from None
    return gains


def controller_gains(controller) -> dict:
    """Return the gains a controller object runs with (JSON-ready).

    A DSC/DSCNDO's scenario-file keys and X^-1, an LQR's ``K`` (2x4 on x), any state
    feedback's ``K_y`` (2x5 on y), a classic controller's design values, nothing for
    other controllers. A
    :class:`mwip.control.motor_drive.VoltageDrive` has the gains of the torque controller
    it wraps.
    """
    from mwip.control import _kernels as k
    from mwip.control.base import StateFeedback
    from mwip.control.dsc import DSC
    from mwip.control.lqr import LQR
    from mwip.control.motor_drive import VoltageDrive

    if isinstance(controller, VoltageDrive):
        controller = controller.controller

    if isinstance(controller, DSC):
        x1, x2, x3 = (float(v) for v in controller.config[k.C_XINV : k.C_XINV + 3])
        return DSCSettings(controller.gains, (x1, x2, x3)).as_dict()
    if isinstance(controller, LQR):
        return {"K": [list(map(float, row)) for row in controller.gain]}
    if isinstance(controller, StateFeedback):
        out = {"K_y": [list(map(float, row)) for row in controller.K]}
        return {**getattr(controller, "design", {}), **out}
    design = getattr(controller, "design", None)
    if isinstance(design, dict):
        return {k: v.tolist() if isinstance(v, np.ndarray) else v for k, v in design.items()}
    return {}
