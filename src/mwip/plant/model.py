"""Equations of motion of the MWIP, eqs. (1)-(4) of Huang et al. (2015), with slope.

State (``state`` arrays; the simulator appends the planar position):

=====  ===============  =======  ===========================================================
index  name             unit     convention
=====  ===============  =======  ===========================================================
0      ``psi``          rad      mean wheel angle (psi_r + psi_l)/2 against the inertial
                                 vertical; forward roll positive
1      ``theta``        rad      body tilt from the gravity vertical projected on the body's
                                 pitch plane; > 0 leans forward
2      ``alpha``        rad      yaw (heading); > 0 when the right wheel runs faster;
                                 on a slope, alpha = 0 faces straight uphill
3      ``psi_dot``      rad/s
4      ``theta_dot``    rad/s
5      ``alpha_dot``    rad/s
6      ``x``            m        axle midpoint, along the slope's uphill direction (flat
                                 ground: the initial heading)
7      ``y``            m        axle midpoint, across the slope (left of uphill)
=====  ===============  =======  ===========================================================

Inputs: ``torque = [u_r, u_l]`` (N m), motor torques from the body on each wheel (with a
gearbox: N times the motor's torque); ``tau_ext`` (N m), generalised external torques
added to the three rows of (1).

Rotors (not in the paper; derivation in ``docs/rotor.md``). With ``rotor_inertia`` J_m > 0
each motor's rotor turns at ``N (psi_i - theta)`` relative to the body about an axis
parallel to the axle. This adds constants to m11, m22, m33 (folded into
:class:`~mwip.RobotParams`) and a constant coupling ``m12c`` to the psi-theta entry of M:
``M12 = m12 cos(theta) + m12c``. No velocity-dependent term is added. J_m = 0 is the
paper's model, bit for bit.

Slope (not in the paper; derivation in ``docs/slope.md``). The ground is a plane inclined
at ``slope`` (rad, > 0 rises ahead when alpha = 0). In the plane's own frame the robot obeys
the flat-ground model (1) in plane coordinates ``q_n = [psi_n, phi, alpha]`` (wheel angle
and pitch measured from the plane normal) with gravity tilted. The tilt convention shifts
them: ``phi = theta + delta(alpha)``, ``psi_n = psi + delta(alpha)``, where
``delta = atan(tan(slope) cos(alpha))`` is the angle between the plane normal and the
projection of the gravity vertical on the pitch plane. This is a point transformation, so
``q_n'' = M_n^-1 (Eu u + J^-T tau_ext - N_n - F_n)`` and
``q'' = q_n'' - (delta'' alpha'^2 + delta' alpha'') [1, 1, 0]``.
At ``slope = 0``, ``delta = 0`` and everything reduces to (1).

The equations are written once, as scalar kernels compiled with numba, in
:mod:`mwip.plant._kernels` (``slope_terms``, ``bias``, ``accel``, ``deriv8``, ``rk4_step``,
``forward_speed``, ``energy``; equation numbers next to each line); the functions here
take and return numpy arrays and call them.
"""

from __future__ import annotations

import math

import numpy as np

from mwip.errors import ParameterError
from mwip.plant import _kernels as kernels
from mwip.plant._arrays import params_array, state_array, vector
from mwip.plant.params import RobotParams

__all__ = [
    "state_derivative",
    "energy",
    "power_balance",
    "mass_matrix",
    "bias_vector",
    "friction_vector",
    "input_matrix",
    "slope_angles",
    "lumped_disturbance",
    "BASE_PARAMETERS",
    "base_parameters",
    "momentum_regressor",
    "regressor_rest",
    "regressor",
    "STATE_NAMES",
]

STATE_NAMES = ("psi", "theta", "alpha", "psi_dot", "theta_dot", "alpha_dot", "x", "y")


def state_derivative(
    params: RobotParams,
    state,
    torque,
    *,
    tau_ext=(0.0, 0.0, 0.0),
    slope: float = 0.0,
) -> np.ndarray:
    """Time derivative of the state, eqs. (1)-(4) with the slope extension.

    Parameters
    ----------
    params : RobotParams
        True physical parameters.
    state : array_like, shape (6,) or (8,)
        ``[psi, theta, alpha, psi_dot, theta_dot, alpha_dot]`` (rad, rad/s), optionally
        followed by the axle position ``[x, y]`` (m).
    torque : array_like, shape (2,)
        Motor torques ``[u_r, u_l]`` (N m).
    tau_ext : array_like, shape (3,)
        External generalised torques on the psi, theta and alpha rows (N m).
    slope : float
        Ground inclination (rad), positive when the ground rises ahead at alpha = 0.

    Returns
    -------
    ndarray, same shape as ``state``.
    """
    P = params_array(params)
    s = state_array(state)
    u = vector(torque, 2, "torque")
    tau = vector(tau_ext, 3, "tau_ext")
    full = np.zeros(8)
    full[: s.size] = s
    d = kernels.deriv8(P, float(slope), tuple(full), u[0], u[1], tau[0], tau[1], tau[2])
    return np.array(d[: s.size])


def energy(params: RobotParams, state, *, slope: float = 0.0) -> float:
    """Kinetic plus potential energy (J) of the state.

    On a slope the potential depends on the along-slope position ``x``, so pass the
    8-entry state there (a 6-entry state is taken at ``x = 0``).
    """
    P = params_array(params)
    s = state_array(state)
    x = s[6] if s.size == 8 else 0.0
    return float(kernels.energy(P, float(slope), s[1], s[2], s[3], s[4], s[5], x))


def power_balance(
    params: RobotParams, state, torque, *, tau_ext=(0.0, 0.0, 0.0), slope: float = 0.0
) -> tuple[float, float]:
    """Input power and friction power at a state: dE/dt = input - friction.

    Returns ``(input_power, friction_power)`` in W. The input power is the motors'
    ``u_i (psi_i' - theta')`` plus ``tau_ext . q'``; the friction power is ``q_n'^T F(q_n')``
    with ``F`` from the dissipation function (2).
    """
    p = params
    s = state_array(state)
    u = vector(torque, 2, "torque")
    tau = vector(tau_ext, 3, "tau_ext")
    _, d1, _ = kernels.slope_terms(float(slope), s[2])
    psi_dot, theta_dot, alpha_dot = s[3], s[4], s[5]
    rel_r = psi_dot + p.b / p.r * alpha_dot - theta_dot
    rel_l = psi_dot - p.b / p.r * alpha_dot - theta_dot
    input_power = u[0] * rel_r + u[1] * rel_l + float(tau @ s[3:6])
    qn_dot = np.array([psi_dot + d1 * alpha_dot, theta_dot + d1 * alpha_dot, alpha_dot])
    friction = friction_vector(params, qn_dot)
    return input_power, float(qn_dot @ friction)


def mass_matrix(params: RobotParams, theta: float) -> np.ndarray:
    """Return M(q) of (4) at tilt ``theta`` (flat ground), 3x3.

    It includes the rotors' constant coupling: ``M12 = m12 cos(theta) + m12c``
    (docs/rotor.md).
    """
    c = np.cos(theta)
    s = np.sin(theta)
    m12 = params.m12 * c + params.m12c
    return np.array(
        [
            [params.m11, m12, 0.0],
            [m12, params.m22, 0.0],
            [0.0, 0.0, params.Ibl * s * s + params.m33],
        ]
    )


def bias_vector(params: RobotParams, theta: float, q_dot) -> np.ndarray:
    """N(q, q') of (4): Coriolis, centrifugal, nonholonomic and gravity terms (flat ground)."""
    psi_dot, theta_dot, alpha_dot = vector(q_dot, 3, "q_dot")
    theta = float(theta)
    p = params
    return np.array(
        kernels.bias(
            p.m12, p.Ibl, p.Gb, math.sin(theta), math.cos(theta), psi_dot, theta_dot, alpha_dot
        )
    )


def friction_vector(params: RobotParams, q_dot) -> np.ndarray:
    """F(q') = dD/dq' of (4), from the dissipation function (2)."""
    psi_dot, theta_dot, alpha_dot = vector(q_dot, 3, "q_dot")
    rel = theta_dot - psi_dot
    return np.array(
        [
            2.0 * params.Dw * psi_dot - 2.0 * params.Db * rel,
            2.0 * params.Db * rel,
            2.0 * params.b**2 / params.r**2 * (params.Dw + params.Db) * alpha_dot,
        ]
    )


def input_matrix(params: RobotParams) -> np.ndarray:
    """Eu of (4): generalised forces of ``[u_r, u_l]``, 3x2."""
    k = params.b / params.r
    return np.array([[1.0, 1.0], [-1.0, -1.0], [k, -k]])


def slope_angles(slope: float, alpha: float) -> tuple[float, float, float]:
    """``delta(alpha) = atan(tan(slope) cos(alpha))`` and its first two alpha-derivatives.

    ``delta`` is how far the gravity vertical, projected on the pitch plane, leans forward
    from the plane normal: plane pitch ``phi = theta + delta``.
    """
    return kernels.slope_terms(float(slope), float(alpha))


def lumped_disturbance(
    nominal: RobotParams,
    plant: RobotParams,
    state,
    torque,
    *,
    tau_ext=(0.0, 0.0, 0.0),
) -> np.ndarray:
    """Return the lumped disturbance tau_d of (5)-(7) that the NDO estimates (flat ground).

    ``tau_d = tau_ext + (M^ - M) q'' + (N^ - N) - F``, with hats the ``nominal`` model,
    the rest the ``plant``, and q'' the plant's acceleration at ``state`` under ``torque``:
    what makes ``M^ q'' + N^ = Eu u + tau_d`` hold exactly.
    """
    s = state_array(state)
    theta = s[1]
    q_dot = s[3:6]
    q_dd = state_derivative(plant, s[:6], torque, tau_ext=tau_ext)[3:6]
    return (
        vector(tau_ext, 3, "tau_ext")
        + (mass_matrix(nominal, theta) - mass_matrix(plant, theta)) @ q_dd
        + bias_vector(nominal, theta, q_dot)
        - bias_vector(plant, theta, q_dot)
        - friction_vector(plant, q_dot)
    )


# --------------------------------------------------------------------------------------
# The model as linear in its base parameters (parameter identification, mwip.identify).

#: The constants through which the flat-ground model (1)-(4) depends on the robot: every
#: term of M, N, F is one of them times a function of (q, q'), with b/r a known factor.
BASE_PARAMETERS = ("m11", "m12", "m22", "m33", "Ibl", "Gb", "Dw", "Db")


def base_parameters(params: RobotParams) -> np.ndarray:
    """Return the base parameters of ``params`` in the order of :data:`BASE_PARAMETERS`."""
    return np.array([getattr(params, name) for name in BASE_PARAMETERS], dtype=np.float64)


def _rates(theta, q_dot):
    theta = np.asarray(theta, dtype=np.float64)
    q_dot = np.asarray(q_dot, dtype=np.float64)
    if q_dot.shape[-1:] != (3,) or q_dot.shape[:-1] != theta.shape:
        raise ParameterError(
            f"q_dot must have shape theta.shape + (3,) = {theta.shape + (3,)}, got {q_dot.shape}"
        )
    return theta, q_dot[..., 0], q_dot[..., 1], q_dot[..., 2]


def momentum_regressor(theta, q_dot) -> np.ndarray:
    """Ym with ``Ym @ base_parameters(p) = M(theta) q'``, the generalised momentum of (4).

    Parameters
    ----------
    theta : array_like, shape S
        Tilt (rad).
    q_dot : array_like, shape S + (3,)
        ``[psi_dot, theta_dot, alpha_dot]`` (rad/s).

    Returns
    -------
    ndarray, shape S + (3, 8)
        Rows psi, theta, alpha of (1); columns :data:`BASE_PARAMETERS`.
    """
    theta, psi_d, theta_d, alpha_d = _rates(theta, q_dot)
    c = np.cos(theta)
    s = np.sin(theta)
    Y = np.zeros(theta.shape + (3, 8))
    Y[..., 0, 0] = psi_d  # m11 psi'
    Y[..., 0, 1] = c * theta_d  # m12 cos(theta) theta'
    Y[..., 1, 1] = c * psi_d  # m12 cos(theta) psi'
    Y[..., 1, 2] = theta_d  # m22 theta'
    Y[..., 2, 3] = alpha_d  # m33 alpha'
    Y[..., 2, 4] = s * s * alpha_d  # Ibl sin^2(theta) alpha'
    return Y


def regressor_rest(theta, q_dot, *, b_over_r: float) -> np.ndarray:
    """Ya with ``Ya @ base_parameters(p) = N(q, q') + F(q') - M'(theta) q'`` (flat ground).

    With :func:`momentum_regressor`, (1) reads ``d/dt(Ym) beta + Ya beta = Eu u``: the
    equations of motion without accelerations, the form the filtered least squares of
    :mod:`mwip.identify` uses. Shapes as in :func:`momentum_regressor`; ``b_over_r`` is
    the known ratio b / r.
    """
    theta, psi_d, theta_d, alpha_d = _rates(theta, q_dot)
    c = np.cos(theta)
    s = np.sin(theta)
    k2 = 2.0 * b_over_r**2
    rel = theta_d - psi_d
    Y = np.zeros(theta.shape + (3, 8))
    # psi row: N1 = -m12 s (theta'^2 + alpha'^2), M1' q' = -m12 s theta'^2.
    Y[..., 0, 1] = -s * alpha_d**2
    Y[..., 0, 6] = 2.0 * psi_d
    Y[..., 0, 7] = -2.0 * rel
    # theta row: N2 = -Ibl s c alpha'^2 - Gb s, M2' q' = -m12 s theta' psi'.
    Y[..., 1, 1] = s * theta_d * psi_d
    Y[..., 1, 4] = -s * c * alpha_d**2
    Y[..., 1, 5] = -s
    Y[..., 1, 7] = 2.0 * rel
    # alpha row: N3 = 2 Ibl s c alpha' theta' + m12 s alpha' psi', M3' q' = N3's Ibl term.
    Y[..., 2, 1] = s * alpha_d * psi_d
    Y[..., 2, 6] = k2 * alpha_d
    Y[..., 2, 7] = k2 * alpha_d
    return Y


def regressor(theta, q_dot, q_ddot, *, b_over_r: float) -> np.ndarray:
    """Return the regressor Y with ``Y @ base_parameters(p) = M(theta) q'' + N(q, q') + F(q')``.

    With it (1) reads ``Y beta = Eu u`` (flat ground).

    ``Y = d/dt(momentum_regressor) + regressor_rest``, the time derivative taken by the
    chain rule. ``q_ddot`` (rad/s^2) has the shape of ``q_dot``; the rest as in
    :func:`momentum_regressor`.
    """
    theta, psi_d, theta_d, alpha_d = _rates(theta, q_dot)
    q_ddot = np.asarray(q_ddot, dtype=np.float64)
    if q_ddot.shape != theta.shape + (3,):
        raise ParameterError(f"q_ddot must have the shape of q_dot, got {q_ddot.shape}")
    psi_dd, theta_dd, alpha_dd = q_ddot[..., 0], q_ddot[..., 1], q_ddot[..., 2]
    c = np.cos(theta)
    s = np.sin(theta)
    Ym_dot = np.zeros(theta.shape + (3, 8))
    Ym_dot[..., 0, 0] = psi_dd
    Ym_dot[..., 0, 1] = c * theta_dd - s * theta_d**2
    Ym_dot[..., 1, 1] = c * psi_dd - s * theta_d * psi_d
    Ym_dot[..., 1, 2] = theta_dd
    Ym_dot[..., 2, 3] = alpha_dd
    Ym_dot[..., 2, 4] = s * s * alpha_dd + 2.0 * s * c * theta_d * alpha_d
    return Ym_dot + regressor_rest(theta, q_dot, b_over_r=b_over_r)
