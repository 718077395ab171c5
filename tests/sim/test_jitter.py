"""Sampling jitter in the loop (SensorModel.sampling_jitter): off by default bit for bit,
seeded and window-independent, and the zero-order hold switching at the jittered instant
t_k + delay, checked against an independent tight-tolerance integrator."""

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import mwip
from _loop_helpers import PyWrap
from mwip.control import DSCNDO
from mwip.control import _kernels as k
from mwip.errors import ParameterError
from mwip.plant._kernels import deriv8
from mwip.sim import inputs
from mwip.sim._kernels import loop_start, motor_deriv, run_loop
from mwip.sim.inputs import loop_inputs
from mwip.sim.loop import simulate
from mwip.sim.protocol import asbuilt_protocol, make_controller, protocol_from_dict
from mwip.sim.scenario import Scenario, SensorModel, require_exact_grid
from mwip.sim.slots import K_SIZE

CASE = mwip.CASES["case0"]
PROTOCOL = mwip.paper_protocol()


def _jittered(scenario, std, kind="uniform"):
    return scenario.replace(
        sensors=replace(scenario.sensors, sampling_jitter=std, jitter_distribution=kind)
    )


def _arrays(r):
    return [r.time, r.state, r.measurement, r.torque, *r.signals.values(), *r.aux.values()]


def _equal(a, b):
    for x, y in zip(_arrays(a), _arrays(b), strict=True):
        np.testing.assert_array_equal(x, y)


def test_default_sensor_repr_is_unchanged():
    # A study's identity carries the protocol's repr: studies written before the jitter
    # existed must keep their identity.
    assert repr(SensorModel()) == (
        "SensorModel(tilt_noise=0.002, gyro_noise=0.01, encoder_cpr=1024, "
        "encoder_on_motor_shaft=False)"
    )
    assert "sampling_jitter=0.0001" in repr(SensorModel(sampling_jitter=1e-4))


@pytest.mark.parametrize("protocol", [PROTOCOL, asbuilt_protocol()], ids=["paper", "asbuilt"])
def test_zero_jitter_is_the_exact_grid_bit_for_bit(protocol):
    sc = protocol.scenario(CASE).replace(duration=2.0)
    zero = _jittered(sc, 0.0, "gaussian")
    L = loop_inputs(zero)
    assert L.jitter.shape == (0,) and L.pieces.shape == (0, 0)
    c = make_controller("dscndo", CASE, protocol)
    _equal(simulate(c, sc), simulate(c, zero))


def test_pieces_with_zero_offsets_are_the_substep_grid():
    # The jittered machinery with every offset 0 integrates the grid's substeps (the
    # grid points cut at t_k are dropped): the same run to round-off.
    sc = PROTOCOL.scenario(CASE).replace(duration=1.0, sensors=SensorModel.ideal(),
                                         actuation_delay=0.002)  # fmt: skip
    ref = simulate(DSCNDO(CASE.nominal), sc)
    L = loop_inputs(sc, jitter=np.zeros(sc.n_steps + 1))
    assert L.pieces.shape[0] == sc.n_steps
    np.testing.assert_allclose(L.pieces.sum(axis=1), sc.sampling_period, rtol=0, atol=1e-15)
    assert np.all(np.isclose(L.pieces, 0.0) | np.isclose(L.pieces, sc.substep, rtol=1e-9))
    carry = np.empty(K_SIZE)
    loop_start(L, carry)
    n = sc.n_steps
    states, ys = np.empty((n + 1, 8)), np.empty((n, 5))
    us, sigs = np.empty((n, 2)), np.empty((n, k.N_SIGNALS_ALL))
    C = DSCNDO(CASE.nominal).config
    done, status = run_loop(L, C, None, None, carry, np.zeros(k.M_SIZE_TRACK), states, ys, us, sigs)
    assert (done, status) == (n, 0)
    np.testing.assert_allclose(states, ref.state, rtol=0, atol=1e-10)


@pytest.mark.parametrize("protocol", [PROTOCOL, asbuilt_protocol()], ids=["paper", "asbuilt"])
@pytest.mark.parametrize("kind", ["uniform", "gaussian"])
def test_jitter_is_seeded_and_window_independent(monkeypatch, protocol, kind):
    sc = _jittered(protocol.scenario(CASE).replace(duration=1.5), 3e-4, kind)
    c = make_controller("dscndo", CASE, protocol)
    first = simulate(c, sc)
    _equal(first, simulate(c, sc))
    monkeypatch.setattr(inputs, "WINDOW_STEPS", 37)
    _equal(first, simulate(c, sc))
    other = simulate(c, sc.replace(seed=sc.seed + 1))
    assert not np.array_equal(first.time, other.time)
    # The sensor noise is the unjittered run's: the jitter has its own stream.
    plain = simulate(c, sc.replace(sensors=protocol.scenario(CASE).sensors))
    np.testing.assert_array_equal(loop_inputs(sc).noise, loop_inputs(plain.scenario).noise)
    e = first.time - np.arange(first.time.size) * sc.sampling_period
    assert e[0] == 0.0 and np.max(np.abs(e)) <= sc.sensors.jitter_bound * (1 + 1e-12)
    assert 0.7 < np.std(e[1:]) / 3e-4 < 1.3
    rec = simulate(c, sc, record_every=7)
    np.testing.assert_array_equal(rec.time[:-1], first.time[:-1][::7])
    assert rec.time[-1] == first.time[-1]


def _disturbance(t):
    t = np.asarray(t, dtype=float)
    return np.stack([0.0 * t, 0.05 * np.sin(7.0 * t), 0.01 * np.cos(3.0 * t)], axis=-1)


def _reference_period(rhs, t0, t_sw, t1, s0, old, new):
    """Integrate one period with DOP853 at tight tolerance, switching at t_sw."""
    s = np.asarray(s0, dtype=float)
    for a, b, u in ((t0, t_sw, old), (t_sw, t1, new)):
        if b > a:
            sol = solve_ivp(lambda t, x, u=u: rhs(t, x, u), (a, b), s, method="DOP853",
                            rtol=1e-12, atol=1e-13)  # fmt: skip
            s = sol.y[:, -1]
    return s


def _torque_rhs(sc):
    P = sc.params.to_array()

    def rhs(t, x, u):
        d = _disturbance(t)
        return np.array(deriv8(P, sc.slope, tuple(x), u[0], u[1], d[0], d[1], d[2]))

    return rhs


def _check_switching(result, rhs, sc, olds, news, period_states):
    """Every period of ``result`` against the reference started from the loop's state:
    with the switch at t_k + delay it agrees to ~1e-11; at the nominal k Ts + delay the
    error is orders of magnitude larger, so the check sees where the switch is."""
    t = result.time
    d = sc.actuation_delay
    right, wrong = [], []
    for j in range(len(t) - 1):
        s0, s1 = period_states(j)
        ref = _reference_period(rhs, t[j], t[j] + d, t[j + 1], s0, olds[j], news[j])
        right.append(np.max(np.abs(ref - s1)))
        nominal = min(max(j * sc.sampling_period + d, t[j]), t[j + 1])
        bad = _reference_period(rhs, t[j], nominal, t[j + 1], s0, olds[j], news[j])
        wrong.append(np.max(np.abs(bad - s1)))
    right, wrong = np.array(right), np.array(wrong)
    assert right.max() < 1e-8
    assert np.median(wrong) > 1e3 * right.max()


def test_torque_switches_at_the_jittered_instant():
    sc = _jittered(
        PROTOCOL.scenario(CASE).replace(duration=0.3, actuation_delay=0.002,
                                        disturbance=_disturbance),
        5e-4,
    )  # fmt: skip
    r = simulate(DSCNDO(CASE.nominal), sc)
    assert r.success
    u = r.torque
    olds = np.vstack([[0.0, 0.0], u[:-1]])
    _check_switching(r, _torque_rhs(sc), sc, olds, u, lambda j: (r.state[j], r.state[j + 1]))


def test_duty_switches_at_the_jittered_instant():
    # Voltage mode (inductance 0: the currents are algebraic, so the 8-state is the
    # whole plant state); the reference integrates the loop's motor right-hand side.
    # Without the gearbox's Coulomb friction (tanh(w / w_c) is stiff at w = 0), deadband
    # and one-way efficiency (it switches with the power flow) the right-hand side is
    # smooth, so RK4 at 1 ms is accurate to the tolerance asked; with them the loop's
    # RK4 error at those kinks, not the switching time, would dominate.
    base = asbuilt_protocol()
    motor = replace(base.motor, coulomb_friction=0.0, deadband_voltage=0.0, gear_efficiency=1.0)
    proto = base.replace(motor=motor)
    assert proto.motor.inductance == 0.0
    sc = _jittered(proto.scenario(CASE).replace(duration=0.3, actuation_delay=0.001,
                                                disturbance=_disturbance), 5e-4)  # fmt: skip
    r = simulate(make_controller("dscndo", CASE, proto), sc)
    assert r.success
    L = loop_inputs(sc)
    duty = np.stack([r.aux["duty_r"], r.aux["duty_l"]], axis=1)
    olds = np.vstack([[0.0, 0.0], duty[:-1]])

    def rhs(t, x, dd):
        ds = motor_deriv(L, tuple(x), 0.0, 0.0, dd[0], dd[1], tuple(_disturbance(t)))[0]
        return np.array(ds)

    _check_switching(r, rhs, sc, olds, duty, lambda j: (r.state[j], r.state[j + 1]))


@pytest.mark.parametrize(
    "changes, match",
    [
        (dict(sampling_jitter=-1e-4), "sampling_jitter"),
        (dict(sampling_jitter=math.nan), "sampling_jitter"),
        (dict(sampling_jitter="1e-4"), "sampling_jitter"),
        (dict(jitter_distribution="box"), "jitter_distribution"),
    ],
)
def test_bad_jitter_is_refused(changes, match):
    with pytest.raises(ParameterError, match=match):
        SensorModel(**changes)


def test_jitter_bound_keeps_the_instants_ordered():
    ok = (0.005 - 0.002) / (2 * math.sqrt(3.0))
    Scenario(sensors=SensorModel(sampling_jitter=ok), actuation_delay=0.002)
    with pytest.raises(ParameterError, match="before the next sample"):
        Scenario(sensors=SensorModel(sampling_jitter=1.01 * ok), actuation_delay=0.002)
    with pytest.raises(ParameterError, match="before the next sample"):
        Scenario(sensors=SensorModel(sampling_jitter=0.9e-3, jitter_distribution="gaussian"))


def test_jitter_in_scenario_files():
    data = {"sensors": {"sampling_jitter_s": 2e-4, "jitter_distribution": "gaussian"}}
    p = protocol_from_dict(data)
    assert p.sensors.sampling_jitter == 2e-4 and p.sensors.jitter_distribution == "gaussian"
    import tomllib

    assert protocol_from_dict(tomllib.loads(p.to_toml())).sensors == p.sensors
    with pytest.raises(ParameterError, match="jitter_distribution"):
        protocol_from_dict({"sensors": {"jitter_distribution": 3}})
    with pytest.raises(ParameterError, match="sampling_jitter"):
        protocol_from_dict({"sensors": {"sampling_jitter_s": 0.004}})


def test_exact_grid_loops_refuse_jitter():
    sc = _jittered(Scenario(), 1e-4)
    with pytest.raises(ParameterError, match="exact grid"):
        require_exact_grid(sc, "this loop")


def test_python_loop_takes_the_same_jittered_schedule():
    sc = _jittered(PROTOCOL.scenario(CASE).replace(duration=1.0, actuation_delay=0.001), 4e-4)
    compiled = simulate(DSCNDO(CASE.nominal), sc)
    python = simulate(PyWrap(DSCNDO(CASE.nominal)), sc)  # the Python loop
    np.testing.assert_array_equal(python.time, compiled.time)
    np.testing.assert_allclose(python.state, compiled.state, rtol=0, atol=1e-12)
    np.testing.assert_allclose(python.torque, compiled.torque, rtol=0, atol=1e-12)
