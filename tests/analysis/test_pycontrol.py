"""The python-control form of the loop (mwip.analysis.pycontrol) reproduces mwip.simulate,
and LinearModel.to_statespace is what its docstring says."""

import sys

import numpy as np
import pytest

import mwip
from mwip.control import DSCNDO, LQR, linearize
from mwip.sim.scenario import Pulse

ct = pytest.importorskip("control", reason="needs python-control: pip install 'mwip[control]'")

from mwip.analysis import pycontrol  # noqa: E402

# Same compiled plant step and sensor code, same noise and pushes: the states agree to
# round-off (they are in fact identical on the machines we run on).
STATE_TOL = 1e-12


@pytest.fixture(scope="module")
def scenario():
    """Case 2 (slope), sensor noise, quantised encoders, a push on tilt and yaw, actuation
    delay: every part of the loop in 1 s."""
    case = mwip.CASES["case2"]
    return (
        mwip.paper_protocol()
        .scenario(case)
        .replace(
            duration=1.0, actuation_delay=0.002, disturbance=(Pulse(0.3, 0.5, (0.0, 0.3, 0.05)),)
        )
    )


@pytest.mark.parametrize("name", ["dscndo", "lqr-paper"])
@pytest.mark.parametrize("python_rhs", [False, True], ids=["compiled-step", "python-rk4"])
def test_python_control_loop_reproduces_simulate(scenario, name, python_rhs):
    case = mwip.CASES["case2"]
    controller = DSCNDO(case.nominal) if name == "dscndo" else LQR.paper()
    reference = mwip.simulate(controller, scenario)
    assert reference.success
    if name == "lqr-paper":
        assert reference.saturated  # the clip and the controller's applied() are exercised
    rhs = None
    if python_rhs:
        p, slope = scenario.params, scenario.slope

        def rhs(s, u, tau):
            return mwip.plant.model.state_derivative(p, s, u, tau_ext=tau, slope=slope)

    loop = pycontrol.closed_loop(controller, scenario, rhs=rhs)
    np.testing.assert_array_equal(loop.timepts, reference.time)
    response = loop.simulate()
    states = response.states[:8].T
    assert np.max(np.abs(states - reference.state)) <= STATE_TOL
    y = response.outputs[2:, :-1].T
    assert np.max(np.abs(y - reference.measurement)) <= STATE_TOL
    torque = np.clip(response.outputs[:2, :-1].T, -scenario.torque_limit, scenario.torque_limit)
    assert np.max(np.abs(torque - reference.torque)) <= 1e-9
    assert list(response.output_labels) == [*pycontrol.INPUT_NAMES, *pycontrol.OUTPUT_NAMES]


def test_plant_nlsys_names_and_initial_state(scenario):
    plant = pycontrol.plant_nlsys(scenario)
    assert plant.dt == scenario.sampling_period
    assert list(plant.state_labels) == list(pycontrol.PLANT_STATE_NAMES)
    x0 = pycontrol.plant_initial_state(scenario)
    np.testing.assert_array_equal(x0[:6], scenario.initial_state)
    assert np.all(x0[10:] == 0.0)


def test_controller_nlsys_needs_memory_size_for_python_controllers():
    class Hold:
        sampling_period = 0.005

        def reset(self, y0):
            return np.zeros(1)

        def step(self, memory, y):
            return np.zeros(2), memory

    with pytest.raises(ValueError, match="memory_size"):
        pycontrol.controller_nlsys(Hold())
    sys_ = pycontrol.controller_nlsys(Hold(), memory_size=1)
    assert sys_.nstates == 1 and sys_.dt == 0.005


def test_missing_python_control_names_the_extra(monkeypatch, scenario):
    monkeypatch.setitem(sys.modules, "control", None)
    with pytest.raises(ImportError, match=r"mwip\[control\]"):
        pycontrol.plant_nlsys(scenario)


def test_to_statespace_is_A_B_without_the_slope_offset():
    p = mwip.RobotParams.reference()
    flat = linearize(p)
    sloped = linearize(p, slope=np.radians(5.0))
    assert np.all(flat.offset == 0.0) and np.any(sloped.offset != 0.0)
    for lin in (flat, sloped):
        sys_ = lin.to_statespace()
        np.testing.assert_array_equal(sys_.A, lin.A)
        np.testing.assert_array_equal(sys_.B, lin.B)
        np.testing.assert_array_equal(sys_.C, np.eye(4))
        np.testing.assert_array_equal(sys_.D, np.zeros((4, 2)))
        assert sys_.dt == 0
        assert list(sys_.state_labels) == list(lin.state_names)
        assert list(sys_.input_labels) == ["u_r", "u_l"]  # no input carries the offset
