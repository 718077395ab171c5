"""Nonlinear disturbance observer (NDO), eqs. (8)-(14) of Huang et al. (2015).

The observer estimates the lumped disturbance ``tau_d`` of (7),
``M^ q'' + N^ = Eu u + tau_d``, without measuring accelerations (11)-(12):

    z' = L(q) (N^(q, q') - Eu u - p(q') - z),   tau_d^ = z + p(q'),
    L(q) = X^-1 M^(q)^-1,   p(q') = X^-1 q'.

This is exact for a constant ``X`` (the paper's practice, Remark 1). The discrete update
(exponential Euler, exact for inputs held over a period) is in ``_kernels._ndo_update``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mwip._validate import real_number
from mwip.control import _kernels as k
from mwip.control._config import check_sampling_period, config_array
from mwip.control.base import CompiledController
from mwip.errors import ParameterError
from mwip.plant.params import RobotParams

__all__ = [
    "NDO", "ndo_gain", "ndo_rate", "sigma2", "observer_rates", "check_x_inv", "PAPER_X_INV",
]  # fmt: skip

PAPER_X_INV = 0.0345  # X^-1 = 0.0345 I3 (Sec. V-B)


def check_x_inv(x_inv, owner: str = "") -> tuple[float, float, float]:
    """X^-1 as its 3 diagonal entries: one value for X^-1 = x I3, or three; each > 0."""
    try:
        values = [x_inv] if np.ndim(x_inv) == 0 else list(x_inv)
    except (TypeError, ValueError):
        values = None
    if values is None or len(values) not in (1, 3):
        where = f"{owner}.x_inv" if owner else "x_inv"
        raise ParameterError(f"{where} = {x_inv!r}: must be one value or three (diagonal of X^-1)")
    x = [real_number(owner, "x_inv", v, lo=0.0, lo_open=True) for v in values]
    return (x[0],) * 3 if len(x) == 1 else (x[0], x[1], x[2])


def sigma2(params: RobotParams) -> float:
    """Sup over theta of ||M^(theta)||_2, in the closed form of (14) (corrected (17)).

    ``max(sqrt((J1 + sqrt(J2 + 4 m12^2 J3)) / 2), Ibl + m33)``. With the general inertia
    form Ibl = Ixx - Izz + mb l^2 the yaw entry is ``Ibl sin^2 + m33``, whose sup is
    ``Ibl + m33`` when Ibl >= 0 and ``m33`` otherwise.
    """
    # The largest |M12| = m12 + |m12c| (at theta = 0 or pi) with rotors (docs/rotor.md, 4).
    m11, m12, m22 = params.m11, params.m12 + abs(params.m12c), params.m22
    J1 = m11**2 + 2.0 * m12**2 + m22**2
    J2 = (m11**2 - m22**2) ** 2
    J3 = (m11 + m22) ** 2
    block = math.sqrt((J1 + math.sqrt(J2 + 4.0 * m12**2 * J3)) / 2.0)  # theta = 0
    yaw = params.m33 + max(params.Ibl, 0.0)
    return max(block, yaw)


def _xi(params: RobotParams, max_tilt_rate: float) -> float:
    """Upper bound of ||dM^/dt||: max(m12^, Ibl^) |theta'|max (16)."""
    return max(params.m12, abs(params.Ibl)) * max_tilt_rate


def ndo_gain(params: RobotParams, beta: float, max_tilt_rate: float) -> float:
    """Return the scalar of X^-1 = x I3 from Lemma 1 (13): ``x = (xi + 2 beta sigma2) / 2``.

    Parameters
    ----------
    params : RobotParams
        Nominal parameters.
    beta : float
        Guaranteed convergence rate of the estimation error (1/s), >= 0.
    max_tilt_rate : float
        Assumed bound on ``|theta'|`` (rad/s), >= 0.
    """
    real_number("ndo_gain", "beta", beta, lo=0.0, unit="1/s")
    real_number("ndo_gain", "max_tilt_rate", max_tilt_rate, lo=0.0, unit="rad/s")
    return 0.5 * (_xi(params, max_tilt_rate) + 2.0 * beta * sigma2(params))


def ndo_rate(params: RobotParams, x_inv: float, max_tilt_rate: float) -> float:
    """Invert :func:`ndo_gain`: the rate beta (1/s) that Lemma 1 guarantees for x_inv.

    For X^-1 = x_inv I3. Negative means the lemma guarantees nothing.
    """
    real_number("ndo_rate", "x_inv", x_inv, lo=0.0, lo_open=True)
    return (2.0 * x_inv - _xi(params, max_tilt_rate)) / (2.0 * sigma2(params))


def observer_rates(params: RobotParams, x_inv, theta: float = 0.0) -> np.ndarray:
    """Eigenvalues (1/s) of L = X^-1 M^-1(theta).

    The rates at which the estimate tracks a constant disturbance. Compare them with
    1/Ts.
    """
    x = np.broadcast_to(np.asarray(x_inv, dtype=np.float64), (3,))
    from mwip.plant.model import mass_matrix

    L = np.diag(x) @ np.linalg.inv(mass_matrix(params, theta))
    return np.sort(np.linalg.eigvals(L).real)


@dataclass(frozen=True)
class NDO:
    """The disturbance observer as a design object.

    Parameters
    ----------
    nominal : RobotParams
        Nominal (design) parameters ``M^``, ``N^``.
    x_inv : float or (3,) array
        X^-1 (diagonal); the paper uses 0.0345 I3.
    sampling_period : float
        Ts (s).

    ``NDO.wrap(controller)`` returns the controller with the compensation (22)-(23)
    added; :meth:`estimate` runs the observer over recorded measurements and torques.
    """

    nominal: RobotParams
    x_inv: tuple[float, float, float] = (PAPER_X_INV,) * 3
    sampling_period: float = 0.005

    def __post_init__(self) -> None:
        object.__setattr__(self, "x_inv", check_x_inv(self.x_inv, owner="NDO"))
        object.__setattr__(self, "sampling_period", check_sampling_period(self.sampling_period))
        if not isinstance(self.nominal, RobotParams):
            raise ParameterError(
                f"NDO.nominal must be a RobotParams, got {type(self.nominal).__name__}"
            )

    @classmethod
    def paper(cls, nominal: RobotParams | None = None, sampling_period: float = 0.005) -> NDO:
        """Build the paper's observer, X^-1 = 0.0345 I3 (default: the reference robot)."""
        return cls(nominal or RobotParams.reference(), (PAPER_X_INV,) * 3, sampling_period)

    def rates(self, theta: float = 0.0) -> np.ndarray:
        """Observer rates at tilt ``theta`` (1/s)."""
        return observer_rates(self.nominal, self.x_inv, theta)

    def wrap(self, controller: CompiledController) -> CompiledController:
        """Return ``controller`` plus the NDO compensation (22)-(23), as a new controller.

        The compensation (23) cancels the estimated disturbance in the psi-theta momentum
        and yaw channels; it is the paper's for DSC and applies to any controller.
        """
        if not isinstance(controller, CompiledController):
            raise ParameterError(
                f"NDO.wrap needs a built-in (compiled) controller, got {type(controller).__name__}"
            )
        C = np.array(controller.config)
        C[k.C_NDO] = 1.0
        C[k.C_XINV : k.C_XINV + 3] = self.x_inv
        C[k.C_NOM : k.C_GAIN] = self.nominal.to_array()
        C[k.C_TS] = self.sampling_period
        names = tuple(dict.fromkeys(controller.signal_names + _NDO_SIGNALS))
        return CompiledController(C, name=f"{controller.name}+ndo", signal_names=names)

    def estimate(self, measurement, torque) -> np.ndarray:
        """Run the observer over recorded samples.

        Parameters
        ----------
        measurement : (n, 5) array
            ``y`` per sample.
        torque : (n, 2) array
            Torque applied over the interval following each sample.

        Returns
        -------
        (n, 3) array: the estimate tau_d^ at each sample.
        """
        y = np.asarray(measurement, dtype=np.float64)
        u = np.asarray(torque, dtype=np.float64)
        if y.ndim != 2 or y.shape[1] != 5 or u.shape != (y.shape[0], 2):
            raise ParameterError("estimate needs measurement (n, 5) and torque (n, 2)")
        C = config_array(
            k.KIND_ZERO, nominal=self.nominal, sampling_period=self.sampling_period,
            torque_limit=math.inf, x_inv=self.x_inv,
        )  # fmt: skip
        return _estimate(C, y, u)


_NDO_SIGNALS = ("tau_hat_1", "tau_hat_2", "tau_hat_3", "u_d_r", "u_d_l")


def _estimate(C, y, u):
    out = np.empty((y.shape[0], 3))
    mem = np.empty(k.M_SIZE)
    nxt = np.empty(k.M_SIZE)
    sig = np.empty(k.N_SIGNALS)
    for i in range(y.shape[0]):
        if i == 0:
            k.ctrl_reset(C, y[0], mem)
        k.ctrl_step(C, mem, y[i], nxt, sig)
        k.ctrl_applied(nxt, u[i, 0], u[i, 1])
        mem, nxt = nxt, mem
        out[i] = sig[0:3]
    return out
