"""The benchmark's tuned rows: every tunable controller searched with one budget."""

from __future__ import annotations

import csv
import io
import math

import numpy as np
import pytest

from _cli_helpers import run as run_mwip
from mwip.errors import ParameterError
from mwip.sim.protocol import load_protocol, paper_protocol
from mwip.studies import montecarlo as mc
from mwip.studies import tune as tn
from mwip.studies.benchmark import (
    AUTOMATIC,
    TUNED,
    BenchmarkSpec,
    run_benchmark,
    write_benchmark,
)

_TINY = dict(n=3, roa_points=3, roa_tilt_deg=85.0, roa_rate_deg_s=100.0, roa_duration=2.0,
             delays_ms=(0, 5), noise_multiples=(1, 8), payloads_kg=(0, 2), timing_repeats=1,
             controllers=("lqr-paper", "dscndo", "pid"), tune_evals=3, tune_n=2)  # fmt: skip


@pytest.fixture(scope="module")
def bench():
    return run_benchmark(BenchmarkSpec(**_TINY), workers=1)


def test_every_tunable_controller_has_a_tuned_row_from_the_same_budget(bench):
    rows = bench.leaderboard()
    assert {(r.controller, r.design) for r in rows} == {
        ("lqr-paper", AUTOMATIC), ("dscndo", AUTOMATIC), ("pid", AUTOMATIC),
        ("dscndo", TUNED), ("pid", TUNED),
    }  # fmt: skip
    assert [r.rank_key() for r in rows] == sorted(r.rank_key() for r in rows)
    assert set(bench.tuning.searches) == {"dscndo", "pid"}  # lqr-paper has no settable gains
    for found in bench.tuning.searches.values():
        assert found.evaluations == 3 and found.best is not None and found.best.feasible
        assert found.best.J <= found.start.J  # the start is the automatic design
        assert found.start.runs == 2
    # The training robots (seed + 1) are not the benchmark's: the held-out population.
    spec = bench.spec
    train = spec.tune_spec("pid", paper_protocol()).population(spec.tune_seed, spec.tune_n)
    held = mc.MonteCarloSpec(n=spec.n, seed=spec.seed, perturb=spec.perturb,
                             slope_range=spec.slope_range_deg)  # fmt: skip
    trained = {train.draw(i).noise_seed for i in range(spec.tune_n)}
    assert trained.isdisjoint({held.draw(i).noise_seed for i in range(spec.n)})
    # The tuned table is the benchmark's robots with the tuned gains.
    tuned = bench.tuning.measures.table
    for name in ("dscndo", "pid"):
        for column in ("noise_seed", "plant_mb", "slope_deg"):
            assert np.array_equal(tuned.for_controller(name)[column],
                                  bench.table.for_controller(name)[column])  # fmt: skip


def test_tuned_toml_reproduces_the_tuned_rows(bench, tmp_path):
    files = write_benchmark(bench, tmp_path / "b")
    names = {f.name for f in files}
    assert {"tuned.toml", "roa_tuned.png", "robustness_tuned.png",
            "population_runs_tuned.csv", "asbuilt_tuned.md"} <= names  # fmt: skip
    protocol = load_protocol(tmp_path / "b" / "tuned.toml")
    for name in ("dscndo", "pid"):
        assert protocol.controllers.get(name).as_dict() == bench.tuning.searches[name].best.settings
    assert protocol.controllers.get("lqr") is None  # only what was tuned
    spec = bench.spec
    again = mc.run(
        mc.MonteCarloSpec(
            n=spec.n,
            controllers=("dscndo", "pid"),
            seed=spec.seed,
            perturb=spec.perturb,
            slope_range=spec.slope_range_deg,
            protocol=protocol,
        ),
        execution=mc.Execution(workers=1),
    )
    tuned = bench.tuning.measures.table
    for column in ("status", "rms_tilt_rad", "rms_torque_Nm", "distance_m"):
        assert np.array_equal(again[column], tuned[column]), column
    parsed = list(csv.DictReader(io.StringIO((tmp_path / "b" / "leaderboard.csv").read_text())))
    assert {(r["controller"], r["design"]) for r in parsed} == {
        (r.controller, r.design) for r in bench.leaderboard()}  # fmt: skip
    text = (tmp_path / "b" / "summary.md").read_text()
    assert "Does DSCNDO still rank first on tilt when everyone is tuned?" in text
    assert "| tuned |" in (tmp_path / "b" / "leaderboard.md").read_text()


def test_a_controller_whose_tuning_finds_nothing_is_reported_as_such(tmp_path):
    weak = paper_protocol().replace(torque_limit=0.02)  # far too little torque to stand up
    spec = BenchmarkSpec(**(_TINY | dict(controllers=("dscndo", "pid"), n=2, tune_evals=2,
                                         tune_n=1)))  # fmt: skip
    b = run_benchmark(spec, protocol=weak, workers=1)
    tuned = [r for r in b.leaderboard() if r.design == TUNED]
    assert {r.controller for r in tuned} == {"dscndo", "pid"}
    for r in tuned:
        assert r.note == "no fall-free candidate in 2 evaluations on 1 training robots"
        assert r.failed is None and math.isnan(r.rms_tilt_deg)
    assert b.tuning.measures is None and b.tuned_toml() == ""
    files = write_benchmark(b, tmp_path / "b")
    assert "tuned.toml" not in {f.name for f in files}
    board = (tmp_path / "b" / "leaderboard.md").read_text()
    assert "| - | Cascaded PID | tuned | no fall-free candidate in 2 evaluations" in board
    summary = (tmp_path / "b" / "summary.md").read_text()
    assert "No fall-free candidate, so no tuned row" in summary
    assert "DSCNDO's search found no fall-free candidate" in summary


@pytest.mark.parametrize(
    ("args", "words"),
    [(("--tune-evals", "-1"), "tune_evals = -1"), (("--tune-n", "0"), "tune_n = 0"),
     (("--no-tune", "--tune-evals", "3"), "--no-tune with --tune-evals 3: give one of them")],
)  # fmt: skip
def test_cli_refuses_a_bad_budget_in_one_line_and_writes_nothing(tmp_path, args, words):
    p = run_mwip("benchmark", "--small", "--out", tmp_path / "out", *args, cwd=tmp_path)
    assert p.returncode == 2 and "Traceback" not in p.stderr
    assert p.stderr.count("\n") == 1 and p.stderr.startswith("mwip benchmark: error: ")
    assert words in p.stderr, p.stderr
    assert list(tmp_path.iterdir()) == []


def test_every_search_scores_tilt_plus_yaw_and_spec_txt_states_it(bench, tmp_path):
    objective = bench.spec.tune_objective
    assert objective == tn.Objective(tilt=1.0, yaw=1.0)
    for name, found in bench.tuning.searches.items():
        for e in found.history:
            if e.feasible:
                m = e.metrics
                assert e.J == pytest.approx(m["rms_tilt_deg"] + m["rms_yaw_deg"], rel=1e-12), name
    write_benchmark(bench, tmp_path / "b")
    spec_txt = (tmp_path / "b" / "spec.txt").read_text()
    assert f"tune_objective = {objective!r}\n" in spec_txt and "yaw=1.0" in spec_txt
    for name in ("summary.md", "tuned.toml"):
        assert objective.text() in (tmp_path / "b" / name).read_text(), name
    with pytest.raises(ParameterError, match="tune_objective"):
        BenchmarkSpec(**_TINY, tune_objective="tilt=1")
