"""Parameter identification (mwip.identify): the regressor against the model, the log
format against the simulator's sensors, recovery on noise-free and noisy logs, the
identifiability report, the command-line round trip and every bad-log error."""

from __future__ import annotations

import math
import subprocess
from pathlib import Path

import numpy as np
import pytest
from _identify_helpers import PLANT, closed_loop

import mwip
from _cli_helpers import run as mwip_cli
from mwip.control import DSCNDO
from mwip.errors import LogError, OutputExistsError, ParameterError
from mwip.identify import (
    PRBS,
    Chirp,
    Excitation,
    Excited,
    ExperimentLog,
    export_excitation_c,
    fit,
    log_from_result,
    read_log,
    realize,
    scenario_toml,
    spin_test,
    swing_test,
    validate,
    write_log,
    write_outputs,
)
from mwip.identify._models import swing_accel
from mwip.plant import model
from mwip.studies.montecarlo import draw_run

BASE = ("m11", "m12", "m22", "m33", "Ibl", "Gb", "Dw", "Db")


# --------------------------------------------------------------------------------------
# The regressor is the model


def test_regressor_reproduces_mass_bias_friction():
    rng = np.random.default_rng(3)
    beta = model.base_parameters(PLANT)
    k = PLANT.b / PLANT.r
    for _ in range(200):
        theta = rng.uniform(-1.5, 1.5)
        q_dot = rng.normal(size=3) * 4
        q_dd = rng.normal(size=3) * 20
        lhs = (
            model.mass_matrix(PLANT, theta) @ q_dd
            + model.bias_vector(PLANT, theta, q_dot)
            + model.friction_vector(PLANT, q_dot)
        )
        Y = model.regressor(theta, q_dot, q_dd, b_over_r=k)
        assert np.allclose(Y @ beta, lhs, rtol=1e-13, atol=1e-13)
        assert np.allclose(
            model.momentum_regressor(theta, q_dot) @ beta,
            model.mass_matrix(PLANT, theta) @ q_dot,
            rtol=1e-13,
            atol=1e-15,
        )
        # With the accelerations of the model, Y beta = Eu u.
        u = rng.normal(size=2)
        acc = model.state_derivative(PLANT, np.r_[0.0, theta, 0.0, q_dot], u)[3:]
        Y = model.regressor(theta, q_dot, acc, b_over_r=k)
        assert np.allclose(Y @ beta, model.input_matrix(PLANT) @ u, atol=1e-12)


def test_momentum_form_is_the_time_derivative():
    """d/dt(Ym beta) + Ya beta = Y beta along a trajectory (finite differences)."""
    t = np.linspace(0, 1, 20001)
    theta = 0.7 * np.sin(3 * t)
    q_dot = np.stack([2 * np.cos(2 * t), 2.1 * np.cos(3 * t), 1.5 * np.sin(t)], axis=1)
    q_dd = np.gradient(q_dot, t, axis=0)
    k = PLANT.b / PLANT.r
    Ym_dot = np.gradient(model.momentum_regressor(theta, q_dot), t, axis=0)
    total = Ym_dot + model.regressor_rest(theta, q_dot, b_over_r=k)
    Y = model.regressor(theta, q_dot, q_dd, b_over_r=k)
    assert np.max(np.abs((total - Y)[100:-100])) < 1e-6


def test_swing_and_spin_models_come_from_the_model():
    rng = np.random.default_rng(4)
    for _ in range(50):
        theta, theta_dot, u = rng.uniform(-4, 4), rng.normal(), rng.normal(size=2)
        q_dot = np.array([0.0, theta_dot, 0.0])  # wheels held: psi' = psi'' = alpha' = 0
        # theta row of (1): M22 theta'' + N2 + F2 = (Eu u)_2
        rhs = (model.input_matrix(PLANT) @ u)[1] - model.bias_vector(PLANT, theta, q_dot)[1]
        rhs -= model.friction_vector(PLANT, q_dot)[1]
        expected = rhs / model.mass_matrix(PLANT, theta)[1, 1]
        got = swing_accel(PLANT.m22, PLANT.Gb, PLANT.Db, theta, theta_dot, u.sum())
        assert got == pytest.approx(expected, rel=1e-12, abs=1e-12)
    # Spin test friction: with the body still (theta' = 0) and no ground (Dw = 0), the
    # psi row of F is the two bearings' Db * phi_i', each wheel's share of (2).
    no_ground = PLANT.replace(Dw=0.0)
    w = 3.7
    assert model.friction_vector(no_ground, [w, 0.0, 0.0])[0] == pytest.approx(2 * PLANT.Db * w)


# --------------------------------------------------------------------------------------
# Logs


def test_log_counts_reproduce_the_simulated_measurement(tmp_path):
    result = closed_loop(PLANT, 3.0)
    log = log_from_result(result)
    res = log.resolution
    y = result.measurement
    phi = log.counts * res  # floor(angle / res) * res, as the sensor model read them
    half = PLANT.r / (2 * PLANT.b)
    assert np.allclose(half * (phi[:, 0] - phi[:, 1]), y[:, 3], rtol=0, atol=1e-12)
    rate = np.diff(phi, axis=0) / log.sampling_period
    speed = 0.5 * (rate[:, 0] + rate[:, 1]) + y[1:, 1]
    assert np.allclose(speed, y[1:, 2], atol=1e-9)
    assert np.array_equal(log.tilt, y[:, 0]) and np.array_equal(log.gyro, y[:, 1])
    assert np.array_equal(log.torque, result.torque)
    write_log(log, tmp_path / "run.csv")
    back = read_log(tmp_path / "run.csv")
    assert np.array_equal(back.counts, log.counts)
    for name in ("time", "torque", "gyro", "tilt"):
        assert np.array_equal(getattr(back, name), getattr(log, name))
    assert (back.sampling_period, back.encoder_cpr, back.r, back.b, back.torque_limit) == (
        0.005,
        1024,
        PLANT.r,
        PLANT.b,
        1.5,
    )


# --------------------------------------------------------------------------------------
# Recovery


def test_noise_free_log_recovers_the_parameters():
    sensors = mwip.SensorModel(0.0, 0.0, 2**30)
    log = log_from_result(closed_loop(PLANT, 10.0, sensors=sensors))
    result = fit(log, substeps=5)  # the simulator's 1 ms RK4 step
    for name in BASE:
        e = result.estimates[name]
        assert e.status == "identified"
        assert e.value == pytest.approx(getattr(PLANT, name), rel=1e-6), name
    # The scenario file's robot reproduces the estimates exactly.
    for name in BASE:
        assert getattr(result.robot, name) == pytest.approx(result.estimates[name].value, rel=1e-12)


@pytest.mark.parametrize("index", [11, 17])
def test_noisy_closed_loop_meets_the_targets(index):
    """60 s with the protocol's noise and 1024 counts/rev, a robot drawn as in the Monte
    Carlo study; then DSCNDO designed on the identified model on the true robot."""
    draw = draw_run(index)
    plant = draw.plant
    result = fit(log_from_result(closed_loop(plant, 60.0, seed=index)))
    err = {p: result.estimates[p].value / getattr(plant, p) - 1 for p in BASE}
    for p, tol in (
        ("m11", 0.03),
        ("m12", 0.03),
        ("m33", 0.03),
        ("m22", 0.02),
        ("Gb", 0.02),
        ("Dw", 0.2),
        ("Db", 0.2),
    ):
        assert abs(err[p]) < tol, (p, err[p])
    ibl = result.estimates["Ibl"]
    assert ibl.status in ("identified", "weak") and math.isfinite(ibl.std)
    protocol = mwip.paper_protocol()
    scenario = protocol.scenario(mwip.custom_case(plant, plant), seed=index)
    rms = [
        mwip.run_metrics(mwip.simulate(DSCNDO(p), scenario)).rms_tilt for p in (plant, result.robot)
    ]
    assert rms[1] <= 1.10 * rms[0]


def test_segments_with_unlogged_pushes_are_left_out():
    pushes = mwip.paper_protocol().pushes  # 0.3 N m on theta at 3.0-3.2 s, yaw at 6.0-6.2 s
    result = fit(log_from_result(closed_loop(PLANT, 20.0, pushes=pushes)))
    dropped = result._raw["preps"][0].dropped
    assert any(2.75 <= t <= 3.2 for t in dropped) and len(dropped) <= 8
    assert any("Left out" in line for line in result.identifiability)
    for name in ("m11", "m12", "m22", "m33", "Gb"):
        assert result.estimates[name].value == pytest.approx(getattr(PLANT, name), rel=0.02)


def test_log_without_yaw_motion_reports_what_it_cannot_see():
    no_yaw = Excitation(common=PRBS(0.06, 10, 0xACE1))
    result = fit(log_from_result(closed_loop(PLANT, 20.0, excitation=no_yaw)))
    for name in ("m33", "Ibl"):
        e = result.estimates[name]
        assert e.status == "placeholder" and "no yaw motion" in e.reason
        assert not math.isfinite(e.std)
    text = "\n".join(result.identifiability)
    assert "m33: NOT identifiable" in text and "Ibl: NOT identifiable" in text
    for name in ("m11", "m12", "m22", "Gb"):
        assert result.estimates[name].status == "identified"
        assert result.estimates[name].value == pytest.approx(getattr(PLANT, name), rel=0.03)


def test_spin_and_swing_tests_with_measured_masses():
    Ts = 0.005
    n = int(20 / Ts)
    spin = spin_test(
        PLANT,
        Excitation(PRBS(0.01, 20, 7), PRBS(0.005, 30, 9)).torques(n, Ts),
        seed=3,
        with_masses=True,
    )
    swing = swing_test(
        PLANT, Excitation(PRBS(0.02, 40, 11)).torques(n, Ts), seed=4, with_masses=True
    )
    result = fit([spin, swing])
    for name in ("m11", "m12", "m22", "Gb", "Db", "Iwa"):
        assert result.estimates[name].value == pytest.approx(getattr(PLANT, name), rel=0.01)
        assert result.estimates[name].status == "identified"
    assert "spin" in result.estimates["m11"].source
    assert result.estimates["m33"].status == "placeholder"
    # Together with a balance log every log contributes where it sees something.
    balance = log_from_result(closed_loop(PLANT, 20.0))
    joint = fit([balance, swing, spin])
    assert "swing" in joint.estimates["m22"].source and "spin" in joint.estimates["Db"].source
    assert joint.estimates["m22"].std < fit(balance).estimates["m22"].std


def test_chirp_excitation_identifies_too():
    chirp = Excitation(common=Chirp(0.06, 0.2, 5.0, 10.0), differential=Chirp(0.2, 0.1, 2.0, 10.0))
    result = fit(log_from_result(closed_loop(PLANT, 20.0, excitation=chirp)))
    for name in ("m11", "m12", "m22", "m33", "Gb"):
        assert result.estimates[name].value == pytest.approx(getattr(PLANT, name), rel=0.03)


# --------------------------------------------------------------------------------------
# Outputs


def test_outputs_scenario_report_validation(tmp_path):
    heavy = mwip.CASES["case1"].plant  # taller, heavier load than the reference robot
    log = log_from_result(closed_loop(heavy, 24.0))
    result = fit(log.part(0, 16))
    validation = validate(result, log.part(16, 25), reference=mwip.RobotParams.reference())
    # Identified model predicts the unseen log down to the sensor noise; the reference
    # robot (the nominal model before identification) does much worse on the tilt.
    assert validation.rms["tilt (rad)"] < 1.2 * 0.002
    assert validation.rms_reference["tilt (rad)"] > 2 * validation.rms["tilt (rad)"]
    files = write_outputs(result, tmp_path / "out", validation=validation)
    names = {f.name for f in files}
    assert names == {
        "identified.toml",
        "report.md",
        "residuals.csv",
        "validation.png",
        "residuals.png",
    }
    proto = mwip.load_protocol(tmp_path / "out" / "identified.toml")
    for name in BASE:
        assert getattr(proto.robot.nominal, name) == pytest.approx(
            result.estimates[name].value, rel=1e-12
        )
    report = (tmp_path / "out" / "report.md").read_text()
    assert "| m22 (kg m^2) |" in report and "NOT used in the fit" in report
    with pytest.raises(OutputExistsError):
        write_outputs(result, tmp_path / "out")
    assert scenario_toml(result).count("\n[nominal]\n") == 1


def test_realize_reproduces_base_parameters_and_clips_honestly():
    values = {
        "m11": PLANT.m11,
        "mbl": PLANT.mb * PLANT.l,
        "m22": PLANT.m22,
        "m33": PLANT.m33,
        "Ibl": PLANT.Ibl,
        "Dw": PLANT.Dw,
        "Db": PLANT.Db,
    }
    for masses in ({}, {"mb": PLANT.mb, "mw": PLANT.mw}):
        robot, notes = realize(values, r=PLANT.r, b=PLANT.b, g=PLANT.g, **masses)
        for name in BASE:
            assert getattr(robot, name) == pytest.approx(getattr(PLANT, name), rel=1e-12)
    robot, notes = realize({**values, "Ibl": 10 * PLANT.Ibl}, r=PLANT.r, b=PLANT.b, g=PLANT.g)
    assert any("clipped" in n for n in notes)
    with pytest.raises(LogError, match="m22"):
        realize({"mbl": 0.1}, r=0.05, b=0.09, g=9.81)


# --------------------------------------------------------------------------------------
# Excitation


def test_excited_controller_adds_the_signal_and_reports_the_applied_torque():
    inner = DSCNDO(mwip.RobotParams.reference())
    ex = Excitation.identification()
    ctrl = Excited(inner, ex)
    y = np.array([0.01, 0.0, 0.0, 0.0, 0.0])
    mem = ctrl.reset(y)
    u, mem2 = ctrl.step(mem, y)
    u_inner, _ = inner.step(inner.reset(y), y)
    assert np.allclose(u - u_inner, ex.torques(1, 0.005)[0])
    assert mem[1] == 0 and mem2[1] == 1  # memory not changed in place
    applied = ctrl.applied(mem2, u)
    assert np.allclose(applied[0][:2], u)  # the NDO is told the total torque
    assert np.array_equal(ctrl.torque(40000), ex.torques(40001, 0.005)[40000])  # extended
    values = PRBS(1.0, hold=3, seed=1).values(65535 * 3, 0.005)
    assert set(np.unique(values)) == {-1.0, 1.0}
    bits = values[::3]
    assert abs(bits.sum()) == 1  # maximal-length sequence: one more +1 than -1


@pytest.mark.needs_tools("gcc")
def test_c_excitation_matches_python(tmp_path):
    export_excitation_c(tmp_path)
    with pytest.raises(OutputExistsError):
        export_excitation_c(tmp_path)
    main = tmp_path / "main.c"
    main.write_text(
        '#include <stdio.h>\n#include "mwip_excite.h"\n'
        "int main(void) { mwip_prbs p; mwip_chirp c; int i;\n"
        "  mwip_prbs_init(&p, 0.06, 10, 0xACE1); mwip_chirp_init(&c, 0.2, 0.1, 2.0, 3.0, 0.005);\n"
        '  for (i = 0; i < 2000; i++) printf("%.17g %.17g\\n", mwip_prbs_next(&p),'
        " mwip_chirp_next(&c));\n  return 0; }\n"
    )
    exe = tmp_path / "excite"
    subprocess.run(
        [
            "gcc",
            "-std=c99",
            "-Wall",
            "-Werror",
            "-pedantic",
            "-O2",
            str(main),
            str(tmp_path / "mwip_excite.c"),
            "-o",
            str(exe),
            "-lm",
        ],
        check=True,
    )
    out = np.loadtxt(
        subprocess.run([str(exe)], capture_output=True, text=True, check=True).stdout.splitlines()
    )
    assert np.array_equal(out[:, 0], PRBS(0.06, 10, 0xACE1).values(2000, 0.005))
    assert np.allclose(out[:, 1], Chirp(0.2, 0.1, 2.0, 3.0).values(2000, 0.005), rtol=0, atol=1e-14)


# --------------------------------------------------------------------------------------
# Bad logs


@pytest.fixture(scope="module")
def good_log(tmp_path_factory):
    path = tmp_path_factory.mktemp("logs") / "good.csv"
    write_log(log_from_result(closed_loop(PLANT, 3.0)), path)
    return path


def _edit(src: Path, dst: Path, csv=None, toml=None) -> Path:
    text = src.read_text()
    dst.write_text(csv(text) if csv else text)
    meta = src.with_suffix(".toml").read_text()
    if toml is not None:
        meta = toml(meta)
    if meta is not None:
        dst.with_suffix(".toml").write_text(meta)
    return dst


@pytest.mark.parametrize(
    ("csv", "toml", "message"),
    [
        (
            lambda s: s.replace("enc_l", "encl", 1),
            None,
            "unknown column 'encl'; did you mean 'enc_l'",
        ),
        (
            lambda s: s.replace("\n", ",9\n", 2).replace(",9\n", "\n", 1),
            None,
            "row 2 has 8 values, the header 7",
        ),
        (
            lambda s: "\n".join(ln.rsplit(",", 1)[0] for ln in s.splitlines()),
            None,
            "missing column(s) tilt",
        ),
        (lambda s: s.replace("\n0.01,", "\n0.0125,", 1), None, "time is not uniform: row 4"),
        (lambda s: "\n".join(s.splitlines()[:300]), None, "too short: 299 samples"),
        (
            None,
            lambda m: m.replace("encoder_cpr", "encoder_cpr_x"),
            "unknown key(s) ['encoder_cpr_x']",
        ),
        (None, lambda m: None, "the log's TOML is missing"),
        (
            None,
            lambda m: m.replace("[measured]\n", "[measured]\nl = 0.1\n"),
            "unknown key(s) ['l']",
        ),
    ],
)
def test_bad_log_files(good_log, tmp_path, csv, toml, message):
    path = _edit(good_log, tmp_path / "bad.csv", csv, toml)
    with pytest.raises(LogError) as exc:
        read_log(path)
    assert message in str(exc.value)
    assert "\n" not in str(exc.value)


def test_non_integer_counts(good_log, tmp_path):
    lines = good_log.read_text().splitlines()
    cols = lines[5].split(",")
    cols[3] = cols[3] + ".5"
    lines[5] = ",".join(cols)
    path = _edit(good_log, tmp_path / "bad.csv", lambda s: "\n".join(lines) + "\n")
    with pytest.raises(LogError, match="whole encoder counts; row 6"):
        read_log(path)


def _log(**changes) -> ExperimentLog:
    n = changes.pop("n", 800)
    base = dict(
        name="x.csv",
        experiment="balance",
        time=np.arange(n) * 0.005,
        torque=np.zeros((n, 2)),
        counts=np.zeros((n, 2), dtype=np.int64),
        gyro=np.zeros(n),
        tilt=np.zeros(n),
        sampling_period=0.005,
        encoder_cpr=1024,
        r=0.05,
        b=0.09,
    )
    base.update(changes)
    return ExperimentLog(**base)


def test_no_excitation_names_what_it_cannot_see():
    with pytest.raises(LogError, match="no excitation.*cannot see m11, m12, Gb, m22, m33, Ibl"):
        fit(_log())
    # Motion without torque: only ratios of parameters.
    moving = _log(counts=np.stack([np.arange(800), np.arange(800)], axis=1) // 4)
    with pytest.raises(LogError, match="torque is zero throughout"):
        fit(moving)
    with pytest.raises(LogError, match="does not swing"):
        fit(_log(experiment="swing", torque=np.ones((800, 2))))


def test_saturated_segments_are_refused_or_dropped():
    result = closed_loop(PLANT, 4.0)
    log = log_from_result(result)
    from dataclasses import replace

    low = replace(log, torque_limit=float(np.max(np.abs(log.torque))))
    with pytest.raises(LogError, match=r"saturated: the torque is at the limit .* in 1 samples"):
        fit(low)
    fitted = fit(low, drop_saturated=True, refine=False)
    assert fitted.estimates["m11"].value > 0


def test_other_log_errors():
    with pytest.raises(LogError, match="experiment = 'walk'"):
        _log(experiment="walk")
    with pytest.raises(LogError, match="encoder_cpr = 0"):
        _log(encoder_cpr=0)
    with pytest.raises(LogError, match="time is not uniform"):
        _log(time=np.r_[np.arange(799) * 0.005, 5.0])
    with pytest.raises(LogError, match="disagree on \\[measured\\] r"):
        fit([_log(), _log(r=0.06)])
    with pytest.raises(ParameterError, match="fit takes ExperimentLog"):
        fit([42])
    ideal = mwip.simulate(DSCNDO(PLANT), duration=0.5, sensors=mwip.SensorModel.ideal())
    with pytest.raises(LogError, match="encoder_cpr = 0"):
        log_from_result(ideal)


# --------------------------------------------------------------------------------------
# Command line


_mwip = mwip_cli


def test_cli_round_trip_simulate_identify_design_simulate(tmp_path):
    (tmp_path / "robot.toml").write_text(
        "push = []\n[protocol]\nduration = 30.0\n[robot]\nmb = 1.9\nl = 0.1\nDw = 0.003\n"
        "[nominal]\nmb = 1.5\nl = 0.08\n"
    )
    out = _mwip(
        "simulate",
        "--case",
        "custom",
        "--controller",
        "dscndo",
        "--scenario",
        "robot.toml",
        "--excite",
        "prbs",
        "--log",
        "bal.csv",
        cwd=tmp_path,
    )
    assert out.returncode == 0, out.stderr
    assert (tmp_path / "bal.toml").exists()
    out = _mwip("identify", "bal.csv", "--out", "ident", cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert "| m22 (kg m^2) |" in out.stdout and "validation on bal.csv" in out.stdout
    true = mwip.load_protocol(tmp_path / "robot.toml").robot.plant
    ident = mwip.load_protocol(tmp_path / "ident" / "identified.toml").robot.nominal
    for name in ("m11", "m12", "m22", "m33", "Gb"):
        assert getattr(ident, name) == pytest.approx(getattr(true, name), rel=0.03), name
    out = _mwip("design", "--scenario", "ident/identified.toml", cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert "satisfied" in out.stdout
    out = _mwip(
        "simulate",
        "--case",
        "custom",
        "--controller",
        "dscndo",
        "--scenario",
        "ident/identified.toml",
        "--duration",
        "3",
        cwd=tmp_path,
    )
    assert out.returncode == 0 and "completed 3 s" in out.stdout, out.stderr
    # Errors: one line, exit 2; the existing output is kept.
    out = _mwip("identify", "bal.csv", "--out", "ident", cwd=tmp_path)
    assert out.returncode == 2 and "is not empty" in out.stderr
    assert out.stderr.count("\n") == 1 and "Traceback" not in out.stderr
    out = _mwip("export-c", "--controller", "dscndo", "--scenario", "ident/identified.toml",
                "--out", "fw", "--excitation", cwd=tmp_path)  # fmt: skip
    assert out.returncode == 0, out.stderr
    assert {p.name for p in (tmp_path / "fw").iterdir()} >= {"mwip_excite.c", "mwip_excite.h"}
    out = _mwip("identify", "missing.csv", "--out", "x", cwd=tmp_path)
    assert out.returncode == 2 and "missing.csv: no such log file" in out.stderr
