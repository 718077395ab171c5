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

from mwip.plant._kernels import I_B, I_GB, I_IBL, I_M11, I_M12, I_M12C, I_M22, I_M33, I_R, bias
from mwip.plant.params import PARAM_LAYOUT

KIND_ZERO = 0
KIND_LINEAR = 1  # u = K y, K 2x5 row-major
KIND_DSC = 2  # dynamic surface control (24)-(34)
KIND_DRIVE = 3  # DSC with speed/position and yaw references (docs/drive.md)
KIND_LQI = 4  # linear feedback with odometry and integral action (docs/drive.md)
#: The kinds that track the loop's command (v_d, omega_d) and carry M_SIZE_TRACK memory.
TRACKING_KINDS = (KIND_DRIVE, KIND_LQI)

# Layout of the configuration array C.
C_KIND = 0
C_LIMIT = 1  # actuator limit per wheel, N m (inf: none)
C_TS = 2  # sampling period, s
C_NDO = 3  # 1.0: add the NDO compensation (22)-(23)
C_XINV = 4  # diagonal of X^-1 (3 values), (12)
C_NOM = 7  # nominal parameters, RobotParams.to_array() layout
C_GAIN = C_NOM + len(PARAM_LAYOUT)  # controller gains: LINEAR K (10) | DSC, below
C_SIZE = C_GAIN + 16
# DSC gains, from C_GAIN: surface gains (1/s) and filter time constants (s), (24)-(29).
G_K11, G_K12, G_K21, G_K22, G_T11, G_T12 = range(C_GAIN, C_GAIN + 6)
# DRIVE outer loop, after the DSC gains (docs/drive.md): position (rad/m), speed
# (rad s/m) and integral (rad/(m s)) gains of the tilt reference, the tilt-reference
# filter's time constant (s), the tilt reference's bound (rad), 1.0 to use the NDO lean
# feedforward.
G_KX, G_KV, G_KI, G_TTH, G_THMAX, G_FF = range(C_GAIN + 6, C_GAIN + 12)
# LQI: K is 2x7 row-major on [theta, theta_dot, psi_dot - v_d/r, alpha - alpha_d,
# alpha_dot - omega_d, e_psi, integral of e_psi] (docs/drive.md).
LQI_N = 7

# Layout of the memory array.
M_UR = 0  # torque applied over the last interval (told by the loop), N m
M_UL = 1
M_Z = 2  # NDO auxiliary state z (3), (11)
M_X4D = 5  # DSC filter states (27)
M_X5D = 6
M_PREV = 7  # previous measurement (5)
M_COUNT = 12  # steps taken since reset
M_SIZE = 13  # the paper's controllers' memory (the exported C struct)
# Command tracking (KIND_DRIVE, KIND_LQI only), after the paper's layout:
M_EPOS = 13  # odometry position error: integral of (r psi_dot - v_d), m
M_AREF = 14  # yaw reference alpha_d: integral of omega_d, rad
M_THF = 15  # filtered tilt reference theta_d, rad (DRIVE)
M_XI = 16  # integral of the position error, m s
M_SIZE_TRACK = 17  # memory of the tracking kinds; the loop always allocates this many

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
# Signals of the tracking kinds only, after the paper's (the loop records all of them).
TRACK_SIGNAL_NAMES = ("theta_d", "alpha_d", "pos_err", "theta_ff")
TRACK_SIGNAL_UNITS = ("rad", "rad", "m", "rad")
ALL_SIGNAL_NAMES = SIGNAL_NAMES + TRACK_SIGNAL_NAMES
ALL_SIGNAL_UNITS = SIGNAL_UNITS + TRACK_SIGNAL_UNITS
N_SIGNALS_ALL = len(ALL_SIGNAL_NAMES)
(
    S_TAU1, S_TAU2, S_TAU3, S_S11, S_S12, S_S21, S_S22, S_X4D, S_X5D, S_X4_BAR, S_X5_BAR,
    S_UD_R, S_UD_L, S_URAW_R, S_URAW_L, S_THETA_D, S_ALPHA_D, S_POS_ERR, S_THETA_FF,
) = range(N_SIGNALS_ALL)  # fmt: skip
# The measurement y, by name (base.MEASUREMENT_NAMES).
Y_THETA, Y_THETA_DOT, Y_PSI_DOT, Y_ALPHA, Y_ALPHA_DOT = range(5)


@njit(cache=True, inline="always")
def nominal(C, i):
    """Nominal parameter ``i`` (an ``mwip.plant._kernels.I_*`` index) of configuration ``C``."""
    return C[C_NOM + i]


@njit(cache=True, inline="always")
def _expm2(a11, a12, a21, a22):
    """Exp of a real 2x2 matrix with real eigenvalues (cosh/sinh form, no cancellation)."""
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


@njit(cache=True, inline="always")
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
    N1, N2, N3 = bias(m12, Ibl, Gb, s, c, psd, thd, ald)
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
def ctrl_reset(C, y, mem_out, tracking=True):
    """Write the initial memory for the first measurement ``y`` into ``mem_out``.

    ``mem_out`` has M_SIZE entries, or M_SIZE_TRACK for the tracking kinds.
    ``tracking`` None compiles it without the tracking kinds (:data:`TRACKING_KINDS`),
    for a configuration of another kind; the default keeps them.
    """
    for i in range(mem_out.shape[0]):
        mem_out[i] = 0.0
    # (11)-(12): z(0) = -X^-1 q'(0), so tau_d^(0) = 0.
    mem_out[M_Z] = -C[C_XINV] * y[Y_PSI_DOT]
    mem_out[M_Z + 1] = -C[C_XINV + 1] * y[Y_THETA_DOT]
    mem_out[M_Z + 2] = -C[C_XINV + 2] * y[Y_ALPHA_DOT]
    if C[C_KIND] == KIND_DSC:
        x4_bar, x5_bar = dsc_virtual(C, y)
        mem_out[M_X4D] = x4_bar  # (27): x4d(0) = x4_bar(0)
        mem_out[M_X5D] = x5_bar
    if tracking is not None and (C[C_KIND] == KIND_DRIVE or C[C_KIND] == KIND_LQI):
        mem_out[M_AREF] = y[Y_ALPHA]  # hold the initial heading
    if tracking is not None and C[C_KIND] == KIND_DRIVE:
        x4_bar, x5_bar = _drive_virtual(C, y, 0.0, 0.0, 0.0, mem_out[M_AREF])
        mem_out[M_X4D] = x4_bar
        mem_out[M_X5D] = x5_bar
    for i in range(5):
        mem_out[M_PREV + i] = y[i]


@njit(cache=True, inline="always")
def dsc_virtual(C, y):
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


#: The old name, still read by tests/sim.
_dsc_virtual = dsc_virtual


@njit(cache=True, inline="always")
def _drive_virtual(C, y, theta_d, theta_d_dot, omega_d, alpha_d):
    """Virtual controls of the tracking DSC (docs/drive.md).

    (26) with the surfaces S11 = theta - theta_d, S12 = alpha - alpha_d and the
    references' rates fed forward.
    """
    m11 = nominal(C, I_M11)
    m12 = nominal(C, I_M12)
    m22 = nominal(C, I_M22)
    Mc12 = m12 * math.cos(y[Y_THETA]) + nominal(C, I_M12C)  # (19), + m12c (docs/rotor.md, 4)
    x1 = (m11 + Mc12) * y[Y_PSI_DOT] + (m22 + Mc12) * y[Y_THETA_DOT]  # (18)
    S11 = y[Y_THETA] - theta_d
    S12 = y[Y_ALPHA] - alpha_d
    x4_bar = ((m22 + Mc12) * (C[G_K11] * S11 - theta_d_dot) + x1) / (m11 + Mc12)
    x5_bar = omega_d - C[G_K12] * S12
    return x4_bar, x5_bar


@njit(cache=True, inline="always")
def _dsc_law(C, mem, y, mem_out, sig):
    """u_DSC (32)-(34) and the filter update (27); returns (u_rDSC, u_lDSC)."""
    x4_bar, x5_bar = dsc_virtual(C, y)
    sig[S_S11] = y[Y_THETA]
    sig[S_S12] = y[Y_ALPHA]
    return _dsc_inner(C, mem, y, mem_out, sig, x4_bar, x5_bar)


@njit(cache=True, inline="always")
def _dsc_inner(C, mem, y, mem_out, sig, x4_bar, x5_bar):
    """Step 2 of DSC, (27)-(34), for given virtual controls x4_bar, x5_bar."""
    T11 = C[G_T11]
    T12 = C[G_T12]
    Ts = C[C_TS]
    x4d = mem[M_X4D]
    x5d = mem[M_X5D]
    x4d_dot = (x4_bar - x4d) / T11  # (27)
    x5d_dot = (x5_bar - x5d) / T12
    ur, ul = dsc_torque(C, y, x4d, x5d, x4d_dot, x5d_dot)

    # (27) discretised exactly for a held input: T x' + x = x_bar over one period.
    a4 = math.exp(-Ts / T11)
    a5 = math.exp(-Ts / T12)
    mem_out[M_X4D] = x4_bar + (x4d - x4_bar) * a4
    mem_out[M_X5D] = x5_bar + (x5d - x5_bar) * a5

    sig[S_S21] = y[Y_PSI_DOT] - x4d  # (29)
    sig[S_S22] = y[Y_ALPHA_DOT] - x5d
    sig[S_X4D] = x4d
    sig[S_X5D] = x5d
    sig[S_X4_BAR] = x4_bar
    sig[S_X5_BAR] = x5_bar
    return ur, ul


@njit(cache=True, inline="always")
def dsc_torque(C, y, x4d, x5d, x4d_dot, x5d_dot):
    """Return the torques (32)-(34) (u_r, u_l), N m, for references x4d, x5d and rates.

    DSC takes the references from its filters (27); backstepping
    (:mod:`mwip.control.backstepping`) takes the virtual controls (26) themselves and their
    analytic rates.
    """
    m11 = nominal(C, I_M11)
    m12 = nominal(C, I_M12)
    m22 = nominal(C, I_M22)
    m33 = nominal(C, I_M33)
    Ibl = nominal(C, I_IBL)
    Gb = nominal(C, I_GB)
    rb = nominal(C, I_R) / nominal(C, I_B)
    k21 = C[G_K21]
    k22 = C[G_K22]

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

    S21 = x4 - x4d  # (29)
    S22 = x5 - x5d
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
    return 0.5 * (uA + uB), 0.5 * (uA - uB)  # (32)


@njit(cache=True)
def ctrl_step(C, mem, y, mem_out, sig, v_d=0.0, omega_d=0.0, tracking=True):
    """One controller sample: returns the commanded (u_r, u_l), saturated to C_LIMIT.

    ``mem`` is read only; the next memory goes to ``mem_out``; internal signals to ``sig``.
    ``v_d`` (m/s) and ``omega_d`` (rad/s) are the command at this sample; only the
    tracking kinds (KIND_DRIVE, KIND_LQI) read them. ``tracking`` None compiles the step
    without the tracking kinds (:data:`TRACKING_KINDS`), for a configuration of another
    kind (numba prunes the branches while compiling); the default keeps them.
    """
    for i in range(min(mem.shape[0], mem_out.shape[0])):
        mem_out[i] = mem[i]
    for i in range(sig.shape[0]):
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
    elif tracking is not None and kind == KIND_DRIVE:
        ur, ul = _drive_law(C, mem, y, mem_out, sig, v_d, omega_d)
    elif tracking is not None and kind == KIND_LQI:
        ur, ul = _lqi_law(C, mem, y, mem_out, sig, v_d, omega_d)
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


@njit(cache=True, inline="always")
def ctrl_applied(mem_out, ur, ul):
    """Record the torque actually applied over the coming interval (after saturation)."""
    mem_out[M_UR] = ur
    mem_out[M_UL] = ul


@njit(cache=True, inline="always")
def _odometry(C, mem, y, mem_out, sig, v_d, omega_d):
    """Advance the odometry errors and the yaw reference; returns (e_x, e_v, alpha_d).

    e_x (m) is the integral of r psi_dot - v_d (the measured wheel speed, encoder-
    differenced, against the command); alpha_d (rad) the integral of omega_d. Both are
    the values at this sample; the memory gets those of the next (forward Euler).
    """
    r = nominal(C, I_R)
    Ts = C[C_TS]
    e_x = mem[M_EPOS]
    e_v = r * y[Y_PSI_DOT] - v_d
    alpha_d = mem[M_AREF]
    mem_out[M_EPOS] = e_x + e_v * Ts
    mem_out[M_XI] = mem[M_XI] + e_x * Ts
    mem_out[M_AREF] = alpha_d + omega_d * Ts
    sig[S_POS_ERR] = e_x
    sig[S_ALPHA_D] = alpha_d
    return e_x, e_v, alpha_d


@njit(cache=True, inline="always")
def _drive_law(C, mem, y, mem_out, sig, v_d, omega_d):
    """Tracking DSC (docs/drive.md): outer loop -> tilt reference -> DSC (24)-(34)."""
    e_x, e_v, alpha_d = _odometry(C, mem, y, mem_out, sig, v_d, omega_d)
    Ts = C[C_TS]
    theta_ff = 0.0
    if C[G_FF] != 0.0:
        # Lean feedforward: the summed psi and theta rows' disturbance estimate (the
        # NDO's, already advanced to this sample in mem_out) balanced by gravity, (21a).
        tau12 = (mem_out[M_Z] + C[C_XINV] * y[Y_PSI_DOT]
                 + mem_out[M_Z + 1] + C[C_XINV + 1] * y[Y_THETA_DOT])  # fmt: skip
        ratio = -tau12 / nominal(C, I_GB)
        ratio = min(max(ratio, -0.9), 0.9)
        theta_ff = math.asin(ratio)
    th_max = C[G_THMAX]
    theta_cmd = theta_ff - (C[G_KX] * e_x + C[G_KV] * e_v + C[G_KI] * mem[M_XI])
    theta_cmd = min(max(theta_cmd, -th_max), th_max)
    theta_d = mem[M_THF]
    T = C[G_TTH]
    theta_d_dot = (theta_cmd - theta_d) / T
    mem_out[M_THF] = theta_cmd + (theta_d - theta_cmd) * math.exp(-Ts / T)
    x4_bar, x5_bar = _drive_virtual(C, y, theta_d, theta_d_dot, omega_d, alpha_d)
    sig[S_S11] = y[Y_THETA] - theta_d
    sig[S_S12] = y[Y_ALPHA] - alpha_d
    sig[S_THETA_D] = theta_d
    sig[S_THETA_FF] = theta_ff
    return _dsc_inner(C, mem, y, mem_out, sig, x4_bar, x5_bar)


@njit(cache=True, inline="always")
def _lqi_law(C, mem, y, mem_out, sig, v_d, omega_d):
    """U = K z on the tracking-error state z of docs/drive.md (LQR with integral action)."""
    e_x, e_v, alpha_d = _odometry(C, mem, y, mem_out, sig, v_d, omega_d)
    r = nominal(C, I_R)
    z0 = y[Y_THETA]
    z1 = y[Y_THETA_DOT]
    z2 = e_v / r
    z3 = y[Y_ALPHA] - alpha_d
    z4 = y[Y_ALPHA_DOT] - omega_d
    z5 = e_x / r
    z6 = mem[M_XI] / r
    g = C_GAIN
    n = LQI_N
    ur = (C[g] * z0 + C[g + 1] * z1 + C[g + 2] * z2 + C[g + 3] * z3 + C[g + 4] * z4
          + C[g + 5] * z5 + C[g + 6] * z6)  # fmt: skip
    ul = (C[g + n] * z0 + C[g + n + 1] * z1 + C[g + n + 2] * z2 + C[g + n + 3] * z3
          + C[g + n + 4] * z4 + C[g + n + 5] * z5 + C[g + n + 6] * z6)  # fmt: skip
    return ur, ul
