"""Verification of the linearisation and the LQR baseline (Sec. V-B, docs/equations.md).

Layers: the linearisation against central differences of the nonlinear model (flat and
sloped ground); the Riccati gains against python-control (continuous) and against a
discrete LQR built from an independently integrated sampled cost; closed-loop
eigenvalues (Hurwitz / Schur at Ts with zero-order hold); the yaw gain's closed form; the
paper's printed gains; recovery of the nonlinear sampled-data robot.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg

import mwip
from mwip.control import LQR, LQR_STATE_NAMES, PAPER_LQR_GAIN, linearize, lqr_gain
from mwip.plant.model import mass_matrix, state_derivative
from mwip.sim.loop import simulate
from mwip.sim.scenario import Scenario, SensorModel

REF = mwip.RobotParams.reference()
HEAVY = REF.with_body(REF.body - mwip.REFERENCE_LOAD + mwip.BodyPart(0.8, 0.18))
TS = 0.005
Q = 5.0 * np.eye(4)
R = 25.0 * np.eye(2)


def _f(p, x, u, slope):
    """LQR-state derivative [theta', psi'', theta'', alpha''] from the nonlinear model,
    at alpha = 0 (facing uphill), psi = 0."""
    state = np.array([0.0, x[0], 0.0, x[1], x[2], x[3]])
    d = state_derivative(p, state, u, slope=slope)
    return np.array([d[1], d[3], d[4], d[5]])


def _zoh(A, B, Ts):
    Z = np.zeros((6, 6))
    Z[:4, :4] = A
    Z[:4, 4:] = B
    E = scipy.linalg.expm(Z * Ts)
    return E[:4, :4], E[:4, 4:]


# --------------------------------------------------------------------------------------
# Linearisation


@pytest.mark.parametrize("p", [REF, HEAVY], ids=["reference", "heavier-body"])
@pytest.mark.parametrize("slope", [0.0, math.radians(5.0), -0.2])
def test_linearize_matches_central_differences(p, slope):
    lm = linearize(p, slope=slope)
    h = 1e-6
    zero4, zero2 = np.zeros(4), np.zeros(2)
    A = np.column_stack(
        [(_f(p, h * e, zero2, slope) - _f(p, -h * e, zero2, slope)) / (2 * h) for e in np.eye(4)]
    )
    B = np.column_stack(
        [(_f(p, zero4, h * e, slope) - _f(p, zero4, -h * e, slope)) / (2 * h) for e in np.eye(2)]
    )
    np.testing.assert_allclose(lm.A, A, rtol=0, atol=1e-6 * np.abs(lm.A).max())
    np.testing.assert_allclose(lm.B, B, rtol=0, atol=1e-6 * np.abs(lm.B).max())
    np.testing.assert_allclose(lm.offset, _f(p, zero4, zero2, slope), rtol=1e-12, atol=1e-14)
    # The structure: theta' = theta_dot; the yaw rate decouples.
    assert lm.A[0].tolist() == [0.0, 0.0, 1.0, 0.0]
    assert np.all(lm.A[3, :3] == 0) and np.all(lm.A[:3, 3] == 0)


@pytest.mark.parametrize("slope", [0.0, math.radians(5.0), -0.2])
def test_slope_offset_is_the_gravity_torque_through_m_inverse(slope):
    """Facing uphill upright (theta = 0), the slope adds -(mb + 2 mw) g r sin(slope) on the
    psi row; the body then stands at plane pitch phi = slope, so M is M(phi = slope)."""
    lm = linearize(REF, slope=slope)
    torque = np.array([-(REF.mb + 2 * REF.mw) * REF.g * REF.r * math.sin(slope), 0.0])
    M = mass_matrix(REF, slope)[:2, :2]
    np.testing.assert_allclose(lm.offset[1:3], np.linalg.solve(M, torque), rtol=1e-12, atol=0)
    assert lm.offset[0] == 0.0 and lm.offset[3] == 0.0
    if slope == 0.0:
        assert np.all(lm.offset == 0.0)
    else:  # downhill wheel acceleration: psi'' has the sign of -slope
        assert np.sign(lm.offset[1]) == -np.sign(slope)


def test_linearize_flat_ground_in_closed_form():
    lm = linearize(REF)
    p = REF
    det = p.m11 * p.m22 - p.m12**2
    # theta column: Gb enters the theta row of (1): M^-1 [0, Gb].
    assert lm.A[1, 0] == pytest.approx(-p.m12 * p.Gb / det, rel=1e-12)
    assert lm.A[2, 0] == pytest.approx(p.m11 * p.Gb / det, rel=1e-12)
    assert lm.B[1, 0] == pytest.approx((p.m22 + p.m12) / det, rel=1e-12)
    assert lm.B[2, 0] == pytest.approx(-(p.m11 + p.m12) / det, rel=1e-12)
    c = 2 * p.b**2 / p.r**2 * (p.Dw + p.Db)
    assert lm.A[3, 3] == pytest.approx(-c / p.m33, rel=1e-12)
    assert lm.B[3].tolist() == pytest.approx([p.b / p.r / p.m33, -p.b / p.r / p.m33])


def test_to_statespace_returns_the_same_system():
    control = pytest.importorskip("control")
    lm = linearize(REF)
    sys = lm.to_statespace()
    assert isinstance(sys, control.StateSpace)
    np.testing.assert_array_equal(sys.A, lm.A)
    np.testing.assert_array_equal(sys.B, lm.B)
    np.testing.assert_array_equal(sys.C, np.eye(4))
    np.testing.assert_array_equal(sys.D, np.zeros((4, 2)))
    assert tuple(sys.state_labels) == LQR_STATE_NAMES
    assert tuple(sys.input_labels) == ("u_r", "u_l")


# --------------------------------------------------------------------------------------
# Riccati gains


def test_continuous_gain_matches_python_control():
    control = pytest.importorskip("control")
    lm = linearize(REF)
    K_ctrl, _, _ = control.lqr(lm.A, lm.B, Q, R)  # u = -K x
    np.testing.assert_allclose(lqr_gain(lm, Q, R), -np.asarray(K_ctrl), rtol=1e-9, atol=1e-12)


def _sampled_cost(A, B, Q, R, Ts, nodes=30):
    """int_0^Ts [x; u]' blkdiag(Q, R) [x; u] dt for x(0), u held, by Gauss-Legendre."""
    Z = np.zeros((6, 6))
    Z[:4, :4] = A
    Z[:4, 4:] = B
    W = scipy.linalg.block_diag(Q, R)
    t, w = np.polynomial.legendre.leggauss(nodes)
    t = 0.5 * Ts * (t + 1.0)
    w = 0.5 * Ts * w
    total = np.zeros((6, 6))
    for ti, wi in zip(t, w, strict=True):
        E = scipy.linalg.expm(Z * ti)
        total += wi * E.T @ W @ E
    return total[:4, :4], total[4:, 4:], total[:4, 4:]


def test_discrete_gain_matches_dlqr_on_an_independently_sampled_cost():
    control = pytest.importorskip("control")
    lm = linearize(REF)
    Phi, Gam = _zoh(lm.A, lm.B, TS)
    Qd, Rd, Nd = _sampled_cost(lm.A, lm.B, Q, R, TS)
    K_ctrl, _, _ = control.dlqr(Phi, Gam, Qd, Rd, Nd)
    K = lqr_gain(lm, Q, R, sampling_period=TS)
    np.testing.assert_allclose(K, -np.asarray(K_ctrl), rtol=1e-7, atol=1e-10)
    np.testing.assert_allclose(LQR.design(REF, discrete=True).gain, K, rtol=1e-12)


def test_continuous_design_is_hurwitz():
    lm = linearize(REF)
    K = LQR.design(REF, discrete=False).gain
    ev = np.linalg.eigvals(lm.A + lm.B @ K)
    assert ev.real.max() < 0
    # measured: -468.209, -130.400, -7.020 +- 1.790j
    np.testing.assert_allclose(
        np.sort_complex(ev),
        [-468.2091777951, -130.3996562132, -7.0199093519 - 1.79048646j,
         -7.0199093519 + 1.79048646j],
        rtol=1e-6,
    )  # fmt: skip


def test_discrete_design_is_schur_with_zoh():
    lm = linearize(REF)
    K = LQR.design(REF, discrete=True, sampling_period=TS).gain
    Phi, Gam = _zoh(lm.A, lm.B, TS)
    radius = np.abs(np.linalg.eigvals(Phi + Gam @ K)).max()
    assert radius < 1.0
    assert radius == pytest.approx(0.9655092998, rel=1e-6)
    assert np.linalg.eigvals(lm.A + lm.B @ K).real.max() < 0  # also Hurwitz


def test_continuous_gain_is_not_stable_when_sampled_at_5ms():
    """Why discrete=True is the default: the continuous design puts a pole at -468 1/s,
    beyond what a 5 ms zero-order hold can follow; the sampled loop is unstable."""
    lm = linearize(REF)
    K = LQR.design(REF, discrete=False).gain
    Phi, Gam = _zoh(lm.A, lm.B, TS)
    radius = np.abs(np.linalg.eigvals(Phi + Gam @ K)).max()
    assert radius == pytest.approx(1.3895118566, rel=1e-6)


def test_yaw_gain_obeys_its_closed_form():
    """Continuous design, Q = 5 I4, R = 25 I2: |K14| solves
    K14^2 + (2 b (Dw + Db)/r) |K14| - 0.1 = 0 (docs/equations.md, "LQR baseline")."""
    for p in (REF, HEAVY, REF.replace(Dw=0.0, Db=0.0), REF.replace(Dw=0.05, Db=0.01)):
        K = LQR.design(p, discrete=False).gain
        c = 2 * p.b * (p.Dw + p.Db) / p.r
        k14 = abs(K[0, 3])
        assert k14**2 + c * k14 - 0.1 == pytest.approx(0.0, abs=1e-12)
        assert k14 == pytest.approx((-c + math.sqrt(c * c + 0.4)) / 2, rel=1e-10)
        assert K[0, 3] < 0 < K[1, 3] and K[0, 3] == pytest.approx(-K[1, 3], rel=1e-12)
        assert np.all(K[:, :3] == pytest.approx(K[::-1, :3], rel=1e-12))  # symmetric wheels
        assert k14 <= math.sqrt(0.1) * (1 + 1e-14)  # equal when Dw = Db = 0, up to rounding
    # The printed 0.3177 exceeds the bound sqrt(5/50) for any friction >= 0.
    assert abs(PAPER_LQR_GAIN[0, 3]) > math.sqrt(0.1)
    assert abs(LQR.design(REF, discrete=False).gain[0, 3]) == pytest.approx(0.3091097216, rel=1e-9)


def test_lqr_gain_rejects_bad_weights():
    lm = linearize(REF)
    with pytest.raises(ValueError, match=r"lqr_gain.Q = .*: has shape \(3, 3\); Q may be"):
        lqr_gain(lm, np.eye(3), R)
    with pytest.raises(ValueError, match=r"lqr_gain.R = .*: must be positive definite"):
        lqr_gain(lm, Q, np.diag([1.0, 0.0]))
    with pytest.raises(ValueError, match=r"lqr_gain.Q = .*: must be positive semi-definite"):
        lqr_gain(lm, -np.eye(4), R)
    with pytest.raises(ValueError, match=r"lqr_gain.Q = .*: must be symmetric"):
        lqr_gain(lm, np.triu(np.ones((4, 4))), R)
    with pytest.raises(ValueError, match=r"LQR.design.Q = .*: must be real numbers"):
        LQR.design(REF, Q=[1j, 1, 1, 1])
    with pytest.raises(ValueError, match="sampling_period"):
        lqr_gain(lm, Q, R, sampling_period=-0.005)


def test_weights_are_read_alike_in_the_library_and_in_scenario_files():
    from mwip.control.gains import LQRSettings
    from mwip.control.lqr import weight_matrix
    from mwip.sim.protocol import make_controller, protocol_from_dict

    full = LQR.design(REF, Q=np.diag([1.0, 2.0, 3.0, 4.0]), R=np.diag([20.0, 20.0]))
    for q, r in (([1, 2, 3, 4], [20, 20]), ([1.0, 2.0, 3.0, 4.0], 20.0),
                 (np.diag([1.0, 2.0, 3.0, 4.0]).tolist(), [[20.0, 0.0], [0.0, 20.0]])):  # fmt: skip
        np.testing.assert_array_equal(LQR.design(REF, Q=q, R=r).gain, full.gain)
        s = LQRSettings(Q=q, R=r)  # what [controller.lqr] Q = ..., R = ... is read into
        np.testing.assert_array_equal(np.array(s.Q), weight_matrix(q, "Q"))
        protocol = protocol_from_dict({"controller": {"lqr": {"Q": q, "R": r}}})
        case = mwip.CASES["case0"]
        designed = make_controller("lqr", case, protocol)
        np.testing.assert_array_equal(designed.gain, LQR.design(case.nominal, Q=q, R=r).gain)
    np.testing.assert_array_equal(weight_matrix(5, "Q"), 5.0 * np.eye(4))
    np.testing.assert_array_equal(LQR.design(REF, Q=5).gain, LQR.design(REF).gain)
    # The error says which order x is in, and that y's differs.
    with pytest.raises(ValueError) as err:
        weight_matrix([1.0, 2.0], "Q", "controller.lqr")
    assert "x = [theta, psi_dot, theta_dot, alpha_dot] (the LQR state" in str(err.value)
    assert "y = [theta, theta_dot, psi_dot, alpha, alpha_dot]" in str(err.value)


# --------------------------------------------------------------------------------------
# The paper's printed gains


def test_paper_gains_stabilise_the_reference_linearisation():
    lm = linearize(REF)
    ev = np.sort(np.linalg.eigvals(lm.A + lm.B @ PAPER_LQR_GAIN).real)
    assert np.all(np.abs(np.linalg.eigvals(lm.A + lm.B @ PAPER_LQR_GAIN).imag) < 1e-9)
    # Computed for the reference robot: all real.
    np.testing.assert_allclose(
        ev, [-237.9069847956, -133.941024907, -24.9048677747, -5.4396325782], rtol=1e-6
    )
    Phi, Gam = _zoh(lm.A, lm.B, TS)
    radius = np.abs(np.linalg.eigvals(Phi + Gam @ PAPER_LQR_GAIN)).max()
    assert radius == pytest.approx(0.9731766378, rel=1e-6)  # also Schur at 5 ms
    ctrl = LQR.paper()
    np.testing.assert_array_equal(ctrl.gain, PAPER_LQR_GAIN)
    # u = +K x mapped onto y = [theta, theta', psi', alpha, alpha']:
    np.testing.assert_array_equal(ctrl.K[:, [0, 2, 1, 4]], PAPER_LQR_GAIN)
    assert np.all(ctrl.K[:, 3] == 0.0)


# --------------------------------------------------------------------------------------
# Nonlinear sampled-data robot (ideal sensors: see test docstring)


@pytest.mark.parametrize(
    ("ctrl", "settle_measured"),
    [(LQR.design(REF), 0.835), (LQR.paper(), 0.58)],
    ids=["designed", "paper"],
)
def test_lqr_recovers_from_tilt(ctrl, settle_measured):
    """With ideal sensors. (With the default encoder model the backward-difference wheel
    speed makes these gains limit-cycle at the torque limit; not tested here.)"""
    scen = Scenario(
        params=REF, initial_state=(0.0, 0.1, 0.0, 0.0, 0.0, 0.0), duration=5.0,
        sensors=SensorModel.ideal(),
    )  # fmt: skip
    res = simulate(ctrl, scen)
    assert res.success, res.message
    outside = np.nonzero(np.abs(res.theta) >= 1e-3)[0]
    settle = res.time[outside[-1] + 1]
    assert settle == pytest.approx(settle_measured, abs=0.02)
    late = res.time >= 2.0
    assert np.abs(res.theta[late]).max() < 1e-3
    assert abs(res.theta[-1]) < 1e-10 and abs(res.psi_dot[-1]) < 1e-9
