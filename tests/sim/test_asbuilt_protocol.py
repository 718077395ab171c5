"""Scenario files of the robot as built: [motor], [imu], [estimator], the robot preset
and encoder_on_motor_shaft; every new key validated, round trip through to_toml."""

from __future__ import annotations

import math
import tomllib

import pytest

from mwip.control.motor_drive import VoltageDrive
from mwip.errors import ScenarioFileError
from mwip.plant.robots import ROBOTS
from mwip.sim.protocol import _ESTIMATOR_KEYS, _IMU_KEYS, _MOTOR_KEYS, protocol_from_dict

MOTOR = {
    "supply_voltage_V": 12.0,
    "resistance_ohm": 2.0,
    "torque_constant_Nm_per_A": 0.011,
    "back_emf_constant_Vs_per_rad": 0.011,
}


def test_defaults_have_no_motor_or_imu():
    p = protocol_from_dict({})
    assert p.motor is None and p.imu is None and p.estimator is None
    assert p.rotor_inertia is None and p.gear_ratio is None


@pytest.mark.parametrize("name", list(ROBOTS))
def test_preset_sets_the_robot_as_built(name):
    p = protocol_from_dict({"protocol": {"robot": name}})
    r = ROBOTS[name]
    assert p.motor == r.motor and p.imu == r.imu
    assert p.rotor_inertia == r.params.rotor_inertia and p.gear_ratio == r.params.gear_ratio
    assert p.sensors.encoder_cpr == r.encoder_cpr
    assert p.sensors.encoder_on_motor_shaft == r.encoder_on_motor_shaft
    assert p.estimator.tilt == ("kalman" if r.accelerometer else "noise")
    back = protocol_from_dict(tomllib.loads(p.to_toml()))
    assert back == p
    if name == "nxtway-gs":  # a robot of its own: the file's robot is the preset's
        assert p.robot.plant == r.params and p.robot.nominal == r.params
    else:
        assert p.robot is None


def test_tables_override_the_preset_and_round_trip():
    data = {
        "protocol": {"robot": "reference-gearmotor"},
        "motor": {"inductance_H": 1e-4, "current_limit_A": 3.0},
        "imu": {"position_m": [0.0, 0.0, 0.2], "gyro_noise_rad_per_s": 0.001},
        "estimator": {"tilt": "complementary", "time_constant_s": 0.3, "speed": "lowpass"},
        "sensors": {"encoder_cpr": 128},
        "protocol_extra": None,
    }
    del data["protocol_extra"]
    data["protocol"]["substep"] = 0.0001  # L/R = 46 us: substep < 2.5 L/R
    p = protocol_from_dict(data)
    assert p.motor.inductance == 1e-4 and p.motor.current_limit == 3.0
    assert p.motor.resistance == ROBOTS["reference-gearmotor"].motor.resistance
    assert p.imu.position == (0.0, 0.0, 0.2)
    assert p.estimator.tilt == "complementary" and p.estimator.speed == "lowpass"
    assert p.sensors.encoder_cpr == 128 and p.sensors.encoder_on_motor_shaft
    assert protocol_from_dict(tomllib.loads(p.to_toml())) == p
    from mwip.plant.cases import CASES
    from mwip.sim.protocol import make_controller

    c = make_controller("dscndo", CASES["case1"], p)
    assert isinstance(c, VoltageDrive)
    assert p.scenario(CASES["case1"]).params.rotor_inertia == 3e-6


def test_motor_without_preset_needs_the_four_constants():
    p = protocol_from_dict({"motor": MOTOR})
    assert p.motor.supply_voltage == 12.0
    with pytest.raises(ScenarioFileError, match=r"\[motor\].*missing key\(s\) resistance_ohm"):
        protocol_from_dict({"motor": {k: v for k, v in MOTOR.items() if k != "resistance_ohm"}})


@pytest.mark.parametrize("key", list(_MOTOR_KEYS))
def test_every_motor_key_is_validated(key):
    bad = dict(MOTOR, **{key: -1.0})
    with pytest.raises(ScenarioFileError, match=r"\[motor\]"):
        protocol_from_dict({"motor": bad})
    with pytest.raises(ScenarioFileError, match=rf"\[motor\].*{key} = 'x' must be a number"):
        protocol_from_dict({"motor": dict(MOTOR, **{key: "x"})})


@pytest.mark.parametrize("key", list(_IMU_KEYS))
def test_every_imu_key_is_validated(key):
    vector = key in ("position_m", "accel_bias_m_per_s2", "gyro_bias_rad_per_s")
    bad = [0.0, 0.0] if vector else -1.0
    with pytest.raises(ScenarioFileError, match=rf"\[imu\].*{key}|\[imu\].*accel_noise|"
                                                r"\[imu\].*gyro"):  # fmt: skip
        protocol_from_dict({"imu": {key: bad}})
    with pytest.raises(ScenarioFileError, match=r"\[imu\]"):
        protocol_from_dict({"imu": {key: "x"}})


@pytest.mark.parametrize("key", list(_ESTIMATOR_KEYS))
def test_every_estimator_key_is_validated(key):
    imu = {"gyro_noise_rad_per_s": 0.001}
    bad = "magic" if key in ("tilt", "speed") else -1.0
    if key == "observer_jerk_density_rad2_per_s5" or key == "kalman_tilt_noise_rad":
        bad = 0.0
    with pytest.raises(ScenarioFileError, match=r"\[estimator\]"):
        protocol_from_dict({"imu": imu, "estimator": {key: bad}})


def test_other_refusals():
    with pytest.raises(ScenarioFileError, match="unknown key.*'volts'"):
        protocol_from_dict({"motor": dict(MOTOR, volts=1.0)})
    with pytest.raises(ScenarioFileError, match="unknown key.*'bias'"):
        protocol_from_dict({"imu": {"bias": 1.0}})
    with pytest.raises(ScenarioFileError, match="unknown key.*'kind'"):
        protocol_from_dict({"imu": {}, "estimator": {"kind": "x"}})
    with pytest.raises(ScenarioFileError, match="robot = 'segway'.*reference-gearmotor"):
        protocol_from_dict({"protocol": {"robot": "segway"}})
    with pytest.raises(ScenarioFileError, match="needs an imu"):
        protocol_from_dict({"estimator": {"tilt": "kalman"}})
    with pytest.raises(ScenarioFileError, match="encoder_on_motor_shaft = 1 must be true or false"):
        protocol_from_dict({"sensors": {"encoder_on_motor_shaft": 1}})
    with pytest.raises(ScenarioFileError, match="2.5 L/R"):
        protocol_from_dict({"motor": dict(MOTOR, inductance_H=1e-4)})
    assert math.isinf(protocol_from_dict({"motor": MOTOR}).motor.current_limit)
