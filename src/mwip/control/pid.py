"""Cascaded PID balance control: tilt PID inside, wheel-speed PI outside, yaw PD.

The hobbyist's standard (docs/controllers/pid.md)::

    theta_ref = -(kp_speed psi_dot + ki_speed psi)             outer PI, psi = int psi_dot
    u_f = kp (theta - theta_ref) + ki int(theta - theta_ref) + kd theta_dot
    u_y = -(kp_yaw alpha + kd_yaw alpha_dot)
    u_r, u_l = u_f + u_y, u_f - u_y, each clipped to the torque limit

Anti-windup at the torque limit: back-calculation on the tilt integrator (tracking time
constant ``Tt = sqrt(Ti Td) = sqrt(kd / ki)``, Astrom and Hagglund 2006, Sec. 3.5) and
conditional integration of the outer integrator (frozen while a wheel saturates).

Automatic design on the nominal linear model (:mod:`mwip.control._classic`), with ``p_u``
its unstable pole: the tilt loop alone, ``theta'' = a theta + b u_f``, gets its three
poles at ``-w_i`` (``w_i = 3 p_u``); the outer PI's two gains then make the whole linear
forward loop (5 states) as fast as it can be with every pole inside the cone of damping
0.5: they minimise ``max(Re p + |Im p| / sqrt(3))`` over its poles (a log-spaced grid,
then Nelder-Mead). The textbook rule for the outer loop, tilt loop taken as ideal
(``psi'' = k_v theta_ref``), gives an unstable loop on this robot: a tilt reference acts
on the wheels at once through ``kp``, not only through the tilt. The yaw loop gets a
double pole at ``-w_y`` (``w_y = 2 p_u``).
"""

from __future__ import annotations

import math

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
from mwip.errors import ParameterError
from mwip.plant.params import RobotParams

__all__ = ["design_pid", "pid_step", "forward_loop", "PID_KEYS", "PID_SEARCHED"]

#: Scenario-file keys of ``[controller.pid]``: the design's bandwidths, or the gains.
PID_KEYS = {
    "tilt_bandwidth_rad_per_s": POSITIVE, "yaw_bandwidth_rad_per_s": POSITIVE,
    "kp_Nm_per_rad": POSITIVE, "ki_Nm_per_rad_s": POSITIVE, "kd_Nm_s_per_rad": POSITIVE,
    "kp_speed_s": POSITIVE, "ki_speed": POSITIVE,
    "kp_yaw_Nm_per_rad": POSITIVE, "kd_yaw_Nm_s_per_rad": POSITIVE,
}  # fmt: skip
#: The keys ``mwip tune`` searches: the design's two bandwidths (the design rule then sets
#: the seven gains), not the gains themselves.
PID_SEARCHED = ("tilt_bandwidth_rad_per_s", "yaw_bandwidth_rad_per_s")

# Parameter slots.
P_LIMIT, P_TS, P_KP, P_KI, P_KD, P_KPV, P_KIV, P_KPA, P_KDA, P_TT, P_AW = range(11)
# Memory slots: integral of the tilt error (rad s), integral of psi_dot (rad).
M_ITILT, M_ISPEED = 0, 1


@njit(cache=True)
def pid_step(params, mem, y, mem_next):
    """One sample of the cascaded PID (module docstring); returns the clipped (u_r, u_l)."""
    lim = params[P_LIMIT]
    Ts = params[P_TS]
    theta_ref = -(params[P_KPV] * y[2] + params[P_KIV] * mem[M_ISPEED])
    e = y[0] - theta_ref
    u_f = params[P_KP] * e + params[P_KI] * mem[M_ITILT] + params[P_KD] * y[1]
    u_y = -(params[P_KPA] * y[3] + params[P_KDA] * y[4])
    ur = min(max(u_f + u_y, -lim), lim)
    ul = min(max(u_f - u_y, -lim), lim)
    u_f_applied = 0.5 * (ur + ul)
    # Back-calculation: the integrator is pulled back by what the limit cut off.
    back = params[P_AW] * (u_f_applied - u_f) / (params[P_KI] * params[P_TT])
    mem_next[M_ITILT] = mem[M_ITILT] + Ts * (e + back)
    saturated = ur != u_f + u_y or ul != u_f - u_y
    mem_next[M_ISPEED] = mem[M_ISPEED] + (0.0 if saturated and params[P_AW] != 0.0 else Ts * y[2])
    return ur, ul


def design_pid(nominal: RobotParams | None = None, *, sampling_period: float = 0.005,
               torque_limit: float = 1.5, settings: dict | None = None,
               anti_windup: bool = True, name: str = "pid") -> ClassicController:  # fmt: skip
    """Design the cascaded PID on ``nominal`` (module docstring's rule).

    Parameters
    ----------
    nominal : RobotParams, optional
        The design model (default: the reference robot).
    sampling_period : float
        Ts (s).
    torque_limit : float
        Per-wheel limit (N m) the anti-windup works against.
    settings : dict, optional
        :data:`PID_KEYS` values that replace the design's (bandwidths, or gains).
    anti_windup : bool
        False turns the anti-windup off (for comparison only).
    name : str
        The controller's name.

    Returns
    -------
    ClassicController
    """
    own = dict(settings or {})
    nom = nominal if nominal is not None else RobotParams.reference()
    Ts = check_sampling_period(sampling_period)
    limit = check_torque_limit(torque_limit)
    A_f, B_f, A_y, B_y = channel_models(nom)
    p_u = unstable_rate(nom)
    a, b = A_f[1, 0], B_f[1]
    if not b < 0.0:
        raise ParameterError(f"pid: the nominal model's tilt input gain {b!r} is not negative")
    w_i = rate_or(own, "tilt_bandwidth_rad_per_s", 3.0 * p_u)
    w_y = rate_or(own, "yaw_bandwidth_rad_per_s", 2.0 * p_u)
    # (s + w_i)^3 = s^3 - b kd s^2 - (a + b kp) s - b ki
    kp = float(own.get("kp_Nm_per_rad", -(3.0 * w_i**2 + a) / b))
    ki = float(own.get("ki_Nm_per_rad_s", -(w_i**3) / b))
    kd = float(own.get("kd_Nm_s_per_rad", -3.0 * w_i / b))
    kpv, kiv = _outer_gains(A_f, B_f, kp, ki, kd)
    gains = {
        "kp_Nm_per_rad": kp, "ki_Nm_per_rad_s": ki, "kd_Nm_s_per_rad": kd,
        "kp_speed_s": kpv, "ki_speed": kiv,
        "kp_yaw_Nm_per_rad": w_y**2 / B_y[1],  # (s + w_y)^2 = s^2 + (b_y kd - d) s + b_y kp
        "kd_yaw_Nm_s_per_rad": (2.0 * w_y + A_y[1, 1]) / B_y[1],
    }  # fmt: skip
    for key in gains:
        if key in own:
            gains[key] = float(own[key])
    bad = [k for k, v in gains.items() if not v > 0.0]
    if bad:
        raise ParameterError(f"pid: the design gave non-positive gains {bad}; raise the "
                             "bandwidths")  # fmt: skip
    kp, ki, kd = gains["kp_Nm_per_rad"], gains["ki_Nm_per_rad_s"], gains["kd_Nm_s_per_rad"]
    Tt = math.sqrt(kd / ki)
    params = np.array([limit, Ts, kp, ki, kd, gains["kp_speed_s"], gains["ki_speed"],
                       gains["kp_yaw_Nm_per_rad"], gains["kd_yaw_Nm_s_per_rad"], Tt,
                       1.0 if anti_windup else 0.0])  # fmt: skip
    design = {"tilt_bandwidth_rad_per_s": w_i, "yaw_bandwidth_rad_per_s": w_y, **gains,
              "tracking_time_s": Tt}  # fmt: skip
    return ClassicController(pid_step, params, memory_size=2, sampling_period=Ts,
                             torque_limit=limit, name=name, design=design,
                             memory_names=("tilt_error_integral",
                                           "wheel_angle_integral"))  # fmt: skip


def forward_loop(A_f: np.ndarray, B_f: np.ndarray, gains) -> np.ndarray:
    """Return the continuous linear forward loop of the cascade (5 x 5).

    On ``[theta, theta_dot, psi_dot, int(theta - theta_ref), psi]`` for
    ``gains = (kp, ki, kd, kp_speed, ki_speed)``.
    """
    kp, ki, kd, kpv, kiv = gains
    A = np.zeros((5, 5))
    A[:3, :3] = A_f
    A[3, 0], A[3, 2], A[3, 4] = 1.0, kpv, kiv
    A[4, 2] = 1.0
    K = np.array([kp, kd, kp * kpv, ki, kp * kiv])
    A[:3, :] += np.outer(B_f, K)
    return A


def _outer_gains(A_f, B_f, kp, ki, kd) -> tuple[float, float]:
    """Return the outer PI's gains: the fastest loop in the damping-0.5 cone (docstring)."""
    from scipy.optimize import minimize

    def worst(logs) -> float:
        p = np.linalg.eigvals(forward_loop(A_f, B_f, (kp, ki, kd, *np.exp(logs))))
        return float(np.max(p.real + np.abs(p.imag) / math.sqrt(3.0)))

    grid = [(worst((u, v)), u, v) for u in np.linspace(math.log(1e-4), 0.0, 41)
            for v in np.linspace(math.log(1e-4), math.log(10.0), 41)]  # fmt: skip
    best = min(grid)
    res = minimize(worst, [best[1], best[2]], method="Nelder-Mead",
                   options={"xatol": 1e-6, "fatol": 1e-9})  # fmt: skip
    logs = res.x if res.fun <= best[0] else (best[1], best[2])
    if not worst(logs) < 0.0:
        raise ParameterError("pid: no outer PI gains stabilise the linear loop with this tilt "
                             "PID; change its bandwidth or gains")  # fmt: skip
    return float(math.exp(logs[0])), float(math.exp(logs[1]))
