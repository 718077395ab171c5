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


def _count_evaluations(monkeypatch) -> list:
    """Record the second argument of every ``tune._evaluate`` call from now on (a list)."""
    calls = []
    real = tn._evaluate

    def counting(*args, **kw):
        calls.append(args[1])
        return real(*args, **kw)

    monkeypatch.setattr(tn, "_evaluate", counting)
    return calls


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
    calls = _count_evaluations(monkeypatch)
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


def test_the_yaw_weight_is_parsed_written_and_scored():
    o = tn.Objective.parse("tilt=1,yaw=2.5")
    assert o == tn.Objective(tilt=1.0, yaw=2.5) and o.drift == o.torque == 0.0
    assert o.text() == ("J = 1 x mean RMS tilt (deg) + 2.5 x mean RMS yaw (deg); any fall "
                        "makes a candidate infeasible")  # fmt: skip
    assert tn.Objective.parse("yaw=1") == tn.Objective(tilt=0.0, yaw=1.0)
    with pytest.raises(ParameterError, match="objective.yaw"):
        tn.Objective(yaw=-1.0)
    # The default stays tilt alone, and its text says nothing of yaw.
    assert tn.Objective().yaw == 0.0 and "yaw" not in tn.Objective().text()
    # J weighs the mean RMS yaw of the same runs.
    settings = tn.reference_settings("dscndo")
    parts = {}
    for name, objective in (("tilt", tn.Objective()), ("yaw", tn.Objective(tilt=0.0, yaw=1.0)),
                            ("both", tn.Objective(tilt=1.0, yaw=2.0))):  # fmt: skip
        spec = tn.TuneSpec("dscndo", objective, n=2, n_holdout=1, max_evals=1)
        e = tn._evaluate(spec, settings, tn._base_case(spec), 0, 2, 1)
        assert e.feasible and e.metrics["rms_yaw_deg"] > 0.0
        parts[name] = e
    tilt, yaw = parts["tilt"].metrics["rms_tilt_deg"], parts["tilt"].metrics["rms_yaw_deg"]
    assert parts["tilt"].J == tilt and parts["yaw"].J == yaw
    assert parts["both"].J == pytest.approx(tilt + 2.0 * yaw, rel=1e-12)


def test_a_folder_stored_before_the_yaw_weight_resumes_with_yaw_zero(tmp_path, monkeypatch):
    import json

    out = tmp_path / "tune"
    spec = tn.TuneSpec("dscndo", n=2, n_holdout=2, start=BAD, max_evals=3)
    first = tn.tune(spec, workers=1, out=out)
    # As such a folder was written: no "yaw" in its objective nor in its evaluations.
    doc = json.loads((out / "tune.json").read_text())
    del doc["arguments"]["objective"]["yaw"]
    (out / "tune.json").write_text(json.dumps(doc))
    lines = [json.loads(x) for x in (out / "evaluations.jsonl").read_text().splitlines()]
    for e in lines:
        del e["metrics"]["rms_yaw_deg"]
    (out / "evaluations.jsonl").write_text("".join(json.dumps(e) + "\n" for e in lines))
    assert tn.stored_arguments(out)["objective"] == tn.Objective()
    calls = _count_evaluations(monkeypatch)
    again = tn.tune(spec, workers=1, out=out, resume=True)
    assert len(calls) == 2  # the held-out runs only: every candidate from the journal
    assert again.best.settings == first.best.settings and again.best.J == first.best.J
    assert json.loads((out / "tune.json").read_text())["arguments"]["objective"]["yaw"] == 0.0
    # A yaw weight is another search: refused, named.
    with pytest.raises(ParameterError, match="objective"):
        tn.tune(replace(spec, objective=tn.Objective(yaw=1.0)), workers=1, out=out,
                resume=True)  # fmt: skip
