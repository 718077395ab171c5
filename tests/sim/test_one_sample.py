"""One sample of the loop is written once (mwip.sim._kernels): every loop runs its two
halves, and every loop gives the same numbers on the robot as built."""

import ast
from pathlib import Path

import numpy as np
import pytest

import mwip
from _loop_helpers import PyWrap, linear_step
from mwip.control import LQR, StateFeedback
from mwip.control.motor_drive import VoltageDrive
from mwip.control.numba_controller import NumbaController
from mwip.sim import _kernels, batch
from mwip.sim.inputs import batch_runs
from mwip.sim.protocol import asbuilt_protocol
from mwip.sim.slots import METRIC_COLUMNS, O_DURATION, O_PEAK_TILT, STATUS_NAMES

PACKAGE = Path(mwip.__file__).resolve().parent

#: Stages of a sample and the only functions that call them: its two halves (and the
#: firmware's replay of the estimation over recorded readings, mwip.codegen.io).
STAGES = {
    "estimate": {"sample_start", "replay_io"},
    "drive_period": {"sample_end"},
    "status_of": {"sample_end", "sample_finish"},
    "sample_finish": {"sample_end"},
}
#: Who else may end a sample with sample_finish: the environments' step and the batch
#: kernel with the plant in SIMD lanes, which integrate the period of a block of robots
#: (runs) themselves.
FINISH_CALLERS = {("envs/_kernel.py", "batch_step_lanes"), ("sim/batch.py", "_lanes_loop")}
#: Who runs the two halves: the one compiled loop, the Python loop, the environments, and
#: the start of a sample in the lane batch kernel (its end is sample_finish).
HALVES_CALLERS = {
    ("sim/_kernels.py", "_run_loop"),
    ("sim/loop.py", "run_window"),
    ("envs/_kernel.py", "_step_with"),
    ("envs/_kernel.py", "_observe"),
    ("sim/batch.py", "_lanes_loop"),
}


def _calls():
    """(file, enclosing function, name) of every call of a function of
    mwip.sim._kernels in the package, by import name or module alias."""
    found = []
    for path in sorted(PACKAGE.rglob("*.py")):
        tree = ast.parse(path.read_text())
        rel = path.relative_to(PACKAGE).as_posix()
        names = {n: n for n in vars(_kernels)} if rel == "sim/_kernels.py" else {}
        aliases = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module == "mwip.sim._kernels":
                names.update({a.asname or a.name: a.name for a in node.names})
            elif isinstance(node, ast.ImportFrom) and node.module == "mwip.sim":
                aliases |= {a.asname or a.name for a in node.names if a.name == "_kernels"}

        def visit(node, where, rel=rel, names=names, aliases=aliases):
            for child in ast.iter_child_nodes(node):
                inner = child.name if isinstance(child, ast.FunctionDef) else where
                if isinstance(child, ast.Call):
                    f = child.func
                    if isinstance(f, ast.Name) and f.id in names:
                        found.append((rel, where, names[f.id]))
                    elif (isinstance(f, ast.Attribute) and isinstance(f.value, ast.Name)
                          and f.value.id in aliases):  # fmt: skip
                        found.append((rel, where, f.attr))
                visit(child, inner)

        visit(tree, None)
    return found


def test_the_stages_of_a_sample_are_called_by_its_two_halves_only():
    calls = _calls()
    for rel, where, name in calls:
        if name == "sample_finish" and (rel, where) in FINISH_CALLERS:
            continue
        if name in STAGES:
            assert rel == "sim/_kernels.py" and where in STAGES[name], (
                f"{rel}: {where}() calls the loop's stage {name}() itself; run the sample "
                "through sample_start/sample_end (mwip.sim._kernels) instead"
            )
    callers = {(rel, where) for rel, where, name in calls if name in ("sample_start", "sample_end")}
    assert callers == HALVES_CALLERS


def test_the_built_in_and_the_numba_loop_are_one_function():
    assert _kernels.run_loop.py_func is _kernels.run_loop_numba.py_func


def _arrays(r):
    return [r.time, r.state, r.measurement, r.torque, *r.aux.values()]


@pytest.fixture(scope="module")
def asbuilt():
    """The robot as built (DC motors, IMU with its estimator, motor encoders, sensor
    noise), a power-of-two torque limit (exact in the environment's action scale)."""
    protocol = asbuilt_protocol().replace(torque_limit=2.0)
    scenario = protocol.scenario(mwip.CASES["case0"]).replace(duration=1.5)
    assert scenario.motor is not None and scenario.imu is not None
    assert scenario.sensors.tilt_noise > 0 and scenario.sensors.sampling_jitter == 0
    return protocol, scenario


def test_every_loop_gives_the_same_run_on_the_robot_as_built(asbuilt):
    protocol, scenario = asbuilt
    K = LQR.paper().K
    nominal = scenario.motor
    compiled = mwip.simulate(VoltageDrive(StateFeedback(K), nominal), scenario)
    numba = mwip.simulate(
        VoltageDrive(NumbaController(linear_step, K.ravel(), memory_size=1), nominal), scenario
    )
    python = mwip.simulate(VoltageDrive(PyWrap(StateFeedback(K)), nominal), scenario)
    assert compiled.torque.shape[0] > 100 and set(compiled.aux) >= {"duty_r", "tilt_estimate"}
    for other in (numba, python):
        assert other.status == compiled.status
        for a, b in zip(_arrays(compiled), _arrays(other), strict=True):
            np.testing.assert_array_equal(a, b)
    # The batch kernel runs the same loop: its peak tilt and duration are exact.
    shared, runs = batch_runs([scenario], motor_nominal=nominal)
    out = np.empty((1, len(METRIC_COLUMNS)))
    batch.run_batch(runs, shared, StateFeedback(K).config, out)
    assert STATUS_NAMES[int(out[0, 0])] == compiled.status
    assert out[0, O_PEAK_TILT] == np.max(np.abs(compiled.state[:, 1]))
    assert out[0, O_DURATION] == compiled.time[-1]


def test_the_environment_steps_the_same_sample_as_simulate(asbuilt):
    pytest.importorskip("gymnasium", reason="needs gymnasium: pip install 'mwip[rl]'")
    from mwip.envs import BalanceEnv

    protocol, _ = asbuilt
    env = BalanceEnv(protocol=protocol)
    obs, _ = env.reset(seed=4)
    controller = protocol.motor_drive(StateFeedback(LQR.paper().K))
    run = mwip.simulate(controller, env.scenario.replace(duration=1.5))
    observations = [obs]
    for u in run.torque:
        obs, _, terminated, _, _ = env.step(u / env.torque_limit)
        observations.append(obs)
    np.testing.assert_array_equal(np.array(observations)[:-1, :5], run.measurement)
    np.testing.assert_array_equal(env.state, run.state[-1])
    assert terminated == (run.status != "completed")
