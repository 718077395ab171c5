"""The sampled-data simulator: input validation, determinism, falls, the Python controller
path, disturbance sampling, and the slope model's straight-uphill form."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mwip.control import LQR, StateFeedback, ZeroController
from mwip.plant import model
from mwip.plant.params import RobotParams
from mwip.sim.inputs import disturbance_table
from mwip.sim.loop import simulate
from mwip.sim.scenario import Pulse, Scenario, SensorModel

REF = RobotParams.reference()


# --- validation ----------------------------------------------------------------------


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("slope", math.nan), ("slope", math.pi / 2), ("slope", -2.0), ("slope", "0.1"),
        ("duration", 0.0), ("duration", -1.0), ("duration", math.inf), ("duration", None),
        ("sampling_period", 0.0), ("sampling_period", math.nan), ("sampling_period", True),
        ("substep", -1e-3), ("substep", math.inf),
        ("torque_limit", 0.0), ("torque_limit", -1.0), ("torque_limit", math.nan),
        ("fall_angle", 0.0), ("fall_angle", 3.5), ("fall_angle", math.nan),
    ],
)  # fmt: skip
def test_scenario_rejects_bad_numbers_naming_field_and_value(field, value):
    with pytest.raises(ValueError) as excinfo:
        Scenario(**{field: value})
    message = str(excinfo.value)
    assert f"Scenario.{field}" in message
    assert repr(value) in message


def test_scenario_accepts_the_boundaries():
    sc = Scenario(fall_angle=math.pi, torque_limit=math.inf, slope=-1.5)
    assert sc.fall_angle == math.pi and sc.torque_limit == math.inf


def test_scenario_substep_must_divide_the_period():
    with pytest.raises(ValueError, match=r"Scenario.substep = 0.002: must divide") as excinfo:
        Scenario(sampling_period=0.005, substep=0.002)
    assert "0.005" in str(excinfo.value)
    with pytest.raises(ValueError, match="Scenario.substep = 0.01"):
        Scenario(sampling_period=0.005, substep=0.01)
    assert Scenario(sampling_period=0.005, substep=0.0005).n_substeps == 10


@pytest.mark.parametrize(
    "state",
    [(0.0, 0.1, 0.0), (0.0,) * 7, (0.0, math.nan, 0.0, 0.0, 0.0, 0.0), (0.0,) * 9],
    ids=["3", "7", "nan", "9"],
)
def test_scenario_initial_state(state):
    with pytest.raises(ValueError) as excinfo:
        Scenario(initial_state=state)
    assert "Scenario.initial_state" in str(excinfo.value)
    assert repr(state) in str(excinfo.value)


def test_scenario_other_fields():
    with pytest.raises(ValueError, match="Scenario.params must be a RobotParams, got dict"):
        Scenario(params={"mb": 1.0})
    with pytest.raises(ValueError, match="Scenario.sensors must be a SensorModel, got str"):
        Scenario(sensors="ideal")
    with pytest.raises(ValueError, match="Scenario.disturbance .* item of type tuple"):
        Scenario(disturbance=[(0.0, 1.0, (0.0, 0.0, 0.0))])
    with pytest.raises(ValueError, match=r"Scenario.seed = 1.5: must be a whole number"):
        Scenario(seed=1.5)
    with pytest.raises(ValueError, match=r"Scenario has no field\(s\) \['durations'\]"):
        Scenario().replace(durations=1.0)


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("tilt_noise", -0.1), ("tilt_noise", math.nan), ("tilt_noise", math.inf),
        ("gyro_noise", -1e-3), ("gyro_noise", "0.01"),
        ("encoder_cpr", -1), ("encoder_cpr", 10.5), ("encoder_cpr", True),
    ],
)  # fmt: skip
def test_sensor_model_rejects_bad_values(field, value):
    with pytest.raises(ValueError) as excinfo:
        SensorModel(**{field: value})
    assert f"SensorModel.{field}" in str(excinfo.value)
    assert repr(value) in str(excinfo.value)


def test_pulse_validation():
    with pytest.raises(ValueError, match="Pulse.torque"):
        Pulse(0.0, 1.0, (0.0, 1.0))
    with pytest.raises(ValueError, match=r"Pulse.stop = 0.5: must be >= start = 1.0"):
        Pulse(1.0, 0.5, (0.0, 0.0, 0.0))


# --- determinism -----------------------------------------------------------------------


def _noisy_scenario(**changes):
    base = Scenario(
        params=REF, initial_state=(0.0, 0.08, 0.05, 0.0, 0.0, 0.0), duration=2.0,
        sensors=SensorModel(tilt_noise=0.004, gyro_noise=0.02, encoder_cpr=512),
        disturbance=(Pulse(0.5, 0.7, (0.0, 0.05, 0.01)),), seed=7,
    )  # fmt: skip
    return base.replace(**changes) if changes else base


def _arrays(res):
    return (res.time, res.state, res.measurement, res.torque)


def test_same_seed_same_run_bit_for_bit():
    lqr = LQR.paper()
    a = simulate(lqr, _noisy_scenario())
    b = simulate(lqr, _noisy_scenario())
    assert a.status == "completed"
    for x, y in zip(_arrays(a), _arrays(b), strict=True):
        np.testing.assert_array_equal(x, y)


def test_different_seed_different_run():
    lqr = LQR.paper()
    a = simulate(lqr, _noisy_scenario())
    b = simulate(lqr, _noisy_scenario(seed=8))
    assert a.time.shape == b.time.shape
    assert not np.array_equal(a.measurement, b.measurement)
    assert np.max(np.abs(a.state[:, 1] - b.state[:, 1])) > 1e-5
    # The noise seed is the only difference: the encoder-only channels (yaw, yaw rate)
    # of the first measurement carry no noise and agree.
    np.testing.assert_array_equal(a.measurement[0, 3:], b.measurement[0, 3:])


# --- falls -----------------------------------------------------------------------------


def test_falling_robot_is_a_result_not_an_exception():
    sc = Scenario(params=REF, initial_state=(0.0, 0.05, 0.0, 0.0, 0.0, 0.0), duration=5.0)
    res = simulate(ZeroController(), sc)
    assert res.status == "fell"
    assert res.fell and not res.success
    assert "fell" in res.message and "60.0 deg" in res.message
    n = res.torque.shape[0]
    assert n < sc.n_steps
    assert res.state.shape == (n + 1, 8) and res.time.shape == (n + 1,)
    assert abs(res.theta[-1]) > sc.fall_angle
    assert np.all(np.abs(res.theta[:-1]) <= sc.fall_angle)
    assert f"t = {n * sc.sampling_period:.3f} s" in res.message
    assert np.all(np.isfinite(res.state))


# --- Python controllers ------------------------------------------------------------------


class PythonStateFeedback:
    """torque = K y in plain Python, saturated like StateFeedback."""

    def __init__(self, K, torque_limit=1.5):
        self.K = np.asarray(K, dtype=np.float64)
        self.limit = float(torque_limit)

    def reset(self, y0):
        return ()

    def step(self, memory, y):
        out = []
        for row in self.K:
            u = 0.0
            for k_j, y_j in zip(row, y, strict=True):
                u += float(k_j) * float(y_j)
            out.append(min(max(u, -self.limit), self.limit))
        return np.array(out), memory


@pytest.mark.parametrize("slope", (0.0, math.radians(5.0)), ids=("flat", "slope5deg"))
def test_python_controller_reproduces_compiled_state_feedback(slope):
    rng = np.random.default_rng(3)
    K = LQR.paper().K + 0.05 * rng.standard_normal((2, 5))
    compiled = StateFeedback(K, torque_limit=1.2)
    python = PythonStateFeedback(K, torque_limit=1.2)
    sc = _noisy_scenario(slope=slope, initial_state=(0.0, 0.15, 0.1, 0.0, 0.0, 0.5))
    a = simulate(compiled, sc)
    b = simulate(python, sc)
    assert a.status == b.status == "completed"
    assert np.any(np.abs(a.torque) == 1.2)  # the controller's clipping is exercised
    for x, y in zip(_arrays(a), _arrays(b), strict=True):
        np.testing.assert_array_equal(x, y)


def test_controller_without_step_is_rejected():
    class NoStep:
        def reset(self, y0):
            return None

    with pytest.raises(TypeError, match="no step"):
        simulate(NoStep(), Scenario(duration=0.01))


# --- disturbance sampling ------------------------------------------------------------


@pytest.mark.parametrize(
    ("substep", "period", "start", "stop"),
    [(1e-3, 5e-3, 0.052, 0.153), (3e-4, 1.5e-3, 0.0015, 0.0069)],
)
def test_pulse_edges_on_substep_boundaries(substep, period, start, stop):
    """An edge written on a substep boundary switches exactly there, whichever way k*h
    rounds (52 * 0.001 > 0.052; 5 * 0.0003 < 0.0015)."""
    sc = Scenario(
        duration=0.2, sampling_period=period, substep=substep,
        disturbance=(Pulse(start, stop, (1.0, 2.0, 3.0)),),
    )  # fmt: skip
    D = disturbance_table(sc)
    k_on = round(start / substep)
    k_off = round(stop / substep)
    on = np.zeros(D.shape[0], dtype=bool)
    on[k_on:k_off] = True
    # All three stages (start, middle, end) of a substep are on exactly when it is inside.
    for stage in range(3):
        np.testing.assert_array_equal(D[:, 3 * stage] == 1.0, on)
        np.testing.assert_array_equal(D[:, 3 * stage + 2], 3.0 * on)


# --- the slope's straight-uphill form ----------------------------------------------


@pytest.mark.parametrize("slope", (math.radians(5.0), math.radians(15.0), math.radians(-8.0)))
def test_straight_uphill_is_flat_model_in_plane_coordinates(slope):
    """Facing straight up the slope (alpha = 0) with no yaw rate, delta = slope and
    delta' = 0, so q_n = q + [slope, slope, 0] and q_n' = q'. The robot is then the flat
    model at the plane pitch phi = theta + slope (M(phi), N(phi) and F of (4)) with its
    gravity split along the plane: the constant -(mb + 2 mw) g r sin(slope) on the psi row,
    and the body torque Gb sin(phi - slope) = Gb sin(theta) about the true vertical in
    place of the flat Gb sin(phi)."""
    rng = np.random.default_rng(17)
    p = REF
    for _ in range(30):
        theta = rng.uniform(-1.0, 1.0)
        psi_dot, theta_dot = rng.uniform(-6, 6, 2)
        torque = rng.uniform(-1.5, 1.5, 2)
        tau = rng.uniform(-0.3, 0.3, 3)
        state = np.array([0.3, theta, 0.0, psi_dot, theta_dot, 0.0, 0.1, 0.0])
        q_dot = state[3:6]
        phi = theta + slope
        rhs = (
            model.input_matrix(p) @ torque + tau
            - model.bias_vector(p, phi, q_dot) - model.friction_vector(p, q_dot)
            + np.array([-p.total_mass * p.g * p.r * math.sin(slope),
                        p.Gb * (math.sin(theta) - math.sin(phi)), 0.0])
        )  # fmt: skip
        expected = np.linalg.solve(model.mass_matrix(p, phi), rhs)
        got = model.state_derivative(p, state, torque, tau_ext=tau, slope=slope)
        np.testing.assert_allclose(
            got[3:6], expected, rtol=1e-12, atol=1e-12 * np.abs(expected).max()
        )
        np.testing.assert_array_equal(got[:3], q_dot)
        assert got[6] == pytest.approx(p.r * psi_dot, rel=1e-15)
        assert got[7] == 0.0


def test_straight_uphill_slope_constant_at_rest():
    """At rest with the body on the gravity vertical (theta = 0) facing uphill, the only
    generalised force is the along-slope pull -(mb + 2 mw) g r sin(slope) on the psi row:
    accelerations M(slope)^-1 [-(mb + 2 mw) g r sin(slope), 0, 0], and the robot
    accelerates downhill."""
    slope = math.radians(5.0)
    p = REF
    got = model.state_derivative(p, np.zeros(8), (0.0, 0.0), slope=slope)
    pull = -p.total_mass * p.g * p.r * math.sin(slope)
    expected = np.linalg.solve(model.mass_matrix(p, slope), [pull, 0.0, 0.0])
    np.testing.assert_allclose(got[3:6], expected, rtol=1e-13, atol=0)
    assert got[3] < 0.0 and got[4] > 0.0  # wheels roll back, body pitches forward
    # Flat ground: the same state is an equilibrium.
    np.testing.assert_array_equal(model.state_derivative(p, np.zeros(8), (0.0, 0.0)), 0.0)


def test_controller_and_scenario_sampling_periods_must_agree():
    from mwip.control import DSCNDO

    with pytest.raises(ValueError, match="built for a sampling period of 0.01 s but the scenario"):
        simulate(DSCNDO(sampling_period=0.01), duration=0.1)
    r = simulate(DSCNDO(sampling_period=0.01), duration=0.1, sampling_period=0.01, substep=0.002)
    assert r.success and r.torque.shape == (10, 2)
