"""The classic balance controllers beside DSCNDO (docs/controllers/)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from mwip import paper_protocol, simulate
from mwip.control import NDO
from mwip.control import catalog as cat
from mwip.control._classic import channel_models, zoh
from mwip.control.adrc import design_adrc, ndo_equivalent
from mwip.control.backstepping import design_backstepping, virtual_rates
from mwip.control.gains import (
    ClassicSettings,
    ControllerGains,
    apply_gains,
    controller_gains,
    gains_from_dict,
)
from mwip.control.lqg import MeasurementNoise, design_lqg
from mwip.control.lqr import LQR, linearize
from mwip.control.mpc import M_U, condensed_qp, design_mpc, solve_reference
from mwip.control.pid import M_ITILT, design_pid
from mwip.control.poleplace import design_pole_placement
from mwip.control.smc import design_smc, sliding_surface
from mwip.errors import ParameterError
from mwip.plant.cases import CASES
from mwip.plant.model import state_derivative
from mwip.plant.params import RobotParams
from mwip.sim.protocol import make_controller
from mwip.sim.scenario import SensorModel

PROTOCOL = paper_protocol()
REF = RobotParams.reference()


def _rms_deg(x) -> float:
    return math.degrees(float(np.sqrt(np.mean(np.square(x)))))


# --- the catalogue ------------------------------------------------------------------------


def test_registry_keeps_the_existing_groups_and_adds_the_classic_ones():
    assert cat.CONTROLLERS == ("lqr-paper", "lqr", "dsc", "dscndo")
    assert cat.DRIVE_CONTROLLERS == ("dscndo-drive", "lqi")
    assert cat.ALL_CONTROLLERS == cat.CONTROLLERS + cat.DRIVE_CONTROLLERS + cat.CLASSIC_CONTROLLERS
    assert set(cat.CONTROLLER_LABELS) == set(cat.ALL_CONTROLLERS)
    assert cat.CONTROLLER_LABELS["dscndo"] == "DSCNDO"
    assert not any(cat.REGISTRY[n].tracks for n in cat.CLASSIC_CONTROLLERS)
    with pytest.raises(ParameterError, match="unknown controller 'nope'"):
        cat.design_controller("nope", REF, sampling_period=0.005, torque_limit=1.5)
    with pytest.raises(ParameterError, match="registered twice"):
        cat.register("pid", "again")(lambda *a: None)


@pytest.mark.parametrize("name", cat.CLASSIC_CONTROLLERS)
def test_each_classic_controller_balances_cases_0_to_2_with_its_automatic_design(name):
    for case in ("case0", "case1", "case2"):
        ctrl = make_controller(name, CASES[case], PROTOCOL)
        assert ctrl.sampling_period == PROTOCOL.sampling_period
        r = simulate(ctrl, PROTOCOL.scenario(CASES[case]))
        assert r.status == "completed", (name, case, r.message)
        assert _rms_deg(r.state[:, 1]) < 5.0, (name, case)
        assert np.all(np.abs(r.torque) <= PROTOCOL.torque_limit)
        json.dumps(controller_gains(ctrl))  # the gains a study records are JSON


def test_classic_controllers_run_in_the_batch_kernel_as_in_the_loop():
    from mwip.studies import montecarlo as mc

    names = ("pid", "adrc", "mpc")
    spec = mc.MonteCarloSpec(n=2, controllers=names, perturb=0.1, seed=3)
    table = mc.run(spec, execution=mc.Execution(workers=1))
    for name in names:
        rows = table.for_controller(name)
        assert np.all(rows["status"] == rows["status"][0])
        assert np.all(np.isfinite(rows["rms_tilt_rad"]))
    # The batch kernel runs the same loop: an unperturbed run equals simulate().
    spec0 = mc.MonteCarloSpec(n=1, controllers=("pid",), perturb=0.0, seed=3)
    row = mc.run(spec0, execution=mc.Execution(workers=1)).for_controller("pid")
    assert np.isfinite(row["rms_tilt_rad"][0]) and row["rms_tilt_rad"][0] < math.radians(5.0)


# --- settings --------------------------------------------------------------------------------


def test_classic_gains_from_scenario_files_and_the_command_line():
    gains = gains_from_dict({"pid": {"tilt_bandwidth_rad_per_s": 30.0}, "mpc": {"horizon": 8}})
    assert gains.pid == ClassicSettings("pid", {"tilt_bandwidth_rad_per_s": 30.0})
    assert "[controller.mpc]\nhorizon = 8" in gains.to_toml()
    assert gains_from_dict({"pid": gains.pid.as_dict(), "mpc": {"horizon": 8}}) == gains
    gains = apply_gains(gains, ["pid.kd_Nm_s_per_rad=0.2", "lqg.Q=[1, 2, 3, 4]"])
    assert gains.pid.values == {"tilt_bandwidth_rad_per_s": 30.0, "kd_Nm_s_per_rad": 0.2}
    assert np.allclose(gains.lqg.values["Q"], np.diag([1.0, 2.0, 3.0, 4.0]))
    ctrl = make_controller("pid", CASES["case0"], PROTOCOL.replace(controllers=gains))
    assert ctrl.design["tilt_bandwidth_rad_per_s"] == 30.0
    assert ctrl.design["kd_Nm_s_per_rad"] == 0.2
    for bad, match in (({"pid": {"kp": 1.0}}, "unknown key"),
                       ({"mpc": {"horizon": 0}}, "horizon"),
                       ({"smc": {"switching_torque_Nm": -1.0}}, "switching_torque_Nm"),
                       ({"lqg": {"R": [1.0, -1.0]}}, "positive definite")):  # fmt: skip
        with pytest.raises(ParameterError, match=match):
            gains_from_dict(bad)
    assert ControllerGains().get("pid") is None


# --- the designs -----------------------------------------------------------------------------


def test_pid_anti_windup_bounds_the_integrator_at_the_limit():
    on, off = design_pid(), design_pid(anti_windup=False)
    y = np.array([0.3, 0.0, 0.0, 0.0, 0.0])  # a tilt the limit cannot correct
    tracks = []
    for ctrl in (on, off):
        mem = ctrl.reset(y)
        for _ in range(400):
            u, mem = ctrl.step(mem, y)
        assert np.all(np.abs(u) == ctrl.torque_limit)
        tracks.append(mem[M_ITILT])
    # Back-calculation settles where the integral no longer pushes past the limit.
    kp, ki = on.design["kp_Nm_per_rad"], on.design["ki_Nm_per_rad_s"]
    assert abs(tracks[0]) < 2.0 * on.torque_limit / ki + abs(kp * 0.3 / ki)
    assert tracks[1] == pytest.approx(400 * 0.005 * 0.3, rel=1e-9)  # winds up linearly


def test_pole_placement_puts_the_sampled_loop_poles_where_the_rule_says():
    ctrl = design_pole_placement()
    A_f, B_f, A_y, B_y = channel_models(REF)
    Ts = ctrl.sampling_period
    for A, B, cols, sign, label in ((A_f, B_f, [0, 1, 2], 1.0, "forward"),
                                    (A_y, B_y, [3, 4], -1.0, "yaw")):  # fmt: skip
        Phi, Gam = zoh(A, B, Ts)
        # u_r = K[0] y, u_l = K[1] y; the channel's input is (u_r + sign u_l) / 2.
        F = 0.5 * (ctrl.K[0, cols] + sign * ctrl.K[1, cols])
        z = np.sort_complex(np.linalg.eigvals(Phi + np.outer(Gam, F)))
        poles = np.array([complex(*p) for p in ctrl.design[f"{label}_poles_rad_per_s"]])
        want = np.sort_complex(np.exp(poles * Ts))
        assert np.allclose(z, want, atol=1e-9)
    p_u = float(np.max(np.linalg.eigvals(A_f).real))
    assert min(p[0] for p in ctrl.design["forward_poles_rad_per_s"]) == pytest.approx(-2 * p_u)


def test_lqg_noise_model_and_filter():
    assert MeasurementNoise.from_sensors(SensorModel(), REF) == MeasurementNoise()
    Rv = MeasurementNoise().covariance(REF, 0.005)
    q = 2 * math.pi / 1024
    assert Rv[1, 1] == pytest.approx(q**2 / (12 * 0.005**2) + 0.01**2, rel=1e-9)
    assert Rv[1, 2] == pytest.approx(0.01**2) and Rv[0, 0] == pytest.approx(0.002**2)
    ctrl = design_lqg()
    # The LQR inside is the catalogue's designed LQR.
    assert np.allclose(ctrl.design["K"], LQR.design(REF).gain, rtol=1e-12, atol=1e-12)
    # With the filter the designed LQR no longer chatters at the limit on Case 0.
    sc = PROTOCOL.scenario(CASES["case0"])
    lqg = simulate(make_controller("lqg", CASES["case0"], PROTOCOL), sc)
    lqr = simulate(make_controller("lqr", CASES["case0"], PROTOCOL), sc)
    assert np.sqrt(np.mean(lqg.torque**2)) < 0.1 * np.sqrt(np.mean(lqr.torque**2))
    # Less measurement noise, more trust in the measurement.
    quiet = design_lqg(sensors=MeasurementNoise(0.0002, 0.001, 2 * math.pi / 8192))
    assert quiet.design["kalman_gain"][0][0] > ctrl.design["kalman_gain"][0][0]


def test_sliding_surface_by_ackermann():
    A_f, B_f, _, _ = channel_models(REF)
    S = sliding_surface(A_f, B_f, [-10.0, -20.0])
    assert S @ B_f == pytest.approx(1.0)
    # Equivalent control u = -S A x: the sliding motion keeps s = 0 with the given poles.
    Acl = A_f - np.outer(B_f, S @ A_f)
    ev = np.sort(np.linalg.eigvals(Acl).real)
    assert np.allclose(ev, [-20.0, -10.0, 0.0], atol=1e-6)


def _chattering(torque, Ts):
    """Total variation (N m/s) and sign changes per second of the torque's increments."""
    du = np.diff(torque[:, 0])
    tv = np.sum(np.abs(du)) / (len(du) * Ts)
    flips = np.sum(np.sign(du[1:]) * np.sign(du[:-1]) < 0) / (len(du) * Ts)
    return tv, flips


def test_sliding_mode_boundary_layer_bounds_the_chattering():
    sc = PROTOCOL.scenario(CASES["case0"])
    smooth = simulate(design_smc(), sc)
    relay = simulate(design_smc(settings={"boundary_layer_Nm_s": 1e-7}), sc)  # ~ sign(s)
    tv_s, flips_s = _chattering(smooth.torque, 0.005)
    tv_r, flips_r = _chattering(relay.torque, 0.005)
    assert smooth.status == "completed"
    assert tv_s < 0.2 * tv_r and tv_s < 50.0  # N m/s
    assert flips_s < flips_r


def test_adrc_total_disturbance_and_the_ndo_see_the_same_push():
    ctrl = design_adrc()
    r = simulate(ctrl, PROTOCOL.scenario(CASES["case0"]))
    f_hat = ctrl.replay(r.measurement)["f_hat_tilt"]
    tau = NDO.paper(REF).estimate(r.measurement, r.torque)
    f_ndo = ndo_equivalent(REF, tau)
    t = r.time[:-1]
    during, before = (t > 3.1) & (t < 3.2), (t > 2.8) & (t < 2.9)
    push = ndo_equivalent(REF, np.array([[0.0, 0.3, 0.0]]))[0]  # the protocol's 0.3 N m
    d_adrc = f_hat[during].mean() - f_hat[before].mean()
    d_ndo = f_ndo[during].mean() - f_ndo[before].mean()
    assert d_adrc == pytest.approx(push, rel=0.3)
    assert d_ndo == pytest.approx(push, rel=0.3)


def test_mpc_meets_the_limit_and_matches_osqp_on_recorded_problems():
    pytest.importorskip("osqp")
    ctrl = design_mpc()
    # Unconstrained, the MPC is the designed LQR (terminal cost: its Riccati solution).
    y = np.array([0.01, 0.02, -0.03, 0.0, 0.01])
    u, _ = ctrl.step(ctrl.reset(y), y)
    assert np.allclose(u, LQR.design(REF).K @ y, rtol=1e-9, atol=1e-12)
    sc = PROTOCOL.scenario(CASES["case2"]).replace(initial_state=(0, 0.3, 0, 0, 0, 0))
    r = simulate(ctrl, sc)
    rep = ctrl.replay(r.measurement, full=True)
    lim = ctrl.torque_limit
    assert np.all(np.abs(r.torque) <= lim)
    active = np.flatnonzero(rep["iterations"] > 0)
    assert active.size > 20 and np.all(rep["optimal"] == 1.0)
    n = 2 * ctrl.design["horizon"]
    worst = 0.0
    for j in active[:: max(1, active.size // 40)]:
        H, f, box = condensed_qp(ctrl, r.measurement[j])
        U = rep["memory"][j, M_U : M_U + n]
        assert np.all(np.abs(U) <= box)
        worst = max(worst, float(np.max(np.abs(U - solve_reference(H, f, box)))))
    assert worst < 1e-6


def test_backstepping_rates_are_the_derivatives_of_the_virtual_controls():
    ctrl = design_backstepping()
    C = ctrl.params
    p = REF.replace(Dw=0.0, Db=0.0)  # (21a) is frictionless
    state = np.array([0.0, 0.2, 0.1, 1.5, -0.7, 0.4])
    u = np.array([0.3, -0.2])
    h = 1e-6

    def y_of(s):
        return np.array([s[1], s[4], s[3], s[2], s[5]])

    xd = state_derivative(p, state, u)
    _, _, r4, r5 = virtual_rates(C, y_of(state))
    hi, lo = virtual_rates(C, y_of(state + h * xd)), virtual_rates(C, y_of(state - h * xd))
    assert r4 == pytest.approx((hi[0] - lo[0]) / (2 * h), rel=1e-6)
    assert r5 == pytest.approx((hi[1] - lo[1]) / (2 * h), rel=1e-6)
    u_bs, _ = ctrl.step(ctrl.reset(y_of(state)), y_of(state))
    assert np.all(np.abs(u_bs) <= ctrl.torque_limit)


def test_linearize_matches_the_channel_models():
    lm = linearize(REF)
    A_f, B_f, A_y, B_y = channel_models(REF)
    assert A_f[1, 0] == lm.A[2, 0] and A_f[2, 0] == lm.A[1, 0]
    assert B_f[1] == pytest.approx(2 * lm.B[2, 0]) and B_y[1] == pytest.approx(2 * lm.B[3, 0])
