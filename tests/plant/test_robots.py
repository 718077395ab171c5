"""Preset robots as built: numbers traced to their sources (mwip.plant.robots)."""

from __future__ import annotations

import math
import subprocess
import sys

import pytest

from mwip.errors import ParameterError
from mwip.plant.robots import ROBOTS, get_robot


def test_pololu_gearmotor_reproduces_its_datasheet_points():
    """The derived motor gives back the product page's no-load speed and current and its
    stall current and torque (without the assumed supply resistance)."""
    p = get_robot("reference-gearmotor")
    motor = p.motor.replace(supply_resistance=0.0)
    N = p.params.gear_ratio
    assert N == 30.0
    # Stall: 5.5 A, 14 kg cm at the output.
    assert motor.supply_voltage / motor.resistance == pytest.approx(5.5, rel=1e-12)
    assert motor.stall_torque(N) == pytest.approx(14 * 9.80665 / 100, rel=1e-12)
    # No load at 330 rpm: the current that balances the friction is 0.2 A.
    w = 330 * N * 2 * math.pi / 60
    i = (motor.supply_voltage - motor.back_emf_constant * w) / motor.resistance
    assert i == pytest.approx(0.2, rel=1e-12)
    assert motor.torque_constant * i == pytest.approx(motor.coulomb_friction, rel=1e-12)
    assert 0.7 < motor.gear_efficiency < 0.8
    assert p.counts_per_wheel_rev == pytest.approx(1920, rel=1e-12)
    # The reflected rotor inertia dwarfs the wheel's: the reason rotors matter.
    assert p.params.rotor_inertia * N**2 > 10 * p.params.Iwa


def test_nxtway_matches_yamamoto_matrices():
    """Against the NXTway-GS document's E matrix and yaw inertia, written here from its
    symbols: E11 is ours exactly; our exact rotor energy differs from its relative-rate
    form by 2 Jm in E12 and E22 (docs/rotor.md); its yaw inertia omits 2 Iwd."""
    p = get_robot("nxtway-gs").params
    m, R, M, W, D, H = 0.03, 0.04, 0.6, 0.14, 0.04, 0.144
    L = H / 2
    Jw, Jm, n = m * R**2 / 2, 1e-5, 1.0
    Jpsi, Jphi = M * L**2 / 3, M * (W**2 + D**2) / 12
    E11 = (2 * m + M) * R**2 + 2 * Jw + 2 * n**2 * Jm
    E12 = M * L * R - 2 * n**2 * Jm
    E22 = M * L**2 + Jpsi + 2 * n**2 * Jm
    I_yaw = m * W**2 / 2 + Jphi + W**2 * (Jw + n**2 * Jm) / (2 * R**2)
    assert p.m11 == pytest.approx(E11, rel=1e-14)
    assert p.m12 + p.m12c == pytest.approx(E12 + 2 * Jm, rel=1e-14)
    assert p.m22 == pytest.approx(E22 - 2 * Jm, rel=1e-14)
    assert p.m33 == pytest.approx(I_yaw + 2 * p.Iwd, rel=1e-14)
    assert p.l == pytest.approx(0.072) and p.b == pytest.approx(0.07)
    assert p.Db == 0.0022 and p.Dw == 0.0
    motor = get_robot("nxtway-gs").motor
    assert (motor.resistance, motor.back_emf_constant, motor.torque_constant) == (
        6.69,
        0.468,
        0.317,
    )
    assert get_robot("nxtway-gs").counts_per_wheel_rev == pytest.approx(360, rel=1e-12)


def test_every_preset_states_sources_and_is_valid():
    for preset in ROBOTS.values():
        assert preset.sources and all(len(s) > 20 for s in preset.sources)
        assert preset.stall_torque > 0
    with pytest.raises(ParameterError, match="unknown robot 'segway'"):
        get_robot("segway")


def test_cases_command_lists_the_robots():
    out = subprocess.run([sys.executable, "-m", "mwip", "cases"], capture_output=True,
                         text=True, timeout=300, check=False)  # fmt: skip
    assert out.returncode == 0
    for name in ROBOTS:
        assert f"{name}: " in out.stdout
    assert "Yorihisa Yamamoto" in out.stdout and "Pololu" in out.stdout
