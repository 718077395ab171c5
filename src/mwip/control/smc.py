"""Sliding-mode control of the tilt/speed and yaw channels, with a boundary layer.

(docs/controllers/smc.md.) Per channel (linear nominal model ``x' = A x + B u``,
:mod:`mwip.control._classic`) the sliding variable ``s = S x`` comes from Ackermann's
formula for sliding surfaces (Ackermann and Utkin 1998)::

    S = e_n' [B, A B, ..., A^(n-1) B]^-1 p(A),      S B = 1,

which puts the sliding motion's ``n - 1`` poles at the roots of ``p``. The law is the
equivalent control plus a switching term smoothed in a boundary layer (Slotine and Li
1991, Sec. 7.2)::

    u = -S A x - eta sat(s / phi),      so that s' = -eta sat(s / phi) (+ disturbances)

Design rule: forward ``p(s) = (s + lam)^2`` on ``[theta, theta_dot, psi_dot]``, yaw
``p(s) = s + lam_y`` on ``[alpha, alpha_dot]``, ``lam = lam_y = p_u``; the switching
torque ``eta = 0.2 torque_limit`` (N m per wheel, each channel) and the boundary layer
``phi = eta / k_s`` with the layer's rate ``k_s = min(3 lam, 0.5 / Ts)`` (inside the layer
the law is linear with ``s' = -k_s s``; the cap keeps ``k_s Ts <= 0.5`` for the sampled
loop). A first rule, ``lam = 2 p_u``, kept Case 1 upright only with a 12 degree RMS tilt
and about 0.3 N m RMS of torque: the surface's wheel-speed weight passes the
encoder-differenced wheel speed's noise into the law at the layer's gain ``eta / phi``.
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
)
from mwip.control._config import check_sampling_period, check_torque_limit
from mwip.plant.params import RobotParams

__all__ = ["design_smc", "smc_step", "sliding_surface", "SMC_KEYS", "SMC_SEARCHED"]

#: Scenario-file keys of ``[controller.smc]``.
SMC_KEYS = {
    "sliding_rate_rad_per_s": POSITIVE, "yaw_sliding_rate_rad_per_s": POSITIVE,
    "reaching_rate_per_s": POSITIVE, "switching_torque_Nm": POSITIVE,
    "boundary_layer_Nm_s": POSITIVE,
}  # fmt: skip
#: The keys ``mwip tune`` searches: every one (the sliding rates, the reaching rate, the
#: switching torque and the boundary layer).
SMC_SEARCHED = tuple(SMC_KEYS)

# Parameters: limit, S_f (3), S_f A_f (3), S_y (2), S_y A_y (2), eta, phi (forward),
# eta, phi (yaw). x_f = y[0], y[1], y[2]; x_y = y[3], y[4].
P_LIMIT, P_SF, P_SAF, P_SY, P_SAY, P_ETA, P_PHI, P_ETAY, P_PHIY = 0, 1, 4, 7, 9, 11, 12, 13, 14
P_SIZE = 15


def sliding_surface(A: np.ndarray, B: np.ndarray, roots) -> np.ndarray:
    """Return ``S`` of Ackermann's formula for the sliding motion's ``roots`` (rad/s).

    Parameters
    ----------
    A : ndarray (n, n)
        The channel's matrix.
    B : ndarray (n,)
        Its single input column.
    roots : sequence of n - 1 complex
        The sliding motion's poles (conjugate pairs together).

    Returns
    -------
    ndarray (n,)
        ``S`` with ``S B = 1``.
    """
    n = A.shape[0]
    W = np.column_stack([np.linalg.matrix_power(A, i) @ B for i in range(n)])
    coeffs = np.real(np.poly(roots))  # monic, degree n - 1
    pA = sum(c * np.linalg.matrix_power(A, n - 1 - i) for i, c in enumerate(coeffs))
    return np.linalg.solve(W.T, np.eye(n)[-1]) @ pA


@njit(cache=True)
def _sat(v):
    return min(max(v, -1.0), 1.0)


@njit(cache=True)
def smc_step(params, mem, y, mem_next):
    """One sample of the sliding-mode law (module docstring); returns the clipped torques."""
    lim = params[P_LIMIT]
    s_f = params[P_SF] * y[0] + params[P_SF + 1] * y[1] + params[P_SF + 2] * y[2]
    eq_f = params[P_SAF] * y[0] + params[P_SAF + 1] * y[1] + params[P_SAF + 2] * y[2]
    u_f = -eq_f - params[P_ETA] * _sat(s_f / params[P_PHI])
    s_y = params[P_SY] * y[3] + params[P_SY + 1] * y[4]
    eq_y = params[P_SAY] * y[3] + params[P_SAY + 1] * y[4]
    u_y = -eq_y - params[P_ETAY] * _sat(s_y / params[P_PHIY])
    mem_next[0] = s_f
    mem_next[1] = s_y
    return min(max(u_f + u_y, -lim), lim), min(max(u_f - u_y, -lim), lim)


def design_smc(nominal: RobotParams | None = None, *, sampling_period: float = 0.005,
               torque_limit: float = 1.5, settings: dict | None = None,
               name: str = "smc") -> ClassicController:  # fmt: skip
    """Design the sliding-mode controller on ``nominal`` (module docstring's rule).

    Parameters
    ----------
    nominal : RobotParams, optional
        The design model (default: the reference robot).
    sampling_period : float
        Ts (s).
    torque_limit : float
        Per-wheel limit (N m); sets the default switching torque.
    settings : dict, optional
        :data:`SMC_KEYS` values replacing the design's.
    name : str
        The controller's name.

    Returns
    -------
    ClassicController
        Its memory: the sliding variables ``s_f``, ``s_y`` (N m s) of the last sample.
    """
    own = dict(settings or {})
    nom = nominal if nominal is not None else RobotParams.reference()
    Ts = check_sampling_period(sampling_period)
    limit = check_torque_limit(torque_limit)
    A_f, B_f, A_y, B_y = channel_models(nom)
    p_u = unstable_rate(nom)
    lam = rate_or(own, "sliding_rate_rad_per_s", p_u)
    lam_y = rate_or(own, "yaw_sliding_rate_rad_per_s", p_u)
    k_s = rate_or(own, "reaching_rate_per_s", min(3.0 * lam, 0.5 / Ts))
    eta = rate_or(own, "switching_torque_Nm", 0.2 * min(limit, 1e3))
    phi = rate_or(own, "boundary_layer_Nm_s", eta / k_s)
    S_f = sliding_surface(A_f, B_f, [-lam, -lam])
    S_y = sliding_surface(A_y, B_y, [-lam_y])
    params = np.zeros(P_SIZE)
    params[P_LIMIT] = limit
    params[P_SF : P_SF + 3] = S_f
    params[P_SAF : P_SAF + 3] = S_f @ A_f
    params[P_SY : P_SY + 2] = S_y
    params[P_SAY : P_SAY + 2] = S_y @ A_y
    params[P_ETA], params[P_PHI] = eta, phi
    params[P_ETAY], params[P_PHIY] = eta, phi
    design = {"sliding_rate_rad_per_s": lam, "yaw_sliding_rate_rad_per_s": lam_y,
              "reaching_rate_per_s": k_s, "switching_torque_Nm": eta,
              "boundary_layer_Nm_s": phi, "S_forward": S_f.tolist(),
              "S_yaw": S_y.tolist()}  # fmt: skip
    return ClassicController(smc_step, params, memory_size=2, sampling_period=Ts,
                             torque_limit=limit, name=name, design=design,
                             memory_names=("s_forward", "s_yaw"))  # fmt: skip
