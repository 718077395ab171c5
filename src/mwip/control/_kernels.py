"""Compiled per-sample code of the built-in controllers (numba, ``cache=True``).

Every built-in controller is a float64 configuration array ``C`` plus an explicit memory
array that the loop carries; :func:`ctrl_step` reads ``mem`` and writes the next memory
into ``mem_out`` (never in place), so a step can be repeated with the same result.

Measurement ``y = [theta, theta_dot, psi_dot, alpha, alpha_dot]`` (rad, rad/s).
Equation numbers are Huang et al. (2015) as cleaned up in ``docs/equations.md``.
"""

from __future__ import annotations

import math

from numba import njit

from ..model import I_B, I_GB, I_IBL, I_M11, I_M12, I_M12C, I_M22, I_M33, I_R, _bias
from ..params import PARAM_LAYOUT

KIND_ZERO = 0
KIND_LINEAR = 1  # u = K y, K 2x5 row-major
KIND_DSC = 2  # dynamic surface control (24)-(34)

# Layout of the configuration array C.
C_KIND = 0
C_LIMIT = 1  # actuator limit per wheel, N m (inf: none)
C_TS = 2  # sampling period, s
C_NDO = 3  # 1.0: add the NDO compensation (22)-(23)
C_XINV = 4  # diagonal of X^-1 (3 values), (12)
C_NOM = 7  # nominal parameters, RobotParams.to_array() layout
C_GAIN = C_NOM + len(PARAM_LAYOUT)  # controller gains: LINEAR K (10) | DSC, below
C_SIZE = C_GAIN + 10
# DSC gains, from C_GAIN: surface gains (1/s) and filter time constants (s), (24)-(29).
G_K11, G_K12, G_K21, G_K22, G_T11, G_T12 = range(C_GAIN, C_GAIN + 6)

# Layout of the memory array.
M_UR = 0  # torque applied over the last interval (told by the loop), N m
M_UL = 1
M_Z = 2  # NDO auxiliary state z (3), (11)
M_X4D = 5  # DSC filter states (27)
M_X5D = 6
M_PREV = 7  # previous measurement (5)
M_COUNT = 12  # steps taken since reset
M_SIZE = 13

# Internal signals written per step.
SIGNAL_NAMES = (
    "tau_hat_1", "tau_hat_2", "tau_hat_3",
    "S11", "S12", "S21", "S22",
    "x4d", "x5d", "x4_bar", "x5_bar",
    "u_d_r", "u_d_l", "u_raw_r", "u_raw_l",
)  # fmt: skip
SIGNAL_UNITS = (
    "N m", "N m", "N m",
    "rad", "rad", "rad/s", "rad/s",
    "rad/s", "rad/s", "rad/s", "rad/s",
    "N m", "N m", "N m", "N m",
)  # fmt: skip
N_SIGNALS = len(SIGNAL_NAMES)
(
    S_TAU1, S_TAU2, S_TAU3, S_S11, S_S12, S_S21, S_S22, S_X4D, S_X5D, S_X4_BAR, S_X5_BAR,
    S_UD_R, S_UD_L, S_URAW_R, S_URAW_L,
) = range(N_SIGNALS)  # fmt: skip
# The measurement y, by name (base.MEASUREMENT_NAMES).
Y_THETA, Y_THETA_DOT, Y_PSI_DOT, Y_ALPHA, Y_ALPHA_DOT = range(5)


@njit(cache=True)
def nominal(C, i):
    """Nominal parameter ``i`` (an ``mwip.model.I_*`` index) of configuration ``C``."""
    return C[C_NOM + i]


@njit(cache=True)
def _expm2(a11, a12, a21, a22):
    """exp of a real 2x2 matrix with real eigenvalues (cosh/sinh form, no cancellation)."""
    m = 0.5 * (a11 + a22)
    d2 = 0.25 * (a11 - a22) ** 2 + a12 * a21  # ((l1 - l2)/2)^2
    if d2 < 0.0:  # complex pair; cannot happen for X^-1 M^-1 with M SPD, kept for safety
        w = math.sqrt(-d2)
        ch = math.cos(w)
        sh = math.sin(w) / w
    else:
        w = math.sqrt(d2)
        ch = math.cosh(w)
        sh = math.sinh(w) / w if w > 1e-8 else 1.0 + w * w / 6.0
    em = math.exp(m)
    return (
        em * (ch + sh * (a11 - m)),
        em * sh * a12,
        em * sh * a21,
        em * (ch + sh * (a22 - m)),
    )


@njit(cache=True)
def _ndo_update(C, mem, mem_out):
    """Advance the NDO state z over the last interval (11)-(12), exponential Euler.

    With q, q' and the applied torque held at their values at the start of the interval,
    z' = L(w - z), w = N^(q, q') - Eu u - p(q'), L = X^-1 M^-1(theta) constant, whose exact
    solution is z+ = w + exp(-L Ts)(z - w). The rates (eigenvalues of L) are a few 1/s
    against 1/Ts = 200/s for the paper's robot, so freezing L over one period is accurate;
    exp(-L Ts) has eigenvalues in (0, 1) for any Ts, so the update is stable.
    """
    m11 = nominal(C, I_M11)
    m12 = nominal(C, I_M12)
    m22 = nominal(C, I_M22)
    m33 = nominal(C, I_M33)
    Ibl = nominal(C, I_IBL)
    Gb = nominal(C, I_GB)
    kbr = nominal(C, I_B) / nominal(C, I_R)
    xi1 = C[C_XINV]
    xi2 = C[C_XINV + 1]
    xi3 = C[C_XINV + 2]
    Ts = C[C_TS]

    th = mem[M_PREV + Y_THETA]
    thd = mem[M_PREV + Y_THETA_DOT]
    psd = mem[M_PREV + Y_PSI_DOT]
    ald = mem[M_PREV + Y_ALPHA_DOT]
    ur = mem[M_UR]
    ul = mem[M_UL]
    s = math.sin(th)
    c = math.cos(th)
    # N^(q, q') of (4), nominal, flat ground (the model's one definition).
    N1, N2, N3 = _bias(m12, Ibl, Gb, s, c, psd, thd, ald)
    w1 = N1 - (ur + ul) - xi1 * psd
    w2 = N2 + (ur + ul) - xi2 * thd
    w3 = N3 - kbr * (ur - ul) - xi3 * ald
    # L = X^-1 M^-1: the psi-theta block and the yaw scalar.
    mc = m12 * c + nominal(C, I_M12C)  # M12 with the rotors' constant coupling (docs/rotor.md)
    det = m11 * m22 - mc * mc
    l11 = xi1 * m22 / det
    l12 = -xi1 * mc / det
    l21 = -xi2 * mc / det
    l22 = xi2 * m11 / det
    l33 = xi3 / (Ibl * s * s + m33)
    e11, e12, e21, e22 = _expm2(-l11 * Ts, -l12 * Ts, -l21 * Ts, -l22 * Ts)
    e33 = math.exp(-l33 * Ts)
    dz1 = mem[M_Z] - w1
    dz2 = mem[M_Z + 1] - w2
    mem_out[M_Z] = w1 + e11 * dz1 + e12 * dz2
    mem_out[M_Z + 1] = w2 + e21 * dz1 + e22 * dz2
    mem_out[M_Z + 2] = w3 + e33 * (mem[M_Z + 2] - w3)


@njit(cache=True)
def ctrl_reset(C, y, mem_out):
    """Initial memory for first measurement ``y``."""
    for i in range(M_SIZE):
        mem_out[i] = 0.0
    # (11)-(12): z(0) = -X^-1 q'(0), so tau_d^(0) = 0.
    mem_out[M_Z] = -C[C_XINV] * y[Y_PSI_DOT]
    mem_out[M_Z + 1] = -C[C_XINV + 1] * y[Y_THETA_DOT]
    mem_out[M_Z + 2] = -C[C_XINV + 2] * y[Y_ALPHA_DOT]
    if C[C_KIND] == KIND_DSC:
        x4_bar, x5_bar = _dsc_virtual(C, y)
        mem_out[M_X4D] = x4_bar  # (27): x4d(0) = x4_bar(0)
        mem_out[M_X5D] = x5_bar
    for i in range(5):
        mem_out[M_PREV + i] = y[i]


@njit(cache=True)
def _dsc_virtual(C, y):
    """Virtual controls x4_bar, x5_bar (26)."""
    m11 = nominal(C, I_M11)
    m12 = nominal(C, I_M12)
    m22 = nominal(C, I_M22)
    k11 = C[G_K11]
    k12 = C[G_K12]
    x2 = y[Y_THETA]
    x3 = y[Y_THETA_DOT]
    x4 = y[Y_PSI_DOT]
    Mc12 = m12 * math.cos(x2) + nominal(C, I_M12C)  # (19), + m12c (docs/rotor.md, 4)
    x1 = (m11 + Mc12) * x4 + (m22 + Mc12) * x3  # (18)
    S11 = x2  # (24)
    S12 = y[Y_ALPHA]
    x4_bar = ((m22 + Mc12) * k11 * S11 + x1) / (m11 + Mc12)  # (26)
    x5_bar = -k12 * S12  # (26)
    return x4_bar, x5_bar


@njit(cache=True)
def _dsc_law(C, mem, y, mem_out, sig):
    """u_DSC (32)-(34) and the filter update (27); returns (u_rDSC, u_lDSC)."""
    m11 = nominal(C, I_M11)
    m12 = nominal(C, I_M12)
    m22 = nominal(C, I_M22)
    m33 = nominal(C, I_M33)
    Ibl = nominal(C, I_IBL)
    Gb = nominal(C, I_GB)
    rb = nominal(C, I_R) / nominal(C, I_B)
    k21 = C[G_K21]
    k22 = C[G_K22]
    T11 = C[G_T11]
    T12 = C[G_T12]
    Ts = C[C_TS]

    x2 = y[Y_THETA]
    x3 = y[Y_THETA_DOT]
    x4 = y[Y_PSI_DOT]
    x5 = y[Y_ALPHA_DOT]
    s = math.sin(x2)
    c = math.cos(x2)
    m12c = nominal(C, I_M12C)
    Mc12 = m12 * c + m12c  # (19), + m12c (docs/rotor.md, 4)
    Ms12 = m12 * s
    Gs12 = Gb * s
    A = m11 * m22 - Mc12 * Mc12
    B = m33 + Ibl * s * s

    x4_bar, x5_bar = _dsc_virtual(C, y)
    x4d = mem[M_X4D]
    x5d = mem[M_X5D]
    S21 = x4 - x4d  # (29)
    S22 = x5 - x5d
    x4d_dot = (x4_bar - x4d) / T11  # (27)
    x5d_dot = (x5_bar - x5d) / T12
    m22c = m22 + Mc12
    if m12c == 0.0:
        yaw_term = Ms12 * (Ibl * c * c - m22) * x5 * x5  # the paper's (33)
    else:
        yaw_term = (Mc12 * Ibl * s * c - m22 * Ms12) * x5 * x5  # general form, docs/rotor.md
    uA = (
        -m22 * Ms12 * x3 * x3 / m22c
        + (yaw_term + Mc12 * Gs12) / m22c
        + A * x4d_dot / m22c
        - A * k21 * S21 / m22c
    )  # (33)
    uB = (
        rb * (2.0 * Ibl * c * x3 + m12 * x4) * s * x5 + rb * B * x5d_dot - rb * B * k22 * S22
    )  # (34)

    # (27) discretised exactly for a held input: T x' + x = x_bar over one period.
    a4 = math.exp(-Ts / T11)
    a5 = math.exp(-Ts / T12)
    mem_out[M_X4D] = x4_bar + (x4d - x4_bar) * a4
    mem_out[M_X5D] = x5_bar + (x5d - x5_bar) * a5

    sig[S_S11] = x2
    sig[S_S12] = y[Y_ALPHA]
    sig[S_S21] = S21
    sig[S_S22] = S22
    sig[S_X4D] = x4d
    sig[S_X5D] = x5d
    sig[S_X4_BAR] = x4_bar
    sig[S_X5_BAR] = x5_bar
    return 0.5 * (uA + uB), 0.5 * (uA - uB)  # (32)


@njit(cache=True)
def ctrl_step(C, mem, y, mem_out, sig):
    """One controller sample: returns the commanded (u_r, u_l), saturated to C_LIMIT.

    ``mem`` is read only; the next memory goes to ``mem_out``; internal signals to ``sig``.
    """
    for i in range(M_SIZE):
        mem_out[i] = mem[i]
    for i in range(N_SIGNALS):
        sig[i] = math.nan
    if mem[M_COUNT] > 0.0:
        _ndo_update(C, mem, mem_out)
    kind = C[C_KIND]
    if kind == KIND_LINEAR:
        g = C_GAIN
        ur = 0.0
        ul = 0.0
        for j in range(5):
            ur += C[g + j] * y[j]
            ul += C[g + 5 + j] * y[j]
    elif kind == KIND_DSC:
        ur, ul = _dsc_law(C, mem, y, mem_out, sig)
    else:
        ur = 0.0
        ul = 0.0

    # The observer runs in every controller (its estimate is a useful signal even when
    # unused); its compensation (22)-(23) is added only when C_NDO is set.
    tau1 = mem_out[M_Z] + C[C_XINV] * y[Y_PSI_DOT]  # (11): tau_d^ = z + p(q'), p = X^-1 q'
    tau2 = mem_out[M_Z + 1] + C[C_XINV + 1] * y[Y_THETA_DOT]
    tau3 = mem_out[M_Z + 2] + C[C_XINV + 2] * y[Y_ALPHA_DOT]
    sig[S_TAU1] = tau1
    sig[S_TAU2] = tau2
    sig[S_TAU3] = tau3
    if C[C_NDO] != 0.0:
        Mc12 = nominal(C, I_M12) * math.cos(y[Y_THETA]) + nominal(C, I_M12C)
        m22 = nominal(C, I_M22)
        half_rb = 0.5 * nominal(C, I_R) / nominal(C, I_B)
        common = (-m22 * tau1 + Mc12 * tau2) / (2.0 * (m22 + Mc12))  # (23)
        udr = common - half_rb * tau3
        udl = common + half_rb * tau3
        ur += udr  # (22)
        ul += udl
        sig[S_UD_R] = udr
        sig[S_UD_L] = udl
    sig[S_URAW_R] = ur
    sig[S_URAW_L] = ul

    limit = C[C_LIMIT]
    ur = min(max(ur, -limit), limit)
    ul = min(max(ul, -limit), limit)
    for i in range(5):
        mem_out[M_PREV + i] = y[i]
    mem_out[M_COUNT] = mem[M_COUNT] + 1.0
    # Until the loop reports the applied torque, assume the command was applied.
    mem_out[M_UR] = ur
    mem_out[M_UL] = ul
    return ur, ul


@njit(cache=True)
def ctrl_applied(mem_out, ur, ul):
    """Record the torque actually applied over the coming interval (after saturation)."""
    mem_out[M_UR] = ur
    mem_out[M_UL] = ul
