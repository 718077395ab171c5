"""The controller interface: explicit, read-only memory; repeatable steps; validation.

Every built-in controller keeps its memory (filter states, observer state, previous
sample) in an array the loop carries. ``step`` must not modify it, so stepping twice from
the same memory and measurement gives identical torques and identical new memory (the
output may be evaluated several times per sample). Bad input raises ``ValueError``
naming what was wrong.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import mwip
from mwip.control import DSC, DSCNDO, LQR, NDO, DSCGains, StateFeedback, ZeroController
from mwip.control import _kernels as k
from mwip.sim.loop import simulate
from mwip.sim.scenario import Scenario, SensorModel

REF = mwip.RobotParams.reference()


def _controllers():
    return {
        "zero": ZeroController(),
        "state-feedback": StateFeedback(np.arange(10.0).reshape(2, 5) * 0.01),
        "lqr-paper": LQR.paper(),
        "dsc": DSC(),
        "dscndo": DSCNDO(),
        "lqr-paper+ndo": NDO.paper().wrap(LQR.paper()),
    }


CONTROLLERS = _controllers()
Y0 = np.array([0.1, -0.2, 0.5, 0.3, 0.05])
Y1 = np.array([0.09, -0.25, 0.6, 0.29, 0.04])


@pytest.mark.parametrize("name", list(CONTROLLERS))
def test_memory_is_read_only_and_steps_are_repeatable(name):
    ctrl = CONTROLLERS[name]
    mem0 = ctrl.reset(Y0)
    assert mem0.shape == (k.M_SIZE,)
    assert not mem0.flags.writeable
    with pytest.raises(ValueError):
        mem0[0] = 1.0  # read-only
    # Advance a few samples so that filters and observer hold non-trivial values.
    mem = mem0
    for i in range(5):
        u, mem = ctrl.step(mem, Y0 + 0.01 * i)
        mem = ctrl.applied(mem, np.clip(u, -0.2, 0.2))
    snapshot = mem.copy()
    u_a, mem_a = ctrl.step(mem, Y1)
    u_b, mem_b = ctrl.step(mem, Y1)
    np.testing.assert_array_equal(mem, snapshot)  # unchanged by step
    np.testing.assert_array_equal(u_a, u_b)
    np.testing.assert_array_equal(mem_a, mem_b)
    assert mem_a is not mem and mem_a is not mem_b
    assert not mem_a.flags.writeable
    # signals() and applied() do not touch the memory either.
    sig_a = ctrl.signals(mem, Y1)
    sig_b = ctrl.signals(mem, Y1)
    assert sig_a.keys() == sig_b.keys() and all(
        (math.isnan(sig_a[n]) and math.isnan(sig_b[n])) or sig_a[n] == sig_b[n] for n in sig_a
    )
    told = ctrl.applied(mem_a, [0.01, -0.02])
    np.testing.assert_array_equal(mem, snapshot)
    assert told[k.M_UR] == 0.01 and told[k.M_UL] == -0.02
    assert not told.flags.writeable
    # Memory is state, not decoration: the next step depends on it (except open loop).
    u_c, _ = ctrl.step(told, Y1)
    u_d, _ = ctrl.step(ctrl.reset(Y1), Y1)
    if name == "zero":
        assert np.all(u_c == 0.0) and np.all(u_d == 0.0)
    elif name in ("dsc", "dscndo", "lqr-paper+ndo"):
        assert not np.array_equal(u_c, u_d)


@pytest.mark.parametrize("name", list(CONTROLLERS))
def test_simulation_is_deterministic(name):
    ctrl = CONTROLLERS[name]
    scen = Scenario(duration=0.5, initial_state=(0, 0.02, 0.1, 0, 0, 0), seed=7)
    a = simulate(ctrl, scen)
    b = simulate(ctrl, scen)
    np.testing.assert_array_equal(a.state, b.state)
    np.testing.assert_array_equal(a.torque, b.torque)
    for n in a.signals:
        np.testing.assert_array_equal(a.signals[n], b.signals[n])


def test_python_loop_matches_the_compiled_loop():
    """The same controller through the generic Python loop (a thin wrapper object)
    gives the compiled loop's run exactly: the memory protocol carries everything."""
    ctrl = DSCNDO()

    class Wrapped:
        name = "wrapped"
        signal_names = ctrl.signal_names

        def reset(self, y0):
            return ctrl.reset(y0)

        def step(self, memory, y):
            return ctrl.step(memory, y)

        def applied(self, memory, torque):
            return ctrl.applied(memory, torque)

        def signals(self, memory, y):
            return ctrl.signals(memory, y)

    scen = Scenario(duration=1.0, initial_state=(0, 0.1, 0.3, 0, 0, 0), sensors=SensorModel())
    a = simulate(ctrl, scen)
    b = simulate(Wrapped(), scen)
    np.testing.assert_array_equal(a.state, b.state)
    np.testing.assert_array_equal(a.torque, b.torque)
    np.testing.assert_array_equal(a.signals["tau_hat_2"], b.signals["tau_hat_2"])


def test_torque_limit_saturates_the_output():
    ctrl = LQR.paper(torque_limit=0.3)
    u, _ = ctrl.step(ctrl.reset(Y0), Y0)
    raw = LQR.paper(torque_limit=math.inf)
    u_raw, _ = raw.step(raw.reset(Y0), Y0)
    assert np.all(np.abs(u_raw) > 0.3)
    np.testing.assert_array_equal(u, np.clip(u_raw, -0.3, 0.3))
    assert ctrl.torque_limit == 0.3 and math.isinf(raw.torque_limit)


# --------------------------------------------------------------------------------------
# Validation


@pytest.mark.parametrize("name", list(CONTROLLERS))
@pytest.mark.parametrize("bad_y", [np.zeros(4), np.zeros(6), np.zeros((5, 1)), np.zeros((1, 5))])
def test_wrong_measurement_shape_is_rejected(name, bad_y):
    ctrl = CONTROLLERS[name]
    with pytest.raises(ValueError, match="measurement y"):
        ctrl.reset(bad_y)
    mem = ctrl.reset(Y0)
    with pytest.raises(ValueError, match="measurement y"):
        ctrl.step(mem, bad_y)


def test_wrong_memory_is_rejected():
    ctrl = DSCNDO()
    with pytest.raises(ValueError, match="memory"):
        ctrl.step(np.zeros(k.M_SIZE - 1), Y0)


@pytest.mark.parametrize("limit", [0.0, -1.0, math.nan])
@pytest.mark.parametrize(
    "make",
    [
        lambda lim: ZeroController(torque_limit=lim),
        lambda lim: StateFeedback(np.zeros((2, 5)), torque_limit=lim),
        lambda lim: LQR.paper(torque_limit=lim),
        lambda lim: LQR.design(torque_limit=lim),
        lambda lim: DSC(torque_limit=lim),
        lambda lim: DSCNDO(torque_limit=lim),
    ],
    ids=["zero", "state-feedback", "lqr-paper", "lqr-design", "dsc", "dscndo"],
)
def test_bad_torque_limit_is_rejected(make, limit):
    with pytest.raises(ValueError, match="torque_limit"):
        make(limit)


@pytest.mark.parametrize("period", [0.0, -0.005, math.inf, math.nan])
def test_bad_sampling_period_is_rejected(period):
    for make in (
        lambda: LQR.paper(sampling_period=period),
        lambda: DSC(sampling_period=period),
        lambda: DSCNDO(sampling_period=period),
    ):
        with pytest.raises(ValueError, match="sampling_period"):
            make()


@pytest.mark.parametrize("field", ["k11", "k12", "k21", "k22", "T11", "T12"])
@pytest.mark.parametrize("value", [-1, -1.0, 0.0, math.nan, math.inf])
def test_bad_dsc_gains_are_rejected(field, value):
    with pytest.raises(ValueError, match=rf"DSCGains\.{field}"):
        DSCGains(**{field: value})


def test_bad_gain_arrays_are_rejected():
    with pytest.raises(ValueError, match="K must be a finite"):
        StateFeedback(np.zeros((2, 4)))
    with pytest.raises(ValueError, match="K must be a finite"):
        StateFeedback(np.full((2, 5), math.nan))
    with pytest.raises(ValueError, match="LQR gain K.*feeds back alpha"):
        LQR(np.ones((2, 5)))  # (2, 5) on y is accepted only without yaw-angle feedback
    with pytest.raises(ValueError, match="LQR gain K.*got shape"):
        LQR(np.zeros((2, 3)))
    with pytest.raises(ValueError, match="LQR gain K"):
        LQR(np.array([[1.0, 0, 0, math.inf], [1.0, 0, 0, 0]]))
    with pytest.raises(ValueError, match="x_inv"):
        DSCNDO(x_inv=-0.01)


def test_dsc_records_its_configuration():
    g = DSCGains(k11=20.0, T12=0.01)
    ctrl = DSCNDO(REF, g, sampling_period=0.002, torque_limit=2.0, x_inv=0.05)
    C = ctrl.config
    assert not C.flags.writeable
    assert C[k.C_KIND] == k.KIND_DSC and C[k.C_NDO] == 1.0
    assert C[k.C_TS] == 0.002 and C[k.C_LIMIT] == 2.0
    np.testing.assert_array_equal(C[k.C_XINV : k.C_XINV + 3], [0.05] * 3)
    np.testing.assert_array_equal(C[k.C_GAIN : k.C_GAIN + 6], g.as_tuple())
    np.testing.assert_array_equal(C[k.C_NOM : k.C_GAIN], REF.to_array())
    assert DSC().config[k.C_NDO] == 0.0
    assert ctrl.gains == g and ctrl.nominal == REF


def test_lqr_gains_round_trip_in_either_layout():
    for lqr in (LQR.paper(), LQR.design(name="mine")):
        for K in (lqr.K, lqr.gain):
            again = LQR(K, name=lqr.name)
            np.testing.assert_array_equal(again.config, lqr.config)
            np.testing.assert_array_equal(again.gain, lqr.gain)
    assert LQR.design(name="mine").name == "mine"
    assert LQR.paper(name="printed").name == "printed"


def test_lqr_design_that_cannot_stabilise_is_a_clear_error():
    with pytest.raises(ValueError, match=r"LQR design \(Ts = 10.0 s\) has no stabilising"):
        LQR.design(sampling_period=10.0)


def test_dsc_signature_has_no_private_arguments_and_names_are_settable():
    import inspect

    for cls in (DSC, DSCNDO):
        params = inspect.signature(cls.__init__).parameters
        assert not [p for p in params if p.startswith("_")]
    assert DSC().name == "dsc" and DSCNDO().name == "dscndo"
    assert DSCNDO(name="mine").name == "mine" and DSCNDO().uses_ndo and not DSC().uses_ndo


@pytest.mark.parametrize("value", [True, "35", None, 1 + 0j])
def test_dsc_gains_reject_non_numbers(value):
    with pytest.raises(ValueError, match="DSCGains.k11.*real number"):
        DSCGains(k11=value)


def test_numpy_scalars_are_accepted_everywhere():
    g = DSCGains(k11=np.float32(30.0), T11=np.float64(0.02))
    assert g.k11 == 30.0 and type(g.k11) is float
    assert DSCNDO(x_inv=np.float32(0.05)).config is not None
