"""The files a command writes, through the command line: an output never replaces an input of
the same command (the TOML written beside a ``--log`` included), one command never writes two
outputs to one path, and an existing output is replaced only with ``--force``. Every refusal
ends with exit status 2 and one line on stderr naming the option, the path and what to do,
before anything is written: the folder is byte for byte as it was."""

import sys
from pathlib import Path

import pytest

from _cli_helpers import run, snapshot

MWIP = [sys.executable, "-m", "mwip"]
SCENARIO = "[protocol]\nduration = 2.5\n"
SIM = ("simulate", "--case", "case0", "--controller", "dsc")
ASBUILT = '[protocol]\nrobot = "reference-gearmotor"\n'
EXPORT = ("export-c", "--controller", "lqr-paper", "--scenario", "asbuilt.toml", "--out", "fw")


def refused(tmp: Path, args, words) -> None:
    before = snapshot(tmp)
    r = run(*args, cwd=tmp)
    err = r.stderr.strip()
    assert r.returncode == 2, (r.returncode, r.stdout, r.stderr)
    assert "Traceback" not in r.stderr and "\n" not in err, err
    for word in words:
        assert word in err, (word, err)
    assert r.stdout == ""  # refused before the run: nothing printed, nothing written
    assert snapshot(tmp) == before


def with_scenario(tmp: Path) -> None:
    (tmp / "run.toml").write_text(SCENARIO, encoding="utf-8")


def exported(tmp: Path) -> None:
    """A folder ``fw`` holding an earlier export of every module the cases write."""
    (tmp / "asbuilt.toml").write_text(ASBUILT, encoding="utf-8")
    r = run(*EXPORT, "--name", "bot", "--io", "--excitation", cwd=tmp)
    assert r.returncode == 0, r.stderr
    assert len(list((tmp / "fw").iterdir())) == 6
    (tmp / "fw" / "mwip_excite.h").write_text("/* mine */\n", encoding="utf-8")


# (id, set-up of the folder, arguments, words the error must hold)
CASES = [
    ("log-toml-is-scenario", with_scenario,
     (*SIM, "--scenario", "run.toml", "--log", "run.csv", "--force"),
     ("--log run.csv", "run.toml", "--scenario", "never replaces an input",
      "give --log another path")),
    ("log-toml-is-scenario-spelt-otherwise", with_scenario,
     (*SIM, "--scenario", "./run.toml", "--log", "sub/../run.csv", "--force"),
     ("--log sub/../run.csv", "run.toml", "--scenario", "give --log another path")),
    ("log-toml-is-scenario-through-a-link",
     lambda t: (with_scenario(t), (t / "link.toml").symlink_to("run.toml")),
     (*SIM, "--scenario", "link.toml", "--log", "run.csv", "--force"),
     ("--log run.csv", "run.toml", "--scenario", "give --log another path")),
    ("csv-is-scenario", lambda t: (t / "run.csv").write_text(SCENARIO, encoding="utf-8"),
     (*SIM, "--scenario", "run.csv", "--csv", "run.csv", "--force"),
     ("--csv run.csv", "--scenario", "give --csv another path")),
    ("csv-and-log-one-file", lambda t: None,
     (*SIM, "--csv", "same.csv", "--log", "same.csv"),
     ("--log same.csv", "also written by --csv same.csv", "give --log another path")),
    ("csv-and-log-one-file-forced", lambda t: (t / "same.csv").write_text("x\n"),
     (*SIM, "--csv", "same.csv", "--log", "./same.csv", "--force"),
     ("--log ./same.csv", "also written by --csv same.csv", "give --log another path")),
    ("log-toml-exists", lambda t: (t / "run.toml").write_text("mine\n"),
     (*SIM, "--duration", "2.5", "--log", "run.csv"),
     ("--log run.csv", "run.toml already exists", "--force")),
    ("export-name-is-io", exported,
     (*EXPORT, "--name", "mwip_io", "--io", "--force"),
     ("--io", "fw/mwip_io.h", "also written by --name mwip_io", "choose a --name")),
    ("export-name-is-excitation", exported,
     (*EXPORT, "--name", "mwip_excite", "--excitation", "--force"),
     ("--excitation", "fw/mwip_excite.h", "also written by --name mwip_excite",
      "choose a --name")),
    ("export-excitation-exists", exported,
     (*EXPORT, "--name", "ctrl", "--excitation"),
     ("--excitation", "fw/mwip_excite.h already exists", "--force")),
]  # fmt: skip


@pytest.mark.parametrize("setup, args, words", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_an_output_that_would_replace_a_file_is_refused(tmp_path, setup, args, words):
    (tmp_path / "sub").mkdir()
    setup(tmp_path)
    refused(tmp_path, args, words)


def test_force_replaces_the_log_and_the_toml_beside_it(tmp_path):
    for name in ("run.csv", "run.toml", "other.toml"):
        (tmp_path / name).write_text("old\n", encoding="utf-8")
    (tmp_path / "other.toml").write_text(SCENARIO, encoding="utf-8")
    r = run(*SIM, "--scenario", "other.toml", "--log", "run.csv", "--force", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "wrote run.csv and run.toml" in r.stdout
    assert (tmp_path / "run.toml").read_text(encoding="utf-8").startswith("# mwip")
    assert (tmp_path / "other.toml").read_text(encoding="utf-8") == SCENARIO


def test_a_driving_run_reports_tracking_errors_and_writes_the_command(tmp_path):
    (tmp_path / "drive.toml").write_text(
        "[protocol]\nduration = 3.0\n[command]\ntime_s = [0.0, 1.0, 2.0]\n"
        "speed_m_per_s = [0.0, 0.4, 0.4]\nyaw_rate_rad_per_s = [0.0, 0.0, 0.8]\n"
    )
    done = run("simulate", "--case", "case0", "--controller", "dscndo-drive", "--scenario",
               "drive.toml", "--csv", "d.csv", cwd=tmp_path)  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "RMS speed error" in done.stdout and " m/s (forward speed - v_d)" in done.stdout
    assert "RMS yaw-rate error" in done.stdout and "rad/s" in done.stdout
    assert "RMS yaw   " not in done.stdout  # not an error while commanded to turn
    header = (tmp_path / "d.csv").read_text().splitlines()[0].split(",")
    assert header[-2:] == ["v_d_mps", "omega_d_rad_s"]
    done = run("simulate", "--case", "case0", "--controller", "dscndo", "--duration", "0.5",
               "--csv", "h.csv", cwd=tmp_path)  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "RMS yaw   " in done.stdout and "error" not in done.stdout
    assert "v_d" not in (tmp_path / "h.csv").read_text().splitlines()[0]
