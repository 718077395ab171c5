"""Linear active disturbance rejection control (ADRC) with bandwidth parameterisation.

(docs/controllers/adrc.md.) Gao (2003): write each channel as a double integrator plus a
"total disturbance" ``f`` (everything but the nominal input gain ``b0``), estimate ``f``
with an extended state observer (ESO) and cancel it::

    theta'' = f + b0 u_f,        alpha'' = f_y + b0_y u_y

The ESO is reduced-order (the rates are measured: gyro, encoders), on
``z = [rate estimate, f estimate]`` driven by the measured rate ``w``::

    z1' = z2 + b0 u + beta1 (w - z1),      z2' = beta2 (w - z1),
    beta1 = 2 w_o, beta2 = w_o^2           (both observer poles at -w_o)

discretised exactly for inputs held over the period. The law is
``u = (-kp angle - kd z1 - z2) / b0`` with ``kp = w_c^2``, ``kd = 2 w_c`` (both poles of
the disturbance-free loop at ``-w_c``). Design rule: ``b0`` from the nominal linear model
(``B_f[1]``, ``B_y[1]``); ``w_c = 2 p_u`` and ``w_o = 4 w_c`` in both channels (Gao's
``w_o`` = 3-5 ``w_c``), ``w_o`` capped at ``0.5 / Ts``.

The tilt channel's estimate ``z2`` (rad/s^2) is the ADRC counterpart of the NDO's
``tau_d^`` (N m): :meth:`ClassicController.replay` returns it (``f_hat_tilt``) for a
run, and :func:`ndo_equivalent` maps an NDO estimate of the same run to the same
quantity. Wheel speed is not regulated (like the paper's DSC): the wheel-speed motion
is the zero dynamics of the tilt loop, damped by the wheel friction only.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from mwip.control._classic import (
    POSITIVE,
    ClassicController,
    channel_models,
    rate_or,
    unstable_rate,
    zoh,
)
from mwip.control._config import check_sampling_period, check_torque_limit
from mwip.plant.params import RobotParams

__all__ = ["design_adrc", "adrc_step", "adrc_reset", "ndo_equivalent", "ADRC_KEYS",
           "ADRC_SEARCHED"]  # fmt: skip

#: Scenario-file keys of ``[controller.adrc]``.
ADRC_KEYS = {
    "controller_bandwidth_rad_per_s": POSITIVE, "observer_bandwidth_rad_per_s": POSITIVE,
    "yaw_controller_bandwidth_rad_per_s": POSITIVE,
    "yaw_observer_bandwidth_rad_per_s": POSITIVE,
}  # fmt: skip
#: The keys ``mwip tune`` searches: the four bandwidths.
ADRC_SEARCHED = tuple(ADRC_KEYS)

# Per channel: kp, kd, b0, Phi_o (2x2), Gamma_o (2x2: columns u, w). Tilt from 1, yaw from 12.
P_LIMIT, P_TILT, P_YAW, P_CHANNEL = 0, 1, 12, 11
P_SIZE = 1 + 2 * P_CHANNEL
# Memory: tilt z1 (rad/s), z2 = f_hat (rad/s^2); yaw z1, z2.
M_Z1, M_F, M_Z1Y, M_FY = 0, 1, 2, 3


@njit(cache=True)
def adrc_reset(params, y0, mem):
    """Start the observers at the measured rates with no disturbance."""
    mem[M_Z1] = y0[1]
    mem[M_F] = 0.0
    mem[M_Z1Y] = y0[4]
    mem[M_FY] = 0.0


@njit(cache=True)
def _law(params, c, z1, f, angle):
    return (-params[c] * angle - params[c + 1] * z1 - f) / params[c + 2]


@njit(cache=True)
def _eso(params, c, z1, f, u, w):
    """Advance the ESO over one period (exact for u and w held)."""
    p = c + 3
    g = c + 7
    n1 = params[p] * z1 + params[p + 1] * f + params[g] * u + params[g + 1] * w
    n2 = params[p + 2] * z1 + params[p + 3] * f + params[g + 2] * u + params[g + 3] * w
    return n1, n2


@njit(cache=True)
def adrc_step(params, mem, y, mem_next):
    """One sample of the two ADRC channels (module docstring); returns clipped torques."""
    lim = params[P_LIMIT]
    u_f = _law(params, P_TILT, mem[M_Z1], mem[M_F], y[0])
    u_y = _law(params, P_YAW, mem[M_Z1Y], mem[M_FY], y[3])
    ur = min(max(u_f + u_y, -lim), lim)
    ul = min(max(u_f - u_y, -lim), lim)
    # The observers see the torque applied.
    z1, f = _eso(params, P_TILT, mem[M_Z1], mem[M_F], 0.5 * (ur + ul), y[1])
    mem_next[M_Z1] = z1
    mem_next[M_F] = f
    z1, f = _eso(params, P_YAW, mem[M_Z1Y], mem[M_FY], 0.5 * (ur - ul), y[4])
    mem_next[M_Z1Y] = z1
    mem_next[M_FY] = f
    return ur, ul


def _channel(b0: float, w_c: float, w_o: float, Ts: float) -> np.ndarray:
    """One channel's parameters: kp, kd, b0, Phi_o, Gamma_o (row-major)."""
    Ao = np.array([[-2.0 * w_o, 1.0], [-(w_o**2), 0.0]])
    Bo = np.array([[b0, 2.0 * w_o], [0.0, w_o**2]])
    Phi, Gam = zoh(Ao, Bo, Ts)
    return np.concatenate([[w_c**2, 2.0 * w_c, b0], Phi.ravel(), Gam.ravel()])


def design_adrc(nominal: RobotParams | None = None, *, sampling_period: float = 0.005,
                torque_limit: float = 1.5, settings: dict | None = None,
                name: str = "adrc") -> ClassicController:  # fmt: skip
    """Design the linear ADRC on ``nominal`` (module docstring's rule).

    Parameters
    ----------
    nominal : RobotParams, optional
        The design model (default: the reference robot).
    sampling_period : float
        Ts (s).
    torque_limit : float
        Per-wheel limit (N m).
    settings : dict, optional
        :data:`ADRC_KEYS` values replacing the design's bandwidths (rad/s).
    name : str
        The controller's name.

    Returns
    -------
    ClassicController
        Its memory (:meth:`~ClassicController.replay`): ``tilt_rate_hat`` (rad/s),
        ``f_hat_tilt`` (rad/s^2), ``yaw_rate_hat``, ``f_hat_yaw``.
    """
    own = dict(settings or {})
    nom = nominal if nominal is not None else RobotParams.reference()
    Ts = check_sampling_period(sampling_period)
    limit = check_torque_limit(torque_limit)
    _, B_f, _, B_y = channel_models(nom)
    p_u = unstable_rate(nom)
    cap = 0.5 / Ts
    w_c = rate_or(own, "controller_bandwidth_rad_per_s", 2.0 * p_u)
    w_o = rate_or(own, "observer_bandwidth_rad_per_s", min(4.0 * w_c, cap))
    w_cy = rate_or(own, "yaw_controller_bandwidth_rad_per_s", 2.0 * p_u)
    w_oy = rate_or(own, "yaw_observer_bandwidth_rad_per_s", min(4.0 * w_cy, cap))
    params = np.concatenate([[limit], _channel(B_f[1], w_c, w_o, Ts),
                             _channel(B_y[1], w_cy, w_oy, Ts)])  # fmt: skip
    design = {"controller_bandwidth_rad_per_s": w_c, "observer_bandwidth_rad_per_s": w_o,
              "yaw_controller_bandwidth_rad_per_s": w_cy,
              "yaw_observer_bandwidth_rad_per_s": w_oy, "b0_tilt": float(B_f[1]),
              "b0_yaw": float(B_y[1])}  # fmt: skip
    return ClassicController(adrc_step, params, memory_size=4, reset=adrc_reset,
                             sampling_period=Ts, torque_limit=limit, name=name, design=design,
                             memory_names=("tilt_rate_hat", "f_hat_tilt", "yaw_rate_hat",
                                           "f_hat_yaw"))  # fmt: skip


def ndo_equivalent(nominal: RobotParams, tau_hat) -> np.ndarray:
    """Map NDO estimates ``tau_d^`` (N m, rows psi, theta, alpha) to tilt accelerations.

    Parameters
    ----------
    nominal : RobotParams
        The nominal robot both observers use.
    tau_hat : array_like, shape (n, 3)
        NDO estimates (e.g. :meth:`mwip.control.NDO.estimate` on a run).

    Returns
    -------
    ndarray (n,)
        ``[M^-1 tau_d^]_theta`` (rad/s^2) at the upright: the tilt acceleration the
        estimated disturbance causes, the part of the ESO's total disturbance ``f``
        that is disturbance rather than model.
    """
    p = nominal
    M = np.array([[p.m11, p.m12 + p.m12c], [p.m12 + p.m12c, p.m22]])
    tau = np.asarray(tau_hat, dtype=np.float64)
    return (np.linalg.inv(M) @ tau[:, :2].T)[1]
