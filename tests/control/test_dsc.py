"""Verification of the dynamic surface controller (DSC) and DSCNDO, eqs. (18)-(36).

Layers:

- closed form on the continuous model: the torque of (32)-(34) + (23), fed into
  ``mwip.plant.model.state_derivative``, makes the surfaces obey S21' = -k21 S21 and
  S22' = -k22 S22 exactly when the disturbance is known exactly (even with a plant/model
  mismatch), and leaves the residual (m22^ tau1 - Mc12 tau2)/A, tau3/B of corrected (40)
  when it is not compensated; the step-1 surfaces obey S11' = -k11 S11, S12' = -k12 S12 on
  x4 = x4_bar, x5 = x5_bar;
- cross-implementation: (26), (33), (34), (23) reimplemented here from docs/equations.md
  (with the paper's own form of the first term of uA) against the compiled kernel;
- closed loop on the sampled-data simulator: settling of DSCNDO, and the steady tilt that
  DSC leaves under a constant torque (against an independently derived steady state) and
  that DSCNDO removes;
- the stability conditions (35)-(36).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import brentq

import mwip
from mwip.control import DSC, DSCNDO, DSCGains, stability_margins
from mwip.control import _kernels as k
from mwip.plant.model import friction_vector, lumped_disturbance, mass_matrix, state_derivative
from mwip.sim.loop import simulate
from mwip.sim.scenario import Pulse, Scenario, SensorModel

REF = mwip.RobotParams.reference()
# Case-1-like plant: the test load replaced by a heavier, higher one.
HEAVY = REF.with_body(REF.body - mwip.REFERENCE_LOAD + mwip.BodyPart(0.8, 0.18))
GAINS = DSCGains(k11=35.0, k12=30.0, k21=40.0, k22=45.0, T11=0.015, T12=0.02)
N_STATES = 200


# --------------------------------------------------------------------------------------
# Helpers


def _random_states(rng, n=N_STATES):
    """Random [psi, theta, alpha, psi', theta', alpha'] and filter states (x4d, x5d)."""
    states = np.column_stack(
        [
            rng.uniform(-5.0, 5.0, n),
            rng.uniform(-0.6, 0.6, n),
            rng.uniform(-1.0, 1.0, n),
            rng.uniform(-4.0, 4.0, n),
            rng.uniform(-3.0, 3.0, n),
            rng.uniform(-3.0, 3.0, n),
        ]
    )
    filters = rng.uniform(-4.0, 4.0, (n, 2))
    return states, filters


def _y(state):
    """Ideal measurement y = [theta, theta', psi', alpha, alpha'] of a 6-state."""
    return np.array([state[1], state[4], state[3], state[2], state[5]])


def _memory(ctrl, x4d, x5d, tau_hat=(0.0, 0.0, 0.0), y=None):
    """A crafted controller memory: filter states x4d, x5d and an observer state z that
    gives the estimate ``tau_hat`` at this step (no observer update: step count 0)."""
    mem = np.zeros(k.M_SIZE)
    mem[k.M_X4D] = x4d
    mem[k.M_X5D] = x5d
    if y is not None:
        x_inv = ctrl.config[k.C_XINV : k.C_XINV + 3]
        q_dot = np.array([y[2], y[1], y[4]])
        mem[k.M_Z : k.M_Z + 3] = np.asarray(tau_hat) - x_inv * q_dot  # (11)
        mem[k.M_PREV : k.M_PREV + 5] = y
    return mem


def _lumped(nominal, plant, state, torque, tau_ext):
    """tau_d of (5)-(7), from the plant's acceleration (mwip.plant.model.lumped_disturbance)."""
    return lumped_disturbance(nominal, plant, state, torque, tau_ext=tau_ext)


def _surface_rates(nominal, gains, state, x4d, x5d, q_dd):
    """(S21', S22') = (x4' - x4d', x5' - x5d') with x4d' = (x4_bar - x4d)/T11 (27)."""
    x4_bar, x5_bar = _virtual_reference(nominal, gains, _y(state))
    return (
        q_dd[0] - (x4_bar - x4d) / gains.T11,
        q_dd[2] - (x5_bar - x5d) / gains.T12,
    )


# Independent reimplementation of the law from docs/equations.md.


def _virtual_reference(p, g, y):
    """(18), (24), (26)."""
    x2, x3, x4, alpha = y[0], y[1], y[2], y[3]
    Mc12 = p.m12 * math.cos(x2)
    x1 = (p.m11 + Mc12) * x4 + (p.m22 + Mc12) * x3
    x4_bar = ((p.m22 + Mc12) * g.k11 * x2 + x1) / (p.m11 + Mc12)
    x5_bar = -g.k12 * alpha
    return x4_bar, x5_bar


def _dsc_torque_reference(p, g, y, x4d, x5d):
    """(32)-(34); the first term of uA in the paper's printed form
    -m22 Ms12 (x1 - (m11 + Mc12) x4)^2 / (m22 + Mc12)^3."""
    x2, x3, x4, x5 = y[0], y[1], y[2], y[4]
    s, c = math.sin(x2), math.cos(x2)
    Mc12, Ms12, Gs12 = p.m12 * c, p.m12 * s, p.Gb * s
    A = p.m11 * p.m22 - p.m12**2 * c**2
    B = p.m33 + p.Ibl * s**2
    x1 = (p.m11 + Mc12) * x4 + (p.m22 + Mc12) * x3
    x4_bar, x5_bar = _virtual_reference(p, g, y)
    S21 = x4 - x4d
    S22 = x5 - x5d
    m22c = p.m22 + Mc12
    uA = (
        -p.m22 * Ms12 * (x1 - (p.m11 + Mc12) * x4) ** 2 / m22c**3
        + (Ms12 * (p.Ibl * c**2 - p.m22) * x5**2 + Mc12 * Gs12) / m22c
        + A * (x4_bar - x4d) / (m22c * g.T11)
        - A * g.k21 * S21 / m22c
    )
    rb = p.r / p.b
    uB = (
        rb * (2.0 * p.Ibl * c * x3 + p.m12 * x4) * s * x5
        + rb * B * (x5_bar - x5d) / g.T12
        - rb * B * g.k22 * S22
    )
    return np.array([0.5 * (uA + uB), 0.5 * (uA - uB)])


def _compensation_reference(p, y, tau_hat):
    """(23)."""
    Mc12 = p.m12 * math.cos(y[0])
    common = (-p.m22 * tau_hat[0] + Mc12 * tau_hat[1]) / (2.0 * (p.m22 + Mc12))
    half = p.r / (2.0 * p.b) * tau_hat[2]
    return np.array([common - half, common + half])


# --------------------------------------------------------------------------------------
# Coordinates (18)-(21)


def test_x1_is_the_summed_momentum_and_obeys_the_identity():
    rng = np.random.default_rng(1)
    states, _ = _random_states(rng)
    for st in states:
        th, q_dot = st[1], st[3:6]
        momentum = mass_matrix(REF, th) @ q_dot
        x1 = momentum[0] + momentum[1]  # (18): sum of psi and theta momenta
        Mc12 = REF.m12 * math.cos(th)
        x3, x4 = st[4], st[3]
        assert x1 == pytest.approx((REF.m11 + Mc12) * x4 + (REF.m22 + Mc12) * x3, rel=1e-13)
        # Identity used by (33): x1 - (m11 + Mc12) x4 = (m22 + Mc12) x3.
        assert x1 - (REF.m11 + Mc12) * x4 == pytest.approx(
            (REF.m22 + Mc12) * x3, rel=1e-10, abs=1e-14
        )


def _x1_dot_model(p, st, q_dd):
    """d/dt of x1 = (M(theta) q')_1 + (M(theta) q')_2 from the plant's accelerations."""
    th, th_dot = st[1], st[4]
    q_dot = st[3:6]
    M_dot = -p.m12 * math.sin(th) * th_dot * np.array([[0, 1, 0], [1, 0, 0], [0, 0, 0]])
    d = mass_matrix(p, th) @ q_dd + M_dot @ q_dot
    return d[0] + d[1]


def _x1_dot_21a(p, st, tau_d):
    th, x3, x4, x5 = st[1], st[4], st[3], st[5]
    s, c = math.sin(th), math.cos(th)
    Ms12 = p.m12 * s
    return (
        -Ms12 * (x3 * x4 - x5**2) + p.Ibl * s * c * x5**2 + p.Gb * s + tau_d[0] + tau_d[1]
    )  # (21a)


def test_x1_dot_21a_matches_the_model_and_contains_no_input():
    rng = np.random.default_rng(2)
    states, _ = _random_states(rng)
    tau_ext = np.array([0.03, -0.02, 0.01])
    for st in states:
        values = []
        for torque in (rng.uniform(-1.5, 1.5, 2), rng.uniform(-1.5, 1.5, 2)):
            q_dd = state_derivative(REF, st, torque, tau_ext=tau_ext)[3:6]
            tau_d = tau_ext - friction_vector(REF, st[3:6])  # nominal = true: (7)
            model = _x1_dot_model(REF, st, q_dd)
            assert model == pytest.approx(_x1_dot_21a(REF, st, tau_d), rel=1e-9, abs=1e-12)
            values.append(model)
        # Two different torques, same x1': the input does not enter (21a).
        assert values[0] == pytest.approx(values[1], rel=1e-9, abs=1e-12)


def test_x1_dot_21a_holds_with_model_mismatch_in_tau_d():
    """(21a) in nominal quantities holds on a mismatched plant once tau_d is (7)."""
    rng = np.random.default_rng(3)
    states, _ = _random_states(rng, 50)
    tau_ext = np.array([0.01, 0.04, -0.02])
    for st in states:
        torque = rng.uniform(-1.0, 1.0, 2)
        q_dd = state_derivative(HEAVY, st, torque, tau_ext=tau_ext)[3:6]
        tau_d = _lumped(REF, HEAVY, st, torque, tau_ext)
        assert _x1_dot_model(REF, st, q_dd) == pytest.approx(
            _x1_dot_21a(REF, st, tau_d), rel=1e-9, abs=1e-12
        )


# --------------------------------------------------------------------------------------
# The law against its reimplementation


def test_kernel_virtual_controls_and_torque_match_the_equations():
    rng = np.random.default_rng(4)
    states, filters = _random_states(rng)
    ctrl = DSC(REF, GAINS, torque_limit=math.inf)
    for st, (x4d, x5d) in zip(states, filters, strict=True):
        y = _y(st)
        mem = _memory(ctrl, x4d, x5d)
        torque, _ = ctrl.step(mem, y)
        sig = ctrl.signals(mem, y)
        x4_bar, x5_bar = _virtual_reference(REF, GAINS, y)
        assert sig["x4_bar"] == pytest.approx(x4_bar, rel=1e-12, abs=1e-12)
        assert sig["x5_bar"] == pytest.approx(x5_bar, rel=1e-12, abs=1e-12)
        assert sig["S21"] == pytest.approx(y[2] - x4d, rel=1e-14, abs=1e-14)
        assert sig["S22"] == pytest.approx(y[4] - x5d, rel=1e-14, abs=1e-14)
        expected = _dsc_torque_reference(REF, GAINS, y, x4d, x5d)
        scale = np.abs(expected).max()
        np.testing.assert_allclose(torque, expected, rtol=0, atol=1e-11 * scale)


def test_kernel_compensation_matches_23():
    rng = np.random.default_rng(5)
    states, filters = _random_states(rng, 50)
    dsc = DSC(REF, GAINS, torque_limit=math.inf)
    dscndo = DSCNDO(REF, GAINS, torque_limit=math.inf)
    for st, (x4d, x5d) in zip(states, filters, strict=True):
        y = _y(st)
        tau_hat = rng.uniform(-0.1, 0.1, 3)
        mem = _memory(dscndo, x4d, x5d, tau_hat, y)
        u_dsc, _ = dsc.step(mem, y)
        u_total, _ = dscndo.step(mem, y)
        sig = dscndo.signals(mem, y)
        np.testing.assert_allclose(
            [sig["tau_hat_1"], sig["tau_hat_2"], sig["tau_hat_3"]], tau_hat, rtol=0, atol=1e-15
        )
        u_d = _compensation_reference(REF, y, tau_hat)
        np.testing.assert_allclose([sig["u_d_r"], sig["u_d_l"]], u_d, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(u_total, u_dsc + u_d, rtol=1e-12, atol=1e-14)


def test_filters_27_are_discretised_exactly_for_a_held_input():
    ctrl = DSC(REF, GAINS, torque_limit=math.inf)
    y = np.array([0.05, -0.2, 1.0, 0.3, 0.4])
    x4d, x5d = -0.7, 2.0
    _, mem = ctrl.step(_memory(ctrl, x4d, x5d), y)
    x4_bar, x5_bar = _virtual_reference(REF, GAINS, y)
    Ts = ctrl.sampling_period
    # T x' + x = x_bar with x_bar constant: x(Ts) = x_bar + (x(0) - x_bar) exp(-Ts/T).
    assert mem[k.M_X4D] == pytest.approx(x4_bar + (x4d - x4_bar) * math.exp(-Ts / GAINS.T11))
    assert mem[k.M_X5D] == pytest.approx(x5_bar + (x5d - x5_bar) * math.exp(-Ts / GAINS.T12))
    # (27): x4d(0) = x4_bar(0), x5d(0) = x5_bar(0).
    mem0 = ctrl.reset(y)
    assert mem0[k.M_X4D] == pytest.approx(x4_bar, rel=1e-14)
    assert mem0[k.M_X5D] == pytest.approx(x5_bar, rel=1e-14)


# --------------------------------------------------------------------------------------
# Closed form on the continuous model


def _assert_rate(lhs, rhs, terms, rtol=1e-9):
    """|lhs - rhs| <= rtol * (size of the terms that cancel)."""
    assert abs(lhs - rhs) <= rtol * max(sum(abs(t) for t in terms), 1e-12), (lhs, rhs)


def test_step2_surfaces_decay_exactly_on_the_frictionless_nominal_plant():
    """Model (20): no friction, no disturbance, plant = nominal, DSC alone."""
    plant = REF.replace(Dw=0.0, Db=0.0)
    ctrl = DSC(plant, GAINS, torque_limit=math.inf)
    rng = np.random.default_rng(6)
    states, filters = _random_states(rng)
    for st, (x4d, x5d) in zip(states, filters, strict=True):
        y = _y(st)
        torque, _ = ctrl.step(_memory(ctrl, x4d, x5d), y)
        q_dd = state_derivative(plant, st, torque)[3:6]
        dS21, dS22 = _surface_rates(plant, GAINS, st, x4d, x5d, q_dd)
        S21, S22 = st[3] - x4d, st[5] - x5d
        x4_bar, x5_bar = _virtual_reference(plant, GAINS, y)
        _assert_rate(dS21, -GAINS.k21 * S21, (q_dd[0], (x4_bar - x4d) / GAINS.T11, GAINS.k21 * S21))
        _assert_rate(dS22, -GAINS.k22 * S22, (q_dd[2], (x5_bar - x5d) / GAINS.T12, GAINS.k22 * S22))


@pytest.mark.parametrize("plant", [REF, HEAVY], ids=["nominal", "heavier-body"])
def test_step2_surfaces_decay_exactly_with_exact_compensation(plant):
    """Friction, external torque and (for the heavier body) model mismatch all lumped in
    tau_d (7); DSCNDO with tau_hat = tau_d gives S21' = -k21 S21, S22' = -k22 S22.

    tau_d depends on q'' and so on the torque, which depends on tau_hat: the map
    tau_hat -> tau_d is affine, so its fixed point is found with one linear solve.
    """
    ctrl = DSCNDO(REF, GAINS, torque_limit=math.inf)
    rng = np.random.default_rng(7)
    states, filters = _random_states(rng, 100)
    for st, (x4d, x5d) in zip(states, filters, strict=True):
        y = _y(st)
        tau_ext = rng.uniform(-0.05, 0.05, 3)

        def tau_d_of(tau_hat, st=st, y=y, x4d=x4d, x5d=x5d, tau_ext=tau_ext):
            torque, _ = ctrl.step(_memory(ctrl, x4d, x5d, tau_hat, y), y)
            return _lumped(REF, plant, st, torque, tau_ext), torque

        a, _ = tau_d_of(np.zeros(3))
        J = np.column_stack([tau_d_of(e)[0] - a for e in np.eye(3)])
        tau_star = np.linalg.solve(np.eye(3) - J, a)
        tau_check, torque = tau_d_of(tau_star)
        np.testing.assert_allclose(tau_check, tau_star, rtol=1e-9, atol=1e-12)

        q_dd = state_derivative(plant, st, torque, tau_ext=tau_ext)[3:6]
        dS21, dS22 = _surface_rates(REF, GAINS, st, x4d, x5d, q_dd)
        S21, S22 = st[3] - x4d, st[5] - x5d
        x4_bar, x5_bar = _virtual_reference(REF, GAINS, y)
        _assert_rate(dS21, -GAINS.k21 * S21, (q_dd[0], (x4_bar - x4d) / GAINS.T11, GAINS.k21 * S21))
        _assert_rate(dS22, -GAINS.k22 * S22, (q_dd[2], (x5_bar - x5d) / GAINS.T12, GAINS.k22 * S22))


def test_uncompensated_residual_is_corrected_40():
    """DSC without compensation: S21' = -k21 S21 + (m22 tau_d1 - Mc12 tau_d2)/A and
    S22' = -k22 S22 + tau_d3/B (docs/equations.md correction 3; printed (40) has
    (m22 + Mc12) tau1)."""
    ctrl = DSC(REF, GAINS, torque_limit=math.inf)
    rng = np.random.default_rng(8)
    states, filters = _random_states(rng)
    for st, (x4d, x5d) in zip(states, filters, strict=True):
        y = _y(st)
        tau_ext = rng.uniform(-0.05, 0.05, 3)
        torque, _ = ctrl.step(_memory(ctrl, x4d, x5d), y)
        q_dd = state_derivative(REF, st, torque, tau_ext=tau_ext)[3:6]
        tau_d = tau_ext - friction_vector(REF, st[3:6])
        th = st[1]
        Mc12 = REF.m12 * math.cos(th)
        A = REF.m11 * REF.m22 - Mc12**2
        B = REF.m33 + REF.Ibl * math.sin(th) ** 2
        dS21, dS22 = _surface_rates(REF, GAINS, st, x4d, x5d, q_dd)
        S21, S22 = st[3] - x4d, st[5] - x5d
        res21 = (REF.m22 * tau_d[0] - Mc12 * tau_d[1]) / A
        res22 = tau_d[2] / B
        x4_bar, x5_bar = _virtual_reference(REF, GAINS, y)
        terms21 = (q_dd[0], (x4_bar - x4d) / GAINS.T11, GAINS.k21 * S21, res21)
        _assert_rate(dS21, -GAINS.k21 * S21 + res21, terms21)
        _assert_rate(dS22, -GAINS.k22 * S22 + res22, (q_dd[2], GAINS.k22 * S22, res22))
        # The residual is far above the tolerance, so the check above is not vacuous.
        assert abs(res21) > 1e-6 * sum(abs(t) for t in terms21[:3])
        assert abs(res22) > 1e-6 * (abs(q_dd[2]) + GAINS.k22 * abs(S22))


def test_step1_surfaces_decay_on_the_virtual_controls():
    """S11' = -k11 S11 when x4 = x4_bar; S12' = -k12 S12 when x5 = x5_bar."""
    ctrl = DSC(REF, GAINS, torque_limit=math.inf)
    rng = np.random.default_rng(9)
    states, _ = _random_states(rng, 100)
    for st in states:
        st = st.copy()

        def x4_gap(x3, st=st):
            s2 = st.copy()
            s2[4] = x3
            return ctrl.signals(ctrl.reset(_y(s2)), _y(s2))["x4_bar"] - s2[3]

        # x4_bar - x4 is affine in x3: solve x4_bar = x4 for theta' from the kernel.
        g0, g1 = x4_gap(0.0), x4_gap(1.0)
        st[4] = -g0 / (g1 - g0)
        st[5] = ctrl.signals(ctrl.reset(_y(st)), _y(st))["x5_bar"]  # x5 = x5_bar
        assert ctrl.signals(ctrl.reset(_y(st)), _y(st))["x4_bar"] == pytest.approx(
            st[3], rel=1e-10, abs=1e-12
        )
        d = state_derivative(REF, st, rng.uniform(-1, 1, 2))
        S11, S12 = st[1], st[2]  # (24)
        assert d[1] == pytest.approx(-GAINS.k11 * S11, rel=1e-9, abs=1e-12)
        assert d[2] == pytest.approx(-GAINS.k12 * S12, rel=1e-12, abs=1e-14)


# --------------------------------------------------------------------------------------
# Closed loop (sampled data, ideal sensors)


def test_dscndo_settles_the_reference_robot_from_tilt_and_yaw():
    scen = Scenario(
        params=REF, initial_state=(0.0, 0.1, 0.3, 0.0, 0.0, 0.0), duration=6.0,
        sensors=SensorModel.ideal(),
    )  # fmt: skip
    res = simulate(DSCNDO(REF), scen)
    assert res.success, res.message
    t = res.time
    outside = (np.abs(res.theta) >= 1e-3) | (np.abs(res.alpha) >= 1e-3)
    settle = t[np.nonzero(outside)[0][-1] + 1]
    # Measured 0.365 s; the criterion is 3 s, and it stays inside up to 6 s.
    assert settle < 3.0
    assert settle == pytest.approx(0.365, abs=0.02)
    assert np.all(np.abs(res.theta[t >= 3.0]) < 1e-3)
    assert np.all(np.abs(res.alpha[t >= 3.0]) < 1e-3)
    # The tilt tail follows the slowly decaying wheel speed (no speed loop): 6.8e-6 rad
    # at 6 s, shrinking; the yaw is gone.
    assert abs(res.theta[-1]) < 2e-5 and abs(res.alpha[-1]) < 1e-10
    assert abs(res.theta[-1]) < 0.5 * abs(res.theta[t >= 3.0][0])
    assert not res.saturated  # peak torque 1.09 N m against the 1.5 N m limit


def _dsc_steady_tilt(p, gains, tau_ext):
    """Steady state of DSC (no observer) under constant tau_ext on the true = nominal
    plant with friction, from the algebra: q'' = 0, theta' = alpha' = 0, x4d = x4_bar.

    Plant rows 1+2: 2 Dw psi' = t1 + t2 + Gb sin(theta); row 2 gives the torque sum
    u_r + u_l = t2 + Gb sin(theta) + 2 Db psi'; the law (33) at that point gives
    u_r + u_l = (Mc12 Gb sin(theta) - A k21 S21)/(m22 + Mc12) with
    S21 = psi' - x4_bar = -(m22 + Mc12) k11 theta/(m11 + Mc12).
    """
    t1, t2, _ = tau_ext

    def psi_dot(th):
        return (t1 + t2 + p.Gb * math.sin(th)) / (2.0 * p.Dw)

    def residual(th):
        Mc12 = p.m12 * math.cos(th)
        A = p.m11 * p.m22 - Mc12**2
        S21 = -(p.m22 + Mc12) * gains.k11 * th / (p.m11 + Mc12)
        law = (Mc12 * p.Gb * math.sin(th) - A * gains.k21 * S21) / (p.m22 + Mc12)
        return t2 + p.Gb * math.sin(th) + 2.0 * p.Db * psi_dot(th) - law

    th = brentq(residual, -0.5, 0.5)
    return th, psi_dot(th)


def test_dscndo_removes_the_steady_tilt_that_dsc_leaves_under_a_constant_torque():
    tau_ext = (0.0, 0.05, 0.0)  # +0.05 N m on the tilt row
    scen = Scenario(
        params=REF, initial_state=(0.0, 0.1, 0.3, 0.0, 0.0, 0.0), duration=60.0,
        sensors=SensorModel.ideal(), disturbance=[Pulse(0.0, 1e9, tau_ext)],
    )  # fmt: skip
    dsc = simulate(DSC(REF), scen)
    dscndo = simulate(DSCNDO(REF), scen)
    assert dsc.success and dscndo.success
    late = dsc.time >= 50.0
    tilt_dsc = np.abs(dsc.theta[late]).min()
    tilt_ndo = np.abs(dscndo.theta[late]).max()
    # Measured: DSC 0.0692 rad (4.0 deg); DSCNDO below 1e-7 rad.
    assert tilt_dsc > 0.06
    assert tilt_ndo < 1e-6
    assert tilt_ndo < tilt_dsc / 10.0
    # DSC's steady tilt and speed agree with the independently derived steady state.
    th_ss, psi_dot_ss = _dsc_steady_tilt(REF, DSCGains(), tau_ext)
    assert th_ss == pytest.approx(0.06925, abs=1e-4)
    assert dsc.theta[-1] == pytest.approx(th_ss, rel=1e-3)
    assert dsc.psi_dot[-1] == pytest.approx(psi_dot_ss, rel=1e-3)
    # With the tilt removed the push is balanced by wheel friction alone (21a):
    # psi' = (t1 + t2)/(2 Dw) = 12.5 rad/s -- the documented forward drift.
    assert dscndo.psi_dot[-1] == pytest.approx((tau_ext[0] + tau_ext[1]) / (2 * REF.Dw), rel=1e-4)


# --------------------------------------------------------------------------------------
# Stability conditions (35)-(36)


def test_stability_margins_of_the_paper_gains_on_the_reference_robot():
    # Reference robot constants by hand: m11 = 1.8 * 0.05^2 + 2 * 1.875e-4,
    # m12 = 1.5 * 0.08 * 0.05, m22 = 1.5 * 0.08^2 + 4.0e-3.
    m11 = 1.8 * 0.05**2 + 2 * 1.875e-4
    m12 = 1.5 * 0.08 * 0.05
    m22 = 1.5 * 0.08**2 + 4.0e-3
    assert (m11, m12, m22) == pytest.approx((0.004875, 0.006, 0.0136), rel=1e-12)
    rho = (m11 + m12) / m22
    assert rho == pytest.approx(0.7996323529411764, rel=1e-12)
    k_, T = 35.0, 0.015
    expected = (
        k_ - rho,  # a1
        k_ - 1.0,  # a2
        k_ - k_ / 2 - rho / 2,  # a3
        k_ - k_ / 2 - 0.5,  # a4
        1 / T - 3 * k_ / 2 - rho / 2,  # a5
        1 / T - 3 * k_ / 2 - 0.5,  # a6 (corrected)
    )
    m = stability_margins(REF, DSCGains())
    assert m.as_tuple() == pytest.approx(expected, rel=1e-12)
    assert m.as_tuple() == pytest.approx(
        (34.20036765, 34.0, 17.10018382, 17.0, 13.76685049, 13.66666667), abs=1e-7
    )
    assert all(a > 0 for a in m.as_tuple())
    assert m.gamma == pytest.approx(13.666666666666671, rel=1e-12)  # a6 is the smallest
    assert m.satisfied
    # The printed a6 = 1/T12 + k12/2 - 1/2 is kept and is not the corrected one.
    assert m.a6_printed == pytest.approx(1 / T + k_ / 2 - 0.5, rel=1e-12)
    assert m.a6_printed == pytest.approx(83.66666667, abs=1e-7)
    assert m.a6_printed - m.a6 == pytest.approx(2 * k_, rel=1e-12)


def test_stability_margins_detect_violations():
    # Slow filters: 1/T11 < 3 k11/2 + rho/2 makes a5 and a6 negative.
    m = stability_margins(REF, DSCGains(T11=0.05, T12=0.05))
    assert m.a5 == pytest.approx(20.0 - 52.5 - 0.7996323529411764 / 2, rel=1e-12)
    assert m.a6 == pytest.approx(20.0 - 52.5 - 0.5, rel=1e-12)
    assert not m.satisfied and m.gamma == m.a6 < m.a5 < 0
    # k11 below rho makes a1 negative.
    m = stability_margins(REF, DSCGains(k11=0.5))
    assert m.a1 == pytest.approx(0.5 - 0.7996323529411764, rel=1e-12)
    assert not m.satisfied
