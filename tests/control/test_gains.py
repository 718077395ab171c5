"""Gains in scenario files and on the command line (issue 12)."""

from __future__ import annotations

import json
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from mwip import RobotParams, paper_protocol
from mwip.control import DSC, DSCNDO, LQR, DSCGains
from mwip.control.gains import ControllerGains, apply_gains, gains_from_dict
from mwip.errors import ParameterError, ScenarioFileError
from mwip.plant.cases import CASES
from mwip.sim.protocol import load_protocol, make_controller, protocol_from_dict
from mwip.studies import montecarlo as mc

TOML = """
[controller.dscndo]
k11_per_s = 40.0
k12_per_s = 30
k21_per_s = 45.0
k22_per_s = 38.0
T11_s = 0.01
T12_s = 0.02
x_inv = [0.02, 0.03, 0.04]

[controller.dsc]
k21_per_s = 50.0

[controller.lqr]
Q = [1.0, 2.0, 3.0, 4.0]
R = [[10.0, 0.0], [0.0, 20.0]]
"""


def test_gains_from_toml_equal_gains_from_python():
    protocol = protocol_from_dict(tomllib.loads(TOML))
    case = CASES["case1"]
    kw = {"sampling_period": 0.005, "torque_limit": 1.5}
    g = DSCGains(k11=40.0, k12=30.0, k21=45.0, k22=38.0, T11=0.01, T12=0.02)
    want = DSCNDO(case.nominal, g, x_inv=(0.02, 0.03, 0.04), **kw)
    assert np.array_equal(make_controller("dscndo", case, protocol).config, want.config)
    want = DSC(case.nominal, DSCGains(k21=50.0), **kw)
    assert np.array_equal(make_controller("dsc", case, protocol).config, want.config)
    want = LQR.design(case.nominal, np.diag([1.0, 2.0, 3.0, 4.0]), np.diag([10.0, 20.0]), **kw)
    assert np.array_equal(make_controller("lqr", case, protocol).config, want.config)
    # Without settings: the paper's defaults, as before.
    assert np.array_equal(make_controller("dscndo", case, paper_protocol()).config,
                          DSCNDO(case.nominal, **kw).config)  # fmt: skip
    # An LQR gain K given directly.
    K = LQR.paper().gain * 0.9
    p = protocol_from_dict({"controller": {"lqr": {"K": K.tolist()}}})
    assert np.array_equal(make_controller("lqr", case, p).gain, K)


def test_scenario_round_trips_its_gains():
    protocol = protocol_from_dict(tomllib.loads(TOML))
    again = protocol_from_dict(tomllib.loads(protocol.to_toml()))
    assert again == protocol and again.controllers == protocol.controllers


@pytest.mark.parametrize(
    ("table", "match"),
    [
        ({"dscndo": {"k11_per_s": -1.0}}, r"dscndo.k11_per_s = -1.0: must be a finite value > 0"),
        ({"dscndo": {"k11": 40.0}}, r"unknown key\(s\) 'k11'; allowed: T11_s"),
        ({"dsc": {"T12_s": "fast"}}, r"dsc.T12_s = 'fast': must be a real number"),
        ({"dscndo": {"x_inv": [1.0, 2.0]}}, r"x_inv = \[1.0, 2.0\]: must be one value or three"),
        ({"dscndo": {"x_inv": 0.0}}, r"x_inv = 0.0: must be a finite value > 0"),
        ({"lqi": {"kp": 1.0}}, r"\[controller.lqi\] has no settable gains"),
        (
            {"lqr": {"Q": [1.0, 2.0]}},
            r"lqr.Q = \[1.0, 2.0\]: has shape \(2,\); Q may be a "
            r"number \(times I4\), 4 diagonal entries or a symmetric \(4, 4\) array on x = ",
        ),
        ({"lqr": {"R": [1.0, -1.0]}}, r"R = \[1.0, -1.0\]: must be positive definite"),
        ({"lqr": {"Q": "five"}}, r"lqr.Q = 'five': must be real numbers"),
        ({"lqr": {"K": [[1.0] * 4] * 2, "Q": [1.0] * 4}}, r"the gain K or the weights Q, R"),
    ],
)
def test_bad_gains_are_named(table, match):
    with pytest.raises(ScenarioFileError, match=match):
        protocol_from_dict({"controller": table}, where="f.toml")


def test_cli_style_assignments():
    g = apply_gains(ControllerGains(), ["dscndo.k11_per_s=40", "x_inv=[0.02,0.03,0.04]"],
                    "dscndo")  # fmt: skip
    assert g.dscndo.gains.k11 == 40.0 and g.dscndo.x_inv == (0.02, 0.03, 0.04)
    assert g == gains_from_dict({"dscndo": {"k11_per_s": 40, "x_inv": [0.02, 0.03, 0.04]}})
    with pytest.raises(ParameterError, match="name the controller"):
        apply_gains(ControllerGains(), ["k11_per_s=40"])
    with pytest.raises(ParameterError, match="must be a number or a JSON array"):
        apply_gains(ControllerGains(), ["dsc.k11_per_s=fast"])


def _mwip() -> list[str]:
    return [str(Path(sys.executable).with_name("mwip"))]


def test_cli_gain_reaches_simulate_export_and_montecarlo(tmp_path):
    run = subprocess.run(_mwip() + ["simulate", "--case", "case0", "--controller", "dscndo",
                                    "--gain", "k11_per_s=-2", "--duration", "1"],
                         capture_output=True, text=True, timeout=60)  # fmt: skip
    assert run.returncode == 2 and "k11_per_s = -2" in run.stderr
    assert "Traceback" not in run.stderr
    out = tmp_path / "c"
    run = subprocess.run(_mwip() + ["export-c", "--controller", "dscndo", "--gain",
                                    "dscndo.x_inv=0.05", "--out", str(out)],
                         capture_output=True, text=True, timeout=120)  # fmt: skip
    assert run.returncode == 0, run.stderr
    default = tmp_path / "d"
    run = subprocess.run(_mwip() + ["export-c", "--controller", "dscndo", "--out", str(default)],
                         capture_output=True, text=True, timeout=120)  # fmt: skip
    assert (out / "mwip_ctrl.c").read_text() != (default / "mwip_ctrl.c").read_text()
    study = tmp_path / "mc"
    run = subprocess.run(_mwip() + ["montecarlo", "--n", "2", "--controllers", "dscndo,lqr",
                                    "--gain", "dscndo.k21_per_s=40", "--gain", "lqr.R=[30,30]",
                                    "--workers", "1", "--no-figure", "--out", str(study)],
                         capture_output=True, text=True, timeout=120)  # fmt: skip
    assert run.returncode == 0, run.stderr
    used = json.loads((study / "gains.json").read_text())
    assert used["dscndo"]["k21_per_s"] == 40.0 and used["dscndo"]["k11_per_s"] == 35.0
    want = LQR.design(RobotParams.reference(), None, 30.0 * np.eye(2))
    assert np.array_equal(np.array(used["lqr"]["K"]), want.gain)
    manifest = json.loads((study / "study.json").read_text())
    assert manifest["study"]["gains"]["dscndo"]["k21_per_s"] == 40.0
    proto = load_protocol(study / "protocol.toml")
    serial = mc.Execution(workers=1)
    table = mc.run(
        mc.MonteCarloSpec(n=2, controllers="dscndo,lqr", protocol=proto), execution=serial
    )
    assert table.equals(mc.read_table(study))
    other = mc.run(mc.MonteCarloSpec(n=2, controllers="dscndo,lqr"), execution=serial)
    assert not np.array_equal(other["rms_tilt_rad"], table["rms_tilt_rad"])
