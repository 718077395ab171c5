"""What ``mwip design --write`` writes (mwip.analysis.design): an unstable designed LQR
replaced, the changed values rounded without losing a check, what gains cannot fix said,
and the options checked once for every caller."""

from __future__ import annotations

from pathlib import Path

import pytest

from mwip import paper_protocol
from mwip.analysis.design import (
    LQR_CANDIDATES,
    WRITE_DIGITS,
    Check,
    DesignReport,
    check_options,
    design_report,
    round_gains,
    suggest_gains,
    unfixable,
)
from mwip.analysis.linearise import sampled_loop_radius
from mwip.control import ndo_rate
from mwip.control.gains import LQRSettings, apply_gains
from mwip.errors import ParameterError
from mwip.plant.cases import custom_case
from mwip.sim.protocol import load_protocol, make_controller

SCENARIO = Path(__file__).parents[2] / "scenarios" / "my_robot.toml"
TALL = load_protocol(SCENARIO).robot.plant.replace(l=0.13)
HOT_K = "lqr.K=[[20,2,3,-1],[20,2,3,1]]"


def _protocol(*gains):
    p = paper_protocol().replace(robot=custom_case(TALL))
    return p.replace(controllers=apply_gains(p.controllers, gains))


def _radius(name, protocol):
    case = protocol.robot
    return sampled_loop_radius(make_controller(name, case, protocol), case.plant, protocol)[0]


def test_an_unstable_designed_lqr_gets_the_first_stable_weights_and_a_stable_one_is_kept():
    hot = _protocol(HOT_K)
    assert _radius("lqr", hot) > 1.0
    gains = suggest_gains(hot)
    Q, R = LQR_CANDIDATES[0]
    assert gains.lqr == LQRSettings(Q=Q, R=R)
    assert _radius("lqr", hot.replace(controllers=gains)) < 1.0
    assert suggest_gains(_protocol()).lqr is None  # the default design is stable: untouched


def test_rounding_changes_only_what_was_changed_and_keeps_every_check():
    protocol = _protocol("dsc.T11_s=0.05", HOT_K)
    gains = suggest_gains(protocol)
    assert gains.dsc.gains.T11 != round(gains.dsc.gains.T11, 6)  # not a short number
    rounded, digits = round_gains(protocol, gains)
    assert digits == WRITE_DIGITS == 3
    assert rounded.dsc.gains.T11 == 0.0172
    assert rounded.dsc.gains.k11 == 35.0 and rounded.dsc.gains.T12 == 0.015  # kept
    x = rounded.dscndo.x_inv[0]
    assert x == float(f"{x:.3g}") and x >= gains.dscndo.x_inv[0]  # up: beta stays >= 5
    assert ndo_rate(protocol.as_built(TALL), x, 2.0) >= 5.0
    report = design_report(protocol.replace(controllers=rounded), controllers=("lqr", "dsc",
                           "dscndo"), headroom=False)  # fmt: skip
    assert report.passed, report.to_text()


def test_what_gains_cannot_fix_is_said_with_its_reason():
    def fail(name, controller):
        return Check(name, controller, False, 2.0, "< 1", "detail")

    report = DesignReport("r", 0.005, (
        fail("sampled_loop", "lqr-paper"), fail("torque_headroom", "lqr-paper"),
        fail("sampled_loop", "dsc"), fail("torque_headroom", "dsc"),
        fail("torque_headroom", "dscndo"), fail("sampled_loop", "lqr"),
        Check("sampled_loop", "dscndo", True, 0.9, "< 1", "detail"),
    ))  # fmt: skip
    lines = unfixable(report)
    assert len(lines) == 6 and all(": not fixed by --write: " in ln for ln in lines)
    assert "paper's printed gain K" in lines[0] and "paper's printed gain K" in lines[1]
    assert "continuous-time design" in lines[2] and "sample faster" in lines[2]
    assert "its sampled loop is unstable" in lines[3]
    assert "set by the pushes and the torque limit" in lines[4]
    assert "no LQR weights tried" in lines[5]


def test_the_options_are_checked_once_under_the_callers_names():
    assert check_options(2.0, 5.0) == (2.0, 5.0)
    with pytest.raises(ParameterError, match=r"^--beta = -5.0: must be a finite value > 0 1/s"):
        check_options(2.0, -5.0, ("--max-tilt-rate", "--beta"))
    with pytest.raises(ParameterError, match=r"^max_tilt_rate = nan"):
        design_report(paper_protocol(), max_tilt_rate=float("nan"))
    with pytest.raises(ParameterError, match=r"^target_beta = 0"):
        suggest_gains(paper_protocol(), target_beta=0)
