"""Energy invariants of the model and of the simulator's integrator.

- Without friction, torque or disturbance the energy (8-state, with the along-slope
  position x in the potential) is conserved along large nonlinear motions, integrated by
  the simulator's fixed-step RK4 kernel; the drift shrinks at 4th order with the step.
- With friction and inputs, dE/dt equals input power minus friction power.

Both hold for the paper's robot and for the same robot with geared rotors
(docs/rotor.md): J_m = 1.5e-6 kg m^2 at N = 30, whose reflected inertia 2 N^2 J_m is
seven times the wheels' 2 Iwa and whose constant coupling m12c is -0.43 m12.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from mwip.plant import model
from mwip.plant._kernels import rk4_step
from mwip.plant.params import RobotParams

SLOPES = (0.0, math.radians(5.0), math.radians(15.0))
SLOPE_IDS = ("flat", "slope5deg", "slope15deg")
NO_TAU = (0.0, 0.0, 0.0)

# Large nonlinear motions: the body starts 57 deg (0.6 rad backwards for the second) off
# the vertical with fast yaw; it falls, swings through horizontal and round the axle.
INITIAL_STATES = {
    "lean57deg-yaw6": (0.0, 1.0, 0.3, 4.0, -2.0, 6.0, 0.0, 0.0),
    "back34deg-yaw10": (0.0, -0.6, 2.0, -3.0, 3.0, 10.0, 0.0, 0.0),
}
DURATION = 5.0


ROTORS = {"rotor_inertia": 1.5e-6, "gear_ratio": 30.0}
ROBOTS = ("paper", "rotors")


def _robot(name: str) -> RobotParams:
    ref = RobotParams.reference()
    return ref.replace(**ROTORS) if name == "rotors" else ref


def _frictionless(name: str = "paper") -> RobotParams:
    return _robot(name).replace(Dw=0.0, Db=0.0)


def _energy_along(params, state0, slope, h, duration=DURATION):
    """Energy and kinetic energy at every step of a free RK4 run (no torque)."""
    P = params.to_array()
    n = int(round(duration / h))
    s = tuple(float(v) for v in state0)
    energy = np.empty(n + 1)
    kinetic = np.empty(n + 1)
    tilt = np.empty(n + 1)
    for i in range(n + 1):
        if i:
            s = rk4_step(P, slope, s, 0.0, 0.0, NO_TAU, NO_TAU, NO_TAU, h)
        a = np.asarray(s)
        energy[i] = model.energy(params, a, slope=slope)
        at_rest = a.copy()
        at_rest[3:6] = 0.0
        kinetic[i] = energy[i] - model.energy(params, at_rest, slope=slope)
        tilt[i] = a[1]
    return energy, kinetic, tilt


@pytest.fixture(scope="module")
def drift_runs():
    """Relative drift max|E(t) - E(0)| / max KE for each case at h = 1 ms and 0.5 ms."""
    out = {}
    for robot in ROBOTS:
        params = _frictionless(robot)
        for name, s0 in INITIAL_STATES.items():
            for slope, sid in zip(SLOPES, SLOPE_IDS, strict=True):
                drifts = []
                for h in (1e-3, 5e-4):
                    energy, kinetic, tilt = _energy_along(params, s0, slope, h)
                    drifts.append(np.max(np.abs(energy - energy[0])) / kinetic.max())
                out[robot, name, sid] = (drifts, tilt, kinetic)
    return out


CASES = [(r, n, s) for r in ROBOTS for n in INITIAL_STATES for s in SLOPE_IDS]


@pytest.mark.parametrize(("robot", "name", "sid"), CASES)
def test_energy_conserved_without_friction(drift_runs, robot, name, sid):
    (drift_1ms, _), tilt, kinetic = drift_runs[robot, name, sid]
    # The motion is large: the body passes horizontal and the kinetic energy is of the
    # order of the body's potential energy mb g l (1.18 J).
    assert np.ptp(tilt) > 2.0 * math.pi / 3
    assert kinetic.max() > 1.0
    assert drift_1ms < 1e-7


@pytest.mark.parametrize(("robot", "name", "sid"), CASES)
def test_energy_drift_is_fourth_order(drift_runs, robot, name, sid):
    (drift_1ms, drift_05ms), _, _ = drift_runs[robot, name, sid]
    # Well above round-off, so the ratio measures truncation error.
    assert drift_05ms > 1e-13
    assert 10.0 < drift_1ms / drift_05ms < 25.0


def test_energy_changes_with_friction():
    """The same motion with the reference friction loses energy far beyond the drift."""
    params = RobotParams.reference()
    energy, kinetic, _ = _energy_along(params, INITIAL_STATES["lean57deg-yaw6"], 0.0, 1e-3, 1.0)
    assert energy[-1] < energy[0] - 1e-3 * kinetic.max()
    assert np.all(np.diff(energy) <= 1e-12 * kinetic.max())  # never gains energy


def test_potential_uses_along_slope_position():
    """On a slope the potential grows by (mb + 2 mw) g sin(slope) per metre uphill and
    does not depend on the cross-slope position y."""
    params = RobotParams.reference()
    slope = math.radians(15.0)
    base = np.array([0.0, 0.2, 0.7, 0.0, 0.0, 0.0, 0.0, 0.0])
    uphill = base.copy()
    uphill[6] = 1.5
    across = base.copy()
    across[7] = 2.0
    e0 = model.energy(params, base, slope=slope)
    rise = params.total_mass * params.g * math.sin(slope) * 1.5
    assert model.energy(params, uphill, slope=slope) - e0 == pytest.approx(rise, rel=1e-12)
    assert model.energy(params, across, slope=slope) == e0
    # theta = 0 puts the body on the gravity vertical projected on its pitch plane: the
    # highest CoM for that heading, l |projection| = l sqrt(1 - sin^2(slope) sin^2(alpha))
    # above the axle (l itself only when facing along the fall line).
    alpha = 1.1
    upright = np.zeros(8)
    upright[2] = alpha
    height = math.sqrt(1.0 - math.sin(slope) ** 2 * math.sin(alpha) ** 2)
    e_up = model.energy(params, upright, slope=slope)
    assert e_up == pytest.approx(params.Gb * height, rel=1e-14)
    for tilt in (-1e-3, 1e-3, 0.3, -0.3):
        tilted = upright.copy()
        tilted[1] = tilt
        assert model.energy(params, tilted, slope=slope) < e_up
    facing_up = np.zeros(8)
    assert model.energy(params, facing_up, slope=slope) == pytest.approx(params.Gb, rel=1e-14)


# --- power balance -------------------------------------------------------------------


def _energy_rate(params, state, torque, tau, slope, h=1e-4):
    """dE/dt along the flow: 5-point central difference of E(s + t f(s)) at t = 0
    (error O(h^4))."""
    f = model.state_derivative(params, state, torque, tau_ext=tau, slope=slope)

    def e(t):
        return model.energy(params, state + t * f, slope=slope)

    return (-e(2 * h) + 8 * e(h) - 8 * e(-h) + e(-2 * h)) / (12 * h)


@pytest.mark.parametrize("robot", ROBOTS)
@pytest.mark.parametrize("slope", (0.0, math.radians(5.0), math.radians(15.0), -0.3))
def test_energy_rate_equals_input_minus_friction_power(slope, robot):
    rng = np.random.default_rng(2024)
    params = _robot(robot).replace(Dw=0.01, Db=0.02)
    worst = 0.0
    for _ in range(100):
        state = np.concatenate(
            [
                rng.uniform(-3, 3, 1), rng.uniform(-1.0, 1.0, 1), rng.uniform(-math.pi, math.pi, 1),
                rng.uniform(-6, 6, 3), rng.uniform(-2, 2, 2),
            ]
        )  # fmt: skip
        torque = rng.uniform(-1.5, 1.5, 2)
        tau = rng.uniform(-0.3, 0.3, 3)
        rate = _energy_rate(params, state, torque, tau, slope)
        input_power, friction_power = model.power_balance(
            params, state, torque, tau_ext=tau, slope=slope
        )
        scale = abs(input_power) + abs(friction_power)
        assert friction_power > 0.0
        worst = max(worst, abs(rate - (input_power - friction_power)) / scale)
    assert worst < 1e-10


def test_power_balance_components_flat():
    """Hand check on flat ground: motor power u_i (psi_i' - theta'), tau . q', and the
    friction power 2 Dw psi'^2 + 2 Db (theta' - psi')^2 + (2 b^2/r^2)(Dw + Db) alpha'^2."""
    p = RobotParams.reference()
    state = np.array([0.0, 0.1, 0.0, 2.0, -1.0, 3.0])
    torque = np.array([0.3, -0.2])
    tau = np.array([0.01, 0.02, 0.03])
    k = p.b / p.r
    expected_in = 0.3 * (2.0 + 3.0 * k + 1.0) - 0.2 * (2.0 - 3.0 * k + 1.0) + 0.01 * 2 - 0.02 + 0.09
    expected_fr = 2 * p.Dw * 4.0 + 2 * p.Db * 9.0 + 2 * k**2 * (p.Dw + p.Db) * 9.0
    got_in, got_fr = model.power_balance(p, state, torque, tau_ext=tau)
    assert got_in == pytest.approx(expected_in, rel=1e-14)
    assert got_fr == pytest.approx(expected_fr, rel=1e-14)


def test_rotor_energy_is_the_rotor_kinetic_energy():
    """The energy of the rotor robot minus that of the paper's robot is, by hand, the two
    rotors' 1/2 J_m (phi' + N (psi_i' - theta'))^2, phi' the body's pitch rate about the
    axle (theta' + delta' alpha' on a slope), on flat ground and on a slope."""
    paper = _robot("paper")
    rotors = _robot("rotors")
    Jm, N = ROTORS["rotor_inertia"], ROTORS["gear_ratio"]
    k = paper.b / paper.r
    rng = np.random.default_rng(8)
    for slope in (0.0, math.radians(15.0)):
        for _ in range(20):
            state = rng.uniform(-3.0, 3.0, 8)
            _, d1, _ = model.slope_angles(slope, state[2])
            psi_dot, theta_dot, alpha_dot = state[3:6]
            pitch_rate = theta_dot + d1 * alpha_dot
            expected = sum(
                0.5 * Jm * (pitch_rate + N * (psi_dot + sign * k * alpha_dot - theta_dot)) ** 2
                for sign in (1.0, -1.0)
            )
            got = model.energy(rotors, state, slope=slope) - model.energy(paper, state, slope=slope)
            assert got == pytest.approx(expected, rel=1e-9)
            assert expected > 0.0
