"""The live run and the page's session, without a browser.

A live run cut into windows of any sizes is mwip.simulate's run bit for bit; the session's
pushes and commands become a scenario file that replays the run exactly; bad values are
one-line ParameterErrors naming the field.
"""

import tomllib

import numpy as np
import pytest

from mwip.app.live import LiveRun
from mwip.app.session import Session
from mwip.errors import ParameterError
from mwip.plant.cases import get_case
from mwip.sim.loop import simulate
from mwip.sim.protocol import make_controller, paper_protocol, protocol_from_dict
from mwip.sim.scenario import SensorModel
from mwip.sim.slots import K_PENDING, K_UL, K_UR


@pytest.mark.parametrize("name", ["dscndo", "lqi"])
def test_windows_of_any_size_are_the_whole_run(name):
    protocol = paper_protocol().replace(duration=2.0)  # its pushes at 3 s and 6 s are outside
    protocol = protocol.replace(sensors=SensorModel(sampling_jitter=2e-4))
    case = get_case("case1")
    scenario = protocol.scenario(case)
    whole = simulate(make_controller(name, case, protocol), scenario)
    live = LiveRun(make_controller(name, case, protocol), scenario, nominal=case.nominal)
    sizes = np.random.default_rng(3).integers(1, 12, size=10_000)
    i = 0
    while live.step < scenario.n_steps:
        live.advance(min(int(sizes[i]), scenario.n_steps - live.step))
        i += 1
    assert i > 50  # many windows
    np.testing.assert_array_equal(live.state, whole.state[-1])
    np.testing.assert_array_equal(live.result().torque, whole.torque)


def test_windows_of_a_long_delay_with_jitter_are_the_whole_run():
    """The ring of pending commands and the earlier instants carried across windows."""
    protocol = paper_protocol().replace(duration=1.0, actuation_delay=0.012)
    protocol = protocol.replace(sensors=SensorModel(sampling_jitter=2e-4))
    case = get_case("case0")
    scenario = protocol.scenario(case)
    whole = simulate(make_controller("lqr", case, protocol), scenario)
    live = LiveRun(make_controller("lqr", case, protocol), scenario, nominal=case.nominal)
    while live.step < scenario.n_steps:
        live.advance(min(7, scenario.n_steps - live.step))
    np.testing.assert_array_equal(live.result().state, whole.state)


def test_the_delay_reaches_twenty_periods_and_may_grow_mid_run():
    session = Session(controllers=("lqr",))
    assert session.setting_range("delay_s") == (0.0, 20 * session.protocol.sampling_period)
    session.handle({"type": "set", "name": "delay_s", "value": 0.1})
    assert session.scenario().actuation_delay == 0.1
    run = LiveRun(make_controller("lqr", get_case("case0"), paper_protocol()),
                  paper_protocol().scenario(get_case("case0")))  # fmt: skip
    run.advance(30)
    last = run.carry[K_UR : K_UL + 1].copy()
    assert np.all(last != 0.0)
    run.set_scenario(run.scenario.replace(actuation_delay=0.012))
    # The commands the longer delay reads and nobody kept repeat the last one.
    np.testing.assert_array_equal(run.carry[K_PENDING : K_PENDING + 4], np.tile(last, 2))
    run.advance(30)
    assert run.running


def _replay(text, name):
    protocol = protocol_from_dict(tomllib.loads(text), where="exported")
    case = protocol.robot
    return simulate(make_controller(name, case, protocol), protocol.scenario(case))


def test_pushes_and_commands_export_a_file_that_replays_the_run():
    session = Session(controllers=("dscndo-drive", "lqi"))
    session.advance(37)
    session.handle({"type": "push", "axis": "pitch", "size_Nm": 0.4})
    session.advance(50)
    session.handle({"type": "drive", "speed_m_per_s": 0.5, "yaw_rate_rad_per_s": 0.0, "seq": 1})
    session.advance(3)
    session.handle({"type": "drive", "speed_m_per_s": 0.5, "yaw_rate_rad_per_s": 1.0, "seq": 2})
    session.advance(120)
    session.handle({"type": "push", "axis": "yaw", "size_Nm": -0.05, "duration_s": 0.2})
    session.handle({"type": "drive", "speed_m_per_s": 0.0, "yaw_rate_rad_per_s": 0.0, "seq": 3})
    session.advance(200)
    files = session.scenario_files()
    assert len(files) == 2
    for robot, text in files:
        assert "[[push]]" in text and "[command]" in text
        result = _replay(text, robot.name)
        assert result.time[-1] == pytest.approx(session.time)
        np.testing.assert_array_equal(result.state[-1], robot.run.state)
    # The drive moved the tracking robots: the file is not a run at rest.
    assert abs(files[0][0].run.state[6]) > 0.05


def test_settings_at_t0_are_in_the_file_and_a_change_later_is_refused():
    session = Session(controllers=("dscndo",))
    session.handle({"type": "set", "name": "slope_deg", "value": 5.0})
    session.handle({"type": "set", "name": "payload_kg", "value": 0.5})
    session.handle({"type": "gain", "robot": 0, "key": "k11_per_s", "value": 40.0})
    session.advance(100)
    ((robot, text),) = session.scenario_files()
    assert "k11_per_s = 40.0" in text and "mb = 2.0" in text
    np.testing.assert_array_equal(_replay(text, "dscndo").state[-1], robot.run.state)
    session.handle({"type": "set", "name": "torque_limit_Nm", "value": 1.0})
    with pytest.raises(ParameterError, match="torque limit per wheel changed at t = 0.500 s"):
        session.scenario_files()
    assert session.events[-1]["kind"] == "setting"
    session.handle({"type": "restart"})
    session.advance(10)
    ((robot, text),) = session.scenario_files()
    assert "torque_limit = 1.0" in text


def test_a_gain_change_applies_at_the_next_sample():
    a = Session(controllers=("dscndo",))
    b = Session(controllers=("dscndo",))
    a.advance(100)
    b.advance(100)
    b.handle({"type": "gain", "robot": 0, "key": "k11_per_s", "value": 10.0})
    wa, wb = a.advance(1)[0], b.advance(1)[0]
    np.testing.assert_array_equal(wa["state"], wb["state"])  # the state at the sample
    assert wa["u"][0, 0] != wb["u"][0, 0]  # its torque already comes from the new gain
    assert b.events[-1]["text"] == "dscndo: k11_per_s = 10.0"


@pytest.mark.parametrize(
    ("message", "match"),
    [
        (
            {"type": "set", "name": "payload_kg", "value": 99},
            r"app.payload_kg = 99: must lie in \[0, 5\] kg",
        ),
        ({"type": "set", "name": "slope_deg", "value": "steep"}, r"app.slope_deg = 'steep'"),
        ({"type": "set", "name": "mass", "value": 1}, r"app.name = 'mass': choose one of"),
        ({"type": "push", "axis": "roll", "size_Nm": 1}, r"app.axis = 'roll'"),
        ({"type": "push", "axis": "pitch", "size_Nm": float("nan")}, r"app.size_Nm = nan"),
        ({"type": "drive", "speed_m_per_s": 9, "yaw_rate_rad_per_s": 0}, r"app.speed_m_per_s"),
        ({"type": "gain", "robot": 0, "key": "k11_per_s", "value": -1}, r"app.k11_per_s = -1"),
        ({"type": "gain", "robot": 3, "key": "k11_per_s", "value": 1}, r"app.robot = 3"),
        ({"type": "set", "name": "delay_s", "value": 0.0015}, r"actuation_delay = 0.0015"),
        (
            {"type": "set", "name": "delay_s", "value": 0.2},
            r"app.delay_s = 0.2: must lie in "
            r"\[0, 0.1\] s",
        ),
        ({"type": "controllers", "names": ["os:system"]}, r"controller = 'os:system'"),
        ({"type": "clock", "speed": 3.0}, r"app.speed = 3"),
        ({"type": "nope"}, r"message type = 'nope'"),
    ],
)
def test_a_bad_value_is_a_one_line_error_and_changes_nothing(message, match):
    session = Session(controllers=("dscndo",))
    session.advance(20)
    before = (dict(session.settings), list(session.pushes), session.scenario())
    with pytest.raises(ParameterError, match=match) as info:
        session.handle(message)
    assert "\n" not in str(info.value)
    assert (dict(session.settings), list(session.pushes), session.scenario()) == before
    assert session.advance(5)[0]["t"].size == 5  # the run goes on


def test_module_attr_controllers_are_offered_from_the_command_line_only():
    name = "_app_helpers:zero_controller"
    session = Session(controllers=(name,), extra_controllers=(name,))
    assert session.choices[-1] == name
    session.advance(400)
    assert not session.robots[0].run.running  # open loop: the robot falls, as a result
    assert "fell" in session.robots[0].run.result().message


def test_exports_go_to_the_export_folder_only_and_never_replace_a_file(tmp_path):
    from mwip.app.export import export_run

    session = Session(controllers=("dscndo", "lqr"))
    session.advance(30)
    session.handle({"type": "push", "axis": "pitch", "size_Nm": 0.5})
    session.advance(300)
    folder = tmp_path / "exports"
    written = []
    for what in ("toml", "toml", "csv", "npz", "gif"):
        written += export_run(session, {"type": "export", "what": what, "seconds": 1.0}, folder)
    assert len(written) == 10 and len(set(written)) == 10  # two robots; nothing replaced
    assert all(p.parent == folder for p in written)
    csv_text = next(p for p in written if p.suffix == ".csv").read_text()
    assert csv_text.startswith("time_s,psi_rad,theta_rad")
    assert "tau_d_2_Nm" in csv_text.splitlines()[0]
    npz = np.load(next(p for p in written if p.suffix == ".npz"))
    np.testing.assert_array_equal(npz["final_state"], session.robots[0].run.state)
    assert "[[push]]" in str(npz["scenario_toml"])
    gif = next(p for p in written if p.suffix == ".gif")
    assert gif.read_bytes()[:6] == b"GIF89a"
    with pytest.raises(ParameterError, match="app.what = '../x'"):
        export_run(session, {"type": "export", "what": "../x"}, folder)
    with pytest.raises(ParameterError, match="app.seconds = 1000"):
        export_run(session, {"type": "export", "what": "gif", "seconds": 1000}, folder)
