"""Tuning every controller with settable gains (mwip.studies.tune beyond DSC/DSCNDO)."""

from __future__ import annotations

import math
import tomllib
from dataclasses import replace

import numpy as np
import pytest

from _cli_helpers import run as run_mwip
from mwip.control import _classic
from mwip.control.gains import (
    CLASSIC_KEYS,
    DSC_KEYS,
    LQR_KEYS,
    SEARCHED_KEYS,
    TUNABLE,
    gains_from_dict,
)
from mwip.control.lqr import SharedDiagonal
from mwip.errors import ParameterError
from mwip.sim.protocol import load_protocol, make_controller, paper_protocol
from mwip.studies import montecarlo as mc
from mwip.studies import tune as tn

CLASSIC = tuple(CLASSIC_KEYS)


def test_every_controller_with_settable_gains_declares_a_search_space_of_its_own_keys():
    assert set(SEARCHED_KEYS) == set(TUNABLE) == set(tn.TUNABLE_CONTROLLERS)
    for name, searched in SEARCHED_KEYS.items():
        assert searched and len(set(searched)) == len(searched), name
        if name in CLASSIC_KEYS:
            kinds = CLASSIC_KEYS[name]
            assert set(searched) <= set(kinds), name
            # Positive numbers and weights only: no whole number (horizon, iterations).
            assert all(kinds[k] in (_classic.POSITIVE, _classic.DIAG4, _classic.DIAG2)
                       for k in searched), name  # fmt: skip
            assert not any(kinds[k] == _classic.WHOLE for k in searched), name
        elif name == "lqr":
            assert set(searched) == set(LQR_KEYS) - {"K"}
        else:
            assert set(searched) <= set(DSC_KEYS) | {"x_inv"}


@pytest.mark.parametrize("name", ("lqr", *CLASSIC))
def test_the_start_is_the_automatic_design_exactly_and_the_space_its_declared_keys(name):
    spec = tn.TuneSpec(name, n=1, n_holdout=1, max_evals=1)
    case = spec.population(0, 1).draw(0).case()
    start = tn._start_values(spec, case)
    designed = make_controller(name, case, paper_protocol())
    values = designed.weights if name == "lqr" else designed.design
    for key in SEARCHED_KEYS[name]:
        assert start[key] == values[key], key  # bit for bit, no log/exp round trip
    space = tn.search_space(name, start)
    assert [c.split("[")[0] for c in space] == [
        k for k in SEARCHED_KEYS[name]
        for _ in range(len(start[k]) if isinstance(start[k], list)
                       and not isinstance(k, SharedDiagonal) else 1)
    ]  # fmt: skip
    assert len(space) == len(tn._to_vector(name, start))
    # The candidate built from the start is the automatic design: the same parameters.
    again = make_controller(name, case, tn.candidate_protocol(spec, start))

    def numbers(c):
        return c.params if hasattr(c, "params") else c.config

    assert np.array_equal(numbers(designed), numbers(again))


@pytest.mark.parametrize("name", CLASSIC)
def test_a_short_tune_keeps_or_improves_j_without_falls_and_best_toml_reproduces(name, tmp_path):
    spec = tn.TuneSpec(name, n=2, n_holdout=2, max_evals=4)
    r = tn.tune(spec, workers=1, out=tmp_path / "t")
    assert r.start.feasible, r.to_text()
    assert r.best is not None and r.best.failed == 0 and r.best.feasible
    assert r.best.J <= r.start.J
    assert "automatic design J = " in r.to_text()
    # best.toml is a scenario file: the tuned controller by name under it gives the best's
    # metrics on the training population.
    protocol = load_protocol(tmp_path / "t" / "best.toml")
    table = tomllib.loads((tmp_path / "t" / "best.toml").read_text())["controller"][name]
    assert set(SEARCHED_KEYS[name]) <= set(table)
    population = replace(spec, protocol=protocol).population(spec.seed, spec.n, (name,))
    runs = mc.run(population, execution=mc.Execution(workers=1))
    assert int(np.sum(runs["status"] != "completed")) == 0
    tilt = float(np.degrees(np.mean(runs["rms_tilt_rad"])))
    assert tilt == pytest.approx(r.best.metrics["rms_tilt_deg"], rel=1e-12)
    assert math.isclose(tilt, r.best.J, rel_tol=1e-12)


def test_a_design_that_fails_is_an_infeasible_candidate_not_a_crash(monkeypatch):
    real = tn.make_controller

    def refusing(name, case, protocol):
        if protocol.controllers.pid.values.get("tilt_bandwidth_rad_per_s", 0.0) > 50.0:
            raise ParameterError("pid: the design refuses this bandwidth")
        return real(name, case, protocol)

    monkeypatch.setattr(tn, "make_controller", refusing)
    spec = tn.TuneSpec("pid", n=1, n_holdout=1, max_evals=6)
    case = spec.population(0, 1).draw(0).case()
    e = tn._evaluate(spec, {"tilt_bandwidth_rad_per_s": 60.0}, case, 0, 1, 1)
    assert not e.feasible and e.failed == 1 and "refuses" in e.metrics["design_error"]
    found = tn.search(spec, workers=1)
    assert found.best is not None and found.best.feasible
    assert found.best.settings["tilt_bandwidth_rad_per_s"] <= 50.0
    assert any("design_error" in h.metrics for h in found.history)


def test_lqr_searches_the_weights_and_refuses_a_start_gain():
    with pytest.raises(ParameterError, match="tune lqr: the start gives the gain K"):
        tn.TuneSpec("lqr", n=1, start=gains_from_dict(
            {"lqr": {"K": [[1, 2, 3, 4], [1, 2, 3, -4]]}}))  # fmt: skip


def test_cli_refuses_a_start_gain_for_lqr_before_writing_anything(tmp_path):
    done = run_mwip("tune", "--controller", "lqr", "--start", "K=[[1,2,3,4],[1,2,3,4]]",
                    "--out", "t", cwd=tmp_path)  # fmt: skip
    assert done.returncode == 2 and "Traceback" not in done.stderr
    assert done.stderr.strip() == ("mwip tune: error: tune lqr: the start gives the gain K; "
                                   "the search is over the weights Q and R, so give those "
                                   "(or none: Q = 5 I4, R = 25 I2)")  # fmt: skip
    assert list(tmp_path.iterdir()) == []


def test_design_limits_are_for_dsc_only():
    with pytest.raises(ParameterError, match="pid has none of them"):
        tn.TuneSpec("pid", design_limits=True)


def test_cli_tunes_a_classic_controller_with_start_and_gain(tmp_path):
    done = run_mwip("tune", "--controller", "pid", "--n", "1", "--holdout", "1", "--evals",
                    "2", "--workers", "1", "--start", "tilt_bandwidth_rad_per_s=30",
                    "--gain", "mpc.horizon=10", "--out", "t", cwd=tmp_path)  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "mwip tune pid" in done.stdout and "automatic design J" in done.stdout
    stored = tn.stored_arguments(tmp_path / "t")
    assert stored["start"].pid.values == {"tilt_bandwidth_rad_per_s": 30.0}
    best = tomllib.loads((tmp_path / "t" / "best.toml").read_text())["controller"]
    assert best["mpc"] == {"horizon": 10} and "tilt_bandwidth_rad_per_s" in best["pid"]


def test_the_wheels_weight_is_one_value_and_no_other_search_has_a_left_right_pair():
    # R on [u_r, u_l] is the only left/right pair of any search space: declared shared.
    for name in ("lqr", "lqg", "mpc"):
        shared = [k for k in SEARCHED_KEYS[name] if isinstance(k, SharedDiagonal)]
        assert shared == ["R"], name
        assert not isinstance(next(k for k in SEARCHED_KEYS[name] if k == "Q"), SharedDiagonal)
    for name, searched in SEARCHED_KEYS.items():
        if name not in ("lqr", "lqg", "mpc"):
            assert not any(isinstance(k, SharedDiagonal) for k in searched), name
            assert not any("left" in k or "right" in k or k.endswith(("_r", "_l"))
                           for k in searched), name  # fmt: skip


@pytest.mark.parametrize("name", ("lqr", "mpc"))
def test_a_search_keeps_both_wheels_weighted_alike_and_q_entries_apart(name):
    spec = tn.TuneSpec(name, tn.Objective(tilt=1.0, yaw=1.0), n=1, n_holdout=1, max_evals=8)
    found = tn.search(spec, workers=1)
    assert found.evaluations == 8
    start_q = [found.start.settings["Q"][i][i] for i in range(4)]
    moved_q = False
    rs = set()
    for e in found.history:
        R, Q = e.settings["R"], e.settings["Q"]
        assert R[0][0] == R[1][1] and R[0][1] == R[1][0] == 0.0, R
        rs.add(R[0][0])
        q = [Q[i][i] for i in range(4)]
        moved_q |= len({a / b for a, b in zip(q, start_q, strict=True)}) > 1
    assert len(rs) > 1  # R itself was searched ...
    assert moved_q  # ... and Q's entries each on its own


def test_a_start_with_unequal_wheel_weights_is_refused():
    start = gains_from_dict({"lqr": {"R": [25.0, 30.0]}})
    spec = tn.TuneSpec("lqr", n=1, n_holdout=1, max_evals=2, start=start)
    with pytest.raises(ParameterError, match="give R one value"):
        tn.search(spec, workers=1)
