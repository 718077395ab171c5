"""Command profiles, the [command] table, and the loop's command plumbing."""

from __future__ import annotations

import math

import numpy as np
import pytest

import mwip
from mwip import simulate
from mwip.control import DSCNDO, LQR
from mwip.errors import ParameterError, ScenarioFileError
from mwip.sim.inputs import loop_inputs
from mwip.sim.profiles import CommandProfile
from mwip.sim.protocol import asbuilt_protocol, paper_protocol, protocol_from_dict
from mwip.sim.scenario import Scenario

RAMP = CommandProfile((0.0, 1.0, 3.0, 3.0, 4.0), (0.0, 0.5, 0.5, 0.2, 0.2),
                      (0.0, 0.0, 0.0, 1.0, 1.0))  # fmt: skip


def test_profile_samples_ramps_steps_and_holds():
    t = np.array([-1.0, 0.0, 0.5, 1.0, 2.0, 2.999, 3.0, 3.5, 10.0])
    got = RAMP.sample(t)
    np.testing.assert_allclose(got[:, 0], [0, 0, 0.25, 0.5, 0.5, 0.5, 0.2, 0.2, 0.2])
    np.testing.assert_allclose(got[:, 1], [0, 0, 0, 0, 0, 0, 1.0, 1.0, 1.0])


def test_from_segments_matches_knots():
    p = CommandProfile.from_segments(
        [("ramp", 1.0, 0.5, 0.0), ("hold", 2.0, None, None), ("step", 1.0, 0.2, 1.0)]
    )
    t = np.linspace(0.0, 5.0, 51)
    np.testing.assert_array_equal(p.sample(t), RAMP.sample(t))


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(time_s=(0.0, 1.0), speed_m_per_s=(0.0,), yaw_rate_rad_per_s=(0.0, 0.0)),
         "speed_m_per_s has 1 values"),
        (dict(time_s=(1.0, 0.5), speed_m_per_s=(0, 0), yaw_rate_rad_per_s=(0, 0)),
         r"time_s\[1\] = 0.5"),
        (dict(time_s=(-1.0,), speed_m_per_s=(0,), yaw_rate_rad_per_s=(0,)), ">= 0 s"),
        (dict(time_s=(0.0,), speed_m_per_s=(float("nan"),), yaw_rate_rad_per_s=(0,)),
         r"speed_m_per_s\[0\]"),
        (dict(time_s=(1.0, 1.0, 1.0), speed_m_per_s=(0, 0, 0), yaw_rate_rad_per_s=(0, 0, 0)),
         "at most twice"),
        (dict(time_s=(), speed_m_per_s=(), yaw_rate_rad_per_s=()), "knots"),
        (dict(time_s="abc"), "sequence of numbers"),
    ],
)  # fmt: skip
def test_profile_validation(kwargs, match):
    with pytest.raises(ParameterError, match=match):
        CommandProfile(**kwargs)


def test_command_table_round_trip_and_errors():
    base = {"command": {"time_s": [0.0, 2.0], "speed_m_per_s": [0.0, 0.5],
                        "yaw_rate_rad_per_s": [0.0, 1.0]}}  # fmt: skip
    proto = protocol_from_dict(base)
    assert proto.command == CommandProfile((0.0, 2.0), (0.0, 0.5), (0.0, 1.0))
    import tomllib

    again = protocol_from_dict(tomllib.loads(proto.to_toml()))
    assert again.command == proto.command
    bad = {"command": dict(base["command"], speed_mps=[0.0])}
    with pytest.raises(ScenarioFileError, match="unknown key.*speed_mps"):
        protocol_from_dict(bad)
    bad = {"command": {"time_s": [0.0], "speed_m_per_s": [0.0]}}
    with pytest.raises(ScenarioFileError, match="missing key.*yaw_rate_rad_per_s"):
        protocol_from_dict(bad)
    bad = {"command": dict(base["command"], time_s=[0.0, "x"])}
    with pytest.raises(ScenarioFileError, match=r"\[command\].*must be a number"):
        protocol_from_dict(bad)
    bad = {"command": dict(base["command"], time_s=[2.0, 0.0])}
    with pytest.raises(ScenarioFileError, match="non-decreasing"):
        protocol_from_dict(bad)


def test_loop_inputs_carry_the_sampled_command():
    sc = Scenario(duration=5.0, command=RAMP)
    L = loop_inputs(sc)
    assert L.command.shape == (sc.n_steps, 2)
    t = np.arange(sc.n_steps) * sc.sampling_period
    np.testing.assert_array_equal(L.command, RAMP.sample(t))
    assert not np.any(loop_inputs(Scenario(duration=1.0)).command)


@pytest.mark.parametrize("make", [lambda: DSCNDO(), lambda: LQR.paper()])
def test_paper_controllers_ignore_the_command_bit_for_bit(make):
    proto = paper_protocol()
    from mwip.plant.cases import CASES

    sc = proto.scenario(CASES["case2"]).replace(duration=4.0)
    a = simulate(make(), sc)
    b = simulate(make(), sc.replace(command=RAMP))
    np.testing.assert_array_equal(a.state, b.state)
    np.testing.assert_array_equal(a.torque, b.torque)


class _PlainPy:
    """A Python controller without command support (the old interface)."""

    def reset(self, y0):
        return None

    def step(self, memory, y):
        return np.array([-2.0 * y[0] - 0.2 * y[1], -2.0 * y[0] - 0.2 * y[1]]), memory


class _CommandPy(_PlainPy):
    accepts_command = True

    def __init__(self):
        self.seen = []

    def step(self, memory, y, command):
        self.seen.append(np.array(command))
        return super().step(memory, y)


def test_python_controllers_and_the_command():
    sc = Scenario(duration=0.5)
    a = simulate(_PlainPy(), sc)
    b = simulate(_PlainPy(), sc.replace(command=RAMP))
    np.testing.assert_array_equal(a.state, b.state)
    c = _CommandPy()
    simulate(c, sc.replace(command=RAMP))
    seen = np.array(c.seen)
    t = np.arange(len(seen)) * sc.sampling_period
    np.testing.assert_array_equal(seen, RAMP.sample(t))


def test_commands_beyond_the_robots_reach_are_refused():
    from mwip.sim.profiles import command_bounds

    params = mwip.CASES["case0"].plant
    b = command_bounds(params, 1.5)
    # (1) in steady motion: u = (Dw + Db) v / r per wheel driving straight, and
    # u = (b/r)(Dw + Db) alpha' per wheel turning in place.
    friction = params.Dw + params.Db
    assert b.speed_m_per_s == pytest.approx(params.r * 1.5 / friction, rel=1e-15)
    assert b.yaw_rate_rad_per_s == pytest.approx(params.r * 1.5 / (params.b * friction),
                                                 rel=1e-15)  # fmt: skip
    # Downhill gravity helps: the bound grows with the slope, never shrinks.
    assert command_bounds(params, 1.5, slope=0.1).speed_m_per_s > b.speed_m_per_s
    # Motors: the no-load speed over the gear bounds the wheels.
    motor = asbuilt_protocol().motor
    m = command_bounds(params.replace(gear_ratio=30.0), 1.5, motor=motor)
    no_load = motor.supply_voltage / motor.back_emf_constant / 30.0
    assert m.speed_m_per_s == pytest.approx(params.r * no_load, rel=1e-15)
    assert "no-load" in m.speed_why
    fast = CommandProfile((0.0, 1.0), (0.0, 1e9), (0.0, 0.0))
    with pytest.raises(ParameterError,
                       match=r"Scenario.command.speed_m_per_s\[1\] = 1000000000.0 m/s: must be "
                       r"within \[-18.75, 18.75\] m/s, the steady speed"):  # fmt: skip
        Scenario(params=params, command=fast)
    spin = CommandProfile((0.0,), (0.0,), (-300.0,))
    with pytest.raises(ParameterError, match=r"yaw_rate_rad_per_s\[0\] = -300.0 rad/s"):
        Scenario(params=params, command=spin)
    # At the bound is allowed; no torque limit and no motor: any finite command.
    Scenario(params=params, command=CommandProfile((0.0,), (18.75,), (0.0,)))
    Scenario(params=params, torque_limit=math.inf, command=fast)
