"""The plant's compiled scalar kernels (numba, ``cache=True``).

They are shared by the plant's public modules, the controllers, the loop, the
environments and the MuJoCo plant.

The public face of each is in :mod:`mwip.plant.model` (the equations of motion, eqs.
(1)-(4) of Huang et al. (2015) with slope and rotors: state table and derivation there),
:mod:`mwip.plant.motor` (geared DC motors, ``docs/motor.md``), :mod:`mwip.plant.sensors`
(IMU and encoders, ``docs/imu.md``) and :mod:`mwip.plant.estimators` (the firmware's tilt
and wheel-speed estimators); their numpy functions wrap these kernels. With
``NUMBA_DISABLE_JIT=1`` the kernels run as the same plain Python.

Packed arrays, read through the index names below, never bare indices: ``P`` is
:meth:`mwip.RobotParams.to_array` (:data:`~mwip.plant.params.PARAM_LAYOUT`), ``Mp``/``Mn``
:meth:`mwip.plant.motor.MotorParams.to_array` (:data:`MOTOR_LAYOUT`), ``Ip``
:meth:`mwip.plant.sensors.IMUParams.to_array` (:data:`IMU_LAYOUT`). Kernels take and
return tuples of floats and carry their memory explicitly; noise enters as
standard-normal draws passed in by the caller (seeded by the loop), never drawn inside.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from mwip.plant.params import PARAM_LAYOUT

# Indices into the packed parameter array P.
(
    I_MB, I_MW, I_R, I_B, I_L, I_G, I_IXX, I_IYY, I_IZZ, I_IWA, I_IWD, I_DW, I_DB,
    I_M11, I_M12, I_M22, I_M33, I_IBL, I_GB, I_JM, I_NG, I_M12C,
) = range(len(PARAM_LAYOUT))  # fmt: skip

#: The packed layout of one motor (:meth:`mwip.plant.motor.MotorParams.to_array`).
MOTOR_LAYOUT = (
    "supply_voltage", "resistance", "inductance", "torque_constant", "back_emf_constant",
    "gear_efficiency", "coulomb_friction", "coulomb_speed", "deadband_voltage",
    "current_limit", "supply_resistance",
)  # fmt: skip
(
    I_VS, I_RES, I_IND, I_KT, I_KB, I_ETA, I_TC, I_WC, I_VDB, I_IMAX, I_RS,
) = range(len(MOTOR_LAYOUT))  # fmt: skip

#: The packed layout of the IMU (:meth:`mwip.plant.sensors.IMUParams.to_array`).
IMU_LAYOUT = (
    "forward", "lateral", "up",
    "accel_noise", "accel_bias_x", "accel_bias_y", "accel_bias_z",
    "gyro_noise", "gyro_bias_x", "gyro_bias_y", "gyro_bias_z", "gyro_bias_walk",
)  # fmt: skip
(
    I_FWD, I_LAT, I_UP, I_AN, I_ABX, I_ABY, I_ABZ, I_GN, I_GBX, I_GBY, I_GBZ, I_GBW,
) = range(len(IMU_LAYOUT))  # fmt: skip

# The supply-sag fixed point: stop when the bus voltage moves by less than this fraction
# of the supply voltage (it contracts by 2 R_s / R < 1 per pass, see MotorParams).
_SAG_RTOL = 1e-14
_SAG_MAX_ITER = 200


# --------------------------------------------------------------------------------------
# Equations of motion (mwip.plant.model)


@njit(cache=True, inline="always")
def slope_terms(slope, alpha):
    """delta(alpha) = atan(tan(slope) cos(alpha)) and its first two alpha-derivatives."""
    if slope == 0.0:
        return 0.0, 0.0, 0.0
    t = math.tan(slope)
    c = math.cos(alpha)
    s = math.sin(alpha)
    w = 1.0 + t * t * c * c
    delta = math.atan(t * c)
    d1 = -t * s / w
    d2 = -t * c / w - 2.0 * t**3 * c * s * s / (w * w)
    return delta, d1, d2


@njit(cache=True, inline="always")
def bias(m12, Ibl, Gb, s, c, psi_dot, theta_dot, alpha_dot):
    """N(q, q') of (4) on flat ground, from ``s = sin(theta)``, ``c = cos(theta)``.

    The nominal N^ of the NDO (:mod:`mwip.control._kernels`, the exported C) and
    :func:`mwip.plant.model.bias_vector` are this function. (:func:`accel` writes the same
    terms in plane coordinates with the slope's gravity; the symbolic test ties the two
    together.)
    """
    N1 = -m12 * s * (theta_dot * theta_dot + alpha_dot * alpha_dot)
    N2 = -Ibl * s * c * alpha_dot * alpha_dot - Gb * s
    N3 = 2.0 * Ibl * s * c * alpha_dot * theta_dot + m12 * s * alpha_dot * psi_dot
    return N1, N2, N3


@njit(cache=True)
def accel(P, slope, theta, alpha, psi_dot, theta_dot, alpha_dot, u_r, u_l, tau1, tau2, tau3):
    """Accelerations (psi'', theta'', alpha'') and the plane-frame rate psi_n'.

    Returns ``(psi_dd, theta_dd, alpha_dd, psi_n_dot)``.
    """
    m11 = P[I_M11]
    m12 = P[I_M12]
    m22 = P[I_M22]
    m33 = P[I_M33]
    Ibl = P[I_IBL]
    Gb = P[I_GB]
    Dw = P[I_DW]
    Db = P[I_DB]
    r = P[I_R]
    b = P[I_B]
    m12c = P[I_M12C]

    delta, d1, d2 = slope_terms(slope, alpha)
    phi = theta + delta
    phi_dot = theta_dot + d1 * alpha_dot
    psin_dot = psi_dot + d1 * alpha_dot
    sp = math.sin(phi)
    cp = math.cos(phi)
    ad2 = alpha_dot * alpha_dot

    # Generalised external torque in plane coordinates: J^-T tau_ext.
    tau3n = tau3 - d1 * (tau1 + tau2)
    rel = phi_dot - psin_dot  # = theta' - psi', body rate relative to the wheels

    # Right-hand sides of (1) in plane coordinates; gravity tilted by the slope.
    rhs1 = m12 * sp * (phi_dot * phi_dot + ad2) - 2.0 * Dw * psin_dot + 2.0 * Db * rel
    rhs1 += u_r + u_l + tau1  # (1), psi row
    rhs2 = Ibl * sp * cp * ad2 - 2.0 * Db * rel - u_r - u_l + tau2  # (1), theta row
    rhs3 = (
        -2.0 * Ibl * sp * cp * alpha_dot * phi_dot
        - m12 * sp * alpha_dot * psin_dot
        - 2.0 * b * b / (r * r) * (Dw + Db) * alpha_dot
        + b / r * (u_r - u_l)
        + tau3n
    )  # (1), alpha row
    if slope == 0.0:
        rhs2 += Gb * sp
    else:
        ss = math.sin(slope)
        cs = math.cos(slope)
        ca = math.cos(alpha)
        sa = math.sin(alpha)
        rhs1 -= (P[I_MB] + 2.0 * P[I_MW]) * P[I_G] * r * ss * ca
        rhs2 += Gb * (sp * cs - cp * ss * ca)
        rhs3 += Gb * ss * sp * sa

    # M(phi) q_n'' = rhs, M from (4) with the rotors' constant coupling (docs/rotor.md).
    mc = m12 * cp + m12c
    det = m11 * m22 - mc * mc
    psin_dd = (m22 * rhs1 - mc * rhs2) / det
    phi_dd = (m11 * rhs2 - mc * rhs1) / det
    alpha_dd = rhs3 / (Ibl * sp * sp + m33)

    shift = d2 * ad2 + d1 * alpha_dd
    return psin_dd - shift, phi_dd - shift, alpha_dd, psin_dot


@njit(cache=True)
def forward_speed(P, slope, alpha, psi_dot, alpha_dot):
    """Return the forward speed of the axle midpoint over the ground (m/s).

    The speed is ``r psi_n'``, with the plane-frame wheel rate
    ``psi_n' = psi' + delta'(alpha) alpha'`` (:mod:`mwip.plant.model`).
    """
    _, d1, _ = slope_terms(slope, alpha)
    return P[I_R] * (psi_dot + d1 * alpha_dot)


@njit(cache=True)
def forward_speeds(P, slope, states):
    """:func:`forward_speed` along a trajectory of 8-states (rows)."""
    out = np.empty(states.shape[0])
    for i in range(states.shape[0]):
        out[i] = forward_speed(P, slope, states[i, 2], states[i, 3], states[i, 5])
    return out


@njit(cache=True)
def deriv8(P, slope, s, u_r, u_l, tau1, tau2, tau3):
    """Time derivative of the 8-state (tuple in, tuple out)."""
    psi_dd, theta_dd, alpha_dd, psin_dot = accel(
        P, slope, s[1], s[2], s[3], s[4], s[5], u_r, u_l, tau1, tau2, tau3
    )
    # The forward speed r psi_n' (forward_speed), from the psi_n' that accel has just
    # computed: calling forward_speed here would evaluate the slope angles again at
    # every RK4 stage (a third of the loop's time); a test checks the two agree.
    v = P[I_R] * psin_dot
    return (
        s[3], s[4], s[5], psi_dd, theta_dd, alpha_dd,
        v * math.cos(s[2]), v * math.sin(s[2]),
    )  # fmt: skip


@njit(cache=True)
def rk4_step(P, slope, s, u_r, u_l, tau_a, tau_m, tau_b, h):
    """One classical RK4 step of the 8-state with the torque held (zero-order hold).

    ``tau_a``, ``tau_m``, ``tau_b`` are the external torques (3-tuples) at the start,
    middle and end of the step.
    """
    k1 = deriv8(P, slope, s, u_r, u_l, tau_a[0], tau_a[1], tau_a[2])
    h2 = 0.5 * h
    s2 = (
        s[0] + h2 * k1[0], s[1] + h2 * k1[1], s[2] + h2 * k1[2], s[3] + h2 * k1[3],
        s[4] + h2 * k1[4], s[5] + h2 * k1[5], s[6] + h2 * k1[6], s[7] + h2 * k1[7],
    )  # fmt: skip
    k2 = deriv8(P, slope, s2, u_r, u_l, tau_m[0], tau_m[1], tau_m[2])
    s3 = (
        s[0] + h2 * k2[0], s[1] + h2 * k2[1], s[2] + h2 * k2[2], s[3] + h2 * k2[3],
        s[4] + h2 * k2[4], s[5] + h2 * k2[5], s[6] + h2 * k2[6], s[7] + h2 * k2[7],
    )  # fmt: skip
    k3 = deriv8(P, slope, s3, u_r, u_l, tau_m[0], tau_m[1], tau_m[2])
    s4 = (
        s[0] + h * k3[0], s[1] + h * k3[1], s[2] + h * k3[2], s[3] + h * k3[3],
        s[4] + h * k3[4], s[5] + h * k3[5], s[6] + h * k3[6], s[7] + h * k3[7],
    )  # fmt: skip
    k4 = deriv8(P, slope, s4, u_r, u_l, tau_b[0], tau_b[1], tau_b[2])
    h6 = h / 6.0
    return (
        s[0] + h6 * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0]),
        s[1] + h6 * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1]),
        s[2] + h6 * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2]),
        s[3] + h6 * (k1[3] + 2.0 * k2[3] + 2.0 * k3[3] + k4[3]),
        s[4] + h6 * (k1[4] + 2.0 * k2[4] + 2.0 * k3[4] + k4[4]),
        s[5] + h6 * (k1[5] + 2.0 * k2[5] + 2.0 * k3[5] + k4[5]),
        s[6] + h6 * (k1[6] + 2.0 * k2[6] + 2.0 * k3[6] + k4[6]),
        s[7] + h6 * (k1[7] + 2.0 * k2[7] + 2.0 * k3[7] + k4[7]),
    )


@njit(cache=True)
def energy(P, slope, theta, alpha, psi_dot, theta_dot, alpha_dot, x):
    """Kinetic plus potential energy (J); potential measured from the axle height at x = 0."""
    delta, d1, _ = slope_terms(slope, alpha)
    phi = theta + delta
    phi_dot = theta_dot + d1 * alpha_dot
    psin_dot = psi_dot + d1 * alpha_dot
    cp = math.cos(phi)
    sp = math.sin(phi)
    kinetic = 0.5 * (
        P[I_M11] * psin_dot * psin_dot
        + 2.0 * (P[I_M12] * cp + P[I_M12C]) * psin_dot * phi_dot
        + P[I_M22] * phi_dot * phi_dot
        + (P[I_IBL] * sp * sp + P[I_M33]) * alpha_dot * alpha_dot
    )
    ss = math.sin(slope)
    cs = math.cos(slope)
    # Body CoM height above the axle: l (sin(phi) sin(slope) cos(alpha) + cos(phi) cos(slope)).
    potential = (P[I_MB] + 2.0 * P[I_MW]) * P[I_G] * ss * x + P[I_GB] * (
        sp * ss * math.cos(alpha) + cp * cs
    )
    return kinetic + potential


# --------------------------------------------------------------------------------------
# Geared DC motors and the firmware's torque-to-duty conversion (mwip.plant.motor). State:
# the two currents when L > 0.


@njit(cache=True)
def _effective_duty(Mp, duty):
    """Duty clipped to [-1, 1] with the deadband removed."""
    d = min(max(duty, -1.0), 1.0)
    a = abs(d) - Mp[I_VDB] / Mp[I_VS]
    if a <= 0.0:
        return 0.0
    return a if d > 0.0 else -a


@njit(cache=True)
def _wheel_electrics(Mp, d, v_bus, w, i_state):
    """Compute one motor's electrics at bus voltage ``v_bus``.

    Returns (current, current rate, terminal voltage, bus current).

    With ``L = 0`` the current is algebraic and ``i_state`` is ignored; with ``L > 0`` it
    is ``i_state``. At the current limit the driver lowers the terminal voltage to hold
    the current (``L = 0``: ``i = +-I_max``; ``L > 0``: ``i' = 0`` while pushing outward).
    """
    R = Mp[I_RES]
    L = Mp[I_IND]
    imax = Mp[I_IMAX]
    emf = Mp[I_KB] * w
    v = d * v_bus
    limited = False
    if L == 0.0:
        i = (v - emf) / R
        di = 0.0
        if i > imax or i < -imax:
            i = imax if i > 0.0 else -imax
            limited = True
    else:
        i = i_state
        di = (v - R * i - emf) / L
        if (i >= imax and di > 0.0) or (i <= -imax and di < 0.0):
            di = 0.0
            limited = True
    if limited:
        # The driver chops: terminal voltage R i + K_b w, duty v / v_bus; the bridge
        # passes power unchanged, v_bus i_bus = v i.
        v = R * i + emf
        return i, di, v, v * i / v_bus
    return i, di, v, d * i


@njit(cache=True)
def drive(Mp, N, duty_r, duty_l, w_r, w_l, i_r, i_l):
    """Both motors on one supply.

    Parameters: duties (commands in [-1, 1]), motor shaft speeds ``w = N (psi_i' -
    theta')`` (rad/s), current states (A; used only when ``L > 0``).

    Returns ``(u_r, u_l, i_r, i_l, di_r, di_l, v_bus, v_r, v_l)``: wheel torques (N m),
    currents (A), current rates (A/s; 0 when ``L = 0``), bus and terminal voltages (V).
    """
    d_r = _effective_duty(Mp, duty_r)
    d_l = _effective_duty(Mp, duty_l)
    Vs = Mp[I_VS]
    Rs = Mp[I_RS]
    v_bus = Vs
    a_r = _wheel_electrics(Mp, d_r, v_bus, w_r, i_r)
    a_l = _wheel_electrics(Mp, d_l, v_bus, w_l, i_l)
    if Rs > 0.0:
        # v_bus = Vs - Rs i_bus(v_bus): a contraction (factor <= 2 Rs / R < 1).
        for _ in range(_SAG_MAX_ITER):
            v_new = Vs - Rs * (a_r[3] + a_l[3])
            done = abs(v_new - v_bus) <= _SAG_RTOL * Vs
            v_bus = v_new
            a_r = _wheel_electrics(Mp, d_r, v_bus, w_r, i_r)
            a_l = _wheel_electrics(Mp, d_l, v_bus, w_l, i_l)
            if done:
                break
    u_r = _wheel_torque(Mp, N, a_r[0], w_r)
    u_l = _wheel_torque(Mp, N, a_l[0], w_l)
    return u_r, u_l, a_r[0], a_l[0], a_r[1], a_l[1], v_bus, a_r[2], a_l[2]


@njit(cache=True)
def gear_input_torque(Mp, i, w):
    """Torque into the gearbox: electromagnetic torque minus Coulomb friction."""
    return Mp[I_KT] * i - Mp[I_TC] * math.tanh(w / Mp[I_WC])


@njit(cache=True)
def _wheel_torque(Mp, N, i, w):
    """Return the wheel torque from current ``i`` at shaft speed ``w``.

    The gear efficiency applies by the direction of the power flow.
    """
    tau_in = gear_input_torque(Mp, i, w)
    if tau_in * w >= 0.0:  # the motor drives the wheel
        return N * Mp[I_ETA] * tau_in
    return N * tau_in / Mp[I_ETA]  # the wheel drives the motor


@njit(cache=True)
def shaft_speeds(N, k, psi_dot, theta_dot, alpha_dot):
    """Return the motor shaft speeds ``N (psi_i' - theta')``, with ``k = b / r``.

    They are the same on a slope (the tilt shift cancels in psi_i - theta, docs/slope.md).
    """
    return (
        N * (psi_dot + k * alpha_dot - theta_dot),
        N * (psi_dot - k * alpha_dot - theta_dot),
    )


@njit(cache=True)
def torque_to_duty(Mn, N, u, w_rel):
    """Convert a wheel torque to a duty as the firmware does.

    The duty makes the NOMINAL motor ``Mn`` deliver wheel torque ``u`` (N m) at the
    measured wheel rate relative to the body ``w_rel`` (rad/s).

    Inverts ``_wheel_torque`` and the current law for ``L = 0`` without sag or current
    limit: gear efficiency by power direction, Coulomb friction and deadband
    compensated; clipped to [-1, 1].
    """
    w = N * w_rel
    eta = Mn[I_ETA]
    tau_in = u / (N * eta) if u * w >= 0.0 else u * eta / N
    i = (tau_in + Mn[I_TC] * math.tanh(w / Mn[I_WC])) / Mn[I_KT]
    v = Mn[I_RES] * i + Mn[I_KB] * w  # V = R u / (N K_t eta) + K_b N w_rel (motoring)
    d = v / Mn[I_VS]
    db = Mn[I_VDB] / Mn[I_VS]
    if d > 0.0:
        d += db
    elif d < 0.0:
        d -= db
    return min(max(d, -1.0), 1.0)


# --------------------------------------------------------------------------------------
# IMU and encoders (mwip.plant.sensors)


@njit(cache=True)
def _cross(a0, a1, a2, b0, b1, b2):
    return a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0


@njit(cache=True)
def specific_force(P, slope, s, psi_dd, theta_dd, alpha_dd, fwd, lat, up):
    """Return the specific force (m/s^2) at the IMU point in body components.

    It follows from the state ``s`` (8-tuple or array) and the accelerations (psi'',
    theta'', alpha'') of the model.

    Vectors are written in the orthonormal basis (A.x, A.y, P.z) and turned into body
    components at the end (docs/imu.md).
    """
    alpha = s[2]
    alpha_dot = s[5]
    delta, d1, d2 = slope_terms(slope, alpha)
    phi = s[1] + delta
    phi_dot = s[4] + d1 * alpha_dot
    psin_dot = s[3] + d1 * alpha_dot
    shift = d2 * alpha_dot * alpha_dot + d1 * alpha_dd  # q_n'' - q'' (docs/slope.md)
    psin_dd = psi_dd + shift
    phi_dd = theta_dd + shift
    r = P[I_R]
    cp = math.cos(phi)
    sp = math.sin(phi)
    # IMU offset rho = fwd B.x + lat A.y + up B.z, B.x = (cp, 0, -sp), B.z = (sp, 0, cp).
    rx = fwd * cp + up * sp
    ry = lat
    rz = -fwd * sp + up * cp
    # Body angular velocity and acceleration (inertial derivative) in (A.x, A.y, P.z).
    wx, wy, wz = 0.0, phi_dot, alpha_dot
    ex, ey, ez = -phi_dot * alpha_dot, phi_dd, alpha_dd
    # Axle midpoint: v = r psi_n' A.x, so a = r psi_n'' A.x + v alpha' A.y.
    ax = r * psin_dd
    ay = r * psin_dot * alpha_dot
    az = 0.0
    t = _cross(ex, ey, ez, rx, ry, rz)
    wr = _cross(wx, wy, wz, rx, ry, rz)
    c = _cross(wx, wy, wz, wr[0], wr[1], wr[2])
    g = P[I_G]
    ss = math.sin(slope)
    # Specific force f = a + g E.z, E.z = (sin b cos alpha, -sin b sin alpha, cos b).
    fx = ax + t[0] + c[0] + g * ss * math.cos(alpha)
    fy = ay + t[1] + c[1] - g * ss * math.sin(alpha)
    fz = az + t[2] + c[2] + g * math.cos(slope)
    return fx * cp - fz * sp, fy, fx * sp + fz * cp


@njit(cache=True)
def specific_force_at(P, slope, s, u_r, u_l, tau1, tau2, tau3, fwd, lat, up):
    """:func:`specific_force` with the accelerations from the model under the torques."""
    psi_dd, theta_dd, alpha_dd, _ = accel(
        P, slope, s[1], s[2], s[3], s[4], s[5], u_r, u_l, tau1, tau2, tau3
    )
    return specific_force(P, slope, s, psi_dd, theta_dd, alpha_dd, fwd, lat, up)


@njit(cache=True)
def body_rates(slope, s):
    """Body angular velocity in body components (rad/s): (B.x, B.y, B.z)."""
    delta, d1, _ = slope_terms(slope, s[2])
    phi = s[1] + delta
    alpha_dot = s[5]
    return -alpha_dot * math.sin(phi), s[4] + d1 * alpha_dot, alpha_dot * math.cos(phi)


@njit(cache=True)
def imu_sample(Ip, Ts, f, w, bias, n):
    """One IMU sample with errors.

    ``f``, ``w``: true specific force and body rates (3-tuples); ``bias``: the gyro bias
    state (3-tuple, rad/s); ``n``: 9 standard-normal draws (accel 3, gyro 3, bias walk 3).
    Returns ``(accel 3-tuple, gyro 3-tuple, next bias 3-tuple)``.
    """
    an = Ip[I_AN]
    gn = Ip[I_GN]
    walk = Ip[I_GBW] * math.sqrt(Ts)
    acc = (
        f[0] + Ip[I_ABX] + an * n[0],
        f[1] + Ip[I_ABY] + an * n[1],
        f[2] + Ip[I_ABZ] + an * n[2],
    )
    gyro = (w[0] + bias[0] + gn * n[3], w[1] + bias[1] + gn * n[4], w[2] + bias[2] + gn * n[5])
    nxt = (bias[0] + walk * n[6], bias[1] + walk * n[7], bias[2] + walk * n[8])
    return acc, gyro, nxt


@njit(cache=True)
def quantise(angle, res):
    """Quantise ``angle`` (rad) to an encoder reading with resolution ``res``.

    ``res`` is in rad per count (0: exact); the reading is the angle of the last count
    passed, ``floor(angle / res) res``.
    """
    if res > 0.0:
        return math.floor(angle / res) * res
    return angle


# --------------------------------------------------------------------------------------
# The firmware's estimators (mwip.plant.estimators): ``x_step(config..., state...,
# measurement...) -> new state``, memory explicit (tuples in, tuples out).


@njit(cache=True)
def _accel_tilt(f_x, f_z):
    """Tilt seen by the accelerometer: atan2(-f_x, f_z) (exact at rest, docs/imu.md)."""
    return math.atan2(-f_x, f_z)


@njit(cache=True)
def complementary_step(a, Ts, theta, gyro, f_x, f_z):
    """Complementary filter: next tilt estimate (rad); ``a = tau / (tau + Ts)``."""
    return a * (theta + Ts * gyro) + (1.0 - a) * _accel_tilt(f_x, f_z)


@njit(cache=True)
def tilt_kalman_step(Ts, q_angle, q_bias, r_tilt, x, gyro, f_x, f_z):
    """Kalman filter on [tilt, gyro bias]; ``x = (theta, bias, P11, P12, P22)``.

    ``q_angle``, ``q_bias``: process noise variances per step (rad^2, (rad/s)^2);
    ``r_tilt``: variance of the accelerometer tilt (rad^2). Returns the next ``x``.
    """
    th, b, p11, p12, p22 = x
    # Predict: F = [[1, -Ts], [0, 1]].
    th = th + Ts * (gyro - b)
    p11 = p11 - 2.0 * Ts * p12 + Ts * Ts * p22 + q_angle
    p12 = p12 - Ts * p22
    p22 = p22 + q_bias
    # Update with z = accelerometer tilt, H = [1, 0].
    innov = _accel_tilt(f_x, f_z) - th
    s = p11 + r_tilt
    k1 = p11 / s
    k2 = p12 / s
    th = th + k1 * innov
    b = b + k2 * innov
    p22 = p22 - k2 * p12
    p12 = p12 - k1 * p12
    p11 = p11 - k1 * p11
    return th, b, p11, p12, p22


@njit(cache=True)
def difference_step(Ts, prev_angle, angle):
    """Backward difference: (rate, new previous angle)."""
    return (angle - prev_angle) / Ts, angle


@njit(cache=True)
def lowpass_step(a, Ts, prev_angle, rate, angle):
    """Low-pass the differenced rate with a first-order filter, ``a = exp(-Ts / T)``.

    Returns (filtered rate, new previous angle).
    """
    raw = (angle - prev_angle) / Ts
    return a * rate + (1.0 - a) * raw, angle


@njit(cache=True)
def observer_step(Ts, q_jerk, res, x, angle):
    """Constant-acceleration Kalman filter on the encoder angle.

    ``x = (angle, rate, acc, P11, P12, P13, P22, P23, P33)``; ``q_jerk`` the white jerk's
    spectral density (rad^2/s^5); ``res`` the encoder resolution (rad per count; the
    measurement is the count interval's centre with variance res^2/12; res = 0: exact
    angle with a tiny variance). Returns the next ``x``.
    """
    a0, a1, a2, p11, p12, p13, p22, p23, p33 = x
    T = Ts
    T2 = T * T
    # Predict: F = [[1, T, T^2/2], [0, 1, T], [0, 0, 1]].
    a0 = a0 + T * a1 + 0.5 * T2 * a2
    a1 = a1 + T * a2
    # F P F^T, written out (P symmetric).
    f11 = p11 + 2.0 * T * p12 + T2 * (p13 + p22) + T2 * T * p23 + 0.25 * T2 * T2 * p33
    f12 = p12 + T * (p13 + p22) + 1.5 * T2 * p23 + 0.5 * T2 * T * p33
    f13 = p13 + T * p23 + 0.5 * T2 * p33
    f22 = p22 + 2.0 * T * p23 + T2 * p33
    f23 = p23 + T * p33
    f33 = p33
    q = q_jerk
    p11 = f11 + q * T2 * T2 * T / 20.0
    p12 = f12 + q * T2 * T2 / 8.0
    p13 = f13 + q * T2 * T / 6.0
    p22 = f22 + q * T2 * T / 3.0
    p23 = f23 + q * T2 / 2.0
    p33 = f33 + q * T
    if res > 0.0:
        z = angle + 0.5 * res  # floor quantisation: the true angle is in [z - res/2, z + res/2)
        r = res * res / 12.0
    else:
        z = angle
        r = 1e-18
    innov = z - a0
    s = p11 + r
    k1 = p11 / s
    k2 = p12 / s
    k3 = p13 / s
    a0 = a0 + k1 * innov
    a1 = a1 + k2 * innov
    a2 = a2 + k3 * innov
    # P - K H P, H = [1, 0, 0].
    n11 = p11 - k1 * p11
    n12 = p12 - k1 * p12
    n13 = p13 - k1 * p13
    n22 = p22 - k2 * p12
    n23 = p23 - k2 * p13
    n33 = p33 - k3 * p13
    return a0, a1, a2, n11, n12, n13, n22, n23, n33
