"""mwip design's prediction for the robot as built (asbuilt_loop_eigenvalues)."""

from __future__ import annotations

import numpy as np
import pytest

from mwip.cli import _radius
from mwip.control import LQR, asbuilt_loop_eigenvalues, sampled_loop_eigenvalues
from mwip.params import RobotParams
from mwip.protocol import asbuilt_protocol
from mwip.simulation import EstimatorModel

REF = RobotParams.reference()
P = asbuilt_protocol()


def test_torque_mode_exact_tilt_is_sampled_loop_eigenvalues():
    c = LQR.paper()
    a = sampled_loop_eigenvalues(REF, c)
    b = asbuilt_loop_eigenvalues(REF, c)
    a = np.sort_complex(a[np.abs(a) > 1e-9])
    b = np.sort_complex(b[np.abs(b) > 1e-9])  # two more states (the held torque), at 0
    np.testing.assert_allclose(a, b, atol=1e-12)


def test_rotor_inertia_stabilises_the_paper_lqr_as_the_simulation_shows():
    """Table IV's LQR chatter (2.91 here) is gone with the rotors (0.973), and stays gone
    with motors and the Kalman tilt filter; the simulated as-built study has no sample
    at a limit in Cases 0 and 2."""
    c = LQR.paper()
    rot = P.as_built(REF)
    assert _radius(sampled_loop_eigenvalues(REF, c)) == pytest.approx(2.915, abs=1e-3)
    assert _radius(sampled_loop_eigenvalues(rot, c)) == pytest.approx(0.973, abs=1e-3)
    full = asbuilt_loop_eigenvalues(rot, c, motor=P.motor, imu=P.imu, estimator=P.estimator)
    assert _radius(full) < 1.0
    comp = asbuilt_loop_eigenvalues(rot, c, motor=P.motor, imu=P.imu,
                                    estimator=EstimatorModel(tilt="complementary"))  # fmt: skip
    assert _radius(comp) < 1.0


def test_motor_damping_changes_the_loop():
    c = LQR.paper()
    rot = P.as_built(REF)
    a = asbuilt_loop_eigenvalues(rot, c)
    b = asbuilt_loop_eigenvalues(rot, c, motor=P.motor)
    assert not np.allclose(np.sort(np.abs(a)), np.sort(np.abs(b)))


def test_unmodelled_speed_estimator_is_refused():
    with pytest.raises(ValueError, match="observer"):
        asbuilt_loop_eigenvalues(REF, LQR.paper(), imu=P.imu,
                                 estimator=EstimatorModel(speed="observer"))  # fmt: skip


def _coupling_on_grid(p: RobotParams):
    """|m11 + Mc12| and m22 + Mc12 over the upright half, from the mass matrix."""
    from mwip.model import mass_matrix

    th = np.linspace(-np.pi / 2, np.pi / 2, 2001)  # includes 0 and +-pi/2
    M = np.array([mass_matrix(p, t) for t in th])
    return np.abs(M[:, 0, 0] + M[:, 0, 1]), M[:, 1, 1] + M[:, 0, 1]


@pytest.mark.parametrize("robot", [REF, P.as_built(REF)], ids=["rigid", "rotors"])
def test_theorem1_rho_bounds_the_step1_coupling_from_the_mass_matrix(robot):
    from mwip.control.dsc import theorem1_rho

    num, den = _coupling_on_grid(robot)
    rho = theorem1_rho(robot)
    # The proof's bound: sup |m11 + Mc12| / inf (m22 + Mc12), and so >= sup |c(theta)|.
    assert rho == pytest.approx(num.max() / den.min(), rel=1e-12)
    assert rho >= np.max(num / den)


def test_theorem1_rho_is_the_papers_without_rotors_and_design_uses_the_rotors():
    from mwip.control import stability_margins
    from mwip.control.dsc import theorem1_rho
    from mwip.design import design_report

    assert theorem1_rho(REF) == (REF.m11 + REF.m12) / REF.m22  # bit for bit
    rot = P.as_built(REF)
    assert rot.m12c < 0 and theorem1_rho(rot) != theorem1_rho(REF)
    # The verdict's a1..a6 are the rotor-coupled nominal's (gamma itself is the yaw
    # channel's a6 for the paper's gains, which the rotors do not change).
    report = design_report(P, controllers=(), headroom=False)
    detail = report.get("theorem1_gamma", "dsc").detail
    a1_rot, a1_rigid = stability_margins(rot).a1, stability_margins(REF).a1
    assert f"a1..a6 = {a1_rot:.4g}," in detail and f"{a1_rot:.4g}" != f"{a1_rigid:.4g}"
