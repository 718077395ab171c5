"""Accelerometer, gyro and encoder models (docs/imu.md).

- At rest (accelerations zero) on a slope at any heading the accelerometer reads exactly
  g times the body components of the upward vertical, from rotation matrices built here,
  and atan2(-f_x, f_z) is the tilt theta; also at the robot's true static equilibrium.
- Prescribed motions with known specific force: constant forward acceleration, pure
  spin, driving a circle, spinning while tilted.
- Along a simulated motion on a slope (RK4 of the model), the specific force and the
  body rates equal fourth-order second and first differences of the IMU point's
  position and of the body's rotation matrix.
- Noise, bias and bias random walk statistics; encoder resolution and quantisation.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.optimize

from mwip.errors import ParameterError
from mwip.plant import _kernels as kernels
from mwip.plant import model
from mwip.plant.params import RobotParams
from mwip.plant.sensors import (
    IMUParams,
    body_rates,
    encoder_resolution,
    imu_sample,
    quantise,
    specific_force,
)

REF = RobotParams.reference()
P = REF.to_array()
G = REF.g
NO_TAU = (0.0, 0.0, 0.0)


def _rot_y(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rot_z(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _body_in_plane(state, slope):
    """Rotation matrix P <- B: columns are B.x, B.y, B.z in plane coordinates."""
    delta = model.slope_angles(slope, state[2])[0]
    return _rot_z(state[2]) @ _rot_y(state[1] + delta)


def _up_in_plane(slope):
    """E.z in plane coordinates: P is E turned by -slope about E.y (docs/slope.md)."""
    return np.array([math.sin(slope), 0.0, math.cos(slope)])


@pytest.mark.parametrize("slope_deg", [0.0, 5.0, 15.0, -20.0])
def test_at_rest_reads_gravity_components(slope_deg):
    slope = math.radians(slope_deg)
    rng = np.random.default_rng(int(slope_deg) + 100)
    for _ in range(50):
        s = np.zeros(8)
        s[:3] = rng.uniform(-1.2, 1.2), rng.uniform(-1.0, 1.0), rng.uniform(-math.pi, math.pi)
        s[6:] = rng.uniform(-3, 3, 2)
        pos = rng.uniform(-0.2, 0.2, 3)
        f = np.array(kernels.specific_force(P, slope, s, 0.0, 0.0, 0.0, *pos))
        expected = G * _body_in_plane(s, slope).T @ _up_in_plane(slope)
        np.testing.assert_allclose(f, expected, rtol=0, atol=1e-14 * G)
        # The tilt convention is the accelerometer's pitch angle at rest.
        assert math.atan2(-f[0], f[2]) == pytest.approx(s[1], abs=1e-14)


@pytest.mark.parametrize("heading", [0.0, 0.7, 2.5])
def test_static_equilibrium_on_slope(heading):
    """The robot standing still on a 10 deg slope (tilt and torques that zero all three
    accelerations): the model-based reading is g in body components."""
    slope = math.radians(10.0)
    robot = REF.replace(rotor_inertia=1.5e-6, gear_ratio=30.0)

    def acc(x):
        s = np.array([0.0, x[0], heading, 0.0, 0.0, 0.0])
        return model.state_derivative(robot, s, x[1:], slope=slope)[3:6]

    sol = scipy.optimize.fsolve(acc, [0.0, 0.5, 0.5], xtol=1e-12)
    assert np.max(np.abs(acc(sol))) < 1e-10
    s = np.array([0.0, sol[0], heading, 0.0, 0.0, 0.0, 0.0, 0.0])
    pos = (0.01, -0.02, 0.12)
    f = specific_force(robot, s, sol[1:], slope=slope, position=pos)
    expected = G * _body_in_plane(s, slope).T @ _up_in_plane(slope)
    np.testing.assert_allclose(f, expected, atol=1e-9)
    assert abs(sol[0]) > 0.01  # it leans into the slope: the test is not at theta = 0


def test_prescribed_motions():
    r = REF.r
    pos = (0.03, -0.02, 0.1)
    # Constant forward acceleration a, upright, no rotation: f = (a, 0, g) anywhere.
    a = 1.7
    s = np.zeros(8)
    f = kernels.specific_force(P, 0.0, s, a / r, 0.0, 0.0, *pos)
    np.testing.assert_allclose(f, (a, 0.0, G), atol=1e-14)
    # Pure spin at yaw rate W (wheels opposite, psi' = 0), upright: centripetal toward
    # the spin axis, -W^2 times the horizontal offset.
    W = 4.0
    s = np.zeros(8)
    s[5] = W
    f = kernels.specific_force(P, 0.0, s, 0.0, 0.0, 0.0, *pos)
    np.testing.assert_allclose(f, (-W * W * pos[0], -W * W * pos[1], G), atol=1e-13)
    # Driving a circle at speed v and yaw rate W, IMU on the axle: v W to the left.
    v = 0.8
    s = np.zeros(8)
    s[3] = v / r
    s[5] = W
    f = kernels.specific_force(P, 0.0, s, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    np.testing.assert_allclose(f, (0.0, v * W, G), atol=1e-14)
    # Spinning at a fixed tilt phi0, IMU up the body axis at h: the point circles with
    # radius h sin(phi0); f = R_B^T ((-W^2 h sin phi0, 0, 0) + g E.z).
    phi0, h = 0.3, 0.12
    s = np.zeros(8)
    s[1] = phi0
    s[5] = W
    f = kernels.specific_force(P, 0.0, s, 0.0, 0.0, 0.0, 0.0, 0.0, h)
    c, sn = math.cos(phi0), math.sin(phi0)
    ac = -W * W * h * sn
    np.testing.assert_allclose(f, (ac * c - G * sn, 0.0, ac * sn + G * c), atol=1e-13)
    # Pitching at constant rate p about the axle, upright at this instant: the point at
    # h feels -p^2 h along the body axis (centripetal), nothing else.
    p = 3.0
    s = np.zeros(8)
    s[4] = p  # psi' = 0: the axle stays put
    f = kernels.specific_force(P, 0.0, s, 0.0, 0.0, 0.0, 0.0, 0.0, h)
    np.testing.assert_allclose(f, (0.0, 0.0, G - p * p * h), atol=1e-13)


@pytest.mark.parametrize("slope_deg", [0.0, 12.0])
def test_matches_differentiated_trajectory(slope_deg):
    """Second differences of the IMU point's position along an RK4 run of the model
    (large tilt, yaw, torque, rotors) give the specific force; first differences of the
    body rotation give the gyro rates."""
    slope = math.radians(slope_deg)
    robot = REF.replace(rotor_inertia=1.5e-6, gear_ratio=30.0)
    Pr = robot.to_array()
    torque = (0.25, -0.1)
    pos = np.array([0.02, 0.015, 0.11])
    h = 2e-4
    s = (0.0, 0.5, 0.4, 3.0, -2.0, 5.0, 0.0, 0.0)
    states = [s]
    for _ in range(600):
        s = kernels.rk4_step(Pr, slope, s, torque[0], torque[1], NO_TAU, NO_TAU, NO_TAU, h)
        states.append(s)
    states = np.array(states)

    def point(st):
        return np.array([st[6], st[7], 0.0]) + _body_in_plane(st, slope) @ pos

    worst_f = worst_w = 0.0
    for k in range(2, len(states) - 2, 25):
        st = states[k]
        p = [point(states[k + j]) for j in (-2, -1, 0, 1, 2)]
        a = (-p[0] + 16 * p[1] - 30 * p[2] + 16 * p[3] - p[4]) / (12 * h**2)  # O(h^4)
        R = _body_in_plane(st, slope)
        expected = R.T @ (a + G * _up_in_plane(slope))
        got = specific_force(robot, st, torque, slope=slope, position=pos)
        worst_f = max(worst_f, np.max(np.abs(got - expected)))
        Rs = [_body_in_plane(states[k + j], slope) for j in (-2, -1, 1, 2)]
        dR = (Rs[0] - 8 * Rs[1] + 8 * Rs[2] - Rs[3]) / (12 * h)
        Wm = R.T @ dR
        expected_w = np.array([Wm[2, 1], Wm[0, 2], Wm[1, 0]])
        worst_w = max(worst_w, np.max(np.abs(body_rates(st, slope=slope) - expected_w)))
    assert np.max(np.abs(states[:, 4])) > 1.5 and np.max(np.abs(states[:, 5])) > 3.0
    print(f"worst specific force error {worst_f:.3g} m/s^2, body rate error {worst_w:.3g} rad/s")
    assert worst_f < 1e-6 * G
    assert worst_w < 1e-9


def test_noise_bias_and_random_walk_statistics():
    imu = IMUParams(accel_noise=0.05, accel_bias=(0.1, -0.2, 0.3), gyro_noise=0.01,
                    gyro_bias=(0.0, 0.02, 0.0), gyro_bias_walk=0.003)  # fmt: skip
    rng = np.random.default_rng(0)
    n = 4000
    Ts = 0.005
    f = np.array([0.0, 0.0, G])
    w = np.array([0.0, 1.0, 0.0])
    bias = np.array(imu.gyro_bias)
    accs, gyros, biases = [], [], []
    for _ in range(n):
        acc, gyro, nxt = imu_sample(imu, Ts, f, w, bias, rng.standard_normal(9))
        accs.append(acc)
        gyros.append(gyro - w - bias)  # the white part
        biases.append(nxt - bias)
        bias = nxt
    accs, gyros, biases = np.array(accs), np.array(gyros), np.array(biases)
    np.testing.assert_allclose(accs.mean(axis=0), f + imu.accel_bias, atol=4 * 0.05 / math.sqrt(n))
    np.testing.assert_allclose(accs.std(axis=0), 0.05, rtol=0.05)
    np.testing.assert_allclose(gyros.std(axis=0), 0.01, rtol=0.05)
    np.testing.assert_allclose(biases.std(axis=0), 0.003 * math.sqrt(Ts), rtol=0.05)
    # Without errors the reading is the truth, bit for bit.
    acc, gyro, nxt = imu_sample(IMUParams(), Ts, f, w, (0, 0, 0), rng.standard_normal(9))
    assert np.array_equal(acc, f) and np.array_equal(gyro, w) and not np.any(nxt)


def test_encoder_resolution_and_quantisation():
    assert encoder_resolution(64, gear_ratio=30.0) == pytest.approx(2 * math.pi / 1920, rel=1e-15)
    assert encoder_resolution(360, on_motor_shaft=False) == 2 * math.pi / 360
    res = 2 * math.pi / 360
    np.testing.assert_array_equal(quantise([0.5 * res, -0.5 * res, 3.2 * res], res),
                                  [0.0, -res, 3 * res])  # fmt: skip
    np.testing.assert_array_equal(quantise([0.123], 0.0), [0.123])
    with pytest.raises(ParameterError, match="counts_per_rev = 0: must be a whole number >= 1"):
        encoder_resolution(0)


def test_imu_params_validation():
    with pytest.raises(ParameterError, match=r"IMUParams.position = \(0.1, 0.2\): must be 3"):
        IMUParams(position=(0.1, 0.2))
    with pytest.raises(
        ParameterError, match="IMUParams.gyro_noise = -0.1: must be a finite value >= 0"
    ):
        IMUParams(gyro_noise=-0.1)
    with pytest.raises(
        ParameterError, match=r"IMUParams.accel_bias\[2\] = nan: must be a finite value"
    ):
        IMUParams(accel_bias=(0, 0, math.nan))
