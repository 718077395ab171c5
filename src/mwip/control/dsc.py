"""Dynamic surface control (DSC) and DSCNDO, eqs. (18)-(36) of Huang et al. (2015).

Coordinates (18): ``x1 = (m11^ + Mc12) x4 + (m22^ + Mc12) x3`` (the summed psi and theta
momenta, whose derivative (21a) contains no input), ``x2 = theta``, ``x3 = theta'``,
``x4 = psi'``, ``x5 = alpha'``. Step 1 steers the surfaces ``S11 = theta``,
``S12 = alpha`` (24) with the virtual controls (26) passed through first-order filters
(27); step 2 makes ``S21 = x4 - x4d``, ``S22 = x5 - x5d`` (29) decay at ``k21``, ``k22``
with the control (32)-(34). DSCNDO adds the NDO compensation (22)-(23).

The per-sample code is ``_kernels._dsc_law``; the filters (27) are discretised exactly
for a held input, ``x+ = x_bar + (x - x_bar) exp(-Ts/T)``.

Nothing here regulates forward speed: ``x1`` integrates the uncompensated
``tau_d1 + tau_d2`` (21a), so on a slope or under a steady push the robot drifts.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields

from mwip._validate import real_number
from mwip.control import _kernels as k
from mwip.control._config import config_array
from mwip.control.base import CompiledController
from mwip.control.ndo import PAPER_X_INV, check_x_inv
from mwip.errors import ParameterError
from mwip.plant.params import RobotParams

__all__ = ["DSCGains", "DSC", "DSCNDO", "StabilityMargins", "stability_margins", "theorem1_rho"]


@dataclass(frozen=True)
class DSCGains:
    """Surface gains (1/s) and filter time constants (s); paper defaults (Sec. V-B)."""

    k11: float = 35.0
    k12: float = 35.0
    k21: float = 35.0
    k22: float = 35.0
    T11: float = 0.015
    T12: float = 0.015

    def __post_init__(self) -> None:
        for f in fields(self):
            unit = "s" if f.name.startswith("T") else "1/s"
            value = real_number("DSCGains", f.name, getattr(self, f.name), lo=0.0,
                                lo_open=True, unit=unit)  # fmt: skip
            object.__setattr__(self, f.name, value)

    def as_tuple(self) -> tuple[float, ...]:
        """Return (k11, k12, k21, k22, T11, T12), the order of the gain slots."""
        return tuple(getattr(self, f.name) for f in fields(self))


_DSC_SIGNALS = ("S11", "S12", "S21", "S22", "x4d", "x5d", "x4_bar", "x5_bar")
_NDO_SIGNALS = ("tau_hat_1", "tau_hat_2", "tau_hat_3")


class DSC(CompiledController):
    """The dynamic surface controller (24)-(34), no disturbance compensation.

    Parameters
    ----------
    nominal : RobotParams, optional
        Design model (default: the reference robot). Never the plant's true parameters.
    gains : DSCGains, optional
        Paper defaults k = 35, T = 0.015 s.
    sampling_period : float
        Ts (s), default 5 ms.
    torque_limit : float
        Output saturation per wheel (N m).
    x_inv : float or sequence of 3 floats
        X^-1 of the observer that runs alongside for monitoring (its estimate appears in
        the signals ``tau_hat_*`` but is not used by DSC): x for X^-1 = x I3, or its three
        diagonal entries.
    name : str
        The controller's name in results and tables.
    """

    #: Whether the NDO compensation (22)-(23) is added to the law.
    compensates = False
    #: The design model and the gains the controller was built with.
    nominal: RobotParams
    gains: DSCGains

    def __init__(
        self,
        nominal: RobotParams | None = None,
        gains: DSCGains | None = None,
        *,
        sampling_period: float = 0.005,
        torque_limit: float = 1.5,
        x_inv: float | Sequence[float] = PAPER_X_INV,
        name: str | None = None,
    ):
        gains = gains if gains is not None else DSCGains()
        if not isinstance(gains, DSCGains):
            raise ParameterError(f"gains must be a DSCGains, got {type(gains).__name__}")
        nominal = nominal if nominal is not None else RobotParams.reference()
        x = check_x_inv(x_inv)
        ndo = self.compensates
        C = config_array(
            k.KIND_DSC, nominal=nominal, sampling_period=sampling_period,
            torque_limit=torque_limit, x_inv=x, ndo=ndo, gains=gains.as_tuple(),
        )  # fmt: skip
        names = _DSC_SIGNALS + _NDO_SIGNALS + (("u_d_r", "u_d_l") if ndo else ())
        default = "dscndo" if ndo else "dsc"
        super().__init__(C, name=default if name is None else str(name), signal_names=names)
        object.__setattr__(self, "nominal", nominal)
        object.__setattr__(self, "gains", gains)


class DSCNDO(DSC):
    """DSC plus NDO compensation (22)-(23).

    Paper defaults: k = 35, T = 0.015 s, X^-1 = 0.0345 I3, Ts = 5 ms. Same parameters as
    :class:`DSC`.
    """

    compensates = True


@dataclass(frozen=True)
class StabilityMargins:
    """a1..a6 of (36) and gamma = min(a_i) (35); ``gamma > 0`` is the theorem's condition.

    ``a6`` is the corrected one (docs/equations.md, correction 4); ``a6_printed`` is the
    paper's printed ``1/T12 + k12/2 - 1/2``, kept for reference only.
    """

    a1: float
    a2: float
    a3: float
    a4: float
    a5: float
    a6: float
    a6_printed: float

    @property
    def gamma(self) -> float:
        """The margin gamma = min(a1, ..., a6) of (35)."""
        return min(self.a1, self.a2, self.a3, self.a4, self.a5, self.a6)

    @property
    def satisfied(self) -> bool:
        """Whether the theorem's condition ``gamma > 0`` holds."""
        return self.gamma > 0.0

    def as_tuple(self) -> tuple[float, float, float, float, float, float]:
        """Return (a1, ..., a6)."""
        return (self.a1, self.a2, self.a3, self.a4, self.a5, self.a6)


def theorem1_rho(params: RobotParams) -> float:
    """Rho of Theorem 1 (35)-(36): the bound on the coupling of S11 to S21 and e1.

    Step 1 gives ``S11' = -k11 S11 - c(x2) (S21 + e1)`` with
    ``c = (m11 + Mc12) / (m22 + Mc12)``, ``Mc12 = m12 cos x2 + m12c``. The proof bounds
    ``|c|`` by sup ``|m11 + Mc12|`` / inf (m22 + Mc12) over the upright half ``|x2| <= pi/2``, where
    Mc12 runs over [m12c, m12 + m12c]: ``max(|m11 + m12c|, |m11 + m12 + m12c|) /
    (m22 + m12c)``. Without rotors (m12c = 0) this is the paper's (m11 + m12)/m22
    exactly (docs/rotor.md, section 4).
    """
    lo, hi = params.m12c, params.m12 + params.m12c
    return max(abs(params.m11 + lo), abs(params.m11 + hi)) / (params.m22 + min(lo, hi))


def stability_margins(params: RobotParams, gains: DSCGains | None = None) -> StabilityMargins:
    """Evaluate the conditions (35)-(36) of Theorem 1 for nominal ``params`` and ``gains``.

    rho is :func:`theorem1_rho`'s (the rotors' coupling m12c included).
    """
    g = gains or DSCGains()
    rho = theorem1_rho(params)
    return StabilityMargins(
        a1=g.k11 - rho,
        a2=g.k12 - 1.0,
        a3=g.k21 - g.k11 / 2.0 - rho / 2.0,
        a4=g.k22 - g.k12 / 2.0 - 0.5,
        a5=1.0 / g.T11 - 3.0 * g.k11 / 2.0 - rho / 2.0,
        a6=1.0 / g.T12 - 3.0 * g.k12 / 2.0 - 0.5,
        a6_printed=1.0 / g.T12 + g.k12 / 2.0 - 0.5,
    )
