"""Resumable studies on the command line: mwip montecarlo and mwip tune resume by one rule.

A folder always says whether its tables are complete (INCOMPLETE), a missing option comes
from the folder, the budget may grow, a changed argument is refused by name with the
folder unchanged, and every error names the option as typed.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys

import pytest

from _cli_helpers import run, snapshot
from mwip.studies import montecarlo as mc

# mwip, with the study killed (SIGKILL: no clean-up of any kind) when its second chunk
# starts, so after exactly one new chunk is saved (one worker runs the chunks in order).
KILL_AT_SECOND_CHUNK = """
import os, signal, sys
from mwip.studies.montecarlo import execute
real, started = execute.run_chunk, []
def run_chunk(spec, a, b):
    if started:
        os.kill(os.getpid(), signal.SIGKILL)
    started.append(a)
    return real(spec, a, b)
execute.run_chunk = run_chunk
from mwip.cli import main
sys.exit(main(sys.argv[1:]))
"""
MC = ("montecarlo", "--controllers", "dsc", "--seed", "4", "--workers", "1", "--chunk-size",
      "2", "--no-figure")  # fmt: skip


def one_line_error(done, command: str) -> str:
    """The error of a refused command: exit 2, one line, no traceback; its text."""
    assert done.returncode == 2, done.stderr
    assert "Traceback" not in done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"mwip {command}: error: "), done.stderr
    return lines[0].removeprefix(f"mwip {command}: error: ")


def tables(folder) -> tuple:
    return mc.read_table(folder), (folder / "summary.md").read_bytes()


def test_a_killed_grown_study_says_incomplete_and_resumes_to_the_uninterrupted_tables(tmp_path):
    done = run(*MC, "--n", "4", "--out", "mc", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    folder = tmp_path / "mc"
    assert not (folder / "INCOMPLETE").exists()
    before = snapshot(folder)
    killed = subprocess.run([sys.executable, "-c", KILL_AT_SECOND_CHUNK, *MC, "--n", "8",
                             "--out", "mc", "--resume"], cwd=tmp_path, capture_output=True,
                            text=True, timeout=300, check=False)  # fmt: skip
    assert killed.returncode == -signal.SIGKILL
    # The folder says which state it is in: study.json asks for 8 runs, the tables on disk
    # are the 4-run study's, untouched, and INCOMPLETE says so.
    assert json.loads((folder / "study.json").read_text())["n"] == 8
    marker = (folder / "INCOMPLETE").read_text()
    assert "study of 8 runs" in marker and "cover the 4 runs" in marker and "--resume" in marker
    after = snapshot(folder)
    tables_before = {k: v for k, v in before.items() if k.startswith(("runs.", "summary"))}
    assert {k: after[k] for k in tables_before} == tables_before
    assert "4 robots drawn" in (folder / "summary.md").read_text()
    assert mc.saved_run_count(folder) == 6
    with pytest.raises(ValueError, match="not finished"):
        mc.read_table(folder)
    # A further resume needs no --n (study.json's) and ends with the uninterrupted tables.
    again = run(*MC, "--out", "mc", "--resume", cwd=tmp_path)
    assert again.returncode == 0, again.stderr
    assert not (folder / "INCOMPLETE").exists()
    fresh = run(*MC, "--n", "8", "--out", "fresh", cwd=tmp_path)
    assert fresh.returncode == 0, fresh.stderr
    (grown, grown_md), (whole, whole_md) = tables(folder), tables(tmp_path / "fresh")
    assert grown.equals(whole) and grown_md == whole_md and "8 robots drawn" in whole_md.decode()


def test_an_interrupted_study_says_so_in_one_line(tmp_path):
    script = KILL_AT_SECOND_CHUNK.replace("os.kill(os.getpid(), signal.SIGKILL)",
                                          "raise KeyboardInterrupt")  # fmt: skip
    done = subprocess.run([sys.executable, "-c", script, *MC, "--n", "4", "--out", "mc"],
                          cwd=tmp_path, capture_output=True, text=True, timeout=300,
                          check=False)  # fmt: skip
    assert done.returncode == 130 and "Traceback" not in done.stderr
    message = done.stderr.strip().splitlines()[-1]  # after the progress bar's line
    assert message.startswith("mwip montecarlo: interrupted; 2 finished runs are saved")
    assert "INCOMPLETE" in message and "--resume" in message
    assert (tmp_path / "mc" / "INCOMPLETE").exists()
    assert not (tmp_path / "mc" / "summary.md").exists()


def test_the_ranges_of_the_draw_come_from_the_options_then_the_scenario_then_the_folder(
    tmp_path,
):
    (tmp_path / "s.toml").write_text("[montecarlo]\npayload_mass_kg = [0.3, 0.3]\n"
                                     "perturb = 0.1\n")  # fmt: skip
    done = run(*MC, "--n", "2", "--scenario", "s.toml", "--perturb", "0.15",
               "--payload-height", "0.12,0.14", "--out", "mc", cwd=tmp_path)  # fmt: skip
    assert done.returncode == 0, done.stderr
    study = json.loads((tmp_path / "mc" / "study.json").read_text())["study"]
    assert (study["perturb"], study["payload_mass_kg"], study["payload_height_m"]) == (
        0.15, [0.3, 0.3], [0.12, 0.14])  # fmt: skip
    table = mc.read_table(tmp_path / "mc")
    assert set(table["payload_mass_kg"].tolist()) == {0.3}
    assert all(0.12 <= h <= 0.14 for h in table["payload_height_m"])
    assert "0.3-0.3 kg at 0.12-0.14 m" in (tmp_path / "mc" / "summary.md").read_text()
    # Resumed without options: the folder's ranges; with another range: refused by name.
    again = run(*MC, "--n", "3", "--out", "mc", "--resume", cwd=tmp_path)
    assert again.returncode == 0, again.stderr
    before = snapshot(tmp_path / "mc")
    for args in (("--payload-mass", "0,0.8"), ("--scenario", "s.toml")):
        refused = run(*MC, "--out", "mc", "--resume", *args, cwd=tmp_path)
        message = one_line_error(refused, "montecarlo")
        assert message.startswith("cannot resume 'mc': the arguments differ")
        assert ("payload_mass_kg (--payload-mass): on disk [0.3, 0.3], given [0.0, 0.8]"
                if args[0] == "--payload-mass" else
                "perturb (--perturb): on disk 0.15, given 0.1") in message  # fmt: skip
        assert snapshot(tmp_path / "mc") == before


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (("--payload-mass", "0.5,0.1"),
         "--payload-mass = (0.5, 0.1): must be [LO, HI] with 0 <= LO <= HI <= 1000 kg"),
        (("--payload-mass", "heavy"), "--payload-mass 'heavy': must be LO,HI (two numbers, "
                                      "e.g. 0,0.8)"),
        (("--payload-height", "0.1,11"), "--payload-height = (0.1, 11.0): must be [LO, HI] "
                                         "with 0 <= LO <= HI <= 10 m"),
        (("--perturb", "1.5"), "--perturb = 1.5: must lie in [0, 1)"),
        (("--slope-range", "-1"), "--slope-range = -1.0: must lie in [0, 90) deg"),
        (("--scenario", "bad.toml"), "bad.toml [montecarlo] payload_height_m = [0.2, 0.1]: "
                                     "must be [LO, HI]"),
        (("--scenario", "typo.toml"), "typo.toml [montecarlo]: unknown key(s) 'payload'; "
                                      "allowed: perturb, slope_range_deg, payload_mass_kg"),
    ],
)  # fmt: skip
def test_bad_ranges_are_one_line_naming_what_was_typed(tmp_path, args, words):
    (tmp_path / "bad.toml").write_text("[montecarlo]\npayload_height_m = [0.2, 0.1]\n")
    (tmp_path / "typo.toml").write_text("[montecarlo]\npayload = 1.0\n")
    before = snapshot(tmp_path)
    done = run("montecarlo", "--n", "2", *args, "--out", "mc", cwd=tmp_path)
    assert words in one_line_error(done, "montecarlo")
    assert snapshot(tmp_path) == before


# mwip, with the first evaluation that is not in the journal interrupted (Ctrl-C).
INTERRUPT_FIRST_NEW_EVALUATION = """
import sys
from mwip.studies import tune
def evaluate(*args, **kwargs):
    raise KeyboardInterrupt
tune._evaluate = evaluate
from mwip.cli import main
sys.exit(main(sys.argv[1:]))
"""
TUNE = ("tune", "--n", "1", "--holdout", "1", "--perturb", "0.1", "--seed", "1", "--workers",
        "1")  # fmt: skip


def test_tune_resumes_as_montecarlo_does_and_its_budget_grows(tmp_path):
    done = run(*TUNE, "--evals", "2", "--out", "t", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    folder = tmp_path / "t"
    assert not (folder / "INCOMPLETE").exists() and (folder / "protocol.toml").exists()
    before = snapshot(folder)
    # A changed argument is refused by name, a smaller budget too; nothing changes.
    for args, words in ((("--n", "2"), "n (--n): on disk 1, given 2"),
                        (("--perturb", "0.2"), "perturb (--perturb): on disk 0.1, given 0.2"),
                        (("--start", "k11_per_s=20"), "start (--start): on disk {"),
                        (("--evals", "1"), "with max_evals (--evals) = 1: the study on disk "
                                           "has max_evals = 2, and a study can grow but not "
                                           "shrink")):  # fmt: skip
        message = one_line_error(run("tune", "--out", "t", "--resume", *args, cwd=tmp_path),
                                 "tune")  # fmt: skip
        assert message.startswith("cannot resume 't'") and words in message, message
        assert snapshot(folder) == before
    # Interrupted while it grows: the folder says so, its 2-evaluation report untouched.
    cut = subprocess.run([sys.executable, "-c", INTERRUPT_FIRST_NEW_EVALUATION, "tune", "--out",
                          "t", "--resume", "--evals", "3", "--workers", "1"], cwd=tmp_path,
                         capture_output=True, text=True, timeout=300, check=False)  # fmt: skip
    assert cut.returncode == 130 and "Traceback" not in cut.stderr
    last = cut.stderr.strip().splitlines()[-1]
    assert last.startswith("mwip tune: interrupted; the evaluations so far are saved in t/")
    assert "INCOMPLETE" in last and "mwip tune --out t --resume" in last
    assert "search of 3 evaluations" in (folder / "INCOMPLETE").read_text()
    assert (folder / "summary.txt").read_bytes() == before["summary.txt"]
    # No flag but --evals: the rest comes from the folder; the result is a fresh 3-run one.
    grown = run("tune", "--out", "t", "--resume", "--evals", "3", "--workers", "1", cwd=tmp_path)
    assert grown.returncode == 0, grown.stderr
    fresh = run(*TUNE, "--evals", "3", "--out", "f", cwd=tmp_path)
    assert fresh.returncode == 0, fresh.stderr
    assert grown.stdout.replace("t/", "f/") == fresh.stdout
    for name in ("summary.txt", "best.toml", "protocol.toml"):
        assert (folder / name).read_bytes() == (tmp_path / "f" / name).read_bytes(), name
    assert json.loads((folder / "tune.json").read_text())["arguments"]["max_evals"] == 3


@pytest.mark.parametrize(
    "command", [("montecarlo", "--n", "2", "--controllers", "dsc"), ("tune", "--n", "1")]
)
def test_every_resumable_command_says_the_same(tmp_path, command):
    folder = tmp_path / "held"
    folder.mkdir()
    name = "study.json" if command[0] == "montecarlo" else "tune.json"
    (folder / name).write_text("{}")
    before = snapshot(tmp_path)
    assert one_line_error(run(*command, "--resume", cwd=tmp_path), command[0]) == (
        "--resume needs --out DIR, the folder of the study to continue")  # fmt: skip
    assert one_line_error(run(*command, "--out", "held", cwd=tmp_path), command[0]) == (
        "output folder 'held' holds a study; pass --resume (resume=True) to continue it, or "
        "choose another --out")  # fmt: skip
    assert snapshot(tmp_path) == before


@pytest.mark.parametrize(
    ("start", "words"),
    [
        ("k11_per_s=abc", "--start 'k11_per_s=abc': value 'abc' must be a number"),
        ("k11_per_s=-1", "--start 'k11_per_s=-1': controller.dscndo.k11_per_s = -1: must be "
                         "a finite value > 0 1/s"),
        ("foo=1", "--start 'foo=1': controller.dscndo: unknown key(s) 'foo'"),
        ("k11", "--start 'k11': must be NAME.KEY=VALUE (or KEY=VALUE for dscndo)"),
        ("lqr.Q=[1,1,1,1]", "--start 'lqr.Q=[1,1,1,1]': sets lqr's gains, but --start sets "
                            "dscndo's alone"),
    ],
)  # fmt: skip
def test_a_bad_start_names_start(tmp_path, start, words):
    before = snapshot(tmp_path)
    message = one_line_error(run("tune", "--start", start, "--out", "t", cwd=tmp_path), "tune")
    assert message.startswith(words) and "--gain" not in message, message
    assert snapshot(tmp_path) == before
