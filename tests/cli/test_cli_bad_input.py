"""Bad input and hostile folders through the command line, as a user meets them: every
case ends with exit status 2 and one line on stderr that names the problem, no traceback,
and the output folder exactly as it was (nothing lost, nothing half-written, nothing
written through a link)."""

import json
import sys
from pathlib import Path

import pytest

from _cli_helpers import run, snapshot

MWIP = [sys.executable, "-m", "mwip"]


def scenario(tmp: Path, text: str, name: str = "s.toml") -> str:
    path = tmp / name
    path.write_text(text, encoding="utf-8")
    return name


def study_json(tmp: Path, body) -> None:
    (tmp / "mc").mkdir()
    text = body if isinstance(body, str) else json.dumps(body)
    (tmp / "mc" / "study.json").write_text(text, encoding="utf-8")


GOOD_STUDY = {"controllers": ["dsc"], "perturb": 0.2, "slope_range_deg": 0.0, "seed": 0,
              "protocol": "x", "draw_scheme": 1}  # fmt: skip

LONG = "[protocol]\nduration = 1e6\n[robot]\nmb = 1.5\n"
HUGE = "[protocol]\nduration = 1e308\n[robot]\nmb = 1.5\n"
FINE = "[protocol]\nsubstep = 1e-9\n[robot]\nmb = 1.5\n"
NOMINAL_HUGE = "[robot]\n[nominal]\nmb = 1e200\n"
FAST = (
    "[command]\ntime_s = [0.0, 1.0]\nspeed_m_per_s = [0.0, 1e9]\nyaw_rate_rad_per_s = [0.0, 0.0]\n"
)
SPIN = (
    "[command]\ntime_s = [0.0, 1.0, 2.0]\nspeed_m_per_s = [0.0, 0.0, 0.0]\n"
    "yaw_rate_rad_per_s = [0.0, 1.0, -1e4]\n[robot]\nmb = 1.5\n"
)
SIM = ("simulate", "--case", "custom", "--controller", "dscndo", "--scenario")

# (id, set-up of the working folder returning the arguments, words the error must hold)
CASES = [
    ("mc-huge-n", lambda t: ("montecarlo", "--n", "99999999999999999999999", "--out", "mc"),
     "at most n ="),
    ("sim-long-duration", lambda t: (*SIM, scenario(t, LONG)),
     "record_every"),
    ("sim-duration-1e308", lambda t: (*SIM, scenario(t, HUGE)),
     "sampling periods"),
    ("sim-substep-1e-9", lambda t: (*SIM, scenario(t, FINE)),
     "RK4 substeps"),
    ("sim-command-speed-1e9", lambda t: ("simulate", "--case", "case0", "--controller",
                                          "dscndo-drive", "--scenario", scenario(t, FAST)),
     "command.speed_m_per_s[1] = 1000000000.0 m/s: must be within [-18.75, 18.75] m/s"),
    ("sim-command-yaw-1e4", lambda t: (*SIM, scenario(t, SPIN)),
     "command.yaw_rate_rad_per_s[2] = -10000.0 rad/s: must be within [-208.3, 208.3] rad/s"),
    ("sim-r-tiny", lambda t: (*SIM, scenario(t, "[robot]\nr = 1e-300\n")), "RobotParams.r"),
    ("sim-huge-body", lambda t: (*SIM, scenario(t, "[robot]\nmb = 1e308\nl = 1e308\n")),
     "plausible range"),
    ("design-r-tiny", lambda t: ("design", "--scenario", scenario(t, "[robot]\nr = 1e-300\n")),
     "RobotParams.r"),
    ("export-r-tiny", lambda t: ("export-c", "--controller", "dscndo", "--out", "fw",
                                 "--scenario", scenario(t, "[robot]\nr = 1e-300\n")),
     "RobotParams.r"),
    ("design-slope-90", lambda t: ("design", "--scenario",
                                   scenario(t, "[robot]\nslope_deg = 90.0\n")), "slope_deg"),
    ("export-slope-nan", lambda t: ("export-c", "--controller", "dsc", "--out", "fw",
                                    "--scenario", scenario(t, "[robot]\nslope_deg = nan\n")),
     "slope_deg"),
    ("export-nominal-huge", lambda t: ("export-c", "--controller", "dscndo", "--out", "fw",
                                       "--scenario", scenario(t, NOMINAL_HUGE)),
     "RobotParams.mb"),
    ("export-name-stdint", lambda t: ("export-c", "--controller", "dscndo", "--out", "fw",
                                      "--name", "stdint"), "standard header"),
    ("export-out-file", lambda t: ("export-c", "--controller", "dscndo", "--out", "fw.h"),
     "give a folder"),
    ("scenario-binary", lambda t: (t.joinpath("bin.toml").write_bytes(b"\x89PNG\x00\xff\xfe"),
                                   "design", "--scenario", "bin.toml")[1:], "bin.toml"),
    ("seed-negative", lambda t: ("simulate", "--case", "case0", "--controller", "dsc",
                                 "--seed", "-1"), "seed = -1"),
    ("plot-no-folder", lambda t: ("simulate", "--case", "case0", "--controller", "dsc",
                                  "--plot", "nodir/x.png"), "no folder"),
    ("csv-exists", lambda t: (t.joinpath("run.csv").write_text("keep"), "simulate", "--case",
                              "case0", "--controller", "dsc", "--csv", "run.csv")[1:],
     "already exists"),
    ("out-under-a-file", lambda t: (t.joinpath("afile").write_text("x"), "reproduce", "--out",
                                    "afile/study")[1:], "afile"),
    ("lqr-design-ts-10", lambda t: ("design", "--scenario", scenario(
        t, "[protocol]\nsampling_period = 10.0\nsubstep = 0.01\nduration = 10.0\n")),
     "no stabilising solution"),
    ("scheduler-inproc", lambda t: ("montecarlo", "--n", "2", "--scheduler", "inproc://x",
                                    "--out", "mc"), "tcp://"),
    ("manifest-list", lambda t: (study_json(t, [1, 2]), "montecarlo", "--out", "mc",
                                 "--resume")[1:], "JSON object"),
    ("manifest-controllers-int", lambda t: (study_json(t, {"study": GOOD_STUDY | {
        "controllers": 5}, "n": 4, "format": "csv"}), "montecarlo", "--out", "mc",
        "--resume")[1:], "'controllers' = 5"),
    ("manifest-controllers-str", lambda t: (study_json(t, {"study": GOOD_STUDY | {
        "controllers": "dsc"}, "n": 4, "format": "csv"}), "montecarlo", "--out", "mc",
        "--resume")[1:], "'controllers' = 'dsc'"),
    ("manifest-format-path", lambda t: (study_json(t, {"study": GOOD_STUDY, "n": 4,
                                                       "format": "../../pwned.csv"}),
                                        "montecarlo", "--out", "mc", "--resume")[1:],
     "'format'"),
]  # fmt: skip


@pytest.mark.parametrize(("make", "words"), [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_bad_input_is_one_line_exit_2_and_changes_nothing(tmp_path, make, words):
    args = make(tmp_path)
    before = snapshot(tmp_path)
    done = run(*args, cwd=tmp_path)
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 2, done.stderr
    assert len(lines) == 1 and "Traceback" not in done.stderr, done.stderr
    assert lines[0].startswith(f"mwip {args[0]}: error: ")
    assert words in lines[0]
    assert snapshot(tmp_path) == before
    assert not (tmp_path.parent / "pwned.csv").exists()


def test_a_scenario_with_a_byte_order_mark_is_read(tmp_path):
    (tmp_path / "bom.toml").write_bytes("\ufeff[robot]\nmb = 1.6\n".encode())
    done = run("design", "--scenario", "bom.toml", cwd=tmp_path)
    assert done.returncode == 0, done.stderr


def test_a_duration_that_is_not_whole_periods_is_reported_as_run(tmp_path):
    done = run("simulate", "--case", "case0", "--controller", "dsc", "--duration", "0.0126",
               cwd=tmp_path)  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "completed 0.015 s" in done.stdout and "0.0126" in done.stdout


def test_links_planted_in_an_output_folder_are_replaced_not_followed(tmp_path):
    victim = tmp_path / "victim.txt"
    victim.write_text("keep me", encoding="utf-8")
    fw = tmp_path / "fw"
    fw.mkdir()
    (fw / "mwip_ctrl.h").symlink_to(victim)
    done = run("export-c", "--controller", "dsc", "--out", "fw", "--force", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert victim.read_text(encoding="utf-8") == "keep me"
    assert (
        not (fw / "mwip_ctrl.h").is_symlink()
        and "mwip_ctrl_step" in (fw / "mwip_ctrl.h").read_text()
    )
    csv = tmp_path / "run.csv"
    csv.symlink_to(victim)
    done = run("simulate", "--case", "case0", "--controller", "dsc", "--duration", "0.05",
               "--csv", "run.csv", "--force", cwd=tmp_path)  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert victim.read_text(encoding="utf-8") == "keep me"
    assert csv.read_text().startswith("time_s,psi_rad,theta_rad")


def test_a_finished_reproduction_leaves_no_incomplete_marker(tmp_path):
    from mwip.studies import reproduce as experiments

    study = experiments.reproduce(tmp_path / "r", figures=False)
    assert not (study.out_dir / experiments.INCOMPLETE).exists()
    assert (study.out_dir / "summary.md").is_file()
