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
