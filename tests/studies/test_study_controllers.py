"""Studies over any controller: objects, factories, a user's base robot (issue 12)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from mwip import RobotParams, paper_protocol, run_metrics, simulate
from mwip.control import DSCNDO, LQR
from mwip.control.base import StateFeedback
from mwip.errors import ParameterError
from mwip.plant.cases import custom_case
from mwip.studies import montecarlo as mc


class PyPD:
    """A plain Python controller: PD on the tilt plus damping on the wheel speed."""

    sampling_period = 0.005

    def __init__(self, kp=-3.0, kd=-0.25, kw=0.01):
        self.kp, self.kd, self.kw = kp, kd, kw

    def reset(self, y0):
        return None

    def step(self, memory, y):
        u = -(self.kp * y[0] + self.kd * y[1] - self.kw * y[2])
        return np.array([u, u]), memory


def lqr_factory(params, protocol):
    return LQR.design(params, sampling_period=protocol.sampling_period,
                      torque_limit=protocol.torque_limit, name="lqr-own")  # fmt: skip


def _hand_loop(spec, name, make):
    """Run ``make(draw)`` on every draw with simulate + run_metrics, as a user would."""
    out = []
    for i in range(spec.n):
        d = spec.draw(i)
        out.append(run_metrics(simulate(make(d), d.scenario(spec.protocol))))
    return out


def _assert_rows_match(table, name, expected, exact):
    t = table.for_controller(name)
    assert len(t) == len(expected)
    for i, m in enumerate(expected):
        assert t["status"][i] == m.status, (name, i)
        assert t["peak_tilt_rad"][i] == m.peak_tilt and t["duration_s"][i] == m.duration
        for col, v in (("rms_tilt_rad", m.rms_tilt), ("rms_torque_Nm", m.rms_torque),
                       ("distance_m", m.distance), ("final_speed_mps", m.final_speed)):  # fmt: skip
            if exact:
                assert t[col][i] == v, (name, i, col)
            else:  # the batch kernel sums in order, numpy pairwise
                assert t[col][i] == pytest.approx(v, rel=1e-12, abs=1e-15), (name, i, col)


def test_objects_and_factories_equal_a_hand_written_loop():
    protocol = paper_protocol()
    K = LQR.paper().K * 1.1
    sf = StateFeedback(K, name="sf")
    py = PyPD()
    spec = mc.MonteCarloSpec(
        n=6, controllers=("dscndo", sf, ("pd", py), ("lqr-own", lqr_factory)),
        perturb=0.3, slope_range=4.0, seed=3,
    )  # fmt: skip
    assert spec.controllers == ("dscndo", "sf", "pd", "lqr-own")
    table = mc.run(spec, execution=mc.Execution(workers=2, chunk_size=2))
    assert table.controllers == spec.controllers
    _assert_rows_match(table, "sf", _hand_loop(spec, "sf", lambda d: sf), exact=False)
    _assert_rows_match(table, "pd", _hand_loop(spec, "pd", lambda d: py), exact=True)
    own = _hand_loop(spec, "lqr-own", lambda d: lqr_factory(d.plant, protocol))
    _assert_rows_match(table, "lqr-own", own, exact=False)
    # The factory really designs per robot: its gains differ from the nominal design's.
    d0, d1 = spec.draw(0), spec.draw(1)
    assert not np.allclose(lqr_factory(d0.plant, protocol).K, lqr_factory(d1.plant, protocol).K)


def test_identity_covers_compiled_config_and_python_names():
    a = mc.MonteCarloSpec(n=2, controllers=(StateFeedback(LQR.paper().K, name="sf"),))
    b = mc.MonteCarloSpec(n=2, controllers=(StateFeedback(2 * LQR.paper().K, name="sf"),))
    assert a.digest() != b.digest()
    c = mc.MonteCarloSpec(n=2, controllers=(("pd", PyPD()),))
    d = mc.MonteCarloSpec(n=2, controllers=(("pd", PyPD(kp=-9.0)),))
    assert c.digest() == d.digest()  # documented: a Python controller is trusted by name
    # Built-in names only: the identity is the one studies were written with before.
    assert "controller_defs" not in mc.MonteCarloSpec(n=2).identity()


def test_resume_refuses_a_changed_compiled_controller(tmp_path):
    sf = StateFeedback(LQR.paper().K, name="sf")
    serial = mc.Execution(workers=1)
    mc.run(mc.MonteCarloSpec(n=2, controllers=(sf,)), execution=serial, out=tmp_path / "s",
           figure=False)  # fmt: skip
    changed = mc.MonteCarloSpec(n=2, controllers=(StateFeedback(1.5 * LQR.paper().K, name="sf"),))
    with pytest.raises(ParameterError, match="controller_defs"):
        mc.run(changed, execution=serial, out=tmp_path / "s", resume=True, figure=False)


def test_draws_perturb_around_the_scenarios_robot():
    big = RobotParams.reference().replace(mb=2.2, r=0.065, rotor_inertia=1e-5)
    protocol = paper_protocol().replace(robot=custom_case(big, slope=np.radians(2.0)))
    spec = mc.MonteCarloSpec(n=40, controllers=("dscndo",), perturb=0.1, seed=5, protocol=protocol)
    draws = [spec.draw(i) for i in range(spec.n)]
    r = np.array([d.plant.r for d in draws])
    assert np.all((r >= 0.065 * 0.9) & (r <= 0.065 * 1.1))
    chassis_mass = np.array([d.plant.mb - d.payload_mass for d in draws])
    assert np.all((chassis_mass >= 2.2 * 0.9 - 1e-12) & (chassis_mass <= 2.2 * 1.1 + 1e-12))
    assert all(d.plant.rotor_inertia == 1e-5 for d in draws)
    assert all(d.slope_deg == pytest.approx(2.0) for d in draws)
    assert all(d.case().nominal == big for d in draws)  # designed on the file's nominal
    t = mc.run(replace(spec, n=3), execution=mc.Execution(workers=1))
    m = run_metrics(simulate(DSCNDO(big), spec.draw(0).scenario(protocol)))
    assert t["peak_tilt_rad"][0] == m.peak_tilt


def test_bad_controllers_are_one_line_errors():
    with pytest.raises(ParameterError, match="needs a name"):
        mc.MonteCarloSpec(n=1, controllers=(PyPD(),))
    with pytest.raises(ParameterError, match="unknown controller 'nope'"):
        mc.MonteCarloSpec(n=1, controllers=("nope",))
    with pytest.raises(ParameterError, match="only once"):
        mc.MonteCarloSpec(n=1, controllers=("dsc", ("dsc", PyPD())))
    with pytest.raises(ParameterError, match="sampling period"):
        slow = StateFeedback(LQR.paper().K, sampling_period=0.01, name="x")
        mc.run(mc.MonteCarloSpec(n=1, controllers=(slow,)), execution=mc.Execution(workers=1))


def test_reproduction_takes_an_extra_controller_as_an_extra_row(tmp_path):
    from mwip.studies.reproduce import reproduce, run_study

    base, _ = run_study()
    sf = StateFeedback(1.1 * LQR.paper().K, name="my-sf")
    study = reproduce(tmp_path / "r", figures=True, extra_controllers=[sf, ("pd", PyPD())])
    assert study.table.controllers == (*base.controllers, "my-sf", "pd")
    for row in base.rows:  # the existing rows and numbers unchanged
        assert study.table.get(row.case, row.controller) == row.metrics
    for case in study.table.cases:
        scenario = paper_protocol().scenario(study.cases[case])
        assert study.table.get(case, "my-sf") == run_metrics(simulate(sf, scenario))
    assert "my-sf" in (tmp_path / "r" / "table4.md").read_text()
    assert "pd" in (tmp_path / "r" / "table4_lagfree.csv").read_text()


def test_cli_montecarlo_on_a_scenarios_robot_and_resume(tmp_path):
    import os
    import subprocess
    import sys
    from pathlib import Path

    script = Path(sys.executable).with_name("mwip")
    out = tmp_path / "mc"
    env = dict(os.environ, MPLBACKEND="Agg")
    scen = Path(__file__).parents[2] / "scenarios" / "my_robot.toml"
    cmd = [str(script), "montecarlo", "--n", "3", "--controllers", "dscndo", "--workers", "1",
           "--scenario", str(scen), "--out", str(out), "--no-figure"]  # fmt: skip
    done = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "the scenario's robot (2.6" in (out / "summary.md").read_text()
    table = mc.read_table(out)
    assert np.all(table["plant_r"] >= 0.065 * 0.8)
    grown = subprocess.run([str(script), "montecarlo", "--out", str(out), "--resume", "--n", "5",
                            "--no-figure"], capture_output=True, text=True, env=env,
                           timeout=120)  # fmt: skip
    assert grown.returncode == 0, grown.stderr
    from mwip.sim.protocol import load_protocol

    spec = mc.MonteCarloSpec(n=5, controllers="dscndo", protocol=load_protocol(scen))
    fresh = mc.run(spec, execution=mc.Execution(workers=1))
    assert mc.read_table(out).equals(fresh)
