"""Regression of the reproduction study against stored numbers, and its conclusions."""

import csv
import math
from pathlib import Path

import numpy as np
import pytest

from mwip.control.catalog import CONTROLLERS
from mwip.errors import OutputExistsError
from mwip.plant.cases import CASES
from mwip.sim.protocol import make_controller, paper_protocol
from mwip.sim.scenario import SensorModel
from mwip.studies.reproduce import claim_holds, reproduce, run_study

DATA = Path(__file__).parents[1] / "data"
# Runs whose wheels sit at the torque limit chatter, and chattering is chaotic: a change
# of the initial tilt in its 15th digit moves the designed LQR's RMS yaw in Case 0 between
# 2.7 and 6.3 deg (README, "How to read it"), and another CPU's libraries (LAPACK, libm
# variants) do the same. A chattering run's values are therefore compared with the range
# of an ensemble of such runs, with CHATTER_RTOL around it; smooth runs to SMOOTH_RTOL.
SMOOTH_RTOL = 1e-4
CHATTER_RTOL = 0.15
#: Relative changes of the protocol's initial tilt that span the chattering runs' spread.
CHATTER_ENSEMBLE = (0.0, 1e-15, -1e-15, 2e-15, 1e-14, -1e-14, 1e-13)


def _reference(name):
    with open(DATA / name, newline="") as f:
        return {(r["case"], r["controller"]): r for r in csv.DictReader(f)}


@pytest.fixture(scope="module")
def study():
    table, results = run_study(paper_protocol())
    return table, results


def _lagfree_protocol():
    p = paper_protocol()
    return p.replace(sensors=SensorModel(p.sensors.tilt_noise, p.sensors.gyro_noise, 0))


@pytest.fixture(scope="module")
def lagfree():
    table, _ = run_study(_lagfree_protocol())
    return table


def _chatter_ranges(protocol):
    """(case, controller) -> key -> (min, max) over the initial-tilt ensemble."""
    out = {}
    for e in CHATTER_ENSEMBLE:
        table, _ = run_study(protocol.replace(initial_tilt=protocol.initial_tilt * (1.0 + e)))
        for rec in table.records():
            row = out.setdefault((rec["case"], rec["controller"]), {})
            for key in ("rms_tilt_deg", "rms_yaw_deg", "rms_torque_Nm"):
                lo, hi = row.get(key, (math.inf, -math.inf))
                row[key] = (min(lo, rec[key]), max(hi, rec[key]))
    return out


def _compare(table, reference, protocol):
    ranges = None
    for rec in table.records():
        ref = reference[(rec["case"], rec["controller"])]
        chatter = float(ref["saturation_pct"]) > 5.0 or ref["fell"] == "True"
        for key in ("rms_tilt_deg", "rms_yaw_deg", "rms_torque_Nm"):
            want = float(ref[key])
            if chatter:
                ranges = ranges if ranges is not None else _chatter_ranges(protocol)
                lo, hi = ranges[(rec["case"], rec["controller"])][key]
                assert lo * (1 - CHATTER_RTOL) - 1e-6 <= want <= hi * (1 + CHATTER_RTOL) + 1e-6, (
                    rec["case"], rec["controller"], key, want, (lo, hi),
                )  # fmt: skip
            else:
                assert rec[key] == pytest.approx(want, rel=SMOOTH_RTOL, abs=1e-6), (
                    rec["case"], rec["controller"], key,
                )  # fmt: skip
        if not chatter:
            for key in ("peak_tilt_deg", "final_speed_mps", "distance_m"):
                assert rec[key] == pytest.approx(float(ref[key]), rel=1e-3, abs=1e-5), key
        assert str(rec["fell"]) == ref["fell"]


def test_table4_matches_stored_reference(study):
    _compare(study[0], _reference("table4_reference.csv"), paper_protocol())


def test_lagfree_variant_matches_stored_reference(lagfree):
    _compare(lagfree, _reference("table4_lagfree_reference.csv"), _lagfree_protocol())


@pytest.mark.parametrize("case", ["case0", "case1", "case2"])
def test_paper_claim_holds_in_every_case(study, lagfree, case):
    """DSCNDO beats DSC and the paper's LQR in RMS tilt and yaw (the summary's verdict)."""
    assert all(claim_holds(study[0], case).values())
    assert all(claim_holds(lagfree, case).values())


def test_dscndo_reduces_tilt_error_of_dsc_substantially(study):
    table = study[0]
    for case in CASES:
        assert table.get(case, "dscndo").rms_tilt < 0.5 * table.get(case, "dsc").rms_tilt


def test_dsc_family_drifts_downhill_on_the_slope(study):
    """Nothing regulates forward speed: on the 5 deg slope DSC/DSCNDO roll away downhill."""
    table, results = study
    for name in ("dsc", "dscndo"):
        m = table.get("case2", name)
        assert m.final_speed < -0.5
        assert m.distance > 5.0
        assert results[("case2", name)].x[-1] < -5.0  # x points uphill
    # On flat ground the observer's compensation keeps DSCNDO's drift far below DSC's.
    for case in ("case0", "case1"):
        assert abs(table.get(case, "dscndo").final_speed) < 0.3 * abs(
            table.get(case, "dsc").final_speed
        )


def test_lqr_limit_cycles_with_differenced_encoder_speed(study, lagfree):
    """The finding reported in the README: at Ts = 5 ms the backward-difference wheel
    speed destabilises both LQRs (chatter at the limit); lag-free speed does not."""
    table = study[0]
    for case in ("case0", "case2"):
        for name in ("lqr-paper", "lqr"):
            assert table.get(case, name).saturation > 0.5
    for case in CASES:
        for name in ("dsc", "dscndo"):
            assert table.get(case, name).saturation == 0.0
        for name in CONTROLLERS:
            assert lagfree.get(case, name).saturation == 0.0
            assert not lagfree.get(case, name).fell


def test_controllers_are_designed_on_the_nominal_robot():
    protocol = paper_protocol()
    heavy = CASES["case1"]
    a = make_controller("dscndo", heavy, protocol)
    b = make_controller("dscndo", CASES["case0"], protocol)
    np.testing.assert_array_equal(a.config, b.config)
    with pytest.raises(ValueError, match="unknown controller 'nope'"):
        make_controller("nope", heavy, protocol)


def test_reproduce_writes_every_output(tmp_path):
    out = tmp_path / "run"
    study = reproduce(out)
    names = {p.name for p in out.iterdir()}
    expected = {
        "fig5_case0.png", "fig6_case1.png", "fig7_case2.png",
        "drive_case0.png", "drive_case1.png", "drive_case2.png", "table4.png",
        "table4.md", "table4.csv", "table4_lagfree.md", "table4_lagfree.csv",
        "summary.md", "trajectories.npz", "protocol.toml", "run_info.txt",
    }  # fmt: skip
    assert expected <= names
    for png in out.glob("*.png"):
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert png.stat().st_size > 10_000
    summary = (out / "summary.md").read_text()
    assert summary.count("**holds**") == 3
    assert "Forward drift" in summary
    with np.load(out / "trajectories.npz") as npz:
        theta = npz["case2/dscndo/theta"]
        assert theta.shape == (2000,)
        np.testing.assert_array_equal(theta, study.results[("case2", "dscndo")].theta[:-1])
    rows = list(csv.DictReader((out / "table4.csv").open()))
    assert len(rows) == 12
    got = float(rows[3]["rms_tilt_deg"])
    assert got == pytest.approx(math.degrees(study.table.get("case0", "dscndo").rms_tilt), rel=1e-5)
    # The written protocol reads back as the one used.
    from mwip.sim.protocol import load_protocol

    assert load_protocol(out / "protocol.toml") == study.protocol


def test_reproduce_refuses_to_overwrite(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / "keep.txt").write_text("precious")
    with pytest.raises(OutputExistsError, match="not empty"):
        reproduce(out, figures=False)
    assert (out / "keep.txt").read_text() == "precious"
    assert sorted(p.name for p in out.iterdir()) == ["keep.txt"]


def test_committed_readme_tables_match_the_stored_reference():
    """docs/figures (shown in the README) must come from the code the reference pins."""
    docs = Path(__file__).parents[2] / "docs" / "figures"
    assert (docs / "table4.csv").read_text() == (DATA / "table4_reference.csv").read_text()
    lagfree = (docs / "table4_lagfree.csv").read_text()
    assert lagfree == (DATA / "table4_lagfree_reference.csv").read_text()


def test_import_is_light_and_plotting_leaves_pyplot_alone(tmp_path):
    """`import mwip` loads neither matplotlib nor scipy's linear algebra, nor an optional
    solver; plotting does not load pyplot (backend)."""
    import subprocess
    import sys

    code = (
        "import sys, mwip\n"
        "heavy = {'matplotlib', 'scipy.linalg', 'scipy.signal', 'scipy.optimize', 'osqp'}\n"
        "assert not heavy & set(sys.modules), heavy & set(sys.modules)\n"
        "from mwip.viz.figures import plot_result\n"
        "from mwip.control import DSCNDO\n"
        f"plot_result(mwip.simulate(DSCNDO(), duration=0.5), {str(tmp_path / 'r.png')!r})\n"
        "assert 'matplotlib' in sys.modules and 'matplotlib.pyplot' not in sys.modules\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    assert out.returncode == 0, out.stderr
    assert (tmp_path / "r.png").stat().st_size > 10_000
