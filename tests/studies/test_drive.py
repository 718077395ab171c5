"""The tracking controllers: position hold, speed/yaw tracking, sampled-loop stability."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mwip import simulate
from mwip.analysis.linearise import loop_eigenvalues, loop_jacobian
from mwip.control import DSCNDO, LQI, DriveDSCNDO, DriveGains
from mwip.plant.cases import CASES
from mwip.sim.profiles import CommandProfile
from mwip.sim.protocol import make_controller, paper_protocol
from mwip.sim.scenario import Scenario, SensorModel

PROTOCOL = paper_protocol()
BASE = PROTOCOL.scenario(CASES["case0"])
#: 0 -> 0.5 m/s -> 0 with a 1 rad/s turn while cruising (the study's profile).
SPEED = CommandProfile((0, 1, 3, 6, 6, 8, 8, 10), (0, 0, 0.5, 0.5, 0.5, 0.5, 0.5, 0),
                       (0, 0, 0, 0, 1, 1, 0, 0))  # fmt: skip


def _excursion(r):
    return np.hypot(r.x - r.x[0], r.y - r.y[0])


@pytest.mark.parametrize("slope_deg, heading", [(5.0, 0.0), (5.0, math.pi / 2), (10.0, 0.0)])
def test_drive_holds_position_on_a_slope_with_the_pushes(slope_deg, heading):
    s0 = list(BASE.initial_state)
    s0[2] = heading
    sc = BASE.replace(slope=math.radians(slope_deg), initial_state=tuple(s0))
    r = simulate(DriveDSCNDO(), sc)
    assert r.success, r.message
    d = _excursion(r)
    assert d[-1] <= (0.02 if slope_deg == 5.0 else 0.05)
    assert d.max() <= 0.15
    # plain DSCNDO rolls away on the same slope
    assert _excursion(simulate(DSCNDO(), sc))[-1] > 1.0


@pytest.mark.parametrize("sensors", [SensorModel(), SensorModel.ideal()], ids=["sampled", "ideal"])
def test_drive_tracks_speed_and_yaw_rate(sensors):
    sc = BASE.replace(duration=12.0, command=SPEED, disturbance=(), sensors=sensors)
    r = simulate(DriveDSCNDO(), sc)
    assert r.success
    t = r.time[:-1]
    cmd = SPEED.sample(t)
    v = r.forward_speed[:-1]
    cruise = (t > 4.0) & (t < 6.0)
    assert np.sqrt(np.mean((v[cruise] - cmd[cruise, 0]) ** 2)) <= 0.03
    turn = (t > 6.5) & (t < 8.0)
    assert np.sqrt(np.mean((r.alpha_dot[:-1][turn] - 1.0) ** 2)) <= 0.05
    assert abs(r.alpha[-1] - 2.0) < 0.1  # turned by 2 rad
    assert abs(v[-1]) < 0.05  # and stopped


def test_lqi_holds_and_tracks():
    sc = BASE.replace(slope=math.radians(5.0))
    r = simulate(LQI.design(), sc)
    assert r.success and _excursion(r)[-1] < 0.05
    r = simulate(LQI.design(), BASE.replace(duration=12.0, command=SPEED, disturbance=()))
    assert r.success and abs(r.alpha[-1] - 2.0) < 0.1


def test_catalogue_builds_the_tracking_controllers_on_the_nominal_robot():
    heavy = CASES["case1"]
    c = make_controller("dscndo-drive", heavy, PROTOCOL)
    assert isinstance(c, DriveDSCNDO) and c.nominal == heavy.nominal
    assert isinstance(make_controller("lqi", heavy, PROTOCOL), LQI)


def test_loop_jacobian_agrees_with_the_simulator():
    """J^n x0 from a small tilt against the simulated loop (unquantised encoders)."""
    c = DriveDSCNDO()
    J = loop_jacobian(c)
    tilt = 1e-4
    sc = Scenario(initial_state=(0, tilt, 0, 0, 0, 0), duration=2.0, disturbance=(),
                  sensors=SensorModel(0.0, 0.0, 2**31))  # fmt: skip
    r = simulate(c, sc)
    from mwip.control import _kernels as k
    from mwip.sim._kernels import initial_encoders

    s = np.array(sc.initial_state + (0.0, 0.0))
    enc = initial_encoders(sc.params.to_array(), tuple(s), 0.0, sc.sampling_period)
    mem = c.reset([tilt, 0, 0, 0, 0])
    idx = [i for i in range(c.memory_size) if i != k.M_COUNT]
    x = np.concatenate([s[:6], enc, np.asarray(mem)[idx]])
    pred = []
    for _ in range(sc.n_steps):
        pred.append(x[1])
        x = J @ x  # the equilibrium is all zeros (memory included)
    pred = np.array(pred)
    sim = r.theta[:-1]
    assert np.max(np.abs(sim - pred)) < 0.03 * np.max(np.abs(sim))


def test_stability_prediction_matches_simulation():
    stable = DriveDSCNDO()
    unstable = DriveDSCNDO(drive=DriveGains(k_x=0.8, k_v=1.2, k_i=0.1, T_theta=0.05))
    assert np.max(np.abs(loop_eigenvalues(stable))) < 1.0
    assert np.max(np.abs(loop_eigenvalues(unstable))) > 1.05
    assert np.max(np.abs(loop_eigenvalues(LQI.design()))) < 1.0
    sc = Scenario(initial_state=(0, 1e-3, 0, 0, 0, 0), duration=3.0, disturbance=(),
                  sensors=SensorModel(0.0, 0.0, 2**31))  # fmt: skip
    a = simulate(stable, sc)
    b = simulate(unstable, sc)
    late = a.time > 2.0
    assert np.max(np.abs(a.theta[late])) < 1e-3
    assert not b.success or np.max(np.abs(b.theta[late])) > 2e-2


def test_cli_design_prints_the_tracking_section_and_drive_refuses_bad_n(capsys):
    from mwip.cli import main

    assert main(["design"]) == 0
    out = capsys.readouterr().out
    assert "DSCNDO + drive  largest |eigenvalue| 0.99" in out and "(stable;" in out
    assert "LQI             largest |eigenvalue| 0.99" in out
    assert main(["drive", "--n", "-1"]) == 2
    assert "--n -1: must be >= 0" in capsys.readouterr().err


def test_cli_simulate_runs_a_tracking_controller_with_a_command_file(tmp_path, capsys):
    from mwip.cli import main

    f = tmp_path / "cmd.toml"
    f.write_text("[protocol]\nduration = 4.0\n\n" + SPEED.to_toml())
    assert main(["simulate", "--case", "case0", "--controller", "dscndo-drive",
                 "--scenario", str(f)]) == 0  # fmt: skip
    assert "completed" in capsys.readouterr().out


def test_drive_and_lqi_hold_with_ideal_sensors():
    """The continuous-measurement case: exact rates and angles, no noise, a finer RK4."""
    sc = BASE.replace(slope=math.radians(5.0), sensors=SensorModel.ideal(), substep=0.0005)
    for c in (DriveDSCNDO(), LQI.design()):
        r = simulate(c, sc)
        assert r.success, r.message
        assert _excursion(r)[-1] < 0.02


def test_extra_controllers_appear_as_rows_with_the_same_numbers():
    from mwip.studies import driving as drive

    class Wrapped:  # a Python controller: DSCNDO behind the plain interface
        def __init__(self, inner):
            self.inner = inner

        def reset(self, y0):
            return self.inner.reset(y0)

        def step(self, memory, y):
            return self.inner.step(memory, y)

        def applied(self, memory, torque):
            return self.inner.applied(memory, torque)

    short = PROTOCOL.replace(duration=1.0)
    rows, _ = drive._hold_runs(short, [("mine", lambda nominal, protocol: Wrapped(
        DSCNDO(nominal, sampling_period=protocol.sampling_period,
               torque_limit=protocol.torque_limit)))])  # fmt: skip
    mine = [r for r in rows if r["controller"] == "mine"]
    ref = [r for r in rows if r["controller"] == "dscndo"]
    assert mine and len(mine) == len(ref)
    for a, b in zip(mine, ref, strict=True):
        assert {k: v for k, v in a.items() if k != "controller"} == {
            k: v for k, v in b.items() if k != "controller"
        }


@pytest.mark.parametrize("pushes", [True, False])
def test_the_drive_command_runs_and_writes_its_files(tmp_path, pushes):
    import subprocess
    import sys

    out = tmp_path / "drive"
    extra = []
    if not pushes:  # a protocol without pushes: no yaw motion to compare the yaw with
        (tmp_path / "calm.toml").write_text("push = []\n[protocol]\nduration = 10.0\n")
        extra = ["--scenario", str(tmp_path / "calm.toml")]
    done = subprocess.run([sys.executable, "-m", "mwip", "drive", "--n", "0", "--out",
                           str(out), *extra], capture_output=True, text=True,
                          timeout=600)  # fmt: skip
    assert done.returncode == 0, done.stderr
    for name in ("drive_hold.md", "drive_hold.csv", "drive_summary.md", "drive_hold.png"):
        assert (out / name).stat().st_size > 0
    summary = (out / "drive_summary.md").read_text()
    assert ("no yaw motion to compare) plain" in summary) == (not pushes)
    assert "nan" not in summary


def test_outer_loop_adds_little_tilt_when_standing_upright():
    """From upright with sensor noise only, holding position costs DSCNDO + drive a small
    fraction more RMS tilt than plain DSCNDO (docs/drive.md: 1.16-1.29 x over seeds 1-5;
    the earlier defaults k_x = 1, k_v = 1.5, T_theta = 0.2 s gave 3.2-4.0 x)."""
    sc = PROTOCOL.replace(initial_tilt=0.0).scenario(CASES["case0"]).replace(disturbance=())
    rms = lambda r: float(np.sqrt(np.mean(r.theta**2)))  # noqa: E731
    ratio = rms(simulate(DriveDSCNDO(), sc)) / rms(simulate(DSCNDO(), sc))
    assert 1.0 < ratio < 1.5
    noisy = DriveDSCNDO(drive=DriveGains(k_x=1.0, k_v=1.5, k_i=0.1, T_theta=0.2))
    assert rms(simulate(noisy, sc)) / rms(simulate(DSCNDO(), sc)) > 2.5
