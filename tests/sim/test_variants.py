"""The loop compiled without what a run does not use gives the general loop's numbers.

:func:`mwip.sim._kernels.variant` says which of the command tracking, the IMU and
estimators, the motors and sampling jitter a run uses; the loop compiled without the
others (numba prunes them) must give the same run bit for bit as the loop compiled with
everything, which decides at run time.
"""

from dataclasses import replace

import numpy as np
import pytest

import mwip
from mwip.control._kernels import M_SIZE_TRACK, N_SIGNALS_ALL
from mwip.sim._kernels import loop_start, run_loop, variant
from mwip.sim.inputs import loop_inputs
from mwip.sim.loop import unwrap_drive
from mwip.sim.protocol import asbuilt_protocol, make_controller
from mwip.sim.slots import K_SIZE

CASE = mwip.CASES["case0"]
PAPER = mwip.paper_protocol().replace(duration=1.0)


def _jittered(protocol):
    scenario = protocol.scenario(CASE)
    return scenario.replace(sensors=replace(scenario.sensors, sampling_jitter=2e-4))


def _drive(protocol):
    from mwip.sim.profiles import CommandProfile

    command = CommandProfile.from_segments([("ramp", 0.3, 0.3, 0.2), ("hold", 0.7, 0.3, 0.2)])
    return protocol.scenario(CASE).replace(command=command)


RUNS = {
    "paper": ("dscndo", PAPER, lambda p: p.scenario(CASE), (None, None, None, None)),
    "jitter": ("lqr-paper", PAPER, _jittered, (None, None, None, True)),
    "drive": ("dscndo-drive", PAPER, _drive, (True, None, None, None)),
}


def _window(L, C, flags):
    n = L.n_steps
    carry = np.empty(K_SIZE)
    mem = np.zeros(M_SIZE_TRACK)
    out = (np.full((n + 1, 8), np.nan), np.full((n, 5), np.nan), np.full((n, 2), np.nan),
           np.full((n, N_SIGNALS_ALL), np.nan))  # fmt: skip
    loop_start(L, carry)
    done = run_loop(L, C, None, None, carry, mem, *out, *flags)
    return done, carry, mem, out


@pytest.mark.parametrize("name", list(RUNS))
def test_the_variant_of_a_run_gives_the_general_loops_numbers(name):
    controller_name, protocol, make_scenario, expected = RUNS[name]
    scenario = make_scenario(protocol)
    C = make_controller(controller_name, CASE, protocol).config
    L = loop_inputs(scenario)
    flags = variant(L, C)
    assert flags == expected
    special = _window(L, C, flags)
    general = _window(L, C, ())
    assert special[0] == general[0] and special[0][0] == L.n_steps
    for a, b in zip((special[1], special[2], *special[3]), (general[1], general[2], *general[3]),
                    strict=True):  # fmt: skip
        np.testing.assert_array_equal(a, b)


def test_the_robot_as_built_keeps_its_imu_and_motors():
    protocol = asbuilt_protocol()
    scenario = protocol.scenario(CASE)
    controller, nominal = unwrap_drive(make_controller("dscndo", CASE, protocol), scenario)
    L = loop_inputs(scenario, motor_nominal=nominal)
    assert variant(L, controller.config) == (None, True, True, None)
    # A user's controller never reads the command: no tracking whatever its parameters.
    assert variant(L)[0] is None
