"""Backstepping: the paper's DSC law (24)-(34) without the first-order filters (27).

(docs/controllers/backstepping.md.) Step 2 of DSC tracks the filtered virtual controls
``x4d``, ``x5d`` and feeds forward their filter rates ``(x_bar - x_d) / T``; integrator
backstepping tracks the virtual controls (26) themselves and feeds forward their
analytic time derivatives, which is what the filters were introduced to avoid (Swaroop
et al. 2000). With ``c = (m22^ + Mc12) / (m11^ + Mc12)``, ``Mc12 = m12^ cos x2 + m12c``::

    x4_bar = c k11 x2 + x1 / (m11^ + Mc12)                                       (26)
    x4_bar' = c' k11 x2 + c k11 x3 + x1' / (m11^ + Mc12) - x1 Mc12' / (m11^ + Mc12)^2
    Mc12' = -m12^ sin(x2) x3,    c' = Mc12' (m11^ - m22^) / (m11^ + Mc12)^2
    x1' = -Ms12 (x3 x4 - x5^2) + Ibl^ sin x2 cos x2 x5^2 + Gs12                (21a)
    x5_bar = -k12 alpha,         x5_bar' = -k12 x5

(21a) without its unknown ``tau_d1 + tau_d2``; then the torques (32)-(34) with
``x4d = x4_bar``, ``x5d = x5_bar`` and these rates (:func:`mwip.control._kernels.dsc_torque`,
the one definition DSC uses too). The gains are DSC's (k11, k12, k21, k22; the paper's
35 1/s by default); no NDO.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from mwip.control import _kernels as k
from mwip.control._classic import POSITIVE, ClassicController
from mwip.control._config import check_sampling_period, check_torque_limit, config_array
from mwip.control.dsc import DSCGains
from mwip.plant._kernels import I_GB, I_IBL, I_M11, I_M12, I_M12C, I_M22
from mwip.plant.params import RobotParams

__all__ = ["design_backstepping", "backstepping_step", "virtual_rates", "BACKSTEPPING_KEYS",
           "BACKSTEPPING_SEARCHED"]  # fmt: skip

#: Scenario-file keys of ``[controller.backstepping]``: DSC's surface gains (1/s).
BACKSTEPPING_KEYS = {"k11_per_s": POSITIVE, "k12_per_s": POSITIVE, "k21_per_s": POSITIVE,
                     "k22_per_s": POSITIVE}  # fmt: skip
#: The keys ``mwip tune`` searches: the four surface gains.
BACKSTEPPING_SEARCHED = tuple(BACKSTEPPING_KEYS)


@njit(cache=True)
def virtual_rates(C, y):
    """Return ``(x4_bar, x5_bar, x4_bar', x5_bar')``: (26) and its analytic derivative."""
    m11 = k.nominal(C, I_M11)
    m12 = k.nominal(C, I_M12)
    m22 = k.nominal(C, I_M22)
    Ibl = k.nominal(C, I_IBL)
    Gb = k.nominal(C, I_GB)
    k11 = C[k.G_K11]
    k12 = C[k.G_K12]
    x2 = y[0]
    x3 = y[1]
    x4 = y[2]
    x5 = y[4]
    s = math.sin(x2)
    co = math.cos(x2)
    Mc12 = m12 * co + k.nominal(C, I_M12C)
    Ms12 = m12 * s
    d = m11 + Mc12
    x1 = d * x4 + (m22 + Mc12) * x3  # (18)
    x1_dot = -Ms12 * (x3 * x4 - x5 * x5) + Ibl * s * co * x5 * x5 + Gb * s  # (21a)
    Mc12_dot = -Ms12 * x3
    c = (m22 + Mc12) / d
    c_dot = Mc12_dot * (m11 - m22) / (d * d)
    x4_bar, x5_bar = k.dsc_virtual(C, y)
    x4_bar_dot = c_dot * k11 * x2 + c * k11 * x3 + x1_dot / d - x1 * Mc12_dot / (d * d)
    return x4_bar, x5_bar, x4_bar_dot, -k12 * x5


@njit(cache=True)
def backstepping_step(params, mem, y, mem_next):
    """One sample: (32)-(34) on the unfiltered virtual controls; returns clipped torques."""
    x4_bar, x5_bar, r4, r5 = virtual_rates(params, y)
    ur, ul = k.dsc_torque(params, y, x4_bar, x5_bar, r4, r5)
    lim = params[k.C_LIMIT]
    mem_next[0] = mem[0] + 1.0
    return min(max(ur, -lim), lim), min(max(ul, -lim), lim)


def design_backstepping(nominal: RobotParams | None = None, *, sampling_period: float = 0.005,
                        torque_limit: float = 1.5, settings: dict | None = None,
                        name: str = "backstepping") -> ClassicController:  # fmt: skip
    """Build the backstepping controller on ``nominal`` with DSC's gains.

    Parameters
    ----------
    nominal : RobotParams, optional
        The design model (default: the reference robot).
    sampling_period : float
        Ts (s).
    torque_limit : float
        Per-wheel limit (N m).
    settings : dict, optional
        :data:`BACKSTEPPING_KEYS` values (1/s) replacing the paper's 35 1/s.
    name : str
        The controller's name.

    Returns
    -------
    ClassicController
        Its parameters are a DSC configuration array (:mod:`mwip.control._kernels`).
    """
    own = dict(settings or {})
    nom = nominal if nominal is not None else RobotParams.reference()
    Ts = check_sampling_period(sampling_period)
    limit = check_torque_limit(torque_limit)
    g = DSCGains(**{key[:3]: float(v) for key, v in own.items()})
    C = config_array(k.KIND_DSC, nominal=nom, sampling_period=Ts, torque_limit=limit,
                     gains=g.as_tuple())  # fmt: skip
    design = {f"{f}_per_s": getattr(g, f) for f in ("k11", "k12", "k21", "k22")}
    C = np.where(np.isinf(C), 1e300, C)  # NumbaController wants finite parameters
    return ClassicController(backstepping_step, C, memory_size=1, sampling_period=Ts,
                             torque_limit=limit, name=name, design=design)  # fmt: skip
