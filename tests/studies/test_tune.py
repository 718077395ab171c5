"""The gain tuner (mwip.studies.tune, mwip tune; issue 12)."""

from __future__ import annotations

import math
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest

from mwip.control.gains import gains_from_dict
from mwip.errors import ParameterError
from mwip.studies import tune as tn

BAD = gains_from_dict({"dscndo": {"k11_per_s": 8.0, "k12_per_s": 8.0, "k21_per_s": 10.0,
                                  "k22_per_s": 10.0, "T11_s": 0.05, "T12_s": 0.05,
                                  "x_inv": 0.01}})  # fmt: skip


def test_a_falling_candidate_is_never_the_best():
    good = tn.Evaluation({"k11_per_s": 1.0}, J=0.5, failed=0, runs=10)
    falls = tn.Evaluation({"k11_per_s": 2.0}, J=0.01, failed=1, runs=10)
    assert tn.best_evaluation([falls, good]) is good
    assert tn.best_evaluation([falls]) is None
    assert falls.score > good.score


def test_improves_a_bad_start_without_falls_and_resumes(tmp_path, monkeypatch):
    out = tmp_path / "tune"
    spec = tn.TuneSpec("dscndo", tn.Objective(tilt=1.0), n=4, n_holdout=6, start=BAD,
                       max_evals=16)  # fmt: skip
    r = tn.tune(spec, workers=1, out=out)
    assert r.start.feasible and r.best is not None and r.best.failed == 0
    assert r.best.J < 0.5 * r.start.J
    assert r.holdout_best.failed == 0 and math.isfinite(r.improvement)
    assert (out / "best.toml").exists() and "held-out" in (out / "summary.txt").read_text()
    # Resume: every candidate comes from the journal; only the held-out runs are simulated.
    calls = []
    real = tn._evaluate

    def counting(*args, **kw):
        calls.append(args[1])
        return real(*args, **kw)

    monkeypatch.setattr(tn, "_evaluate", counting)
    again = tn.tune(spec, workers=1, out=out, resume=True)
    assert len(calls) == 2 and again.best == r.best
    with pytest.raises(ParameterError, match="arguments differ"):
        tn.tune(replace(spec, n=5), workers=1, out=out, resume=True)


def test_objective_is_parsed_and_checked():
    assert tn.Objective.parse("tilt=1,torque=0.5") == tn.Objective(1.0, 0.0, 0.5)
    with pytest.raises(ParameterError, match="at least one weight"):
        tn.Objective.parse("tilt=0")
    with pytest.raises(ParameterError, match="each term"):
        tn.Objective.parse("speed=1")
    with pytest.raises(ParameterError, match="tune supports"):
        tn.TuneSpec("lqr-paper")


def test_cli_tune(tmp_path):
    mwip = str(Path(sys.executable).with_name("mwip"))
    done = subprocess.run([mwip, "tune", "--n", "2", "--holdout", "2", "--evals", "3",
                           "--workers", "1", "--out", str(tmp_path / "t"), "--start",
                           "k11_per_s=20"], capture_output=True, text=True,
                          timeout=180)  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "held-out (2 robots" in done.stdout and (tmp_path / "t" / "tune.json").exists()


def test_design_limits_keep_the_best_inside_them():
    from mwip import RobotParams
    from mwip.analysis.design import RATE_TS_MAX
    from mwip.control import observer_rates, stability_margins

    spec = tn.TuneSpec("dscndo", tn.Objective(tilt=1.0), n=3, n_holdout=3, start=BAD,
                       max_evals=25, design_limits=True)  # fmt: skip
    r = tn.tune(spec, workers=1)
    assert r.best is not None and r.best.failed == 0 and r.best.J < r.start.J
    s = tn._settings(r.best.settings)
    g = s.gains
    rates = [g.k11, g.k12, g.k21, g.k22, 1 / g.T11, 1 / g.T12,
             *observer_rates(RobotParams.reference(), s.x_inv)]  # fmt: skip
    assert max(rates) * 0.005 <= RATE_TS_MAX
    assert stability_margins(RobotParams.reference(), g).gamma > 0
