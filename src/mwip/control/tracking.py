"""Controllers that drive: speed and yaw-rate tracking, position hold (docs/drive.md).

:class:`DriveDSCNDO` is DSCNDO (:mod:`mwip.control.dsc`) with an outer loop: the
odometry's position and speed errors against the command become a tilt reference
``theta_d`` (plus the NDO's lean feedforward), the yaw-rate command a yaw reference
``alpha_d``, and the DSC surfaces become ``S11 = theta - theta_d``, ``S12 = alpha -
alpha_d``. :class:`LQI` is the linear baseline: a discrete LQR on the tracking-error
state with integral action on the position error.

Both read the loop's command ``(v_d, omega_d)`` and never the true position: their
position is the integral of the encoder-differenced wheel speed (odometry).

Their sampled loop is linearised by :func:`mwip.analysis.linearise.loop_eigenvalues`
(stability: all eigenvalues inside the unit circle).
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from mwip._validate import real_number
from mwip.control import _kernels as k
from mwip.control._config import check_sampling_period, config_array
from mwip.control._zoh import zoh_cost
from mwip.control.base import CompiledController
from mwip.control.dsc import DSCGains
from mwip.control.lqr import linearize
from mwip.control.ndo import PAPER_X_INV, check_x_inv
from mwip.errors import ParameterError
from mwip.plant.params import RobotParams

__all__ = ["DriveGains", "DriveDSCNDO", "LQI", "LQI_STATE_NAMES"]


@dataclass(frozen=True)
class DriveGains:
    """Outer-loop gains of :class:`DriveDSCNDO` (docs/drive.md).

    ``theta_cmd = theta_ff - (k_x e_x + k_v e_v + k_i integral(e_x))``, bounded to
    ``+-theta_max_rad``, then filtered with time constant ``T_theta`` (s).
    """

    k_x: float = 0.6  # rad/m
    k_v: float = 0.6  # rad s/m
    k_i: float = 0.1  # rad/(m s)
    T_theta: float = 0.4  # s
    theta_max_rad: float = 0.35
    lean_feedforward: bool = True

    def __post_init__(self) -> None:
        units = {"k_x": "rad/m", "k_v": "rad s/m", "k_i": "rad/(m s)"}
        for name, unit in units.items():
            value = real_number("DriveGains", name, getattr(self, name), lo=0.0, unit=unit)
            object.__setattr__(self, name, value)
        for name in ("T_theta", "theta_max_rad"):
            value = real_number("DriveGains", name, getattr(self, name), lo=0.0,
                                lo_open=True, unit="s" if name == "T_theta" else "rad")  # fmt: skip
            object.__setattr__(self, name, value)
        if not isinstance(self.lean_feedforward, bool):
            raise ParameterError(
                f"DriveGains.lean_feedforward = {self.lean_feedforward!r}: must be True or False"
            )

    def as_tuple(self) -> tuple[float, ...]:
        """Return the fields in the order of the gain slots (lean_feedforward as 0 or 1)."""
        return tuple(float(getattr(self, f.name)) for f in fields(self))


_DRIVE_SIGNALS = ("S11", "S12", "S21", "S22", "x4d", "x5d", "x4_bar", "x5_bar",
                  "tau_hat_1", "tau_hat_2", "tau_hat_3", "u_d_r", "u_d_l",
                  "theta_d", "alpha_d", "pos_err", "theta_ff")  # fmt: skip


class DriveDSCNDO(CompiledController):
    """DSCNDO that tracks a forward-speed and yaw-rate command (docs/drive.md).

    Parameters
    ----------
    nominal : RobotParams, optional
        Design model (default: the reference robot).
    gains : DSCGains, optional
        The inner DSC's gains (paper defaults).
    drive : DriveGains, optional
        The outer loop's gains (defaults for the reference robot at Ts = 5 ms).
    sampling_period, torque_limit, x_inv, name
        As :class:`mwip.control.DSCNDO`.
    """

    #: The design model and the inner and outer loops' gains.
    nominal: RobotParams
    gains: DSCGains
    drive: DriveGains

    def __init__(
        self,
        nominal: RobotParams | None = None,
        gains: DSCGains | None = None,
        drive: DriveGains | None = None,
        *,
        sampling_period: float = 0.005,
        torque_limit: float = 1.5,
        x_inv: float = PAPER_X_INV,
        name: str = "dscndo-drive",
    ):
        gains = gains if gains is not None else DSCGains()
        drive = drive if drive is not None else DriveGains()
        if not isinstance(gains, DSCGains):
            raise ParameterError(f"gains must be a DSCGains, got {type(gains).__name__}")
        if not isinstance(drive, DriveGains):
            raise ParameterError(f"drive must be a DriveGains, got {type(drive).__name__}")
        nominal = nominal if nominal is not None else RobotParams.reference()
        C = config_array(
            k.KIND_DRIVE, nominal=nominal, sampling_period=sampling_period,
            torque_limit=torque_limit, x_inv=check_x_inv(x_inv), ndo=True,
            gains=gains.as_tuple() + drive.as_tuple(),
        )  # fmt: skip
        super().__init__(C, name=str(name), signal_names=_DRIVE_SIGNALS)
        object.__setattr__(self, "nominal", nominal)
        object.__setattr__(self, "gains", gains)
        object.__setattr__(self, "drive", drive)


#: The LQI's state, in the order of its gain's columns (SI units, wheel angles in rad).
LQI_STATE_NAMES = ("theta", "theta_dot", "e_psi_dot", "e_alpha", "e_alpha_dot", "e_psi",
                   "int_e_psi")  # fmt: skip


class LQI(CompiledController):
    """LQR with integral action for driving (docs/drive.md), designed for Ts.

    ``u = K z``, ``z = [theta, theta_dot, psi_dot - v_d/r, alpha - alpha_d,
    alpha_dot - omega_d, e_x/r, integral(e_x)/r]`` with ``e_x`` the odometry position
    error (m), ``alpha_d`` the integral of omega_d. The gain is the discrete LQR of the
    linearised nominal model augmented with the wheel-angle error and its integral, at
    the sampling period, with the exactly sampled continuous cost.
    """

    #: The design model.
    nominal: RobotParams

    def __init__(self, K, *, nominal: RobotParams | None = None, sampling_period: float = 0.005,
                 torque_limit: float = 1.5, name: str = "lqi"):  # fmt: skip
        K = np.asarray(K, dtype=np.float64)
        if K.shape != (2, k.LQI_N) or not np.all(np.isfinite(K)):
            raise ParameterError(f"K must be a finite (2, {k.LQI_N}) array on {LQI_STATE_NAMES}")
        nominal = nominal if nominal is not None else RobotParams.reference()
        C = config_array(k.KIND_LQI, nominal=nominal, sampling_period=sampling_period,
                         torque_limit=torque_limit, x_inv=(PAPER_X_INV,) * 3,
                         gains=K)  # fmt: skip
        super().__init__(C, name=str(name),
                         signal_names=("tau_hat_1", "tau_hat_2", "tau_hat_3", "alpha_d",
                                       "pos_err"))  # fmt: skip
        object.__setattr__(self, "nominal", nominal)

    @property
    def K(self) -> np.ndarray:
        """The (2, 7) gain of ``u = K z`` on :data:`LQI_STATE_NAMES` (a copy)."""
        return self.config[k.C_GAIN : k.C_GAIN + 2 * k.LQI_N].reshape(2, k.LQI_N).copy()

    @classmethod
    def design(cls, nominal: RobotParams | None = None, Q=None, R=None, *,
               sampling_period: float = 0.005, torque_limit: float = 1.5,
               name: str = "lqi") -> LQI:  # fmt: skip
        """Discrete LQI for ``nominal`` at ``sampling_period`` (docs/drive.md weights)."""
        nominal = nominal if nominal is not None else RobotParams.reference()
        A, B = lqi_model(nominal)
        Q = np.diag([5.0, 0.1, 10.0, 20.0, 0.5, 5.0, 1.25]) if Q is None else np.asarray(Q)
        R = 800.0 * np.eye(2) if R is None else np.asarray(R)
        import scipy.linalg

        Ts = check_sampling_period(sampling_period)
        Phi, Gam, Qd, Rd, Nd = zoh_cost(A, B, Q, R, Ts)
        P = scipy.linalg.solve_discrete_are(Phi, Gam, Qd, Rd, s=Nd)
        K = -np.linalg.solve(Rd + Gam.T @ P @ Gam, Gam.T @ P @ Phi + Nd.T)
        return cls(K, nominal=nominal, sampling_period=sampling_period,
                   torque_limit=torque_limit, name=name)  # fmt: skip


def lqi_model(nominal: RobotParams) -> tuple[np.ndarray, np.ndarray]:
    """Return (A, B) of the linearised robot (flat ground, upright) on the LQI state."""
    lm = linearize(nominal)  # on [theta, psi_dot, theta_dot, alpha_dot]
    A = np.zeros((7, 7))
    B = np.zeros((7, 2))
    # source index in lm for our states theta, theta_dot, psi_dot, alpha_dot
    src = {0: 0, 1: 2, 2: 1, 4: 3}
    for i, li in src.items():
        for j, lj in src.items():
            A[i, j] = lm.A[li, lj]
        B[i] = lm.B[li]
    A[0, 1] = 1.0
    A[3, 4] = 1.0  # alpha error' = alpha_dot error
    A[5, 2] = 1.0  # wheel-angle error' = wheel-speed error
    A[6, 5] = 1.0  # its integral
    return A, B
