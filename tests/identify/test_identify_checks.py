"""The identification checks its own result: logs with a unit, setting or experiment
mistake made from good simulated logs are refused before the fit (exit 2) or fitted and
reported as not usable with the likely cause (exit 3, no identified.toml); a validation
on another robot fails; malformed CSV files are one-line errors; the output folder never
loses an input, and ``--force`` replaces a whole output set."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from _identify_helpers import PLANT, closed_loop

from _cli_helpers import run as mwip_cli
from _cli_helpers import snapshot
from mwip.errors import LogError, OutputExistsError, ParameterError
from mwip.identify import (
    IDENTIFIED,
    NOT_USABLE,
    PARTIAL,
    PRBS,
    Excitation,
    check_outputs,
    fit,
    log_from_result,
    read_log,
    spin_test,
    swing_test,
    validate,
    write_log,
    write_outputs,
)
from mwip.identify import _outputs as outputs
from mwip.identify._diagnosis import CAUSES, first_failure


@pytest.fixture(scope="module")
def good():
    """A good 4 s balance log of PLANT (the identification excitation, the protocol's
    sensors) and a 2.5 s one of the same robot, for validation."""
    return (
        log_from_result(closed_loop(PLANT, 4.0), name="bal.csv"),
        log_from_result(closed_loop(PLANT, 2.5, seed=2), name="bal2.csv"),
    )


@pytest.fixture(scope="module")
def heavy():
    """A 2.5 s balance log of another robot: PLANT with twice the body mass."""
    return log_from_result(closed_loop(PLANT.replace(mb=2 * PLANT.mb), 2.5, seed=3), name="b.csv")


@pytest.fixture(scope="module")
def unexcited():
    """4 s of the controller alone: the motion is the sensor noise through the loop."""
    quiet = Excitation(common=PRBS(1e-9, 10, 1))  # the loop as it is, no excitation to speak of
    return log_from_result(closed_loop(PLANT, 4.0, excitation=quiet), name="quiet.csv")


# Each mistake made from the good log: the log the robot would have written.
MISTAKES = {
    "torque-in-mNm": lambda g: replace(g, torque=1000 * g.torque, torque_limit=math.inf),
    "torque-in-mNm-with-limit": lambda g: replace(g, torque=1000 * g.torque),
    "tilt-in-degrees": lambda g: replace(g, tilt=np.degrees(g.tilt)),
    "gyro-in-degrees": lambda g: replace(g, gyro=np.degrees(g.gyro)),
    "tilt-and-gyro-in-degrees": lambda g: replace(
        g, tilt=np.degrees(g.tilt), gyro=np.degrees(g.gyro)
    ),
    "encoder_cpr-4x": lambda g: replace(g, encoder_cpr=4 * g.encoder_cpr),
    "encoder_cpr-quarter": lambda g: replace(g, encoder_cpr=g.encoder_cpr // 4),
    "encoder_cpr-2x": lambda g: replace(g, encoder_cpr=2 * g.encoder_cpr),
    "radius-10x": lambda g: replace(g, r=10 * g.r),
    "diameter-for-radius": lambda g: replace(g, r=2 * g.r),
    "balance-declared-spin": lambda g: replace(g, experiment="spin"),
    "balance-declared-swing": lambda g: replace(g, experiment="swing"),
    "zero-torque": lambda g: replace(g, torque=0 * g.torque),
    "masses-contradict": lambda g: replace(g, mb=100.0, mw=0.15),
    "torque-in-mNm-masses-measured": lambda g: replace(
        g, torque=1000 * g.torque, torque_limit=math.inf, mb=PLANT.mb, mw=PLANT.mw
    ),
}
# (mistake, refused before the fit?, symptom, words of the message)
EXPECTED = [
    ("torque-in-mNm", False, "torque_unit", "the torque is likely in mN m or oz in or N cm"),
    ("torque-in-mNm-with-limit", True, "torque_above_limit", "the torque not in N m"),
    ("tilt-in-degrees", True, "tilt_in_degrees", "units, tilt in degrees"),
    ("gyro-in-degrees", True, "gyro_in_degrees", "units, gyro in deg/s"),
    ("tilt-and-gyro-in-degrees", True, "tilt_out_of_range", "tilt and gyro in degrees"),
    ("encoder_cpr-4x", False, "encoder_scale", "encoder_cpr = 1024, not 4096"),
    ("encoder_cpr-quarter", False, "encoder_scale", "encoder_cpr = 1024, not 256"),
    ("encoder_cpr-2x", False, "encoder_scale", "encoder_cpr = 1024, not 2048"),
    ("radius-10x", False, "radius_scale", "r = 0.05 m, not 0.5 m"),
    ("diameter-for-radius", False, "radius_scale", "r = 0.05 m, not 0.1 m"),
    ("balance-declared-spin", True, "body_moves_in_spin", "experiment type"),
    ("balance-declared-swing", True, "upright_in_swing", "experiment type"),
    ("zero-torque", True, None, "the torque is zero throughout"),
    ("masses-contradict", False, "not_rigid_body", "below (mb + 2 mw) r^2"),
    ("torque-in-mNm-masses-measured", False, "torque_unit", "the torque is likely in mN m;"),
]


def test_good_logs_pass_every_check(good):
    log, other = good
    result = fit(log)
    assert result.status == IDENTIFIED and result.usable
    assert result.message == "identified; every check passed"
    names = {c.name.split(" (")[0].split(":")[0] for c in result.checks}
    assert {"model consistency", "plausible mass", "plausible density"} <= names
    assert any(c.name.startswith("residual, tilt") for c in result.checks)
    assert all(c.passed for c in result.checks)
    validation = validate(result, other)
    assert validation.status == "passed" and validation.passed
    assert all(c.passed for c in validation.checks)


@pytest.mark.parametrize(("mistake", "refused", "symptom", "words"), EXPECTED)
def test_mistakes_are_named(good, mistake, refused, symptom, words):
    log = MISTAKES[mistake](good[0])
    if refused:
        with pytest.raises(LogError) as exc:
            fit(log)
        assert words in str(exc.value) and "\n" not in str(exc.value)
        if symptom is not None:
            assert f"likely cause: {CAUSES[symptom].what}" in str(exc.value)
        return
    result = fit(log)
    assert result.status == NOT_USABLE and not result.usable
    assert words in result.message and "\n" not in result.message
    first = first_failure(result.checks)  # the most specific of the failed checks
    assert first.symptom == symptom and result.message == first.message
    assert f"likely cause: {CAUSES[symptom].what}" in result.message
    # No estimate is called identified, and no scenario file can be written.
    assert all(e.status in ("rejected", "placeholder") for e in result.estimates.values())
    with pytest.raises(LogError, match="no scenario file"):
        outputs.scenario_toml(result)


def test_mNm_torque_names_the_masses(good):
    result = fit(MISTAKES["torque-in-mNm"](good[0]))
    assert result.robot.mb + 2 * result.robot.mw == pytest.approx(1800, rel=0.02)
    assert {c.finding.symptom for c in result.checks if not c.passed} == {
        "mass_high",
        "torque_unit",
    }
    assert result.estimates["m11"].status == "rejected"


def test_controller_alone_is_too_little_excitation(unexcited):
    result = fit(unexcited)
    assert result.status == NOT_USABLE
    assert "too little excitation" in result.message
    assert "does not determine m12, Gb" in result.message


def test_validation_on_another_robot_fails(good, heavy):
    result = fit(good[0])
    validation = validate(result, heavy)
    assert validation.status == "failed" and not validation.passed
    assert "validation log 'b.csv'" in validation.message
    assert "likely cause: a different robot or setting" in validation.message
    # The fit alone was fine: only the pair is not usable.
    assert result.status == IDENTIFIED
    assert outputs.scenario_problem(result, validation) == validation.message
    with pytest.raises(LogError, match=r"disagree on \[measured\] r"):
        validate(result, replace(heavy, r=0.06))


def test_spin_test_alone_is_partial():
    Ts = 0.005
    spin = spin_test(PLANT, Excitation(PRBS(0.01, 20, 7), PRBS(0.005, 30, 9)).torques(800, Ts))
    result = fit(spin)
    assert result.status == PARTIAL and result.usable and result.robot is None
    assert result.estimates["Iwa"].status == "identified"
    assert "no robot to write" in result.message and "add a balance or swing log" in result.message


def test_swing_test_checks_its_encoders_and_gyro():
    Ts = 0.005
    swing = swing_test(PLANT, Excitation(PRBS(0.02, 40, 11)).torques(800, Ts), seed=4)
    assert fit(swing).status == PARTIAL  # a swing test alone makes no whole robot
    with pytest.raises(LogError, match=r"encoder_cpr is likely 1024 \(logged 4096\)"):
        fit(replace(swing, encoder_cpr=4096))
    with pytest.raises(LogError, match="likely cause: sign convention"):
        fit(replace(swing, gyro=-swing.gyro))


def test_spin_test_declared_balance_is_refused():
    Ts = 0.005
    spin = spin_test(PLANT, Excitation(PRBS(0.01, 20, 7)).torques(800, Ts))
    with pytest.raises(LogError, match="experiment type, a swing or spin test"):
        fit(replace(spin, experiment="balance"))


def test_measured_values_out_of_range_are_refused(good, tmp_path):
    path = tmp_path / "bal.csv"
    write_log(replace(good[0], mb=1.5, mw=0.15), path)
    toml = path.with_suffix(".toml")
    toml.write_text(toml.read_text().replace("mb = 1.5", "mb = 1e200"))
    with pytest.raises(LogError, match=r"\[measured\] mb = 1e\+200: outside the plausible"):
        read_log(path)


# --------------------------------------------------------------------------------------
# Malformed CSV files


@pytest.mark.parametrize(
    ("edit", "words"),
    [
        (lambda lines: lines[:1], "no samples: the file holds only its header line"),
        (
            lambda lines: lines[:5] + ['0.025,"0.1' + lines[5][5:]] + lines[6:] * 60,
            "line 6: not a valid CSV row: a field longer than 131072 characters (a stray quote",
        ),
        (
            lambda lines: lines[:5] + ['0.025,"0.1' + lines[5][5:]] + lines[6:9],
            'row 6 has 2 values, the header 7 (a stray quote " joins the lines',
        ),
        (
            lambda lines: lines[:3] + [lines[3] + "9" * 200_000] + lines[4:],
            "line 4: not a valid CSV row: a field longer than 131072",
        ),
        (lambda lines: lines[:3] + ["0.01,x,0,0,0,0,0"] + lines[4:], "row 4, column u_r: 'x'"),
    ],
    ids=["header-only", "stray-quote", "stray-quote-short", "huge-field", "not-a-number"],
)
def test_malformed_csv_is_one_line(good, tmp_path, edit, words):
    path = tmp_path / "bal.csv"
    write_log(good[0], path)
    lines = path.read_text().splitlines()
    path.write_text("\n".join(edit(lines)) + "\n")
    with pytest.raises(LogError) as exc:
        read_log(path)
    message = str(exc.value)
    assert message.startswith(f"{path}: ") and words in message and "\n" not in message


def test_missing_csv_is_named_not_its_toml(tmp_path):
    with pytest.raises(LogError, match=r"nope\.csv: no such log file"):
        read_log(tmp_path / "nope.csv")


# --------------------------------------------------------------------------------------
# Output folders


def test_outputs_never_replace_inputs(good, tmp_path):
    log_path = tmp_path / "residuals.csv"
    write_log(good[0], log_path)
    with pytest.raises(ParameterError, match="is an input of this identification"):
        check_outputs(tmp_path, inputs=[log_path], overwrite=True)
    log = read_log(log_path)  # the log knows where it came from
    result = fit(log)
    before = snapshot(tmp_path)
    with pytest.raises(ParameterError, match="residuals.csv is an input"):
        write_outputs(result, tmp_path, overwrite=True)
    assert snapshot(tmp_path) == before
    with pytest.raises(OutputExistsError, match="is not a folder"):
        check_outputs(log_path)


def test_an_interrupted_output_set_says_so(good, tmp_path, monkeypatch):
    log, other = good
    result = fit(log)
    validation = validate(result, other)

    def fail(*_):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(outputs, "plot_residuals", fail)
    with pytest.raises(OSError):
        write_outputs(result, tmp_path / "out", validation=validation)
    assert (tmp_path / "out" / "INCOMPLETE").exists()
    monkeypatch.undo()
    files = write_outputs(result, tmp_path / "out", validation=validation, overwrite=True)
    assert {f.name for f in files} == set(outputs.OUTPUT_FILES)
    assert {p.name for p in (tmp_path / "out").iterdir()} == set(outputs.OUTPUT_FILES)


# --------------------------------------------------------------------------------------
# Through the command line


def _setup(tmp_path, good, heavy, mistake):
    """Write the case's logs into ``tmp_path``; returns the identify arguments."""
    if mistake == "validate-other-robot":
        write_log(good[0], tmp_path / "bal.csv")
        write_log(heavy, tmp_path / "other.csv")
        return ("bal.csv", "--validate", "other.csv")
    if mistake == "mb-1e200":
        write_log(replace(good[0], mb=1.5, mw=0.15), tmp_path / "bal.csv")
        toml = tmp_path / "bal.toml"
        toml.write_text(toml.read_text().replace("mb = 1.5", "mb = 1e200"))
    elif mistake == "missing-csv":
        return ("bal.csv", "--holdout", "0")
    elif mistake == "stray-quote":
        write_log(good[0], tmp_path / "bal.csv")
        lines = (tmp_path / "bal.csv").read_text().splitlines()
        lines[5] = '0.025,"' + lines[5][6:]
        (tmp_path / "bal.csv").write_text("\n".join(lines + lines[6:] * 60) + "\n")
    elif mistake == "header-only":
        write_log(good[0], tmp_path / "bal.csv")
        header = (tmp_path / "bal.csv").read_text().splitlines()[0]
        (tmp_path / "bal.csv").write_text(header + "\n")
    elif mistake == "controller-alone":
        return None
    else:
        write_log(MISTAKES[mistake](good[0]), tmp_path / "bal.csv")
    return ("bal.csv", "--holdout", "0")


# (case, exit status, words of the one-line message)
CLI_CASES = [
    ("torque-in-mNm", 3, "the torque is likely in mN m"),
    ("torque-in-mNm-with-limit", 2, "384 times the logged torque_limit"),
    ("tilt-in-degrees", 2, "units, tilt in degrees"),
    ("encoder_cpr-4x", 3, "encoder_cpr = 1024, not 4096"),
    ("radius-10x", 3, "r = 0.05 m, not 0.5 m"),
    ("balance-declared-spin", 2, "experiment type, a balance or swing log"),
    ("zero-torque", 2, "the torque is zero throughout"),
    ("mb-1e200", 2, "[measured] mb = 1e+200: outside the plausible"),
    ("validate-other-robot", 3, "validation log 'other.csv'"),
    ("missing-csv", 2, "bal.csv: no such log file"),
    ("stray-quote", 2, "bal.csv: line 6: not a valid CSV row"),
    ("header-only", 2, "bal.csv: no samples"),
]


@pytest.mark.parametrize(("mistake", "status", "words"), CLI_CASES)
def test_cli_bad_input_and_unusable_fits(tmp_path, good, heavy, mistake, status, words):
    args = _setup(tmp_path, good, heavy, mistake)
    before = snapshot(tmp_path)
    out = mwip_cli("identify", *args, "--out", "ident", cwd=tmp_path)
    assert out.returncode == status, out.stderr
    assert out.stderr.count("\n") == 1 and "Traceback" not in out.stderr, out.stderr
    assert words in out.stderr, out.stderr
    after = snapshot(tmp_path)
    assert {k: v for k, v in after.items() if not k.startswith("ident")} == before
    if status == 2:  # refused before anything was written
        assert after == before
    else:  # fitted, not usable: the report says why, nothing looks usable
        assert out.stderr.startswith("mwip identify: fit not usable, no identified.toml")
        written = {k for k in after if k.startswith("ident/")}
        assert "ident/report.md" in written and "ident/identified.toml" not in written
        assert "ident/INCOMPLETE" not in written
        assert "NOT USABLE" in (tmp_path / "ident" / "report.md").read_text()


def test_cli_force_replaces_the_whole_output_set(tmp_path, good):
    log, other = good
    write_log(log, tmp_path / "bal.csv")
    write_log(other, tmp_path / "bal2.csv")
    write_log(MISTAKES["encoder_cpr-4x"](log), tmp_path / "cpr.csv")
    out = mwip_cli("identify", "bal.csv", "--validate", "bal2.csv", "--out", "ident", cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert {p.name for p in (tmp_path / "ident").iterdir()} == set(outputs.OUTPUT_FILES)
    (tmp_path / "ident" / "notes.txt").write_text("mine\n")
    # An output may not replace an input: here the scenario compared against.
    before = snapshot(tmp_path)
    out = mwip_cli("identify", "bal.csv", "--holdout", "0", "--compare",
                   "ident/identified.toml", "--out", "ident", "--force", cwd=tmp_path)  # fmt: skip
    assert out.returncode == 2 and "is an input of this identification" in out.stderr
    assert out.stderr.count("\n") == 1 and snapshot(tmp_path) == before
    # Nor the log itself, when --out is the log's own folder.
    for name in ("residuals.csv", "identified.csv"):  # identified.csv: its TOML clashes
        write_log(log, tmp_path / "ident" / name)
        before = snapshot(tmp_path)
        out = mwip_cli("identify", f"ident/{name}", "--out", "ident", "--force", cwd=tmp_path)
        assert out.returncode == 2 and "is an input" in out.stderr, out.stderr
        assert snapshot(tmp_path) == before
        (tmp_path / "ident" / name).unlink()
        (tmp_path / "ident" / name).with_suffix(".toml").unlink()
    # --force with a fit that is not usable: the whole earlier set goes, the user's file stays.
    out = mwip_cli("identify", "cpr.csv", "--holdout", "0", "--out", "ident", "--force",
                   cwd=tmp_path)  # fmt: skip
    assert out.returncode == 3, out.stderr
    assert {p.name for p in (tmp_path / "ident").iterdir()} == {"report.md", "notes.txt"}
    assert (tmp_path / "ident" / "notes.txt").read_text() == "mine\n"
