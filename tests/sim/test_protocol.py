"""Scenario files: every key validated, unknown keys rejected, round trip."""

import math
import tomllib

import pytest

from mwip.errors import ScenarioFileError
from mwip.sim.protocol import Protocol, load_protocol, paper_protocol, protocol_from_dict


def test_paper_protocol_is_the_issue_protocol():
    p = paper_protocol()
    assert p.duration == 10.0 and p.sampling_period == 0.005 and p.substep == 0.001
    assert p.initial_tilt == 0.05 and p.torque_limit == 1.5
    assert p.sensors.tilt_noise == 0.002 and p.sensors.gyro_noise == 0.01
    assert p.sensors.encoder_cpr == 1024
    assert [(q.start, q.stop, q.torque) for q in p.pushes] == [
        (3.0, 3.2, (0.0, 0.3, 0.0)),
        (6.0, 6.2, (0.0, 0.0, 0.05)),
    ]
    assert p.fall_angle == pytest.approx(math.radians(60))
    assert p == Protocol()


def test_round_trip_through_toml():
    p = paper_protocol().replace(duration=3.0, seed=9)
    assert protocol_from_dict(tomllib.loads(p.to_toml())) == p


def test_example_robot_file_loads():
    p = load_protocol("scenarios/my_robot.toml")
    assert p.robot is not None
    assert p.robot.plant.mb == 2.2 and p.robot.nominal.l == 0.09 and p.robot.plant.l == 0.10
    assert p.torque_limit == 0.8


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"protocol": {"duratoin": 3.0}}, "unknown key(s) 'duratoin'"),
        ({"extra": {}}, "unknown key(s) 'extra'"),
        ({"protocol": {"duration": -1.0}}, "duration = -1.0: must be a finite value > 0"),
        ({"protocol": {"duration": "long"}}, "duration = 'long' must be a number"),
        ({"protocol": {"substep": 0.002}}, "must divide sampling_period"),
        ({"protocol": {"seed": 1.5}}, "seed = 1.5 must be a whole number"),
        ({"sensors": {"encoder_cpr": -3}}, "encoder_cpr = -3"),
        ({"sensors": {"noise": 1}}, "unknown key(s) 'noise'"),
        ({"push": [{"start": 1, "stop": 2}]}, "missing key(s) torque"),
        ({"push": [{"start": 1, "stop": 2, "torque": [1, 2]}]}, "must be 3 numbers"),
        ({"push": [{"start": 2, "stop": 1, "torque": [0, 0, 0]}]}, "must be >= start"),
        ({"robot": {"mb": -1.0}}, "RobotParams.mb = -1.0: must be > 0"),
        ({"robot": {"mass": 1.0}}, "unknown key(s) 'mass'"),
        ({"nominal": {"Izz": -1e-3}}, "RobotParams.Izz = -0.001: must be >= 0"),
    ],
)
def test_bad_values_are_named(data, message):
    with pytest.raises(ScenarioFileError) as info:
        protocol_from_dict(data, where="f.toml")
    assert message in str(info.value)
    assert str(info.value).startswith("f.toml")


def test_unreadable_and_invalid_files(tmp_path):
    with pytest.raises(ScenarioFileError, match="cannot read scenario file"):
        load_protocol(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[protocol\nduration = 1")
    with pytest.raises(ScenarioFileError, match="not valid TOML"):
        load_protocol(bad)


def test_numpy_scalars_are_accepted_and_normalised():
    import numpy as np

    from mwip import RobotParams, SensorModel

    p = RobotParams.reference().replace(mb=np.int64(2), l=np.float32(0.1))
    assert type(p.mb) is float and p.mb == 2.0
    s = SensorModel(np.float64(0.1), 0.0, np.int64(3))
    assert type(s.tilt_noise) is float and type(s.encoder_cpr) is int
    with pytest.raises(ValueError, match="RobotParams.mb = True: must be a real number"):
        RobotParams.reference().replace(mb=True)


def test_a_protocol_without_pushes_reads_back_without_pushes():
    # A file without [[push]] tables has the paper's pushes; to_toml says "push = []".
    protocol = paper_protocol().replace(pushes=())
    back = protocol_from_dict(tomllib.loads(protocol.to_toml()))
    assert back.pushes == ()
    assert back == protocol
    with_pushes = paper_protocol()
    assert "push = []" not in with_pushes.to_toml()
    assert protocol_from_dict(tomllib.loads(with_pushes.to_toml())).pushes == with_pushes.pushes
