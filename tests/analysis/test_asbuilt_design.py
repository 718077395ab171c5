"""mwip design's prediction for the robot as built (asbuilt_loop_eigenvalues)."""

from __future__ import annotations

import numpy as np
import pytest

from mwip.cli.design import _radius
from mwip.control import LQR, asbuilt_loop_eigenvalues, sampled_loop_eigenvalues
from mwip.plant.params import RobotParams
from mwip.sim.protocol import asbuilt_protocol
from mwip.sim.scenario import EstimatorModel

REF = RobotParams.reference()
P = asbuilt_protocol()


def test_torque_mode_exact_tilt_is_sampled_loop_eigenvalues():
    c = LQR.paper()
    a = sampled_loop_eigenvalues(REF, c)
    b = asbuilt_loop_eigenvalues(REF, c)
    a = np.sort_complex(a[np.abs(a) > 1e-9])
    b = np.sort_complex(b[np.abs(b) > 1e-9])  # two more states (the held torque), at 0
    np.testing.assert_allclose(a, b, atol=1e-12)


def test_rotor_inertia_stabilises_the_paper_lqr_as_the_simulation_shows():
    """Table IV's LQR chatter (2.91 here) is gone with the rotors (0.973), and stays gone
    with motors and the Kalman tilt filter; the simulated as-built study has no sample
    at a limit in Cases 0 and 2."""
    c = LQR.paper()
    rot = P.as_built(REF)
    assert _radius(sampled_loop_eigenvalues(REF, c)) == pytest.approx(2.915, abs=1e-3)
    assert _radius(sampled_loop_eigenvalues(rot, c)) == pytest.approx(0.973, abs=1e-3)
    full = asbuilt_loop_eigenvalues(rot, c, motor=P.motor, imu=P.imu, estimator=P.estimator)
    assert _radius(full) < 1.0
    comp = asbuilt_loop_eigenvalues(rot, c, motor=P.motor, imu=P.imu,
                                    estimator=EstimatorModel(tilt="complementary"))  # fmt: skip
    assert _radius(comp) < 1.0


def test_motor_damping_changes_the_loop():
    c = LQR.paper()
    rot = P.as_built(REF)
    a = asbuilt_loop_eigenvalues(rot, c)
    b = asbuilt_loop_eigenvalues(rot, c, motor=P.motor)
    assert not np.allclose(np.sort(np.abs(a)), np.sort(np.abs(b)))


def test_unmodelled_speed_estimator_is_refused():
    with pytest.raises(ValueError, match="observer"):
        asbuilt_loop_eigenvalues(REF, LQR.paper(), imu=P.imu,
                                 estimator=EstimatorModel(speed="observer"))  # fmt: skip


def _coupling_on_grid(p: RobotParams):
    """|m11 + Mc12| and m22 + Mc12 over the upright half, from the mass matrix."""
    from mwip.plant.model import mass_matrix

    th = np.linspace(-np.pi / 2, np.pi / 2, 2001)  # includes 0 and +-pi/2
    M = np.array([mass_matrix(p, t) for t in th])
    return np.abs(M[:, 0, 0] + M[:, 0, 1]), M[:, 1, 1] + M[:, 0, 1]


@pytest.mark.parametrize("robot", [REF, P.as_built(REF)], ids=["rigid", "rotors"])
def test_theorem1_rho_bounds_the_step1_coupling_from_the_mass_matrix(robot):
    from mwip.control.dsc import theorem1_rho

    num, den = _coupling_on_grid(robot)
    rho = theorem1_rho(robot)
    # The proof's bound: sup |m11 + Mc12| / inf (m22 + Mc12), and so >= sup |c(theta)|.
    assert rho == pytest.approx(num.max() / den.min(), rel=1e-12)
    assert rho >= np.max(num / den)


def test_theorem1_rho_is_the_papers_without_rotors_and_design_uses_the_rotors():
    from mwip.analysis.design import design_report
    from mwip.control import stability_margins
    from mwip.control.dsc import theorem1_rho

    assert theorem1_rho(REF) == (REF.m11 + REF.m12) / REF.m22  # bit for bit
    rot = P.as_built(REF)
    assert rot.m12c < 0 and theorem1_rho(rot) != theorem1_rho(REF)
    # The verdict's a1..a6 are the rotor-coupled nominal's (gamma itself is the yaw
    # channel's a6 for the paper's gains, which the rotors do not change).
    report = design_report(P, controllers=(), headroom=False)
    detail = report.get("theorem1_gamma", "dsc").detail
    a1_rot, a1_rigid = stability_margins(rot).a1, stability_margins(REF).a1
    assert f"a1..a6 = {a1_rot:.4g}," in detail and f"{a1_rot:.4g}" != f"{a1_rigid:.4g}"


@pytest.mark.parametrize("case", ["case0", "case1"])
def test_the_simulators_loop_linearised_as_built_is_asbuilt_loop_eigenvalues(case):
    """mwip design's verdict (central differences of the compiled as-built loop, motors
    in the motoring direction, the Kalman covariance settled) and the closed-form
    linearisation agree: two derivations of one prediction."""
    import mwip
    from mwip.analysis.linearise import sampled_loop_radius
    from mwip.sim.protocol import make_controller

    c = mwip.CASES[case]
    for name in ("lqr-paper", "lqr"):
        drive = make_controller(name, c, P)
        fd, _ = sampled_loop_radius(drive, c.plant, P)
        full = asbuilt_loop_eigenvalues(P.as_built(c.plant), drive.controller, motor=P.motor,
                                        imu=P.imu, estimator=P.estimator)  # fmt: skip
        assert fd == pytest.approx(_radius(full), abs=2e-6), name


def test_quantised_rate_makes_the_friction_compensation_a_relay():
    """Case 1 as built: the paper's LQR is predicted unstable (1.0035 at 3.35 Hz) with a
    continuous rate estimate, stable (0.9994) with the encoder's 0.654 rad/s step, and the
    simulation shows both: with ideal encoders the 3.3 Hz mode grows from the start-up's
    remainder to degrees, with the robot's encoders it stays a small bounded wobble."""
    from dataclasses import replace

    import mwip
    from mwip.sim.loop import simulate
    from mwip.sim.protocol import make_controller

    case = mwip.CASES["case1"]
    plant = P.as_built(case.plant)
    kw = dict(motor=P.motor, imu=P.imu, estimator=P.estimator)
    step = P.sensors.resolution(plant.gear_ratio) / P.sampling_period
    assert step * plant.gear_ratio > P.motor.coulomb_speed
    c = LQR.paper()
    lam = asbuilt_loop_eigenvalues(plant, c, **kw)
    assert _radius(lam) == pytest.approx(1.0035, abs=1e-4)
    coarse = asbuilt_loop_eigenvalues(plant, c, rate_resolution=step, **kw)
    assert _radius(coarse) < 1.0
    # Without its slope the compensation is as if the firmware compensated no friction.
    no_comp = replace(P.motor, coulomb_friction=0.0)
    none = asbuilt_loop_eigenvalues(plant, c, motor_nominal=no_comp, **kw)
    np.testing.assert_allclose(np.sort_complex(coarse), np.sort_complex(none), atol=1e-12)
    quiet = replace(P.imu, accel_bias=(0.0,) * 3, gyro_bias=(0.0,) * 3, accel_noise=0.0,
                    gyro_noise=0.0, gyro_bias_walk=0.0)  # fmt: skip
    sc = P.scenario(case).replace(disturbance=(), imu=quiet, duration=16.0)
    ctrl = make_controller("lqr-paper", case, P)
    ideal = simulate(ctrl, sc.replace(sensors=replace(sc.sensors, encoder_cpr=0)))
    built = simulate(ctrl, sc)
    peak = [np.max(np.abs(r.theta[-200:])) for r in (ideal, built)]
    early = np.max(np.abs(ideal.theta[800:1000]))  # 4-5 s, after the start-up
    assert peak[0] > 100.0 * early and peak[0] > np.radians(2.0)  # e^(0.70 * 11) = 2200
    assert peak[1] < np.radians(1.5) and built.success


def test_mwip_design_gives_verdicts_for_the_robot_as_built(tmp_path, capsys):
    from mwip.cli import main

    path = tmp_path / "asbuilt.toml"
    path.write_text('[protocol]\nrobot = "reference-gearmotor"\n')
    assert main(["design", "--scenario", str(path)]) == 0
    out = capsys.readouterr().out
    assert "with the encoder's rate step (0.654 rad/s a count)" in out
    for name in ("lqr-paper", "lqr", "dsc", "dscndo"):
        assert f"PASS sampled_loop [{name}]" in out
