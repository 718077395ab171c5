"""The MuJoCo plant: MJCF for every preset, the state mapping, open-loop agreement with
the model (1)-(4) (flat, turning, on a slope) and closed-loop agreement of short runs."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import numpy as np
import pytest

import mwip
from mwip.control import DSCNDO, LQR
from mwip.errors import ParameterError
from mwip.plant.cases import CASES
from mwip.plant.params import RobotParams
from mwip.plant.robots import ROBOTS

mujoco = pytest.importorskip(
    "mujoco", reason="needs MuJoCo: pip install 'mwip[mujoco]' (or: pip install mujoco)"
)
from mwip.mujoco.plant import (  # noqa: E402
    MujocoOptions,
    MujocoPlant,
    mjcf,
    open_loop,
    open_loop_residual,
    simulate_mujoco,
)

REF = RobotParams.reference()
#: Every robot preset: the reference robot, the cases (with their slopes) and the robots
#: as built (mwip.plant.robots: rotor inertia and gear ratio).
PRESETS = (
    {"reference": (REF, 0.0)}
    | {n: (c.plant, c.slope) for n, c in CASES.items()}
    | {n: (p.params, 0.0) for n, p in ROBOTS.items()}
)


def _rigid_bodies(m, names):
    """Total mass, CoM and inertia tensor about the CoM (chassis frame) of the chassis'
    bodies ``names``, computed from MuJoCo's compiled per-body values."""
    total, first, second = 0.0, np.zeros(3), np.zeros((3, 3))
    parts = []
    for n in names:
        i = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, n)
        frame = np.eye(3) if n == "chassis" else np.empty(9)
        if n != "chassis":
            mujoco.mju_quat2Mat(frame, m.body_quat[i])
            frame = frame.reshape(3, 3)
        offset = np.zeros(3) if n == "chassis" else m.body_pos[i]
        rot = np.empty(9)
        mujoco.mju_quat2Mat(rot, m.body_iquat[i])
        rot = frame @ rot.reshape(3, 3)
        com = offset + frame @ m.body_ipos[i]
        parts.append((m.body_mass[i], com, rot @ np.diag(m.body_inertia[i]) @ rot.T))
        total += m.body_mass[i]
        first += m.body_mass[i] * com
    com = first / total
    for mass, c, inertia in parts:
        d = c - com
        second += inertia + mass * (d @ d * np.eye(3) - np.outer(d, d))
    return total, com, second


@pytest.mark.parametrize("name", list(PRESETS))
def test_mjcf_compiles_with_the_parameters_of_every_preset(name):
    params, slope = PRESETS[name]
    xml = mjcf(params, slope)
    ET.fromstring(xml)  # well-formed
    m = mujoco.MjModel.from_xml_string(xml)
    body = lambda n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, n)  # noqa: E731
    wr, wl = body("wheel_r"), body("wheel_l")
    rotors = params.rotor_inertia > 0
    assert (body("rotor_r") >= 0) == (body("rotor_l") >= 0) == rotors
    names = ["chassis"] + (["rotor_r", "rotor_l"] if rotors else [])
    # The body (with the rotors, whose mass and transverse inertia RobotParams counts in
    # mb, Ixx and Izz) is the robot's: total mass, CoM, inertia about the CoM.
    mass, com, inertia = _rigid_bodies(m, names)
    assert mass == pytest.approx(params.mb, rel=1e-12)
    np.testing.assert_allclose(com, [0, 0, params.l], rtol=1e-12, atol=1e-15)
    spin = 2.0 * params.rotor_inertia  # the rotors' spin-axis inertia is not part of Iyy
    np.testing.assert_allclose(
        inertia, np.diag([params.Ixx, params.Iyy + spin, params.Izz]), rtol=1e-9, atol=1e-15
    )
    if rotors:  # each rotor: J_m about the axle direction, geared N:1 to its wheel
        for side in ("r", "l"):
            rotor = body(f"rotor_{side}")
            assert sorted(m.body_inertia[rotor])[-1] == pytest.approx(params.rotor_inertia)
            eq = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_EQUALITY, f"gear_{side}")
            assert m.eq_data[eq][1] == pytest.approx(params.gear_ratio)
            assert mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, m.eq_obj1id[eq]) == (
                f"rotor_{side}"
            )
            assert mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, m.eq_obj2id[eq]) == (
                f"wheel_{side}"
            )
    np.testing.assert_allclose(
        sorted(m.body_inertia[wr]), sorted([params.Iwd, params.Iwd, params.Iwa]), rtol=1e-9
    )
    np.testing.assert_allclose(m.body_pos[wr], [0, -params.b, 0], atol=1e-15)
    np.testing.assert_allclose(m.body_pos[wl], [0, params.b, 0], atol=1e-15)
    hinge = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "wheel_r")
    assert m.dof_damping[m.jnt_dofadr[hinge]] == pytest.approx(params.Db)
    assert m.nu == 5 and m.opt.gravity[2] == pytest.approx(-params.g)
    ground = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "ground")
    normal = np.empty(9)
    mujoco.mju_quat2Mat(normal, m.geom_quat[ground])
    np.testing.assert_allclose(normal.reshape(3, 3)[:, 2],
                               [-math.sin(slope), 0, math.cos(slope)], atol=1e-12)  # fmt: skip


def test_mjcf_rejects_bad_input_naming_it():
    with pytest.raises(ParameterError, match="slope = 2.0"):
        mjcf(REF, 2.0)
    with pytest.raises(ParameterError, match="MujocoOptions.impratio = 0.5"):
        MujocoOptions(impratio=0.5)
    with pytest.raises(ParameterError, match="contact_timeconst"):
        MujocoOptions(timestep=0.001, contact_timeconst=0.001)
    with pytest.raises(ParameterError, match="integrator = 'midpoint'"):
        MujocoOptions(integrator="midpoint")


@pytest.mark.parametrize("slope", [0.0, math.radians(5.0), math.radians(-8.0)])
def test_state_read_back_is_the_state_set(slope):
    plant = MujocoPlant(REF, slope)
    s = np.array([0.3, 0.07, 2.5, 1.2, -0.4, 0.8, 0.25, -0.1])
    plant.set_state(s)
    np.testing.assert_allclose(plant.state(), s, atol=1e-12)
    # The encoder view agrees with the state when nothing has slipped.
    np.testing.assert_allclose(plant.sensor_state(), s, atol=1e-12)


# Open-loop residual bounds over 0.5 s (or until the tilt passes 60 degrees), with the
# default options (RK4, 0.5 ms). Measured values are in docs/mujoco.md; the bounds leave
# a factor of about 3.
D5 = math.radians(5.0)
OPEN_LOOP = [
    ("flat", (0, 0.05, 0, 0, -0.69, 0), (0.0, 0.0), 0.0, 0.45),
    ("flat, turning", (0, 0.05, 0, 1.0, -0.69, 2.0), (0.03, -0.03), 0.0, 0.4),
    ("slope, turning", (0, 0.05, 0.5, 1.0, -0.69, 2.0), (0.05, -0.01), D5, 0.45),
    ("10 deg slope, across", (0, 0.0, 1.5, 0.5, 0.0, -1.0), (0.0, 0.0), 2 * D5, 0.3),
]


@pytest.mark.parametrize(("label", "state", "torque", "slope", "min_horizon"), OPEN_LOOP)
def test_open_loop_agrees_with_the_model(label, state, torque, slope, min_horizon):
    r = open_loop_residual(REF, state, torque, slope=slope)
    assert r.horizon >= min_horizon
    assert r.peak_tilt > math.radians(25)  # the run goes far from its start
    e = r.error
    assert max(e["theta"], e["psi"], e["alpha"]) < 2e-3, e
    assert max(e["theta_dot"], e["alpha_dot"]) < 1.5e-2, e
    assert e["psi_dot"] < 3e-2, e
    assert max(e["x"], e["y"]) < 5e-4, e


def test_open_loop_residual_halves_with_the_step():
    # MuJoCo's soft contacts (time constant 2 x timestep) make the residual first order
    # in the step when the robot turns; it must shrink, not plateau.
    state, torque = (0, 0.05, 0.5, 1.0, -0.69, 2.0), (0.05, -0.01)
    coarse = open_loop_residual(REF, state, torque, slope=D5, duration=0.25,
                                options=MujocoOptions(timestep=0.001))  # fmt: skip
    fine = open_loop_residual(REF, state, torque, slope=D5, duration=0.25,
                              options=MujocoOptions(timestep=0.00025))  # fmt: skip
    for k in ("theta", "alpha", "x"):
        assert fine.error[k] < 0.4 * coarse.error[k], (k, coarse.error, fine.error)


def test_wheel_friction_is_applied_as_in_the_model():
    # Coasting and turning with 5x the reference friction (traction still well below the
    # friction limit): MuJoCo follows the model with friction, not the one without.
    p = REF.replace(Dw=0.01, Db=0.01)
    state = (0, 0.0, 0.0, 8.0, 0.0, 3.0)
    with_friction = open_loop_residual(p, state, duration=0.2)
    without = open_loop_residual(p.replace(Dw=0.0, Db=0.0), state, duration=0.2)
    assert with_friction.horizon == without.horizon == pytest.approx(0.2)
    # Same MuJoCo robot compared against the frictionless model would be far off:
    t, frictionless = open_loop(p.replace(Dw=0.0, Db=0.0), state, duration=0.2)
    t, actual = open_loop(p, state, duration=0.2)
    effect = np.abs(actual - frictionless).max(axis=0)
    for k, i in (("psi_dot", 3), ("alpha_dot", 5)):
        assert with_friction.error[k] < 0.02 * effect[i], (k, with_friction.error, effect)


def test_rotor_inertia_is_mujocos_own_and_agrees_with_the_model():
    """The 30:1 gearmotor's rotors (N^2 J_m = 7 Iwa): MuJoCo's rotor bodies and gears
    follow the model's rotor terms (docs/rotor.md); without them MuJoCo would not."""
    p = ROBOTS["reference-gearmotor"].params
    state, torque = (0, 0.05, 0.5, 1.0, -0.69, 2.0), (0.05, -0.01)
    r = open_loop_residual(p, state, torque, slope=D5, duration=0.3)
    assert r.horizon == pytest.approx(0.3)
    t, geared = open_loop(p, state, torque, slope=D5, duration=0.3)
    t, bare = open_loop(p.replace(rotor_inertia=0.0), state, torque, slope=D5, duration=0.3)
    effect = np.abs(geared - bare).max(axis=0)
    for k, i in (("psi", 0), ("theta", 1), ("psi_dot", 3), ("theta_dot", 4), ("x", 6)):
        assert r.error[k] < 0.1 * effect[i], (k, r.error, effect)
    plant = MujocoPlant(p)
    s = np.array([0.3, 0.07, 2.5, 1.2, -0.4, 0.8, 0.25, -0.1])
    plant.set_state(s)
    np.testing.assert_allclose(plant.state(), s, atol=1e-12)


def test_mjcf_refuses_rotors_larger_than_the_body_allows():
    with pytest.raises(ParameterError, match="rotor_inertia = 0.005"):
        mjcf(REF.replace(rotor_inertia=0.005, gear_ratio=30.0))


def _short(case, **kw):
    proto = mwip.paper_protocol().replace(duration=2.0, **kw)
    return proto.scenario(case)


@pytest.mark.parametrize("case_name", ["case0", "case2"])
def test_closed_loop_short_run_agrees(case_name):
    case = CASES[case_name]
    scenario = _short(case)
    ctrl = DSCNDO(case.nominal)
    a = mwip.simulate(ctrl, scenario)
    b = mwip.simulate(ctrl, scenario, plant="mujoco")
    assert b.success and a.success and b.time.shape == a.time.shape
    assert set(b.signals) >= set(a.signals) | {"wheel_slip_r", "wheel_slip_l"}
    assert np.max(np.abs(b.theta - a.theta)) < math.radians(0.05)
    assert np.max(np.abs(b.alpha - a.alpha)) < math.radians(0.05)
    assert np.max(np.abs(b.x - a.x)) < 2e-3
    ma, mb = mwip.run_metrics(a), mwip.run_metrics(b)
    assert mb.rms_tilt == pytest.approx(ma.rms_tilt, rel=0.01)


def test_closed_loop_same_measurement_pipeline():
    # Same seed, same noise: the first measurement is identical on both plants, and
    # quantised encoders read multiples of the resolution.
    case = CASES["case0"]
    scenario = _short(case).replace(duration=0.2)
    ctrl = LQR.paper(sampling_period=scenario.sampling_period)
    a = mwip.simulate(ctrl, scenario)
    b = simulate_mujoco(ctrl, scenario)
    np.testing.assert_allclose(b.measurement[0], a.measurement[0], atol=1e-12)
    np.testing.assert_allclose(b.torque[0], a.torque[0], atol=1e-12)


def test_a_fall_is_a_result_on_mujoco():
    case = CASES["case0"]
    scenario = _short(case).replace(initial_state=(0, 0.5, 0, 0, 0, 0), duration=1.0)
    r = simulate_mujoco(mwip.control.ZeroController(), scenario)
    assert r.fell and "fell" in r.message and r.time[-1] < 1.0


def test_timestep_must_divide_the_substep():
    with pytest.raises(ParameterError, match="must divide Scenario.substep"):
        simulate_mujoco(mwip.control.ZeroController(), mwip.Scenario(duration=0.01),
                        options=MujocoOptions(timestep=0.0003))  # fmt: skip


def test_unknown_plant_is_refused():
    with pytest.raises(ValueError, match="plant = 'bullet'"):
        mwip.simulate(mwip.control.ZeroController(), plant="bullet")
