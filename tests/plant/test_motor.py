"""The DC gearmotor model and the firmware's torque-to-duty conversion (docs/motor.md).

- Power balance at random operating points (both quadrants, at and off the current
  limit, with sag, friction, gear loss, inductance): supply = supply loss + terminal
  power, terminal = copper + d/dt(1/2 L i^2) + EMF mismatch + friction + gear loss +
  mechanical, and the mechanical power is the robot model's motor input power.
- Closed-form points: stall current, no-load speed, the L/R step response, the deadband.
- The firmware conversion inverts the motor exactly (L = 0, no sag, no limit).
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from mwip.errors import ParameterError
from mwip.plant import _kernels as kernels
from mwip.plant import model
from mwip.plant.motor import (
    MotorParams,
    drive,
    drive_power_balance,
    shaft_speeds,
    torque_to_duty,
)
from mwip.plant.params import RobotParams

N = 30.0
BASE = MotorParams(
    supply_voltage=12.0, resistance=2.2, torque_constant=0.0111, back_emf_constant=0.0111
)
FULL = BASE.replace(
    inductance=1e-3, gear_efficiency=0.75, coulomb_friction=2.2e-3, coulomb_speed=5.0,
    deadband_voltage=0.3, current_limit=3.0, supply_resistance=0.15,
)  # fmt: skip
MOTORS = {
    "ideal": BASE,
    "lossy_L0": FULL.replace(inductance=0.0),
    "lossy_L": FULL,
    "mismatched_emf": FULL.replace(back_emf_constant=0.0148, inductance=0.0),
}


@pytest.mark.parametrize("name", MOTORS)
def test_power_balance(name):
    motor = MOTORS[name]
    rng = np.random.default_rng(hash(name) % 2**32)
    limited = 0
    for _ in range(400):
        duty = rng.uniform(-1.2, 1.2, 2)
        w = rng.uniform(-1100.0, 1100.0, 2)  # motor shaft, rad/s (no-load ~1080 rad/s)
        current = rng.uniform(-4.0, 4.0, 2)
        p = drive_power_balance(motor, N, duty, w, current)
        scale = p["supply"] ** 2 + np.sum(p["electrical"] ** 2)
        scale = math.sqrt(scale) + np.sum(np.abs(p["copper"])) + 1e-3
        sum_el = p["supply_loss"] + np.sum(p["electrical"])
        assert abs(p["supply"] - sum_el) <= 1e-12 * scale
        parts = (
            p["copper"] + p["magnetic"] + p["emf_mismatch"] + p["friction"] + p["gear_loss"]
            + p["mechanical"]
        )  # fmt: skip
        np.testing.assert_allclose(p["electrical"], parts, rtol=0, atol=1e-12 * scale)
        assert np.all(p["copper"] >= 0) and np.all(p["friction"] >= 0)
        assert np.all(p["gear_loss"] >= -1e-12 * scale) and p["supply_loss"] >= 0
        out = drive(motor, N, duty, w, current)
        assert np.all(np.abs(out.current) <= max(motor.current_limit, 4.0) + 1e-12)
        limited += int(np.any(np.abs(out.current) >= motor.current_limit - 1e-12))
        if motor.gear_efficiency < 1.0:
            # Gear loss is (1 - eta) of the power through the gearbox, either direction.
            tau_in = out.torque / np.where(out.torque * w >= 0, N * 0.75, N / 0.75)
            through = np.maximum(np.abs(tau_in * w), np.abs(p["mechanical"]))
            np.testing.assert_allclose(p["gear_loss"], 0.25 * through, rtol=1e-9, atol=1e-12)
    if math.isfinite(motor.current_limit):
        assert limited > 20  # the limit was exercised


def test_mechanical_power_is_the_models_motor_input():
    """The motor's mechanical output u w / N is the model's u_i (psi_i' - theta'), with
    the shaft speeds taken from the robot's state, on a slope too."""
    robot = RobotParams.reference().replace(rotor_inertia=1.5e-6, gear_ratio=N)
    rng = np.random.default_rng(3)
    for slope in (0.0, math.radians(10.0)):
        for _ in range(30):
            state = rng.uniform(-2.0, 2.0, 8)
            w = shaft_speeds(robot, state)
            duty = rng.uniform(-1, 1, 2)
            motor = FULL.replace(inductance=0.0)
            out = drive(motor, robot, duty, w)
            mech = drive_power_balance(motor, robot, duty, w)["mechanical"]
            power_in, _ = model.power_balance(robot, state, out.torque, slope=slope)
            assert power_in == pytest.approx(float(np.sum(mech)), rel=1e-12, abs=1e-12)


def test_stall_and_no_load():
    # Stall: i = V / R, u = N K_t i.
    out = drive(BASE, N, (1.0, -1.0), (0.0, 0.0))
    np.testing.assert_allclose(out.current, [12.0 / 2.2, -12.0 / 2.2], rtol=1e-15)
    np.testing.assert_allclose(out.torque, N * 0.0111 * out.current, rtol=1e-15)
    # No load: at w = V / K_b the back EMF cancels the supply; half duty, half speed.
    w0 = 12.0 / 0.0111
    out = drive(BASE, N, (1.0, 0.5), (w0, 0.5 * w0))
    np.testing.assert_allclose(out.current, 0.0, atol=1e-12)
    np.testing.assert_allclose(out.torque, 0.0, atol=1e-12)
    # Duty beyond 1 is clipped.
    assert np.array_equal(drive(BASE, N, (3.0, -7.0), (0, 0)).current, [12 / 2.2, -12 / 2.2])


def test_deadband_current_limit_and_sag():
    m = BASE.replace(deadband_voltage=0.6)
    db = 0.6 / 12.0
    out = drive(m, N, (0.9 * db, -0.99 * db), (0.0, 0.0))
    assert np.array_equal(out.current, [0.0, 0.0])
    out = drive(m, N, (0.5, -0.5), (0.0, 0.0))
    np.testing.assert_allclose(out.terminal_voltage, [12 * (0.5 - db), -12 * (0.5 - db)],
                               rtol=1e-14)  # fmt: skip
    # Current limit (L = 0): held at the limit, the driver lowers the terminal voltage.
    lim = BASE.replace(current_limit=2.0)
    out = drive(lim, N, (1.0, -1.0), (100.0, 0.0))
    assert np.array_equal(out.current, [2.0, -2.0])
    np.testing.assert_allclose(out.terminal_voltage, [2.2 * 2 + 0.0111 * 100, -4.4], rtol=1e-14)
    # L > 0 at the limit: no further rise, but free to fall back.
    ind = lim.replace(inductance=1e-3)
    out = drive(ind, N, (1.0, 0.0), (0.0, 0.0), current=(2.0, 2.0))
    assert out.current_rate[0] == 0.0
    assert out.current_rate[1] == pytest.approx(-2.2 * 2.0 / 1e-3, rel=1e-14)
    # Sag: v_bus = V_s - R_s i_bus with i_bus = sum of duty x current (no limit active).
    sag = BASE.replace(supply_resistance=0.4)
    out = drive(sag, N, (0.8, -0.6), (200.0, 50.0))
    i_bus = 0.8 * out.current[0] - 0.6 * out.current[1]
    assert out.bus_voltage == pytest.approx(12.0 - 0.4 * i_bus, rel=1e-13)
    assert out.bus_voltage < 12.0
    np.testing.assert_allclose(out.current, (np.array([0.8, -0.6]) * out.bus_voltage
                                             - 0.0111 * np.array([200.0, 50.0])) / 2.2,
                               rtol=1e-13)  # fmt: skip


def test_inductance_step_response_approaches_the_algebraic_current():
    """L i' = V - R i - K_b w at constant speed: i(t) = i_ss (1 - exp(-t R / L))."""
    m = BASE.replace(inductance=2e-3)
    Mp = m.to_array()
    tau = 2e-3 / 2.2
    w = 300.0
    i_ss = drive(BASE, N, (0.7, 0.7), (w, w)).current[0]
    h = tau / 200
    i = 0.0
    for step in range(1, 1001):
        k1 = kernels.drive(Mp, N, 0.7, 0.7, w, w, i, i)[4]
        k2 = kernels.drive(Mp, N, 0.7, 0.7, w, w, i + 0.5 * h * k1, i)[4]
        k3 = kernels.drive(Mp, N, 0.7, 0.7, w, w, i + 0.5 * h * k2, i)[4]
        k4 = kernels.drive(Mp, N, 0.7, 0.7, w, w, i + h * k3, i)[4]
        i += h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        if step == 200:
            assert i == pytest.approx(i_ss * (1 - math.exp(-1.0)), rel=1e-9)
    assert i == pytest.approx(i_ss * (1 - math.exp(-5.0)), rel=1e-9)


def test_firmware_conversion_inverts_the_motor():
    """torque_to_duty with the true (nominal = plant) motor, L = 0, no sag or limit:
    drive(duty) returns the requested torque, with friction, gear loss, deadband."""
    motor = FULL.replace(inductance=0.0, supply_resistance=0.0, current_limit=math.inf)
    rng = np.random.default_rng(12)
    checked = 0
    for _ in range(500):
        u = rng.uniform(-0.6, 0.6, 2)
        w_rel = rng.uniform(-30.0, 30.0, 2)  # wheel rate relative to the body
        duty = torque_to_duty(motor, N, u, w_rel)
        if np.any(np.abs(duty) >= 1.0):
            continue  # clipped: the motor cannot deliver it
        out = drive(motor, N, duty, N * w_rel)
        np.testing.assert_allclose(out.torque, u, rtol=1e-12, atol=1e-14)
        checked += 1
    assert checked > 300
    # The firmware formula as written for the driving quadrant without friction.
    plain = BASE.replace(gear_efficiency=0.8)
    u, w_rel = 0.3, 4.0
    v = 2.2 * u / (N * 0.0111 * 0.8) + 0.0111 * N * w_rel
    assert torque_to_duty(plain, N, (u, u), (w_rel, w_rel))[0] == pytest.approx(v / 12, rel=1e-15)


def test_firmware_conversion_clips():
    d = torque_to_duty(BASE, N, (50.0, -50.0), (0.0, 0.0))
    assert np.array_equal(d, [1.0, -1.0])


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"resistance": 0.0}, "MotorParams.resistance = 0.0: must be a finite value > 0"),
        ({"gear_efficiency": 1.2}, "MotorParams.gear_efficiency = 1.2: must lie in (0, 1]"),
        ({"inductance": -1e-3}, "MotorParams.inductance = -0.001: must be a finite value >= 0"),
        (
            {"current_limit": math.nan},
            "MotorParams.current_limit = nan: must be a value > 0 A (inf: no limit)",
        ),
        ({"deadband_voltage": 12.0}, "MotorParams.deadband_voltage = 12.0: must lie in [0, 12)"),
        ({"supply_resistance": 1.1}, "MotorParams.supply_resistance = 1.1: must lie in [0, 1.1)"),
        ({"torque_constant": "0.01"}, "MotorParams.torque_constant = '0.01': must be a real"),
        (
            {"coulomb_speed": math.inf},
            "MotorParams.coulomb_speed = inf: must be a finite value > 0",
        ),
    ],
)
def test_validation(change, message):
    with pytest.raises(ParameterError, match=re.escape(message)):
        BASE.replace(**change)
    with pytest.raises(ParameterError, match="no field"):
        BASE.replace(resistence=1.0)
    assert BASE.replace(current_limit=math.inf).current_limit == math.inf


def test_battery_energy_goes_to_losses_and_robot_energy():
    """Motors with inductance driving the robot with rotors on a slope, integrated
    together (RK4, 10-state plus energy integrals): the battery's energy equals the
    motor and gear losses, the robot's friction, the magnetic energy and the robot's
    energy change (model.energy, rotor kinetic energy included)."""
    robot = RobotParams.reference().replace(rotor_inertia=1.5e-6, gear_ratio=N)
    P = robot.to_array()
    motor = FULL.replace(inductance=2e-3, current_limit=2.5)
    Mp = motor.to_array()
    slope = math.radians(8.0)
    k = robot.b / robot.r
    duty = (0.6, -0.2)

    def f(x):
        s = tuple(x[:8])
        w_r, w_l = kernels.shaft_speeds(N, k, s[3], s[4], s[5])
        u_r, u_l, i_r, i_l, di_r, di_l, v_bus, v_r, v_l = kernels.drive(
            Mp, N, duty[0], duty[1], w_r, w_l, x[8], x[9]
        )
        ds = kernels.deriv8(P, slope, s, u_r, u_l, 0.0, 0.0, 0.0)
        i_bus = (v_r * i_r + v_l * i_l) / v_bus
        losses = motor.supply_resistance * i_bus**2
        for i, w, u in ((i_r, w_r, u_r), (i_l, w_l, u_l)):
            losses += motor.resistance * i * i
            losses += (motor.back_emf_constant - motor.torque_constant) * i * w
            losses += motor.coulomb_friction * math.tanh(w / motor.coulomb_speed) * w
            losses += kernels.gear_input_torque(Mp, i, w) * w - u * w / N
        _, robot_friction = model.power_balance(robot, np.array(s), (u_r, u_l), slope=slope)
        return np.array([*ds, di_r, di_l, motor.supply_voltage * i_bus, losses + robot_friction])

    x = np.zeros(12)
    x[:6] = (0.0, 0.15, 0.3, 0.0, 0.0, 0.0)
    e0 = model.energy(robot, x[:8], slope=slope)
    h = 1e-4
    for _ in range(3000):
        k1 = f(x)
        k2 = f(x + 0.5 * h * k1)
        k3 = f(x + 0.5 * h * k2)
        k4 = f(x + h * k3)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    magnetic = 0.5 * motor.inductance * (x[8] ** 2 + x[9] ** 2)
    gained = model.energy(robot, x[:8], slope=slope) - e0 + magnetic
    assert abs(x[8]) > 0.3 and abs(x[3]) > 1.0  # the motors really drove the robot
    assert x[10] > 1.0  # joules from the battery (2.4 J; 2.0 J of them lost)
    # Residual 1e-6 J: RK4 error, second order here because the gear efficiency switches
    # with the power direction (measured: 9.9e-7 J at h = 1e-4 s, 2.4e-7 J at 5e-5 s).
    assert abs(x[10] - x[11] - gained) < 1e-6 * x[10]
