"""The mwip command, through a subprocess as a user runs it."""

import subprocess
import sys
from pathlib import Path

import pytest

MWIP = [sys.executable, "-m", "mwip"]


def run(*args, cwd=None):
    return subprocess.run(
        [*MWIP, *args], capture_output=True, text=True, cwd=cwd, timeout=300, check=False
    )


def test_help_lists_commands():
    out = run("--help")
    assert out.returncode == 0
    for word in ("reproduce", "simulate", "cases", "examples:"):
        assert word in out.stdout


def test_cases_lists_true_and_nominal_parameters():
    out = run("cases")
    assert out.returncode == 0
    assert "case1: Case 1: heavier, taller load" in out.stdout
    assert "slope: 5 deg" in out.stdout
    # Case 1's body mass differs from the nominal one and is marked.
    line = next(
        ln for ln in out.stdout.splitlines() if ln.strip().startswith("mb") and "1.95" in ln
    )
    assert line.rstrip().endswith("*")


def test_simulate_writes_plot_and_csv(tmp_path):
    png = tmp_path / "run.png"
    csv_path = tmp_path / "run.csv"
    out = run("simulate", "--case", "case2", "--controller", "dscndo", "--duration", "2",
              "--plot", str(png), "--csv", str(csv_path))  # fmt: skip
    assert out.returncode == 0, out.stderr
    assert "dscndo on case2: completed 2 s" in out.stdout
    assert png.read_bytes()[:4] == b"\x89PNG"
    lines = csv_path.read_text().splitlines()
    assert lines[0].startswith("time_s,psi_rad,theta_rad,alpha_rad")
    assert len(lines) == 401


def test_simulate_custom_robot_from_scenario_file():
    out = run("simulate", "--case", "custom", "--controller", "dsc", "--scenario",
              "scenarios/my_robot.toml", cwd=Path(__file__).parents[2])  # fmt: skip
    assert out.returncode == 0, out.stderr
    assert "dsc on custom: completed 8 s" in out.stdout


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (("simulate", "--case", "case9", "--controller", "dsc"), "invalid choice: 'case9'"),
        (("simulate", "--case", "case0", "--controller", "nope"),
         "--controller nope: unknown controller 'nope'; choose from: lqr-paper, lqr, dsc, dscndo"),
        (("simulate", "--case", "case0", "--controller", "dsc", "--duration", "-1"),
         "--duration -1.0: must be a finite value > 0 s"),
        (("simulate", "--case", "case0", "--controller", "dsc", "--scenario", "/nonexistent.toml"),
         "cannot read scenario file '/nonexistent.toml'"),
        (("simulate", "--case", "custom", "--controller", "dsc"), "needs a --scenario file"),
    ],
)  # fmt: skip
def test_errors_are_one_line_without_traceback(args, message):
    out = run(*args)
    assert out.returncode == 2
    assert message in out.stderr
    assert "Traceback" not in out.stderr


def test_bad_scenario_key_is_named(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text("[protocol]\nduration = 2\nsampling = 0.01\n")
    out = run("simulate", "--case", "case0", "--controller", "dsc", "--scenario", str(f))
    assert out.returncode == 2
    assert "unknown key(s) 'sampling'" in out.stderr
    assert "Traceback" not in out.stderr


def test_reproduce_into_folder_and_refuse_non_empty(tmp_path):
    out_dir = tmp_path / "study"
    out = run("reproduce", "--out", str(out_dir))
    assert out.returncode == 0, out.stderr
    assert (out_dir / "summary.md").exists() and (out_dir / "fig7_case2.png").exists()
    assert "| case0 | DSCNDO |" in out.stdout
    again = run("reproduce", "--out", str(out_dir))
    assert again.returncode == 2
    assert "is not empty" in again.stderr and "--force" in again.stderr


def test_design_reports_margins_rates_and_lqr_stability():
    out = run("design")
    assert out.returncode == 0, out.stderr
    assert "gamma = min(a_i) = 13.6667: satisfied" in out.stdout
    assert "observer rates at theta = 0: 2.07, 3.95, 19 1/s" in out.stdout
    assert "2.9149 with encoder-differenced speed" in out.stdout


def test_montecarlo_lanes_writes_the_scalar_summary(tmp_path):
    # --lanes: the plant of four runs in SIMD lanes; DSC and DSCNDO stay off the torque
    # limit, so the printed summary is the scalar kernel's (tests/studies for the table).
    common = ("montecarlo", "--n", "4", "--controllers", "dsc,dscndo", "--no-figure",
              "--workers", "1")  # fmt: skip
    scalar = run(*common, "--out", str(tmp_path / "scalar"))
    lanes = run(*common, "--lanes", "--out", str(tmp_path / "lanes"))
    assert scalar.returncode == 0 and lanes.returncode == 0, lanes.stderr
    summary = (tmp_path / "scalar" / "summary.md").read_text()
    assert "| DSCNDO | 4 | 0 |" in summary
    assert (tmp_path / "lanes" / "summary.md").read_text() == summary


def test_montecarlo_cli_default_controllers_are_the_papers(tmp_path):
    from mwip.cli.parser import build_parser
    from mwip.cli.study import _montecarlo_spec
    from mwip.control.catalog import PAPER_CONTROLLERS

    args = build_parser().parse_args(["montecarlo", "--n", "2"])
    assert _montecarlo_spec(args, tmp_path).controllers == PAPER_CONTROLLERS
