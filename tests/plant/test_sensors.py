"""The sensor model: what the controller receives, recomputed from the true states."""

import math

import numpy as np
import pytest

from mwip import RobotParams, simulate
from mwip.control import DSCNDO, LQR
from mwip.control import _kernels as k
from mwip.plant.model import slope_angles
from mwip.sim.scenario import Pulse, SensorModel

P = RobotParams.reference()
KB = P.b / P.r


def _motor_angles(state):
    """Encoder angles psi_i - theta of each wheel, rows of the 8-state."""
    return (
        state[:, 0] + KB * state[:, 2] - state[:, 1],
        state[:, 0] - KB * state[:, 2] - state[:, 1],
    )


def _run(sensors, **kw):
    kw.setdefault("initial_state", (0.0, 0.08, 0.2, 0.3, -0.2, 0.5))
    kw.setdefault("disturbance", [Pulse(0.5, 0.7, (0.01, 0.05, 0.02))])
    return simulate(DSCNDO(), sensors=sensors, duration=2.0, **kw)


def test_ideal_sensors_deliver_the_true_state_on_flat_ground():
    r = _run(SensorModel.ideal())
    s = r.state[:-1]
    want = np.column_stack([s[:, 1], s[:, 4], s[:, 3], s[:, 2], s[:, 5]])
    np.testing.assert_allclose(r.measurement, want, rtol=0, atol=1e-12)


@pytest.mark.parametrize("cpr", [1024, 4096])
def test_quantised_encoders_are_counts_differenced_over_one_period(cpr):
    r = _run(SensorModel(tilt_noise=0.0, gyro_noise=0.0, encoder_cpr=cpr))
    res = 2 * math.pi / cpr
    Ts = r.scenario.sampling_period
    s = r.state[:-1]
    mr, ml = _motor_angles(s)
    cr = np.floor(mr / res) * res
    cl = np.floor(ml / res) * res
    # One period before t = 0, extrapolated with the initial rates.
    s0 = s[0]
    rate_r0 = s0[3] + KB * s0[5] - s0[4]
    rate_l0 = s0[3] - KB * s0[5] - s0[4]
    prev_r = np.concatenate([[math.floor((mr[0] - rate_r0 * Ts) / res) * res], cr[:-1]])
    prev_l = np.concatenate([[math.floor((ml[0] - rate_l0 * Ts) / res) * res], cl[:-1]])
    rate_r = (cr - prev_r) / Ts
    rate_l = (cl - prev_l) / Ts
    half = P.r / (2 * P.b)
    y = r.measurement
    np.testing.assert_allclose(y[:, 0], s[:, 1], atol=1e-15)
    np.testing.assert_allclose(y[:, 1], s[:, 4], atol=1e-15)
    np.testing.assert_allclose(y[:, 2], 0.5 * (rate_r + rate_l) + s[:, 4], atol=1e-9)
    np.testing.assert_allclose(y[:, 3], half * (cr - cl), atol=1e-12)
    np.testing.assert_allclose(y[:, 4], half * (rate_r - rate_l), atol=1e-9)
    # Quantisation bounds: yaw within one count of the truth (scaled), speeds lag.
    assert np.max(np.abs(y[:, 3] - s[:, 2])) <= half * res * (1 + 1e-9)
    assert np.max(np.abs(y[:, 3] - s[:, 2])) > 0.1 * half * res  # really quantised


def test_noise_has_the_configured_standard_deviation_and_is_white():
    sensors = SensorModel(tilt_noise=0.002, gyro_noise=0.01, encoder_cpr=0)
    r = simulate(LQR.paper(), sensors=sensors, duration=10.0, initial_state=(0, 0, 0, 0, 0, 0))
    s = r.state[:-1]
    e_tilt = r.measurement[:, 0] - s[:, 1]
    e_gyro = r.measurement[:, 1] - s[:, 4]
    n = e_tilt.size
    for e, sigma in ((e_tilt, 0.002), (e_gyro, 0.01)):
        assert abs(np.std(e) / sigma - 1) < 0.06  # 2000 samples: std error ~1.6 %
        assert abs(np.mean(e)) < 4 * sigma / math.sqrt(n)
        lag1 = np.corrcoef(e[:-1], e[1:])[0, 1]
        assert abs(lag1) < 0.1
    # Wheel speed = exact motor rate + the gyro reading: it carries the gyro's noise.
    np.testing.assert_allclose(r.measurement[:, 2] - s[:, 3], e_gyro, atol=1e-12)
    assert abs(np.corrcoef(e_tilt, e_gyro)[0, 1]) < 0.1


def test_gyro_reads_the_body_pitch_rate_on_a_slope_while_yawing():
    slope = math.radians(10)
    r = _run(SensorModel.ideal(), slope=slope, initial_state=(0, 0.0, 0.4, 0.0, 0.0, 1.0))
    s = r.state[:-1]
    d1 = np.array([slope_angles(slope, a)[1] for a in s[:, 2]])
    assert np.max(np.abs(d1 * s[:, 5])) > 1e-2  # the effect is there to see
    np.testing.assert_allclose(r.measurement[:, 1], s[:, 4] + d1 * s[:, 5], atol=1e-12)
    np.testing.assert_allclose(r.measurement[:, 2], s[:, 3] + d1 * s[:, 5], atol=1e-12)


def test_torque_limit_is_applied_and_reported_to_the_controller():
    # A controller allowed 5 N m on a plant limited to 0.4 N m.
    c = LQR.paper(torque_limit=5.0)
    r = simulate(c, sensors=SensorModel.ideal(), torque_limit=0.4, duration=1.0,
                 initial_state=(0, 0.2, 0, 0, 0, 0))  # fmt: skip
    assert np.max(np.abs(r.torque)) == pytest.approx(0.4)
    assert r.saturated
    # Replay: the memory the loop carries holds the applied torque, not the command.
    mem = c.reset(r.measurement[0])
    for i in range(20):
        u, mem = c.step(mem, r.measurement[i])
        mem = c.applied(mem, r.torque[i])
        assert mem[k.M_UR] == r.torque[i, 0] and mem[k.M_UL] == r.torque[i, 1]
        if i == 0:
            assert np.min(np.abs(u)) > 2.0  # the command exceeded the plant's limit


def test_actuation_delay_holds_the_previous_torque_for_its_substeps():
    """With a 2-substep delay, each period integrates 2 substeps of the old torque."""
    from mwip.plant._kernels import rk4_step
    from mwip.sim.inputs import disturbance_table
    from mwip.sim.scenario import Scenario

    c = LQR.paper()
    sc = Scenario(sensors=SensorModel.ideal(), duration=0.5, actuation_delay=0.002,
                  disturbance=[Pulse(0.1, 0.2, (0.0, 0.05, 0.01))])  # fmt: skip
    r = simulate(c, sc)
    P = sc.params.to_array()
    D = disturbance_table(sc)
    s = tuple(r.state[0])
    prev = (0.0, 0.0)
    for step in range(sc.n_steps):
        u = tuple(r.torque[step])
        for j in range(sc.n_substeps):
            d = D[step * sc.n_substeps + j]
            a = prev if j < 2 else u
            s = rk4_step(P, 0.0, s, a[0], a[1], tuple(d[0:3]), tuple(d[3:6]), tuple(d[6:9]),
                          sc.substep)  # fmt: skip
        prev = u
        np.testing.assert_array_equal(np.array(s), r.state[step + 1])
    # The delay matters: without it the trajectory differs.
    undelayed = simulate(c, sc.replace(actuation_delay=0.0))
    assert np.max(np.abs(undelayed.state[:, 1] - r.state[:, 1])) > 1e-4


def test_actuation_delay_must_be_a_multiple_of_the_substep_within_twenty_periods():
    from mwip.sim.scenario import Scenario

    for bad in (-0.001, 0.0015, 0.101, math.nan, True):
        with pytest.raises(ValueError, match="Scenario.actuation_delay"):
            Scenario(actuation_delay=bad)
    assert Scenario(actuation_delay=0.005).n_delay_substeps == 5
    assert Scenario(actuation_delay=0.006).n_delay_substeps == 6


def test_a_full_period_of_delay_is_survived_by_dscndo():
    r = simulate(DSCNDO(), actuation_delay=0.005, duration=5.0)
    assert r.success and abs(r.theta[-1]) < 0.01
