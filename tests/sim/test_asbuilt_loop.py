"""The robot as built in the compiled loop: DC motors (voltage drive), IMU and estimators.

- Defaults untouched: torque mode and today's tilt sensor are the old loop, bit for bit
  (the reproduction numbers in test_experiments.py check it too).
- Energy with motors in the loop: electrical energy in = copper loss + friction +
  mechanical work on the wheels (+ magnetic energy with inductance), and the mechanical
  work equals the robot's energy change (model.energy, rotor terms included).
- The accelerometer reads exactly the g components at rest on a slope, in the loop.
- Estimators in the loop converge (tilt, gyro bias, wheel rates).
- Seeds, windows and the Python loop give bit-identical runs.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.optimize

import mwip
from _loop_helpers import PyWrap
from mwip.control import DSCNDO, ZeroController
from mwip.control.motor_drive import VoltageDrive
from mwip.errors import ParameterError
from mwip.plant import model
from mwip.plant.motor import MotorParams
from mwip.plant.robots import get_robot
from mwip.plant.sensors import IMUParams
from mwip.sim import inputs
from mwip.sim.inputs import loop_inputs
from mwip.sim.loop import simulate
from mwip.sim.scenario import EstimatorModel, Scenario, SensorModel

ROBOT = get_robot("reference-gearmotor")
CASE = mwip.CASES["case0"]


def _asbuilt(duration=2.0, **changes):
    plant = ROBOT.params
    sc = (
        mwip.paper_protocol()
        .scenario(CASE)
        .replace(
            params=plant,
            duration=duration,
            motor=ROBOT.motor,
            imu=ROBOT.imu,
            estimator=EstimatorModel(tilt="kalman"),
            sensors=SensorModel(encoder_cpr=ROBOT.encoder_cpr, encoder_on_motor_shaft=True),
        )
    )
    return sc.replace(**changes)


def _controller(sc):
    return VoltageDrive(DSCNDO(sc.params, sampling_period=sc.sampling_period), ROBOT.motor)


def test_defaults_are_todays_loop():
    sc = Scenario(duration=0.5)
    L = loop_inputs(sc)
    assert not L.act.any() and not L.sense.any()
    assert L.aux.shape[0] == 0 and L.imu_noise.shape[0] == 0
    assert L.enc_res == 2.0 * math.pi / 1024
    r = simulate(DSCNDO(sc.params), sc)
    assert r.aux == {}
    # Rotor inertia zero and N = 1 with motor-shaft encoders is the wheel encoder.
    same = sc.replace(sensors=SensorModel(encoder_on_motor_shaft=True))
    r2 = simulate(DSCNDO(sc.params), same)
    np.testing.assert_array_equal(r.state, r2.state)


def _ideal_motor(**kw):
    base = dict(supply_voltage=12.0, resistance=2.0, torque_constant=0.011,
                back_emf_constant=0.011)  # fmt: skip
    base.update(kw)
    return MotorParams(**base)


@pytest.mark.parametrize(
    "motor, slope_deg",
    [
        (_ideal_motor(), 0.0),
        (_ideal_motor(coulomb_friction=0.002, coulomb_speed=5.0), 5.0),
        (_ideal_motor(inductance=2e-4, coulomb_friction=0.002), -3.0),
    ],
    ids=["ideal", "friction-slope", "inductance"],
)
def test_energy_balance_with_motors(motor, slope_deg):
    """Over 1 s of balancing with a push: electrical in = copper + friction + mechanical
    (+ 1/2 L i^2), and mechanical work = the robot's energy change (Dw = Db = 0, so the
    only losses are the motors')."""
    robot = ROBOT.params.replace(Dw=0.0, Db=0.0)
    sc = Scenario(
        params=robot, slope=math.radians(slope_deg), duration=1.0, motor=motor,
        sensors=SensorModel.ideal(), torque_limit=1.0,
        # the current's time constant L/R = 0.1 ms must be resolved by RK4
        substep=0.00001 if motor.inductance > 0 else 0.0001,
        initial_state=(0.0, 0.05, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
    )  # fmt: skip
    r = simulate(VoltageDrive(DSCNDO(robot), motor), sc)
    assert r.success
    e_el, e_cu, e_fr, e_me = r.aux["final_energies"]
    assert e_cu > 0.01 and e_me != 0.0
    magnetic = 0.0  # 1/2 L i^2 at the end (the currents start at 0)
    if motor.inductance > 0:
        magnetic = 0.5 * motor.inductance * float(np.sum(r.aux["final_currents"] ** 2))
        assert magnetic > 1e-7
    resid = e_el - (e_cu + e_fr + e_me)
    assert abs(resid - magnetic) <= 1e-7 * e_el
    de = model.energy(robot, r.state[-1], slope=sc.slope) - model.energy(
        robot, r.state[0], slope=sc.slope
    )
    assert abs(e_me - de) < 1e-6 * (abs(e_me) + abs(de)) + 1e-9


def _equilibrium(robot, slope):
    def acc(x):
        s = np.array([0.0, x[0], 0.0, 0.0, 0.0, 0.0])
        return model.state_derivative(robot, s, x[1:], slope=slope)[3:6]

    sol = scipy.optimize.fsolve(acc, [0.0, 0.5, 0.5], xtol=1e-13)
    assert np.max(np.abs(acc(sol))) < 1e-10
    return sol


class Hold:
    """Holds a constant torque."""

    def __init__(self, u):
        self.u = np.array(u)

    def reset(self, y0):
        return None

    def step(self, memory, y):
        return self.u, memory


@pytest.mark.parametrize("slope_deg", [8.0, -12.0])
def test_accelerometer_reads_g_at_rest_on_slope_in_the_loop(slope_deg):
    slope = math.radians(slope_deg)
    robot = ROBOT.params
    th, ur, ul = _equilibrium(robot, slope)
    pos = (0.01, -0.02, 0.12)
    sc = Scenario(params=robot, slope=slope, duration=0.2, sensors=SensorModel.ideal(),
                  initial_state=(0.0, th, 0.0, 0.0, 0.0, 0.0), imu=IMUParams(position=pos),
                  estimator=EstimatorModel(tilt="complementary"))  # fmt: skip
    r = simulate(Hold((ur, ul)), sc)
    phi = th + model.slope_angles(slope, 0.0)[0]  # plane pitch (docs/slope.md)
    up_plane = np.array([math.sin(slope), 0.0, math.cos(slope)])
    c, s = math.cos(phi), math.sin(phi)
    body_in_plane = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    expected = robot.g * body_in_plane.T @ up_plane
    acc = np.stack([r.aux["accel_x"], r.aux["accel_y"], r.aux["accel_z"]], axis=1)
    # Sample 0 sees no torque yet (the loop starts with none); from sample 1 at rest.
    np.testing.assert_allclose(acc[1:], np.broadcast_to(expected, acc[1:].shape), atol=1e-9)
    assert abs(expected[0]) > 0.1  # not trivially zero
    # The accelerometer's tilt atan2(-f_x, f_z) is the body's angle from the VERTICAL,
    # phi - slope at heading 0 (phi the plane pitch), not theta (measured from the plane's
    # normal).
    np.testing.assert_allclose(np.arctan2(-acc[1:, 0], acc[1:, 2]), phi - slope, atol=1e-12)


def test_estimators_converge_in_the_loop():
    """Kalman tilt on the as-built robot finds the gyro's pitch bias (0.005 rad/s) and
    tracks the tilt; the wheel-speed observer tracks the wheel rate."""
    sc = _asbuilt(duration=20.0)
    r = simulate(_controller(sc), sc)
    assert r.success
    bias_true = ROBOT.imu.gyro_bias[1]
    tail = r.time[:-1] > 15.0
    b = r.aux["gyro_bias_estimate"][tail]
    assert abs(np.mean(b) - bias_true) < 0.3 * bias_true  # the walk moves it ~1e-4/sqrt(s)
    err = r.aux["tilt_estimate"] - r.state[:-1, 1]
    assert np.sqrt(np.mean(err[tail] ** 2)) < math.radians(1.0)
    obs = sc.replace(estimator=EstimatorModel(tilt="kalman", speed="observer"), duration=5.0)
    r2 = simulate(_controller(obs), obs)
    assert r2.success
    wheel_rate = r2.measurement[:, 2] - r2.measurement[:, 1]  # mean encoder rate
    true = r2.state[:-1, 3] - r2.state[:-1, 4]
    assert np.sqrt(np.mean((wheel_rate - true)[50:] ** 2)) < 0.5


def test_voltage_mode_runs_and_records():
    sc = _asbuilt(duration=1.0)
    r = simulate(_controller(sc), sc)
    assert r.success
    for name in ("duty_r", "current_r", "bus_voltage", "at_voltage_limit", "tilt_estimate"):
        assert np.all(np.isfinite(r.aux[name])), name
    # The bus sags when the motors draw and rises when they brake (R_s = 0.05 ohm).
    assert np.all(np.abs(r.aux["bus_voltage"] - ROBOT.motor.supply_voltage) < 0.1)
    assert np.min(r.aux["bus_voltage"]) < ROBOT.motor.supply_voltage
    assert r.aux["current_r"][0] == 0.0  # no duty before the first sample
    assert np.all(np.abs(r.aux["current_r"][1:]) > 0)


def test_bit_identical_across_runs_windows_and_loops(monkeypatch):
    sc = _asbuilt(duration=1.0, seed=7)
    a = simulate(_controller(sc), sc)
    b = simulate(_controller(sc), sc)
    monkeypatch.setattr(inputs, "WINDOW_STEPS", 37)
    c = simulate(_controller(sc), sc)
    inner = DSCNDO(sc.params, sampling_period=sc.sampling_period)
    d = simulate(VoltageDrive(PyWrap(inner), ROBOT.motor), sc)
    for other in (b, c, d):
        np.testing.assert_array_equal(a.state, other.state)
        np.testing.assert_array_equal(a.measurement, other.measurement)
        for k in a.aux:
            np.testing.assert_array_equal(a.aux[k], other.aux[k])
    e = simulate(_controller(sc), sc.replace(seed=8))
    assert not np.array_equal(a.state, e.state)


def test_imu_noise_leaves_todays_noise_columns():
    sc = Scenario(duration=0.2, seed=4)
    with_imu = sc.replace(imu=IMUParams(gyro_noise=0.01), estimator=EstimatorModel(tilt="noise"))
    np.testing.assert_array_equal(loop_inputs(sc).noise, loop_inputs(with_imu).noise)
    assert loop_inputs(with_imu).imu_noise.shape == (sc.n_steps, 9)


def test_refusals():
    sc = _asbuilt(duration=0.1)
    with pytest.raises(ParameterError, match="VoltageDrive"):
        simulate(DSCNDO(sc.params), sc)
    with pytest.raises(ParameterError, match="no motor"):
        simulate(VoltageDrive(ZeroController(), ROBOT.motor), Scenario(duration=0.1))
    with pytest.raises(ParameterError, match="needs an imu"):
        Scenario(estimator=EstimatorModel())
    with pytest.raises(ParameterError, match="2.5 L/R"):
        Scenario(motor=_ideal_motor(inductance=1e-4), substep=0.001)
    with pytest.raises(ParameterError, match="EstimatorModel.tilt"):
        EstimatorModel(tilt="magic")
    with pytest.raises(ParameterError, match="time_constant"):
        EstimatorModel(time_constant=-1.0)
    with pytest.raises(ParameterError, match="encoder_on_motor_shaft"):
        SensorModel(encoder_on_motor_shaft=1)
