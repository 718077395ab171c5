"""Pole placement on the zero-order-hold model: a linear feedback ``u = K y``.

Design rule (docs/controllers/linear.md), poles given in continuous time and placed at
their images ``z = exp(s Ts)`` on the exact ZOH discretisation of each channel (one
input per channel, so the gain is unique; :func:`scipy.signal.place_poles`):

- forward channel (``[theta, theta_dot, psi_dot]``, input ``u_f``): the open-loop poles
  with the unstable one, ``p_u``, reflected and moved to ``-m p_u`` (``m = 2``); the
  stable ones (the fast tilt mode, -16.3 rad/s, and the slow wheel mode, -1.6 rad/s, on
  the reference robot) kept. Reflection alone (``m = 1``) is the least-effort
  stabilising placement, the LQR's limit for an expensive input;
- yaw channel (``[alpha, alpha_dot]``, ``u_y``): the second-order Butterworth pattern of
  radius ``w_y = p_u``.

A first rule, all three forward poles on the Butterworth pattern of radius ``2 p_u``,
fell on Case 1 (heavier, taller load): it speeds up the wheel mode too and leaves little
robustness to the changed plant.

The result is a :class:`~mwip.control.StateFeedback`: it runs as a built-in linear
feedback in the compiled loop, the batch kernel and the exported C.
"""

from __future__ import annotations

import numpy as np

from mwip.control._classic import (
    POSITIVE,
    butterworth,
    channel_models,
    check_discrete_stable,
    rate_or,
    unstable_rate,
    zoh,
)
from mwip.control._config import check_sampling_period
from mwip.control.base import StateFeedback
from mwip.plant.params import RobotParams

__all__ = ["PolePlacement", "design_pole_placement", "POLEPLACE_KEYS", "POLEPLACE_SEARCHED"]

#: Scenario-file keys of ``[controller.poleplace]``.
POLEPLACE_KEYS = {"unstable_pole_multiple": POSITIVE, "yaw_bandwidth_rad_per_s": POSITIVE}
#: The keys ``mwip tune`` searches: both (the poles, not the gains).
POLEPLACE_SEARCHED = ("unstable_pole_multiple", "yaw_bandwidth_rad_per_s")


class PolePlacement(StateFeedback):
    """A pole-placement design: a :class:`StateFeedback` that records its design.

    Parameters
    ----------
    K : array_like, shape (2, 5)
        The gain on the measurement y.
    design : dict
        The design values (bandwidths, the discrete poles placed).
    sampling_period, torque_limit, name
        As :class:`StateFeedback`.
    """

    design: dict

    def __init__(self, K, *, design: dict, sampling_period: float = 0.005,
                 torque_limit: float = 1.5, name: str = "poleplace"):  # fmt: skip
        super().__init__(K, sampling_period=sampling_period, torque_limit=torque_limit,
                         name=name)  # fmt: skip
        object.__setattr__(self, "design", dict(design))


def design_pole_placement(nominal: RobotParams | None = None, *, sampling_period: float = 0.005,
                          torque_limit: float = 1.5, settings: dict | None = None,
                          name: str = "poleplace") -> PolePlacement:  # fmt: skip
    """Design the pole-placement feedback on ``nominal`` (module docstring's rule).

    Parameters
    ----------
    nominal : RobotParams, optional
        The design model (default: the reference robot).
    sampling_period : float
        Ts (s).
    torque_limit : float
        Per-wheel limit (N m).
    settings : dict, optional
        :data:`POLEPLACE_KEYS` values replacing the design's ``m`` and ``w_y`` (rad/s).
    name : str
        The controller's name.

    Returns
    -------
    PolePlacement
    """
    import scipy.signal  # heavy: imported when a design is made

    own = dict(settings or {})
    nom = nominal if nominal is not None else RobotParams.reference()
    Ts = check_sampling_period(sampling_period)
    A_f, B_f, A_y, B_y = channel_models(nom)
    p_u = unstable_rate(nom)
    m = rate_or(own, "unstable_pole_multiple", 2.0)
    w_y = rate_or(own, "yaw_bandwidth_rad_per_s", p_u)
    open_loop = np.linalg.eigvals(A_f)
    forward = np.where(open_loop.real > 0.0, -m * open_loop.real, open_loop).astype(complex)
    K = np.zeros((2, 5))
    design: dict = {"unstable_pole_multiple": m, "yaw_bandwidth_rad_per_s": w_y}
    for A, B, poles, cols, label in ((A_f, B_f, forward, [0, 1, 2], "forward"),
                                     (A_y, B_y, butterworth(2, w_y), [3, 4], "yaw")):  # fmt: skip
        Phi, Gam = zoh(A, B, Ts)
        z = np.exp(poles * Ts)
        G = Gam.reshape(-1, 1)
        F = scipy.signal.place_poles(Phi, G, z).gain_matrix  # Phi - G F has the poles z
        check_discrete_stable(name, Phi - G @ F)
        design[f"{label}_poles_rad_per_s"] = [[float(p.real), float(p.imag)] for p in poles]
        # u_f = -F x_f on both wheels; u_y = -F x_y with opposite signs on the wheels.
        sign = np.array([1.0, 1.0]) if label == "forward" else np.array([1.0, -1.0])
        K[:, cols] = -np.outer(sign, F.ravel())
    return PolePlacement(K, design=design, sampling_period=Ts, torque_limit=torque_limit,
                         name=name)  # fmt: skip
