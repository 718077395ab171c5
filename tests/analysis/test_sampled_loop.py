"""The linear sampled-data loop analysis agrees with the simulator and explains the LQR chatter."""

import numpy as np
import pytest

from mwip import CASES, RobotParams, simulate
from mwip.control import LQR, StateFeedback, linearize, sampled_loop_eigenvalues
from mwip.sim.scenario import SensorModel


def test_exact_rates_match_zoh_discretisation_of_the_lqr_model():
    """Without encoder lag the loop is Phi + Gamma K on the LQR state (plus 2 integrators)."""
    import scipy.linalg

    p = RobotParams.reference()
    c = LQR.paper()
    lm = linearize(p)
    E = scipy.linalg.expm(np.block([[lm.A, lm.B], [np.zeros((2, 6))]]) * c.sampling_period)
    closed = E[:4, :4] + E[:4, 4:] @ c.gain
    want = np.sort_complex(np.concatenate([np.linalg.eigvals(closed), [1.0, 1.0]]))
    got = np.sort_complex(sampled_loop_eigenvalues(p, c, differenced_encoders=False))
    np.testing.assert_allclose(got, want, atol=1e-9)


def test_printed_lqr_is_unstable_with_differenced_encoders():
    p = RobotParams.reference()
    radius = np.abs(sampled_loop_eigenvalues(p, LQR.paper()))
    assert radius[0] == pytest.approx(2.9149, abs=1e-3)
    exact = np.abs(sampled_loop_eigenvalues(p, LQR.paper(), differenced_encoders=False))
    assert exact[0] == pytest.approx(1.0, abs=1e-12)  # the wheel-angle integrator
    assert exact[2] < 0.98  # every other mode decays


def test_continuous_lqr_gain_is_not_realisable_at_5_ms():
    p = RobotParams.reference()
    exact = np.abs(sampled_loop_eigenvalues(p, LQR.design(discrete=False),
                                            differenced_encoders=False))  # fmt: skip
    assert exact[0] == pytest.approx(1.3895, abs=1e-3)


@pytest.mark.parametrize(("case", "controller", "unstable"), [
    ("case0", LQR.paper(), True),
    ("case0", LQR.design(), True),
    ("case1", LQR.design(), False),
    ("case1", LQR.paper(), True),
])  # fmt: skip
def test_linear_prediction_matches_simulated_chatter(case, controller, unstable):
    """Spectral radius > 1 predicts the limit cycle at the torque limit in simulation."""
    plant = CASES[case].plant
    radius = np.abs(sampled_loop_eigenvalues(plant, controller))[0]
    assert (radius > 1.0 + 1e-6) == unstable
    sensors = SensorModel(tilt_noise=0.0, gyro_noise=0.0, encoder_cpr=1 << 20)
    r = simulate(controller, params=plant, sensors=sensors, duration=3.0,
                 initial_state=(0, 0.02, 0, 0, 0, 0))  # fmt: skip
    at_limit = np.mean(np.any(np.abs(r.torque) >= 1.5 - 1e-9, axis=1))
    if unstable:
        assert at_limit > 0.3
    else:
        assert at_limit == 0.0 and abs(r.theta[-1]) < 1e-3


def test_requires_linear_feedback():
    with pytest.raises(AttributeError):
        sampled_loop_eigenvalues(RobotParams.reference(), object())
    K = np.zeros((2, 5))
    eig = sampled_loop_eigenvalues(RobotParams.reference(), StateFeedback(K))
    assert np.abs(eig[0]) > 1.0  # open loop: the pendulum is unstable


@pytest.mark.parametrize("controller", [LQR.design(), LQR.paper()], ids=["designed", "paper"])
def test_zero_delay_is_unchanged_and_delay_predicts_simulated_stability(controller):
    p = RobotParams.reference()
    base = sampled_loop_eigenvalues(p, controller, differenced_encoders=False)
    zero = sampled_loop_eigenvalues(p, controller, differenced_encoders=False,
                                    actuation_delay=0.0)  # fmt: skip
    np.testing.assert_array_equal(base, zero)
    radii = []
    for delay in (0.0, 0.001, 0.002, 0.003, 0.004, 0.005):
        eig = sampled_loop_eigenvalues(p, controller, differenced_encoders=False,
                                       actuation_delay=delay)  # fmt: skip
        rest = eig[np.abs(eig - 1.0) > 1e-9]
        radius = float(np.max(np.abs(rest)))
        radii.append(radius)
        r = simulate(controller, sensors=SensorModel.ideal(), actuation_delay=delay,
                     duration=3.0, initial_state=(0, 0.02, 0, 0, 0, 0))  # fmt: skip
        settled = abs(r.theta[-1]) < 1e-6 and not r.saturated
        assert settled == (radius < 1.0), (delay, radius, r.theta[-1])
    # A whole period of delay costs the stability margin of both gains.
    assert radii[-1] > 1.0 > radii[0]
    assert radii[1] < 1.0


@pytest.mark.parametrize("weight", [400.0, 4000.0])
def test_a_delay_of_several_periods_predicts_simulated_stability(weight):
    """Softer gains survive longer delays: the linearised loop with the torques on their
    way as states says which delays the simulated loop (ideal sensors) survives."""
    p = RobotParams.reference()
    controller = LQR.design(R=weight * np.eye(2))
    radii = []
    for delay in (0.005, 0.007, 0.012, 0.02, 0.04):
        eig = sampled_loop_eigenvalues(p, controller, differenced_encoders=False,
                                       actuation_delay=delay)  # fmt: skip
        radius = float(np.max(np.abs(eig[np.abs(eig - 1.0) > 1e-9])))
        radii.append(radius)
        r = simulate(controller, sensors=SensorModel.ideal(), actuation_delay=delay,
                     duration=3.0, initial_state=(0, 0.02, 0, 0, 0, 0))  # fmt: skip
        settled = abs(r.theta[-1]) < 1e-6 and not r.saturated
        assert settled == (radius < 1.0), (delay, radius, r.theta[-1])
    assert radii[0] < 1.0 < radii[-1]


def test_a_negative_delay_is_rejected():
    with pytest.raises(ValueError, match="actuation_delay = -0.001"):
        sampled_loop_eigenvalues(RobotParams.reference(), LQR.paper(), actuation_delay=-0.001)
