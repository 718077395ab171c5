"""The whole firmware on emulated chips: the controller with its sensing and actuation
(mwip.codegen.io), raw readings in and PWM duties out, in closed loop with the robot as
built. Skips, naming the install command, without the cross toolchains and emulators.
"""

import subprocess
import sys

import numpy as np
import pytest

import mwip
from mwip.firmware import build_firmware
from mwip.firmware.pil_io import io_agreement, run_pil_io
from mwip.sim.protocol import asbuilt_protocol, make_controller
from mwip.sim.scenario import EstimatorModel

needs_m3 = pytest.mark.needs_target("cortex-m3")
needs_avr = pytest.mark.needs_target("atmega328p")

_CASE = mwip.CASES["case0"]
MWIP = [sys.executable, "-m", "mwip"]


def _setup(duration, name="lqr-paper", **changes):
    protocol = asbuilt_protocol().replace(duration=duration, **changes)
    return protocol, make_controller(name, _CASE, protocol).controller, protocol.scenario(_CASE)


@needs_m3
@pytest.mark.parametrize("name", ["lqr-paper", "dscndo", "dscndo-drive"])
def test_pil_io_cortex_m3_double_matches_the_python_loop(name, tmp_path):
    protocol, controller, scenario = _setup(2.0, name)
    fw = build_firmware(controller, "cortex-m3", tmp_path, io=scenario)
    run = run_pil_io(controller, scenario, fw)
    res = run.result
    assert res.status == "completed" and len(res.measurement) == 400
    a = io_agreement(run, controller, protocol.motor)
    # newlib's atan2/tanh on the chip, glibc's on the host: round-off, not bit for bit
    scale = np.max(np.abs(res.measurement), axis=0)
    assert np.all(a.y_abs <= 1e-12 * scale)
    assert a.duty_abs <= 1e-12 and a.torque_abs <= 1e-12
    assert a.tilt_abs_rad <= 1e-9 and a.same_outcome
    # what the chip returned is what drove the plant
    duty = np.stack([res.aux["duty_r"], res.aux["duty_l"]], axis=1)
    assert np.array_equal(duty, run.duty_chip)


@needs_m3
@needs_avr
@pytest.mark.parametrize("target", ["cortex-m3", "atmega328p"])
def test_pil_io_float_same_outcome_and_rms_tilt(target, tmp_path):
    protocol, controller, scenario = _setup(4.0)
    fw = build_firmware(controller, target, tmp_path, precision="float", io=scenario)
    run = run_pil_io(controller, scenario, fw)
    a = io_agreement(run, controller, protocol.motor)
    assert run.result.status == "completed" and a.same_outcome
    assert a.rms_tilt_rel <= 0.01
    assert 0.0 < a.duty_abs <= 1e-4
    if target == "atmega328p":
        assert set(run.cost) == {"sense", "controller", "duty"}
        assert np.all(run.cost["sense"][1:] > 1000) and np.all(run.cost["duty"] > 500)


@needs_m3
@needs_avr
@pytest.mark.parametrize(
    "estimator",
    [EstimatorModel(tilt="complementary", speed="lowpass"),
     EstimatorModel(tilt="kalman", speed="observer")],
    ids=["complementary-lowpass", "kalman-observer"],
)  # fmt: skip
def test_every_io_configuration_builds_without_warnings(estimator, tmp_path):
    _, controller, scenario = _setup(1.0, estimator=estimator)
    for target, precision in (("cortex-m3", "double"), ("cortex-m3", "float"),
                              ("atmega328p", "float")):  # fmt: skip
        fw = build_firmware(controller, target, tmp_path / f"{target}-{precision}",
                            precision=precision, io=scenario)  # fmt: skip
        assert fw.io and 0 < fw.flash_bytes <= fw.target.flash_bytes


@needs_m3
def test_cli_pil_io_and_the_as_built_scenario_needs_io(tmp_path):
    toml = tmp_path / "asbuilt.toml"
    toml.write_text('[protocol]\nrobot = "reference-gearmotor"\nduration = 0.5\n')
    base = [*MWIP, "firmware", "pil", "--target", "cortex-m3", "--controller", "lqr-paper",
            "--scenario", str(toml)]  # fmt: skip
    out = subprocess.run([*base, "--io"], capture_output=True, text=True, timeout=300,
                         check=False)  # fmt: skip
    assert out.returncode == 0, out.stderr
    assert "completed 0.5 s" in out.stdout and "same outcome" in out.stdout
    no_io = subprocess.run(base, capture_output=True, text=True, timeout=300, check=False)
    assert no_io.returncode == 2 and "--io" in no_io.stderr
    assert len(no_io.stderr.strip().splitlines()) == 1


@needs_m3
@needs_avr
def test_templates_compile_against_the_generated_modules(tmp_path):
    """The Cortex-M main loop and the Arduino sketch (with the Arduino core's micros()
    declared) compile without a warning against an --io export."""
    from importlib import resources

    from mwip.codegen.exact import export_c
    from mwip.codegen.io import export_io

    protocol, controller, scenario = _setup(1.0)
    templates = resources.files("mwip.firmware") / "templates"
    flags = ["-O2", "-Wall", "-Wextra", "-Werror", f"-I{tmp_path}"]
    for precision, folder in (("double", tmp_path / "m3"), ("float", tmp_path / "uno")):
        export_c(controller, folder, precision=precision)
        export_io(scenario, folder, precision=precision, motor_nominal=protocol.motor)
    m3 = ["arm-none-eabi-gcc", "-std=c99", "-mcpu=cortex-m3", "-mthumb", "-ffreestanding",
          *flags, f"-I{tmp_path / 'm3'}", "-c", str(templates / "cortex_m" / "main.c"), "-o",
          str(tmp_path / "main.o")]  # fmt: skip
    stub = tmp_path / "arduino_stub.h"
    stub.write_text("unsigned long micros(void);\n")
    sketch = templates / "arduino" / "mwip_balance" / "mwip_balance.ino"
    uno = ["avr-g++", "-mmcu=atmega328p", "-x", "c++", *flags, f"-I{tmp_path / 'uno'}",
           "-include", str(stub), "-c", str(sketch), "-o", str(tmp_path / "sketch.o")]  # fmt: skip
    for cmd in (m3, uno):
        out = subprocess.run(cmd, capture_output=True, text=True, check=False)
        assert out.returncode == 0, out.stderr
