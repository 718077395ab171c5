"""Verification of the nonlinear disturbance observer (NDO), eqs. (8)-(14).

Layers:

- closed form: for constant measurements and torque the sampled observer's estimate is
  exactly (I - exp(-L n Ts)) (N^ - Eu u), L = X^-1 M^-1, so each mode converges at an
  eigenvalue of L (the design rates);
- the design tools: ``sigma2`` against a dense numerical sup of ||M^(theta)||_2,
  ``ndo_gain``/``ndo_rate`` as inverses, ``observer_rates`` against eig(X^-1 M^-1), the
  discrete update's stability;
- closed loop on a mismatched plant under constant external torques: the estimate
  converges to the true lumped disturbance (5)-(7) computed from the plant, at the design
  rates; the offline ``NDO.estimate`` reproduces the in-loop estimate.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg

import mwip
from mwip.control import DSCNDO, LQR, NDO, PAPER_X_INV, ndo_gain, ndo_rate, observer_rates, sigma2
from mwip.control import _kernels as k
from mwip.plant.model import (
    bias_vector,
    input_matrix,
    lumped_disturbance,
    mass_matrix,
    state_derivative,
)
from mwip.sim.loop import simulate
from mwip.sim.scenario import Pulse, Scenario, SensorModel

REF = mwip.RobotParams.reference()
HEAVY = REF.with_body(REF.body - mwip.REFERENCE_LOAD + mwip.BodyPart(0.8, 0.18))
TAU_EXT = (0.02, -0.03, 0.01)  # constant external torque on each row, N m
TS = 0.005


def _lumped(nominal, plant, state, torque, tau_ext):
    """tau_d of (5)-(7), from the plant's acceleration (mwip.plant.model.lumped_disturbance)."""
    return lumped_disturbance(nominal, plant, state, torque, tau_ext=tau_ext)


def _estimates(result):
    return np.column_stack([result.signals[f"tau_hat_{i}"] for i in (1, 2, 3)])


def _true_lumped_along(result, nominal, tau_ext):
    n = result.torque.shape[0]
    return np.array(
        [_lumped(nominal, result.scenario.params, result.state[i], result.torque[i], tau_ext)
         for i in range(n)]
    )  # fmt: skip


# --------------------------------------------------------------------------------------
# Design tools


def test_sigma2_is_the_sup_of_the_mass_matrix_norm():
    grid = np.linspace(-math.pi, math.pi, 20001)  # contains 0 and +-pi/2 exactly
    robots = {
        "reference": REF,
        "heavier-body": HEAVY,
        # Large pitch inertia: the psi-theta block (at theta = 0) dominates.
        "block-dominated": REF.replace(l=0.2, Ixx=0.01, Iyy=0.015, Izz=0.008),
        # Ibl = Ixx - Izz + mb l^2 < 0: the yaw sup is m33, at theta = 0.
        "negative-Ibl": REF.replace(l=0.01, Ixx=1e-3, Iyy=6e-3, Izz=6.5e-3),
    }
    branches = set()
    for name, p in robots.items():
        numeric = max(np.linalg.norm(mass_matrix(p, th), 2) for th in grid)
        assert sigma2(p) == pytest.approx(numeric, rel=1e-9), name
        block = np.linalg.norm(mass_matrix(p, 0.0)[:2, :2], 2)
        branches.add("block" if sigma2(p) == pytest.approx(block, rel=1e-12) else "yaw")
    assert robots["negative-Ibl"].Ibl < 0
    assert branches == {"block", "yaw"}  # both branches of (14) exercised


def test_ndo_gain_and_ndo_rate_are_inverses():
    for p in (REF, HEAVY):
        for beta, w in ((0.0, 1.0), (0.5, 0.0), (1.66, 1.0), (10.0, 5.0), (2.0, 0.0)):
            x = ndo_gain(p, beta, w)
            assert ndo_rate(p, x, w) == pytest.approx(beta, rel=1e-12, abs=1e-14)
        for x in (0.01, PAPER_X_INV, 0.2):
            assert ndo_gain(p, ndo_rate(p, x, 0.5), 0.5) == pytest.approx(x, rel=1e-12)


def test_lemma1_rate_of_the_paper_gain_on_the_reference_robot():
    # X^-1 = (xi + 2 beta sigma2)/2 with xi = max(m12, Ibl) |theta'|max (13)-(14).
    s2 = sigma2(REF)
    assert s2 == pytest.approx(REF.m33 + REF.Ibl, rel=1e-12)  # 0.0207325: yaw entry
    assert s2 == pytest.approx(0.0207325, rel=1e-12)
    assert ndo_rate(REF, PAPER_X_INV, 0.0) == pytest.approx(PAPER_X_INV / s2, rel=1e-12)
    assert ndo_rate(REF, PAPER_X_INV, 0.0) == pytest.approx(1.66405402, rel=1e-8)
    xi = max(REF.m12, REF.Ibl) * 1.0
    assert ndo_rate(REF, PAPER_X_INV, 1.0) == pytest.approx(
        (2 * PAPER_X_INV - xi) / (2 * s2), rel=1e-12
    )
    # The lemma's guaranteed rate is below the actual slowest rate of X^-1 M^-1.
    assert ndo_rate(REF, PAPER_X_INV, 0.0) < observer_rates(REF, PAPER_X_INV).min()


def test_design_tools_reject_bad_values():
    with pytest.raises(ValueError, match="beta"):
        ndo_gain(REF, -1.0, 1.0)
    with pytest.raises(ValueError, match="max_tilt_rate"):
        ndo_gain(REF, 1.0, math.nan)
    with pytest.raises(ValueError, match="x_inv"):
        ndo_rate(REF, 0.0, 1.0)
    with pytest.raises(ValueError, match="x_inv"):
        NDO(REF, (0.1, -0.1, 0.1))
    with pytest.raises(ValueError, match="sampling_period"):
        NDO(REF, sampling_period=0.0)


def test_observer_rates_are_the_eigenvalues_of_x_inv_m_inv():
    rates = observer_rates(REF, PAPER_X_INV)
    assert rates == pytest.approx([2.07134858, 3.95075866, 18.96454251], rel=1e-8)
    assert NDO.paper(REF).rates() == pytest.approx(rates, rel=1e-14)
    x = np.array([0.02, 0.03, 0.05])
    for th in (0.0, 0.3, -1.0):
        L = np.diag(x) @ np.linalg.inv(mass_matrix(REF, th))
        assert observer_rates(REF, x, th) == pytest.approx(np.sort(np.linalg.eigvals(L).real))
    # The yaw rate is X^-1 / (Ibl sin^2 + m33).
    assert PAPER_X_INV / REF.m33 == pytest.approx(rates[1], rel=1e-12)


@pytest.mark.parametrize("p", [REF, HEAVY], ids=["reference", "heavier-body"])
def test_discrete_update_is_stable(p):
    """exp(-L Ts) has eigenvalues in (0, 1) at every tilt, for the paper's gain."""
    for th in np.linspace(-math.pi / 2, math.pi / 2, 61):
        L = PAPER_X_INV * np.linalg.inv(mass_matrix(p, th))
        ev = np.linalg.eigvals(scipy.linalg.expm(-L * TS))
        assert np.all(np.abs(ev.imag) < 1e-12)
        assert np.all((ev.real > 0.0) & (ev.real < 1.0))
        # The kernel's 2x2 exponential agrees with scipy's.
        E = scipy.linalg.expm(-L[:2, :2] * TS)
        got = k._expm2(*(-L[:2, :2] * TS).ravel())
        np.testing.assert_allclose(got, E.ravel(), rtol=1e-13, atol=1e-16)
    assert np.exp(-observer_rates(p, PAPER_X_INV).max() * TS) > 0.9  # far from 1/Ts


# --------------------------------------------------------------------------------------
# Closed form of the sampled observer


@pytest.mark.parametrize(
    ("theta", "x_inv"),
    [(0.0, (PAPER_X_INV,) * 3), (0.2, (PAPER_X_INV,) * 3), (0.2, (0.02, 0.03, 0.05))],
)
def test_step_response_for_constant_inputs_is_exact(theta, x_inv):
    """Constant y and u: tau_hat_n = (I - exp(-L n Ts)) (N^ - Eu u), with L = X^-1 M^-1."""
    n = 800
    q_dot = np.array([0.4, -0.3, 0.2])  # psi', theta', alpha'
    y = np.tile([theta, q_dot[1], q_dot[0], 0.1, q_dot[2]], (n, 1))
    u = np.tile([0.3, -0.1], (n, 1))
    est = NDO(REF, x_inv, TS).estimate(y, u)
    target = bias_vector(REF, theta, q_dot) - input_matrix(REF) @ u[0]
    L = np.diag(x_inv) @ np.linalg.inv(mass_matrix(REF, theta))
    E = scipy.linalg.expm(-L * TS)
    expected = np.array([(np.eye(3) - np.linalg.matrix_power(E, i)) @ target for i in range(n)])
    np.testing.assert_allclose(est, expected, rtol=0, atol=1e-12 * np.abs(target).max())
    assert est[0] == pytest.approx(np.zeros(3), abs=1e-15)  # z(0) = -X^-1 q'(0)
    # Each eigen-direction of L converges at its own rate (2.07, 3.95, 18.96 1/s for
    # the paper's gain at theta = 0).
    w, V = np.linalg.eig(L)
    err = np.linalg.solve(V, (est - target).T).T
    i1, i2 = 20, 100
    rates = np.log(np.abs(err[i1] / err[i2])) / ((i2 - i1) * TS)
    np.testing.assert_allclose(rates, w.real, rtol=1e-9)


# --------------------------------------------------------------------------------------
# Closed loop on a mismatched plant


def _run(controller, duration, **changes):
    scen = Scenario(
        params=HEAVY, initial_state=(0.0, 0.0, 0.0, 0.0, 0.0, 0.0), duration=duration,
        sensors=SensorModel.ideal(), disturbance=[Pulse(0.0, 1e9, TAU_EXT)],
        torque_limit=math.inf,
    )  # fmt: skip
    res = simulate(controller, scen.replace(**changes) if changes else scen)
    assert res.success, res.message
    return res


def test_estimate_converges_to_the_true_lumped_disturbance_under_dscndo():
    """DSCNDO designed on the reference robot, plant = heavier body, constant torques.

    In steady state tilt and yaw are regulated and the push is balanced by wheel
    friction: psi' = (t1 + t2)/(2 Dw) = -2.5 rad/s, so tau_d = tau_ext - F(q').
    """
    res = _run(DSCNDO(REF), 30.0)
    est = _estimates(res)
    true = _true_lumped_along(res, REF, TAU_EXT)
    assert res.psi_dot[-1] == pytest.approx((TAU_EXT[0] + TAU_EXT[1]) / (2 * HEAVY.Dw), rel=1e-3)
    q_dd = state_derivative(HEAVY, res.state[-2, :6], res.torque[-1], tau_ext=TAU_EXT)[3:6]
    assert np.abs(q_dd).max() < 1e-3  # steady: accelerations near zero
    # Friction is a large part of the steady disturbance: tau_d1 = 0.04 vs t1 = 0.02.
    assert true[-1] == pytest.approx([0.04, -0.04, 0.01], rel=2e-3)
    # Within 1 % of the true lumped disturbance (measured 2e-6 .. 8e-6).
    np.testing.assert_allclose(est[-1], true[-1], rtol=1e-2)
    np.testing.assert_allclose(est[-1], true[-1], rtol=1e-4)
    # Convergence: relative error below 1 % from 2.11 s on; ln(100)/lambda_min = 2.22 s.
    lam = observer_rates(REF, PAPER_X_INV)
    rel = np.linalg.norm(est - true, axis=1) / np.linalg.norm(true, axis=1)
    t = res.time[: rel.size]
    t_1pct = t[np.nonzero(rel > 0.01)[0][-1] + 1]
    assert math.log(100) / lam.max() < t_1pct < 1.25 * math.log(100) / lam.min()
    assert t_1pct == pytest.approx(2.11, abs=0.05)
    assert rel[t < 0.5 / lam.min()].max() > 0.1  # not faster than the design rate


def test_estimate_converges_to_the_true_lumped_disturbance_with_lqr():
    """LQR (designed on the reference robot) + NDO compensation on the heavier plant.

    The LQR holds a steady tilt offset, so here the model-mismatch term (N^ - N) of (7)
    is a sizeable part of tau_d; an observer that missed it would fail the 1 % check.
    """
    ctrl = NDO.paper(REF).wrap(LQR.design(REF))
    res = _run(ctrl, 8.0)
    est = _estimates(res)
    true = _true_lumped_along(res, REF, TAU_EXT)
    th = res.theta[-1]
    assert th == pytest.approx(4.3446778e-3, rel=1e-6)  # steady tilt offset
    q_dot = res.state[-1, 3:6]
    mismatch = bias_vector(REF, th, q_dot) - bias_vector(HEAVY, th, q_dot)
    assert abs(mismatch[1]) > 0.1 * abs(true[-1, 1])  # 0.0044 of 0.026 N m
    # (measured relative error 3e-8 at 8 s)
    np.testing.assert_allclose(est[-1], true[-1], rtol=1e-2)
    np.testing.assert_allclose(est[-1], true[-1], rtol=1e-6)
    np.testing.assert_allclose(true[-1], [0.02107621, -0.02619075, 0.01], rtol=1e-6)

    # Convergence at the design rates: the error in the eigen-coordinates of L(0).
    lam, V = np.linalg.eig(PAPER_X_INV * np.linalg.inv(mass_matrix(REF, 0.0)))
    err = np.linalg.solve(V, (est - true).T).T
    t = res.time[: err.shape[0]]
    window = (t >= 1.0) & (t <= 3.0)
    for j in range(3):
        if lam[j] > 10.0:
            continue  # the 19 1/s mode is hidden under the slow modes' forcing
        slope = np.polyfit(t[window], np.log(np.abs(err[window, j])), 1)[0]
        tol = 0.01 if abs(lam[j] - lam.real.min()) < 1e-9 else 0.05
        # measured 2.0726 vs 2.0713 (psi-theta) and 3.824 vs 3.951 (yaw: friction couples
        # the yaw rate back into tau_d3 through the compensation)
        assert -slope == pytest.approx(lam[j].real, rel=tol)
    rel = np.linalg.norm(est - true, axis=1) / np.linalg.norm(true, axis=1)
    t_1pct = t[np.nonzero(rel > 0.01)[0][-1] + 1]
    assert t_1pct == pytest.approx(1.755, abs=0.05)
    assert t_1pct < math.log(100) / lam.real.min()


def test_offline_estimate_reproduces_the_in_loop_estimate():
    """NDO.estimate on the recorded measurement and applied torque gives the in-loop
    tau_hat exactly, with noisy quantised sensors and actuator saturation."""
    scen = Scenario(
        params=HEAVY, initial_state=(0.0, 0.15, 0.3, 0.0, 0.0, 0.0), duration=3.0,
        sensors=SensorModel(), disturbance=[Pulse(0.5, 2.0, TAU_EXT)], seed=3,
        torque_limit=0.6,
    )  # fmt: skip
    res = simulate(DSCNDO(REF), scen)
    assert res.success
    assert res.saturated  # the applied, clipped torque is what the observer must use
    est = NDO.paper(REF, sampling_period=scen.sampling_period).estimate(res.measurement, res.torque)
    np.testing.assert_array_equal(est, _estimates(res))
    assert np.abs(est).max() > 0.01  # a non-trivial estimate


def test_estimate_rejects_bad_shapes():
    ndo = NDO.paper(REF)
    with pytest.raises(ValueError, match="measurement"):
        ndo.estimate(np.zeros((10, 4)), np.zeros((10, 2)))
    with pytest.raises(ValueError, match="torque"):
        ndo.estimate(np.zeros((10, 5)), np.zeros((9, 2)))


def test_wrap_adds_the_compensation_and_keeps_the_gain():
    base = LQR.paper()
    wrapped = NDO.paper(REF).wrap(base)
    assert wrapped.uses_ndo and not base.uses_ndo
    np.testing.assert_array_equal(
        wrapped.config[k.C_GAIN : k.C_GAIN + 10], base.config[k.C_GAIN : k.C_GAIN + 10]
    )
    assert {"tau_hat_1", "tau_hat_2", "tau_hat_3", "u_d_r", "u_d_l"} <= set(wrapped.signal_names)
    with pytest.raises(TypeError):
        NDO.paper(REF).wrap(object())
