"""``mwip design`` as a user meets it: every argument checked before the report, and
``--write`` (an output that never replaces an input, the file's comments and layout kept,
gains that pass every check gains can pass, rounded, and what cannot be fixed said)."""

import re
import tomllib
from pathlib import Path

import pytest

from _cli_helpers import run, snapshot

SCENARIO = Path(__file__).parents[2] / "scenarios" / "my_robot.toml"

# (id, set-up of the working folder returning the arguments, words the error must hold)
BAD = [
    ("beta-negative", lambda t: ("design", "--beta", "-5"),
     "--beta = -5.0: must be a finite value > 0 1/s"),
    ("beta-nan", lambda t: ("design", "--beta", "nan"), "--beta = nan"),
    ("tilt-rate-negative", lambda t: ("design", "--max-tilt-rate", "-1"),
     "--max-tilt-rate = -1.0: must be a finite value >= 0 rad/s"),
    ("write-not-toml", lambda t: ("design", "--write", "fixed.txt"),
     "--write fixed.txt: must end in .toml"),
    ("write-no-folder", lambda t: ("design", "--write", "nodir/fixed.toml"),
     "there is no folder 'nodir'"),
    ("write-the-scenario", lambda t: (_copy(t), "design", "--scenario", "s.toml", "--write",
                                      "./s.toml", "--force")[1:],
     "is the --scenario file 's.toml' of this command; an output never replaces an input"),
    ("write-exists", lambda t: (_copy(t), t.joinpath("fixed.toml").write_text("keep"), "design",
                                "--scenario", "s.toml", "--write", "fixed.toml")[2:],
     "--write fixed.toml: already exists; use --force to replace it"),
    ("write-impossible", lambda t: (t.joinpath("w.toml").write_text(
        "[robot]\nl = 0.01\nr = 0.12\nmw = 1.0\nIwa = 0.0072\nIwd = 0.0036\nIxx = 1e-4\n"
        "Iyy = 1e-4\nIzz = 1e-4\n"), "design", "--scenario", "w.toml", "--write",
        "fixed.toml")[1:], "--write fixed.toml: no gains to write: dsc: Theorem 1 needs rates"),
]  # fmt: skip


def _copy(tmp: Path) -> str:
    (tmp / "s.toml").write_bytes(SCENARIO.read_bytes())
    return "s.toml"


@pytest.mark.parametrize(("make", "words"), [c[1:] for c in BAD], ids=[c[0] for c in BAD])
def test_every_argument_is_checked_before_the_report(tmp_path, make, words):
    args = make(tmp_path)
    before = snapshot(tmp_path)
    done = run(*args, cwd=tmp_path)
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 2, done.stderr
    assert len(lines) == 1 and "Traceback" not in done.stderr, done.stderr
    assert lines[0].startswith("mwip design: error: ") and words in lines[0], lines[0]
    assert done.stdout == ""  # refused before a line of the report
    assert snapshot(tmp_path) == before


# The user's robot with a tall body, a filter too slow for Theorem 1, and a hand-tuned LQR
# gain whose sampled loop is unstable: 4 of the 14 checks fail.
CHANGED = ("T11_s = 0.05              # a slow filter",
           "K = [[20.0, 2.0, 3.0, -1.0], [20.0, 2.0, 3.0, 1.0]]  # too hot")  # fmt: skip
TALL = SCENARIO.read_text().replace("\nl = 0.10\n", "\nl = 0.13\n")
BAD_ROBOT = TALL.replace("\nl = 0.09 ", "\nl = 0.13 ") + (
    f"\n[controller.dsc]          # my own try\n{CHANGED[0]}\n\n[controller.lqr]\n{CHANGED[1]}\n"
)


def _verdicts(text: str) -> dict:
    return {(m[1], m[2]): m[0] for m in re.findall(r"(PASS|FAIL) (\w+) \[([\w-]+)\]", text)}


def test_write_keeps_the_file_and_passes_every_check_gains_can_pass(tmp_path):
    (tmp_path / "robot.toml").write_text(BAD_ROBOT, encoding="utf-8")
    done = run("design", "--scenario", "robot.toml", "--write", "fixed.toml", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    report, written = done.stdout.split("wrote fixed.toml; its verdicts:")
    assert "4 of 14 fail" in report
    for check in (("theorem1_gamma", "dsc"), ("sampled_loop", "lqr")):
        assert _verdicts(report)[check] == "FAIL"
    assert (tmp_path / "robot.toml").read_text(encoding="utf-8") == BAD_ROBOT  # the input

    # Checked again as the user will check it: every failure left is one gains cannot fix,
    # and the write said why.
    again = run("design", "--scenario", "fixed.toml", cwd=tmp_path)
    assert again.returncode == 0, again.stderr
    verdicts = _verdicts(again.stdout.split("Verdicts")[1])
    assert len(verdicts) == 14 and verdicts == _verdicts(written)
    failing = [check for check, v in verdicts.items() if v == "FAIL"]
    assert all(controller == "lqr-paper" for _, controller in failing), failing
    for name, controller in failing:
        assert f"{name} [{controller}]: not fixed by --write: lqr-paper is the paper's" in written

    # The user's comments and layout: every line but the two changed ones, in order.
    text = (tmp_path / "fixed.toml").read_text(encoding="utf-8")
    lines = text.splitlines()
    kept = [ln for ln in BAD_ROBOT.splitlines() if ln not in CHANGED]
    it = iter(lines)
    assert all(ln in it for ln in kept), "a line of the scenario was lost or moved"
    assert lines[0].startswith("# Written by mwip design --write:")

    # The values --write changed, rounded to the stated digits (which still pass, above).
    digits = int(re.search(r"rounded to (\d+) significant digits", lines[0])[1])
    assert digits == 3
    tables = tomllib.loads(text)["controller"]
    assert "K" not in tables["lqr"] and tables["lqr"]["R"] == [25.0, 25.0]
    changed = [tables["dsc"]["T11_s"], tables["dscndo"]["x_inv"]]
    assert changed == [0.0172, 0.212]
    for v in changed:
        assert float(f"{v:.{digits}g}") == v
