"""Design verdicts and gains that pass (mwip.analysis.design, mwip design; issue 12)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mwip import RobotParams, paper_protocol
from mwip.analysis.design import design_report, suggest_gains
from mwip.analysis.linearise import sampled_loop_radius
from mwip.control import LQR, ndo_rate, sampled_loop_eigenvalues
from mwip.control.gains import apply_gains
from mwip.errors import ParameterError
from mwip.plant.cases import custom_case
from mwip.sim.protocol import load_protocol

SCENARIO = Path(__file__).parents[2] / "scenarios" / "my_robot.toml"
REF = RobotParams.reference()


def _on(robot: RobotParams, **changes):
    return paper_protocol().replace(robot=custom_case(robot), **changes)


def _with_gains(protocol, *texts):
    return protocol.replace(controllers=apply_gains(protocol.controllers, texts))


# A 2.2 kg robot on 0.065 m wheels with a tall body: Lemma 1 guarantees nothing.
TALL = load_protocol(SCENARIO).robot.plant.replace(l=0.13)
# Heavy, large wheels under a flat body: rho = (m11 + m12)/m22 is large.
WHEELY = REF.replace(l=0.01, r=0.12, mw=1.0, Iwa=0.0072, Iwd=0.0036, Ixx=1e-4, Iyy=1e-4,
                     Izz=1e-4)  # fmt: skip


def test_linearised_loop_equals_the_lqr_eigenvalue_analysis():
    protocol = paper_protocol()
    for c in (LQR.paper(), LQR.design(REF)):
        radius, _ = sampled_loop_radius(c, REF, protocol)
        lam = sampled_loop_eigenvalues(REF, c)
        want = np.max(np.abs(lam[np.abs(lam - 1.0) > 1e-7]))
        assert radius == pytest.approx(want, rel=1e-6)


def test_the_reference_robot_passes_the_gain_conditions():
    r = design_report(paper_protocol(), headroom=False)
    for name in ("theorem1_gamma", "dsc_rates_vs_Ts"):
        assert r.get(name, "dsc").passed and r.get(name, "dscndo").passed
    assert r.get("lemma1_beta", "dscndo").passed and r.get("ndo_rate_vs_Ts", "dscndo").passed
    assert r.get("sampled_loop", "dscndo").passed
    # The paper's printed LQR gain is unstable in the sampled loop with differenced encoders.
    assert not r.get("sampled_loop", "lqr-paper").passed


def test_each_condition_fails_on_a_robot_or_gains_that_break_it():
    beta = design_report(_on(TALL), headroom=False).get("lemma1_beta", "dscndo")
    assert not beta.passed and beta.value < 0 and "raise X^-1 to" in beta.advice
    gamma = design_report(_on(WHEELY), headroom=False).get("theorem1_gamma", "dscndo")
    assert not gamma.passed and "a1 <= 0: make k11 > rho" in gamma.advice
    slow = _with_gains(paper_protocol(), "dsc.T11_s=0.05")
    assert "a5 <= 0" in design_report(slow, headroom=False).get("theorem1_gamma", "dsc").advice
    fast = _with_gains(paper_protocol(), "dscndo.x_inv=1.0")
    ndo = design_report(fast, headroom=False).get("ndo_rate_vs_Ts", "dscndo")
    assert not ndo.passed and "sample faster" in ndo.advice
    rates = design_report(_with_gains(paper_protocol(), "dsc.k21_per_s=150"), headroom=False)
    assert not rates.get("dsc_rates_vs_Ts", "dsc").passed
    loop = design_report(_with_gains(paper_protocol(), "dscndo.k21_per_s=400"), headroom=False,
                         controllers=("dscndo",)).get("sampled_loop", "dscndo")  # fmt: skip
    assert not loop.passed and loop.value > 1.0
    weak = design_report(paper_protocol().replace(torque_limit=0.05), controllers=("dscndo",))
    head = weak.get("torque_headroom", "dscndo")
    assert not head.passed and "higher torque limit" in head.advice
    ok = design_report(paper_protocol(), controllers=("dscndo",)).get("torque_headroom", "dscndo")
    assert ok.passed and 0.0 < ok.value < 1.0


def test_suggested_gains_pass_and_explain_when_impossible():
    protocol = _on(TALL)
    gains = suggest_gains(protocol, target_beta=5.0)
    fixed = protocol.replace(controllers=gains)
    r = design_report(fixed, headroom=False, controllers=("dsc", "dscndo"))
    assert r.passed, r.to_text()
    assert ndo_rate(TALL, min(gains.dscndo.x_inv), 2.0) == pytest.approx(5.0)
    fast = _on(WHEELY, sampling_period=0.0005, substep=0.00025)
    with pytest.raises(ParameterError, match=r"observer rate .* ask for a smaller beta"):
        suggest_gains(fast, target_beta=5.0)
    wheely = suggest_gains(fast, target_beta=0.2)
    r = design_report(fast.replace(controllers=wheely), headroom=False, controllers=(),
                      target_beta=0.2)  # fmt: skip
    assert r.passed, r.to_text()
    with pytest.raises(ParameterError, match=r"sample faster: Ts <= "):
        suggest_gains(_on(WHEELY))


def test_cli_prints_verdicts_and_writes_a_passing_scenario(tmp_path):
    robot = tmp_path / "tall.toml"
    text = SCENARIO.read_text().replace("l = 0.10", "l = 0.13").replace("l = 0.09", "l = 0.13")
    robot.write_text(text)
    out = tmp_path / "fixed.toml"
    mwip = str(Path(sys.executable).with_name("mwip"))
    done = subprocess.run([mwip, "design", "--scenario", str(robot), "--write", str(out)],
                          capture_output=True, text=True, timeout=180)  # fmt: skip
    assert done.returncode == 0, done.stderr
    first, written = done.stdout.split(f"wrote {out}")
    assert "FAIL lemma1_beta [dscndo]" in first and "PASS lemma1_beta" in written
    fixed = load_protocol(out)
    assert fixed.controllers.dscndo is not None and fixed.robot == load_protocol(robot).robot
    again = subprocess.run([mwip, "design", "--scenario", str(robot), "--write", str(out)],
                           capture_output=True, text=True, timeout=180)  # fmt: skip
    assert again.returncode == 2 and "already exists" in again.stderr
