"""The controller benchmark (mwip.studies.benchmark, mwip benchmark) on a tiny spec."""

from __future__ import annotations

import csv
import io
import math

import numpy as np
import pytest

from _cli_helpers import run as run_mwip
from mwip.control.catalog import REGISTRY
from mwip.errors import ParameterError
from mwip.sim.protocol import paper_protocol
from mwip.studies.benchmark import (
    BenchmarkSpec,
    balance_controllers,
    run_benchmark,
    write_benchmark,
)

# Three points per axis: the origin and two initial tilts beyond the 60 deg fall angle.
_TINY = dict(n=3, roa_points=3, roa_tilt_deg=85.0, roa_rate_deg_s=100.0, roa_duration=2.0,
             delays_ms=(0, 5), noise_multiples=(1, 8), payloads_kg=(0, 2),
             timing_repeats=1, tune_evals=0)  # fmt: skip


@pytest.fixture(scope="module")
def bench():
    return run_benchmark(BenchmarkSpec(**_TINY), workers=1)


def test_every_balance_controller_of_the_catalogue_is_benchmarked(bench):
    expected = {n for n, e in REGISTRY.items() if not e.tracks}
    assert set(balance_controllers()) == expected
    assert {r.controller for r in bench.leaderboard()} == expected
    assert "dscndo-drive" not in expected and "pid" in expected


def test_leaderboard_equals_the_monte_carlo_table(bench, tmp_path):
    table = bench.table
    rows = {r.controller: r for r in bench.leaderboard()}
    for name, row in rows.items():
        t = table.for_controller(name)
        ok = t["status"] == "completed"
        assert row.runs == len(t) == 3
        assert row.failed == int(np.sum(~ok)) and row.fell == int(np.sum(t["fell"]))
        if ok.any():
            assert row.rms_tilt_deg == pytest.approx(np.degrees(np.median(t["rms_tilt_rad"][ok])))
            assert row.rms_yaw_deg == pytest.approx(np.degrees(np.median(t["rms_yaw_rad"][ok])))
            assert row.rms_torque_Nm == pytest.approx(np.median(t["rms_torque_Nm"][ok]))
            assert row.drift_m == pytest.approx(np.median(np.abs(t["distance_m"][ok])))
    keys = [(r.failed, r.rms_tilt_deg if math.isfinite(r.rms_tilt_deg) else math.inf)
            for r in bench.leaderboard()]  # fmt: skip
    assert keys == sorted(keys)
    files = write_benchmark(bench, tmp_path / "b")
    expected = {"leaderboard.md", "leaderboard.csv", "summary.md", "roa.png", "robustness.png",
                "population_runs.csv"}  # fmt: skip
    assert {f.name for f in files} >= expected
    assert not (tmp_path / "b" / "INCOMPLETE").exists()
    parsed = list(csv.DictReader(io.StringIO((tmp_path / "b" / "leaderboard.csv").read_text())))
    for line in parsed:
        row = rows[line["controller"]]
        assert int(line["failed"]) == row.failed
        assert float(line["rms_tilt_deg"]) == row.rms_tilt_deg or math.isnan(row.rms_tilt_deg)
    text = (tmp_path / "b" / "summary.md").read_text()
    assert "Tuned rows were not run (tune_evals = 0)" in text and "DSCNDO is **" in text


def test_region_of_attraction_is_sane(bench):
    for name, roa in bench.roa.items():
        assert roa.shape == (3, 3)
        assert roa[1, 1], f"{name} does not recover from upright"
        assert not roa[:, 0].any() and not roa[:, 2].any(), f"{name} recovers from 85 deg"
        assert bench.roa_area(name) == pytest.approx(np.sum(roa) * (85.0 * 100.0))


def test_a_controller_that_falls_is_a_fall_not_a_crash():
    weak = paper_protocol().replace(torque_limit=0.02)  # far too little torque to stand up
    spec = BenchmarkSpec(**(_TINY | dict(controllers=("dscndo", "pid"), n=2)))
    b = run_benchmark(spec, protocol=weak, workers=1)
    for row in b.leaderboard():
        assert row.fell == row.failed == 2 and math.isnan(row.rms_tilt_deg)
        assert math.isnan(row.max_payload_kg)  # fell at the first level
    assert set(b.table["status"]) == {"fell"}
    assert "| 2/2 |" in b.leaderboard_markdown()


_BAD = [dict(n=0), dict(roa_points=4), dict(delays_ms=(5, 1)), dict(controllers=("lqi",)),
        dict(controllers=("pid",)), dict(tune_evals=-1), dict(tune_n=0)]  # fmt: skip


@pytest.mark.parametrize("bad", _BAD)
def test_spec_refuses_bad_values(bad):
    with pytest.raises(ParameterError):
        BenchmarkSpec(**bad)


@pytest.mark.parametrize("args", [("--n", "0"), ("--roa-points", "4"), ("--seed", "-1"),
                                  ("--workers", "0")])  # fmt: skip
def test_cli_refuses_bad_arguments_in_one_line_and_writes_nothing(tmp_path, args):
    p = run_mwip("benchmark", "--small", "--out", tmp_path / "out", *args, cwd=tmp_path)
    assert p.returncode == 2
    assert p.stderr.count("\n") == 1 and p.stderr.startswith("mwip benchmark: error: ")
    assert args[0].lstrip("-").replace("-", "_").split("_")[0] in p.stderr
    assert list(tmp_path.iterdir()) == []


def test_cli_refuses_a_value_of_the_wrong_kind_without_a_traceback(tmp_path):
    p = run_mwip("benchmark", "--small", "--out", tmp_path / "out", "--n", "x", cwd=tmp_path)
    assert p.returncode == 2 and "Traceback" not in p.stderr
    last = p.stderr.splitlines()[-1]
    assert last == "mwip benchmark: error: argument --n: invalid int value: 'x'"
    assert list(tmp_path.iterdir()) == []


def test_cli_refuses_a_non_empty_folder_without_force(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    p = run_mwip("benchmark", "--small", "--out", out, cwd=tmp_path)
    assert p.returncode == 2 and "not empty" in p.stderr and "Traceback" not in p.stderr
    assert [f.name for f in out.iterdir()] == ["keep.txt"]


def test_the_as_built_protocol_is_the_scenario_file_s():
    from pathlib import Path

    from mwip.sim.protocol import asbuilt_protocol, load_protocol
    from mwip.studies.benchmark import ASBUILT_PRESET

    root = Path(__file__).resolve().parents[2]
    scenario = load_protocol(root / "scenarios" / "reference_gearmotor.toml")
    assert asbuilt_protocol(ASBUILT_PRESET) == scenario


def test_the_stress_payload_sits_in_the_middle_of_the_drawn_heights():
    from mwip.studies.benchmark import STRESS_PAYLOAD_HEIGHT
    from mwip.studies.montecarlo.draws import PAYLOAD_HEIGHT

    assert STRESS_PAYLOAD_HEIGHT == pytest.approx(0.5 * sum(PAYLOAD_HEIGHT), rel=1e-12)
