"""Tilt and wheel-speed estimators on signals with known truth (docs/imu.md, section 5).

- Closed-form truths: a still robot with a biased gyro (the complementary filter settles
  at the known offset tau b, the Kalman filter finds the bias), a wheel at constant
  acceleration (differencing lags Ts/2, the low-pass its known lag, the observer none).
- Recorded signals: a closed-loop DSCNDO run of the reference robot with the paper's
  pushes (ideal sensors), its true states turned into IMU and encoder readings with
  noise, bias and quantisation by mwip.plant.sensors; every estimator is compared with the
  true tilt and wheel rate.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import mwip
from mwip.errors import ParameterError
from mwip.plant import estimators as est
from mwip.plant.sensors import IMUParams, body_rates, imu_sample, quantise, specific_force
from mwip.sim.protocol import make_controller
from mwip.sim.scenario import sample_disturbance

TS = 0.005
G = 9.81


def _rms(e) -> float:
    return float(np.sqrt(np.mean(np.square(e))))


def test_still_robot_with_biased_gyro():
    """Standing still at tilt 0.1 rad (the accelerometer reads gravity only), gyro bias
    0.02 rad/s, no noise: the complementary filter converges to tilt + tau b (its
    closed-form offset for a constant bias), the Kalman filter to the tilt and the bias."""
    n = 8000
    tilt, b, tau = 0.1, 0.02, 0.5
    gyro = np.full(n, b)
    fx = np.full(n, -G * math.sin(tilt))
    fz = np.full(n, G * math.cos(tilt))
    cf = est.complementary_filter(gyro, fx, fz, sampling_period=TS, time_constant=tau,
                                  initial_tilt=0.0)  # fmt: skip
    assert cf[-1] == pytest.approx(tilt + tau * b, abs=1e-12)
    th, bias = est.tilt_kalman(gyro, fx, fz, sampling_period=TS, gyro_noise=1e-3,
                               gyro_bias_walk=1e-4, tilt_noise=0.02, initial_tilt=0.0)  # fmt: skip
    assert abs(th[n // 4] - tilt) > 10 * abs(th[-1] - tilt)  # still converging at 10 s
    assert th[-1] == pytest.approx(tilt, abs=1e-6)
    assert bias[-1] == pytest.approx(b, abs=1e-6)


def test_wheel_at_constant_acceleration():
    """angle = w0 t + a t^2 / 2 read exactly: differencing gives the rate half a sample
    late, the low-pass (c = exp(-Ts/T)) lags a further c / (1 - c) samples, the observer
    converges to the rate itself."""
    w0, acc = 2.0, 3.0
    t = np.arange(2000) * TS
    angle = w0 * t + 0.5 * acc * t**2
    rate = w0 + acc * t
    d = est.wheel_speed_difference(angle, sampling_period=TS)
    np.testing.assert_allclose(d[1:], rate[1:] - acc * TS / 2, rtol=0, atol=1e-9)
    T = 0.02
    lp = est.wheel_speed_lowpass(angle, sampling_period=TS, time_constant=T)
    c = math.exp(-TS / T)
    lag = acc * TS * (0.5 + c / (1 - c))
    assert lp[-1] == pytest.approx(rate[-1] - lag, abs=1e-9)
    ob = est.wheel_speed_observer(angle, sampling_period=TS, resolution=0.0, jerk_density=1e3)
    assert abs(ob[-1] - rate[-1]) < 1e-6
    assert abs(d[-1] - rate[-1]) > 1e-3  # the lag the observer removes


@pytest.fixture(scope="module")
def recording():
    """True states of a closed-loop run and the signals its sensors would give."""
    case = mwip.CASES["case0"]
    protocol = mwip.paper_protocol()
    sc = protocol.scenario(case).replace(sensors=mwip.SensorModel.ideal(), duration=6.0)
    res = mwip.simulate(make_controller("dscndo", case, protocol), sc)
    assert res.success
    n = res.torque.shape[0]
    tau = sample_disturbance(sc.disturbance, res.time[:n])
    pos = (0.0, 0.0, 0.1)
    states = res.state[:n]
    f = np.array([
        specific_force(sc.params, states[k], res.torque[k], tau_ext=tau[k], position=pos)
        for k in range(n)
    ])  # fmt: skip
    w = np.array([body_rates(s) for s in states])
    imu = IMUParams(position=pos, accel_noise=0.04, gyro_noise=1e-3, gyro_bias=(0.0, 0.02, 0.0),
                    gyro_bias_walk=1e-4)  # fmt: skip
    rng = np.random.default_rng(1)
    bias = np.array(imu.gyro_bias)
    acc, gyro, true_bias = np.empty((n, 3)), np.empty((n, 3)), np.empty(n)
    for k in range(n):
        true_bias[k] = bias[1]
        acc[k], gyro[k], bias = imu_sample(imu, TS, f[k], w[k], bias, rng.standard_normal(9))
    k_ = sc.params.b / sc.params.r
    phi = states[:, 0] + k_ * states[:, 2] - states[:, 1]  # right encoder's angle
    phi_rate = states[:, 3] + k_ * states[:, 5] - states[:, 4]
    return dict(theta=states[:, 1], acc=acc, gyro=gyro[:, 1], bias=true_bias, phi=phi,
                phi_rate=phi_rate, n=n)  # fmt: skip


def test_tilt_estimators_on_recorded_run(recording):
    r = recording
    h = r["n"] // 2
    theta = r["theta"]
    raw = np.arctan2(-r["acc"][:, 0], r["acc"][:, 2])
    cf = est.complementary_filter(r["gyro"], r["acc"][:, 0], r["acc"][:, 2],
                                  sampling_period=TS, time_constant=0.5)  # fmt: skip
    kf, kb = est.tilt_kalman(r["gyro"], r["acc"][:, 0], r["acc"][:, 2], sampling_period=TS,
                             gyro_noise=1e-3, gyro_bias_walk=1e-4, tilt_noise=0.05)  # fmt: skip
    e_raw, e_cf, e_kf = (_rms(x[h:] - theta[h:]) for x in (raw, cf, kf))
    # The accelerometer alone is off by the robot's own acceleration (the tilt moves
    # over 0.06 rad); both filters do better, the Kalman filter best (it removes the bias).
    assert np.ptp(theta) > 0.05
    assert e_cf < 0.6 * e_raw
    assert e_kf < 0.5 * e_raw and e_kf < e_cf
    assert _rms(kb[h:] - r["bias"][h:]) < 0.35 * 0.02


@pytest.mark.parametrize("cpr", [360, 1024, 1920])
def test_wheel_speed_estimators_on_recorded_run(recording, cpr):
    r = recording
    h = r["n"] // 2
    res = 2 * math.pi / cpr
    z = quantise(r["phi"], res)
    d = est.wheel_speed_difference(z, sampling_period=TS)
    lp = est.wheel_speed_lowpass(z, sampling_period=TS, time_constant=0.02)
    ob = est.wheel_speed_observer(z, sampling_period=TS, resolution=res, jerk_density=1e4)
    e_d, e_lp, e_ob = (_rms(x[h:] - r["phi_rate"][h:]) for x in (d, lp, ob))
    assert e_ob < e_lp < e_d
    # Differencing errs by about one count per period (res / Ts / sqrt(6)) plus its lag.
    assert e_d > 0.5 * res / TS / math.sqrt(6)


def test_estimator_arguments_validated():
    finite_positive = "must be a finite value > 0"
    with pytest.raises(ParameterError, match=f"estimator.sampling_period = 0.0: {finite_positive}"):
        est.wheel_speed_difference([0.0, 1.0], sampling_period=0.0)
    with pytest.raises(ParameterError, match="angle must be a non-empty 1-D signal"):
        est.wheel_speed_difference([], sampling_period=TS)
    with pytest.raises(ParameterError, match=f"tilt_kalman.tilt_noise = 0.0: {finite_positive}"):
        est.tilt_kalman([0.0], [0.0], [G], sampling_period=TS, gyro_noise=0.0,
                        gyro_bias_walk=0.0, tilt_noise=0.0)  # fmt: skip
