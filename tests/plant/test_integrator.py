"""The simulator's fixed-step integration against scipy's solve_ivp (DOP853, tight
tolerances) on the same zero-order-hold inputs.

The reference integrates ``mwip.plant.model.state_derivative`` segment by segment between the
instants where the inputs jump, so it is smooth on every segment. What is tested is the
simulator's loop: RK4 substeps, the torque held over the sampling period, external torques
sampled at the RK4 stage times, and the position states x, y. Each comparison is repeated
at half the substep: the difference must shrink about 16 times (RK4's order 4), which
shows it is truncation error and not a timing or hold error (those would not shrink with
the substep).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from mwip.control import LQR, ZeroController
from mwip.plant import model
from mwip.plant._kernels import rk4_step
from mwip.plant.params import RobotParams
from mwip.sim.loop import simulate
from mwip.sim.scenario import Pulse, Scenario, SensorModel

PARAMS = RobotParams.reference()
TS = 0.005
RTOL, ATOL = 1e-12, 1e-13
SLOPES = (0.0, math.radians(10.0))
SLOPE_IDS = ("flat", "slope10deg")


def _reference(s0, slope, edges, torque_of, tau_of):
    """solve_ivp from edge to edge with the inputs of each segment; states at the edges."""
    s = np.asarray(s0, dtype=np.float64)
    out = [s]
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        mid = 0.5 * (a + b)
        u, tau = torque_of(mid), tau_of(mid)
        sol = solve_ivp(
            lambda t, x, u=u, tau=tau: model.state_derivative(
                PARAMS, x, u, tau_ext=tau, slope=slope
            ),
            (a, b), s, method="DOP853", rtol=RTOL, atol=ATOL,
        )  # fmt: skip
        assert sol.success
        s = sol.y[:, -1]
        out.append(s)
    return np.array(out)


def _pulses_at(pulses, t):
    tau = np.zeros(3)
    for p in pulses:
        if p.start <= t < p.stop:
            tau += p.torque
    return tau


def _normalised_error(state, ref):
    """Largest difference of each state component relative to its largest magnitude."""
    return np.max(np.abs(state - ref), axis=0) / np.max(np.abs(ref), axis=0)


# --- open loop through the simulator: piecewise-constant torque and disturbance ---------

SEGMENT = 0.03  # s, the open-loop torque changes every 6 samples
OPEN_TORQUES = np.array(
    [[0.05, 0.02], [-0.1, 0.04], [0.08, -0.06], [0.0, 0.1], [-0.05, -0.05],
     [0.12, 0.0], [-0.02, 0.07], [0.03, -0.09], [0.1, 0.1], [-0.08, 0.02]]
)  # fmt: skip
OPEN_PULSES = (Pulse(0.06, 0.12, (0.02, -0.01, 0.005)), Pulse(0.18, 0.24, (-0.03, 0.02, -0.004)))
# The open-loop robot falls: its tilt passes 180 deg (the simulator's largest fall angle)
# soon after 0.3 s.
OPEN_DURATION = 0.3


class OpenLoopTorque:
    """A Python controller that plays OPEN_TORQUES regardless of the measurement."""

    def reset(self, y0):
        return 0

    def step(self, memory, y):
        return OPEN_TORQUES[int(memory * TS / SEGMENT + 1e-9)], memory + 1


def _open_scenario(slope, substep):
    return Scenario(
        params=PARAMS, slope=slope, initial_state=(0.0, 0.15, 0.2, 0.5, 1.0, 3.0, 0.0, 0.0),
        duration=OPEN_DURATION, sampling_period=TS, substep=substep,
        sensors=SensorModel.ideal(), disturbance=OPEN_PULSES, torque_limit=1.5,
        fall_angle=math.pi,
    )  # fmt: skip


@pytest.fixture(scope="module")
def open_loop_runs():
    out = {}
    for slope, sid in zip(SLOPES, SLOPE_IDS, strict=True):
        edges = np.arange(0, round(OPEN_DURATION / TS) + 1) * TS
        ref = _reference(
            _open_scenario(slope, 1e-3).initial_state, slope, edges,
            lambda t: OPEN_TORQUES[int(t / SEGMENT)], lambda t: _pulses_at(OPEN_PULSES, t),
        )  # fmt: skip
        for h in (1e-3, 5e-4):
            res = simulate(OpenLoopTorque(), _open_scenario(slope, h))
            out[sid, h] = (res, ref)
    return out


@pytest.mark.parametrize("sid", SLOPE_IDS)
def test_open_loop_simulation_matches_solve_ivp(open_loop_runs, sid):
    res, ref = open_loop_runs[sid, 1e-3]
    assert res.status == "completed"
    assert res.theta.max() > 2.0  # falls through horizontal: strongly nonlinear
    np.testing.assert_array_equal(res.torque[:6], np.tile(OPEN_TORQUES[0], (6, 1)))
    np.testing.assert_array_equal(res.torque[6], OPEN_TORQUES[1])
    # Measured 1.9e-9 (flat) and 9.5e-9 (slope): RK4's truncation error at 1 ms, as the
    # 16:1 ratio at half the step shows (next test).
    assert np.max(_normalised_error(res.state, ref)) < 3e-8


@pytest.mark.parametrize("sid", SLOPE_IDS)
def test_open_loop_difference_is_rk4_truncation(open_loop_runs, sid):
    (res1, ref), (res2, _) = open_loop_runs[sid, 1e-3], open_loop_runs[sid, 5e-4]
    e1 = np.max(np.abs(res1.state - ref))
    e2 = np.max(np.abs(res2.state - ref))
    assert e2 > 1e-13  # above the reference's own error
    assert 10.0 < e1 / e2 < 25.0


def test_compiled_zero_controller_with_pulses_matches_solve_ivp():
    """The fully compiled loop (ZeroController) with external torque pulses whose edges
    fall between samples, on the substep grid."""
    pulses = (Pulse(0.052, 0.153, (0.02, -0.015, 0.004)), Pulse(0.201, 0.3, (0.0, 0.01, -0.01)))
    slope = math.radians(10.0)
    sc = Scenario(
        params=PARAMS, slope=slope, initial_state=(0.0, -0.1, 1.0, 0.0, 0.5, -2.0, 0.3, 0.1),
        duration=0.35, sampling_period=TS, substep=1e-3, sensors=SensorModel.ideal(),
        disturbance=pulses, fall_angle=math.pi,
    )  # fmt: skip
    res = simulate(ZeroController(), sc)
    assert res.status == "completed"
    samples = np.arange(71) * TS
    edges = np.unique(np.r_[samples, [p.start for p in pulses], [p.stop for p in pulses]])
    ref = _reference(
        sc.initial_state, slope, edges, lambda t: np.zeros(2), lambda t: _pulses_at(pulses, t)
    )
    at_samples = np.searchsorted(edges, samples)
    np.testing.assert_allclose(edges[at_samples], samples, rtol=0, atol=1e-15)
    assert np.max(np.abs(res.state - ref[at_samples])) < 1e-8


# --- closed loop through the simulator: the torque comes from the sampled state ---------


def _ideal_measurement(s, slope):
    """Ideal sensors: tilt, body pitch rate, wheel speed psi_n', yaw, yaw rate."""
    _, d1, _ = model.slope_angles(slope, s[2])
    return np.array([s[1], s[4] + d1 * s[5], s[3] + d1 * s[5], s[2], s[5]])


CLOSED_PULSES = (Pulse(0.25, 0.75, (0.02, -0.01, 0.005)), Pulse(1.0, 1.5, (-0.03, 0.02, -0.004)))
CLOSED_DURATION = 2.0


def _closed_reference(K, s0, slope, limit):
    s = np.asarray(s0, dtype=np.float64)
    out = [s]
    for i in range(round(CLOSED_DURATION / TS)):
        a, b = i * TS, (i + 1) * TS
        u = np.clip(K @ _ideal_measurement(s, slope), -limit, limit)
        tau = _pulses_at(CLOSED_PULSES, a + 0.5 * TS)
        sol = solve_ivp(
            lambda t, x, u=u, tau=tau: model.state_derivative(
                PARAMS, x, u, tau_ext=tau, slope=slope
            ),
            (a, b), s, method="DOP853", rtol=RTOL, atol=ATOL,
        )  # fmt: skip
        s = sol.y[:, -1]
        out.append(s)
    return np.array(out)


@pytest.fixture(scope="module")
def closed_loop_runs():
    lqr = LQR.paper()
    out = {}
    for slope, sid in zip((0.0, math.radians(5.0)), ("flat", "slope5deg"), strict=True):
        base = Scenario(
            params=PARAMS, slope=slope, initial_state=(0.0, 0.2, 0.3, 0.5, -0.3, 1.0, 0.0, 0.0),
            duration=CLOSED_DURATION, sampling_period=TS, sensors=SensorModel.ideal(),
            disturbance=CLOSED_PULSES, torque_limit=1.5,
        )  # fmt: skip
        ref = _closed_reference(lqr.K, base.initial_state, slope, 1.5)
        for h in (1e-3, 5e-4):
            out[sid, h] = (simulate(lqr, base.replace(substep=h)), ref)
    return out


@pytest.mark.parametrize("sid", ("flat", "slope5deg"))
def test_closed_loop_simulation_matches_solve_ivp(closed_loop_runs, sid):
    res, ref = closed_loop_runs[sid, 1e-3]
    assert res.status == "completed"
    assert res.saturated  # the 0.2 rad start saturates the motors: a hard nonlinearity
    # Measured 1.6e-8 (flat) and 1.1e-8 (slope): RK4 truncation at 1 ms (ratio 16 at
    # half the step); absolute 1.4e-7 rad/s on wheel rates of up to 9 rad/s.
    assert np.max(_normalised_error(res.state, ref)) < 5e-8
    # The recorded measurement is the ideal one of the recorded state.
    y = np.array([_ideal_measurement(s, res.scenario.slope) for s in res.state[:-1]])
    np.testing.assert_allclose(res.measurement, y, rtol=0, atol=1e-12)


@pytest.mark.parametrize("sid", ("flat", "slope5deg"))
def test_closed_loop_difference_is_rk4_truncation(closed_loop_runs, sid):
    (res1, ref), (res2, _) = closed_loop_runs[sid, 1e-3], closed_loop_runs[sid, 5e-4]
    e1 = np.max(np.abs(res1.state - ref))
    e2 = np.max(np.abs(res2.state - ref))
    assert e2 > 1e-12
    assert 10.0 < e1 / e2 < 25.0


# --- the RK4 kernel alone over 2 s of free fall and swing ------------------------------


@pytest.mark.parametrize("slope", SLOPES, ids=SLOPE_IDS)
def test_rk4_kernel_matches_solve_ivp_over_two_seconds(slope):
    """2 s open loop with the kernel the simulator uses (no fall check): the body falls,
    swings round the axle; torque piecewise constant every 0.25 s."""
    torques = np.array([[0.05, 0.02], [-0.1, 0.04], [0.08, -0.06], [0.0, 0.1],
                        [-0.05, -0.05], [0.12, 0.0], [-0.02, 0.07], [0.03, -0.09]])  # fmt: skip
    P = PARAMS.to_array()
    h = 1e-3
    s = (0.0, 0.3, 0.2, 0.5, -0.3, 2.0, 0.0, 0.0)
    states = [s]
    no_tau = (0.0, 0.0, 0.0)
    for i in range(2000):
        u = torques[i // 250]
        s = rk4_step(P, slope, s, u[0], u[1], no_tau, no_tau, no_tau, h)
        if (i + 1) % 250 == 0:
            states.append(s)
    states = np.array(states)
    ref = _reference(
        states[0], slope, np.arange(9) * 0.25, lambda t: torques[int(t / 0.25)],
        lambda t: np.zeros(3),
    )  # fmt: skip
    assert np.ptp(states[:, 1]) > math.pi
    assert np.max(_normalised_error(states, ref)) < 1e-8


def _smooth_disturbance(t):
    t = np.asarray(t, dtype=np.float64)
    return np.stack(
        [0.03 * np.sin(40.0 * t), 0.02 * np.cos(25.0 * t), 0.01 * np.sin(60.0 * t + 0.3)], axis=-1
    )


@pytest.mark.parametrize("slope", SLOPES, ids=SLOPE_IDS)
def test_smooth_disturbance_is_sampled_at_the_stage_times(slope):
    """A disturbance that varies within a substep must be taken at each RK4 stage's own
    time (start, middle, end); any other choice makes the error O(h), not O(h^4)."""
    sc = Scenario(
        params=PARAMS, slope=slope, initial_state=(0.0, 0.1, 0.4, 0.5, 0.0, 2.0, 0.0, 0.0),
        duration=0.3, sampling_period=TS, substep=1e-3, sensors=SensorModel.ideal(),
        disturbance=_smooth_disturbance, fall_angle=math.pi,
    )  # fmt: skip
    samples = np.arange(round(0.3 / TS) + 1) * TS
    sol = solve_ivp(
        lambda t, x: model.state_derivative(
            PARAMS, x, (0.0, 0.0), tau_ext=_smooth_disturbance(t), slope=slope
        ),
        (0.0, 0.3), np.asarray(sc.initial_state), method="DOP853", rtol=RTOL, atol=ATOL,
        t_eval=samples,
    )  # fmt: skip
    ref = sol.y.T
    errors = []
    for h in (1e-3, 5e-4):
        res = simulate(ZeroController(), sc.replace(substep=h))
        assert res.status == "completed"
        errors.append(np.max(np.abs(res.state - ref)))
    assert np.max(_normalised_error(simulate(ZeroController(), sc).state, ref)) < 3e-8
    assert 10.0 < errors[0] / errors[1] < 25.0


def test_integrated_speed_is_the_forward_speed_helper():
    """deriv8's x', y' use r psi_n' from accel; it is forward_speed bit for bit."""
    import math

    from mwip.plant._kernels import deriv8, forward_speed

    P = RobotParams.reference().to_array()
    rng = np.random.default_rng(5)
    for slope in (0.0, 0.09, -0.2):
        for _ in range(50):
            s = tuple(rng.normal(size=8))
            d = deriv8(P, slope, s, 0.1, -0.2, 0.0, 0.0, 0.0)
            v = forward_speed(P, slope, s[2], s[3], s[5])
            assert d[6] == v * math.cos(s[2]) and d[7] == v * math.sin(s[2])
