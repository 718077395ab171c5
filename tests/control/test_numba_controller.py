"""A user's numba controller in the compiled loop and the batch kernel."""

from __future__ import annotations

import numpy as np
import pytest
from tests._loop_helpers import linear_step

from mwip import paper_protocol, simulate
from mwip.control import LQR, StateFeedback
from mwip.control.numba_controller import NumbaController
from mwip.errors import ParameterError
from mwip.plant.cases import CASES
from mwip.studies import montecarlo as mc


def test_numba_state_feedback_equals_the_built_in_bit_for_bit():
    K = LQR.paper().K
    builtin = StateFeedback(K, name="sf")
    mine = NumbaController(linear_step, K.ravel(), memory_size=1, name="mine")
    for case in ("case0", "case1"):
        sc = paper_protocol().scenario(CASES[case])
        a, b = simulate(builtin, sc), simulate(mine, sc)
        assert a.status == b.status
        assert np.array_equal(a.state, b.state) and np.array_equal(a.torque, b.torque)
        assert np.array_equal(a.measurement, b.measurement)
    # The Python interface gives the same torque as the compiled loop's step.
    y = np.array([0.1, 0.2, 0.3, 0.0, 0.4])
    u, mem = mine.step(mine.reset(y), y)
    assert np.allclose(u, K @ y, rtol=1e-15) and mem[0] == 1.0


def test_numba_controller_in_the_batch_kernel_equals_the_built_in():
    K = LQR.paper().K
    both = (StateFeedback(K, name="sf"), NumbaController(linear_step, K.ravel(), name="mine"))
    study = mc.MonteCarloSpec(n=6, controllers=both, perturb=0.3, seed=2)
    t = mc.run(study, execution=mc.Execution(workers=1))
    a, b = t.for_controller("sf"), t.for_controller("mine")
    for col in ("status", "rms_tilt_rad", "peak_tilt_rad", "rms_torque_Nm", "distance_m",
                "saturation_frac", "duration_s", "final_speed_mps"):  # fmt: skip
        assert np.array_equal(a[col], b[col]), col
    spec = mc.MonteCarloSpec(n=2, controllers=(NumbaController(linear_step, K.ravel(), name="m"),))
    other = mc.MonteCarloSpec(n=2, controllers=(NumbaController(linear_step, 2 * K.ravel(),
                                                           name="m"),))  # fmt: skip
    assert spec.digest() != other.digest()


def test_bad_numba_controllers_are_named():
    with pytest.raises(ParameterError, match="must be a numba @njit function"):
        NumbaController(lambda p, m, y, n: (0.0, 0.0), [1.0])
    with pytest.raises(ParameterError, match="memory_size = 0"):
        NumbaController(linear_step, [1.0], memory_size=0)
