"""The firmware's sensing and actuation in C (mwip.codegen.io) against the simulator's loop.

A closed-loop run of the robot as built records the raw readings (gyro, accelerometer,
encoder counts) the loop's estimators saw, the measurement y they made and the duties
the torque-to-duty conversion gave. The generated C, fed the same readings and torque
commands, must reproduce y and the duties bit for bit in double on the host, and compile
without a warning in float.
"""

import ctypes
import subprocess
from pathlib import Path

import numpy as np
import pytest

import mwip
from mwip.codegen.io import export_io, io_replay, raw_readings
from mwip.errors import ParameterError
from mwip.sim.protocol import asbuilt_protocol, make_controller
from mwip.sim.scenario import EstimatorModel

needs_gcc = pytest.mark.needs_tools("gcc")
_CASE = mwip.CASES["case0"]
_FLAGS = ["-std=c99", "-O2", "-Wall", "-Wextra", "-Wpedantic", "-Wshadow", "-Wconversion",
          "-Werror"]  # fmt: skip
_FLOAT_FLAGS = ["-Wdouble-promotion", "-Wfloat-conversion"]


def _run(protocol, controller="dscndo", duration=None):
    if duration is not None:
        protocol = protocol.replace(duration=duration)
    scenario = protocol.scenario(_CASE)
    result = mwip.simulate(make_controller(controller, _CASE, protocol), scenario)
    assert result.success, result.message
    return protocol, scenario, result


@pytest.fixture(scope="module")
def whole_run():
    """The as-built protocol's whole 10 s run (Kalman tilt, differenced motor encoders)."""
    return _run(asbuilt_protocol())


def _library(scenario, motor, folder: Path, precision: str):
    export_io(scenario, folder, name="io", precision=precision, motor_nominal=motor)
    lib = folder / "libio.so"
    extra = _FLOAT_FLAGS if precision == "float" else []
    out = subprocess.run(
        ["gcc", *_FLAGS, *extra, "-shared", "-fPIC", str(folder / "io.c"), "-o", str(lib), "-lm"],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    dll = ctypes.CDLL(str(lib))
    real = ctypes.c_double if precision == "double" else ctypes.c_float
    dll.io_reset.argtypes = [ctypes.c_void_p, ctypes.c_int32, ctypes.c_int32]
    dll.io_sense.argtypes = [ctypes.c_void_p, real, real, real, ctypes.c_int32, ctypes.c_int32,
                             ctypes.POINTER(real)]  # fmt: skip
    dll.io_duty.argtypes = [ctypes.c_void_p, ctypes.POINTER(real), ctypes.POINTER(real)]
    return dll, real


def _c_replay(scenario, motor, raw, torque, before, folder, precision="double"):
    """The generated C over the readings: (y, duty) per step."""
    dll, real = _library(scenario, motor, folder, precision)
    state = ctypes.create_string_buffer(1024)  # larger than any configuration's state
    dll.io_reset(state, int(before[0]), int(before[1]))
    n = len(raw)
    ys, duties = np.empty((n, 5)), np.empty((n, 2))
    y, u, d = (real * 5)(), (real * 2)(), (real * 2)()
    for j in range(n):
        g, ax, az, cr, cl = raw[j]
        dll.io_sense(state, g, ax, az, int(cr), int(cl), y)
        u[0], u[1] = torque[j]
        dll.io_duty(state, u, d)
        ys[j], duties[j] = list(y), list(d)
    return ys, duties


def _duties(result):
    return np.stack([result.aux["duty_r"], result.aux["duty_l"]], axis=1)


@needs_gcc
def test_c_matches_the_loop_bit_for_bit_over_a_whole_run(whole_run, tmp_path):
    protocol, scenario, result = whole_run
    raw, before = raw_readings(result)
    assert len(raw) == 2000
    # The readings are those the loop's estimators saw: its own code over them gives
    # back its measurement and duties exactly.
    y_py, d_py = io_replay(scenario, raw, result.torque, before, motor_nominal=protocol.motor)
    assert np.array_equal(y_py, result.measurement)
    assert np.array_equal(d_py, _duties(result))
    y_c, d_c = _c_replay(scenario, protocol.motor, raw, result.torque, before, tmp_path)
    assert np.array_equal(y_c, result.measurement)
    assert np.array_equal(d_c, _duties(result))
    # The run exercises the conversion: both signs of duty, braking and driving.
    assert np.any(d_c > 0.05) and np.any(d_c < -0.05)
    w = 30.0 * np.stack([result.measurement[:, 2] - result.measurement[:, 1]] * 2, axis=1)
    assert np.any(result.torque * w < 0.0) and np.any(result.torque * w > 0.0)


_VARIANTS = {
    # every tilt filter and wheel-speed estimator, encoders on the motor and the wheel,
    # a driver deadband and a nominal motor that differs from the true one
    "complementary-lowpass": dict(estimator=EstimatorModel(tilt="complementary",
                                                           speed="lowpass")),
    "kalman-observer": dict(estimator=EstimatorModel(tilt="kalman", speed="observer")),
    "complementary-observer-wheel-encoder": dict(
        estimator=EstimatorModel(tilt="complementary", speed="observer"),
        sensors=mwip.SensorModel(encoder_cpr=1024)),
    "kalman-difference-deadband": dict(deadband=0.3),
}  # fmt: skip


@needs_gcc
@pytest.mark.parametrize("variant", sorted(_VARIANTS))
def test_c_matches_the_loop_for_every_estimator(variant, tmp_path):
    changes = dict(_VARIANTS[variant])
    deadband = changes.pop("deadband", None)
    protocol = asbuilt_protocol().replace(**changes)
    if deadband is not None:
        protocol = protocol.replace(motor=protocol.motor.replace(deadband_voltage=deadband))
    protocol, scenario, result = _run(protocol, duration=3.5)
    raw, before = raw_readings(result)
    y_c, d_c = _c_replay(scenario, protocol.motor, raw, result.torque, before, tmp_path)
    assert np.array_equal(y_c, result.measurement)
    assert np.array_equal(d_c, _duties(result))
    if deadband is not None:
        moving = np.abs(d_c) > 0
        assert np.all(np.abs(d_c[moving]) > deadband / protocol.motor.supply_voltage)


@needs_gcc
def test_float_compiles_clean_and_stays_close(whole_run, tmp_path):
    protocol, scenario, result = whole_run
    raw, before = raw_readings(result)
    y_f, d_f = _c_replay(scenario, protocol.motor, raw, result.torque, before, tmp_path,
                         precision="float")  # fmt: skip
    dy = np.max(np.abs(y_f - result.measurement), axis=0)
    # theta, theta_dot within float round-off of the filter; the rates carry a whole
    # count's quantum (res / Ts = 0.65 rad/s) when float rounds an angle across a count
    assert dy[0] < 1e-4 and dy[1] < 1e-4
    assert np.max(np.abs(d_f - _duties(result))) < 0.05


def test_raw_readings_need_an_imu_run():
    result = mwip.simulate(mwip.control.LQR.paper(), mwip.Scenario(duration=0.05))
    with pytest.raises(ParameterError, match="no IMU"):
        raw_readings(result)


@pytest.mark.parametrize(
    "changes, message",
    [
        (dict(imu=None, estimator=None), "no IMU"),
        (dict(estimator=EstimatorModel(tilt="noise")), "not firmware"),
        (dict(sensors=mwip.SensorModel(encoder_cpr=0)), "encoder_cpr = 0"),
        (dict(motor=None), "no motor"),
    ],
)
def test_refuses_what_firmware_cannot_do(changes, message, tmp_path):
    scenario = asbuilt_protocol().scenario(_CASE).replace(**changes)
    with pytest.raises(ParameterError, match=message):
        export_io(scenario, tmp_path)
    assert not list(tmp_path.iterdir())


def test_precision_and_name_are_checked(tmp_path):
    scenario = asbuilt_protocol().scenario(_CASE)
    with pytest.raises(ParameterError, match="precision"):
        export_io(scenario, tmp_path, precision="half")
    with pytest.raises(ParameterError, match="C keyword"):
        export_io(scenario, tmp_path, name="math")


class _RawIOInPython:
    """A raw_io controller made of the loop's own pieces (estimation, torque law,
    torque-to-duty): run by the Python loop it must retrace the compiled loop's run of
    the same controller behind VoltageDrive exactly."""

    raw_io = True

    def __init__(self, controller, scenario, motor):
        from mwip.sim.inputs import loop_inputs

        self.ctl = controller
        self.L = loop_inputs(scenario, 0, 1, motor_nominal=motor)
        self.sampling_period = controller.sampling_period

    def reset(self, counts):
        from mwip.sim.slots import K_PREV_L, K_PREV_R, K_SIZE

        self.c = np.zeros(K_SIZE)
        self.c[K_PREV_R], self.c[K_PREV_L] = np.asarray(counts) * self.L.enc_res
        self.first = True
        return None

    def step(self, mem, raw):
        from mwip.plant._kernels import I_NG, torque_to_duty
        from mwip.sim._kernels import estimate
        from mwip.sim.slots import A_NOM, K_RATE_L, K_RATE_R

        L, c, res = self.L, self.c, self.L.enc_res
        y = np.empty(5)
        estimate(L, c, raw[0], raw[1], raw[2], raw[3] * res, raw[4] * res, self.first, 0.0, y)
        if self.first:
            mem = self.ctl.reset(y)
            self.first = False
        u, mem = self.ctl.step(mem, y)
        mem = self.ctl.applied(mem, u)
        Mn, N = L.act[A_NOM:], L.P[I_NG]
        self._duty = [torque_to_duty(Mn, N, u[0], c[K_RATE_R]),
                      torque_to_duty(Mn, N, u[1], c[K_RATE_L])]  # fmt: skip
        return u, mem

    def duty(self, mem):
        return self._duty


def test_the_loop_runs_raw_io_controllers_exactly():
    protocol = asbuilt_protocol().replace(duration=1.5)
    scenario = protocol.scenario(_CASE)
    drive = make_controller("dscndo", _CASE, protocol)
    reference = mwip.simulate(drive, scenario)
    raw_io = mwip.simulate(_RawIOInPython(drive.controller, scenario, protocol.motor), scenario)
    assert np.array_equal(raw_io.state, reference.state)
    assert np.array_equal(raw_io.measurement, reference.measurement)
    assert np.array_equal(raw_io.torque, reference.torque)
    assert np.array_equal(raw_io.aux["duty_r"], reference.aux["duty_r"])
    with pytest.raises(ParameterError, match="raw IMU"):
        mwip.simulate(_RawIOInPython(drive.controller, scenario, protocol.motor),
                      mwip.Scenario(duration=0.1))  # fmt: skip


def test_cli_export_c_writes_the_io_module_beside_the_controller(tmp_path):
    import sys

    toml = tmp_path / "asbuilt.toml"
    toml.write_text('[protocol]\nrobot = "reference-gearmotor"\n')
    cmd = [sys.executable, "-m", "mwip", "export-c", "--controller", "lqr-paper", "--io"]
    out = subprocess.run([*cmd, "--scenario", str(toml), "--out", str(tmp_path / "a")],
                         capture_output=True, text=True, timeout=120, check=False)  # fmt: skip
    assert out.returncode == 0, out.stderr
    names = sorted(p.name for p in (tmp_path / "a").iterdir())
    assert names == ["mwip_ctrl.c", "mwip_ctrl.h", "mwip_io.c", "mwip_io.h"]
    # without the robot as built: one line, exit 2, nothing written
    bad = subprocess.run([*cmd, "--out", str(tmp_path / "b")], capture_output=True, text=True,
                         timeout=120, check=False)  # fmt: skip
    assert bad.returncode == 2 and "no IMU" in bad.stderr and not (tmp_path / "b").exists()
