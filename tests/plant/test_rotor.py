"""Rotor inertia and gear ratio in RobotParams and the model (docs/rotor.md).

The physics is checked against the independent Kane derivation in
``tests/plant/test_model_symbolic.py`` and by the energy tests in ``tests/plant/test_energy.py``;
here: the derived constants by hand, and J_m = 0 giving the paper's model bit for bit.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from mwip.plant import model
from mwip.plant._kernels import I_JM, I_M12C, I_NG
from mwip.plant.params import PARAM_LAYOUT, RobotParams

REF = RobotParams.reference()


def test_rotor_constants_by_hand():
    p = REF.replace(rotor_inertia=2e-6, gear_ratio=30.0)
    k2 = (0.09 / 0.05) ** 2
    assert p.m11 - REF.m11 == pytest.approx(2 * 2e-6 * 900, rel=1e-12)
    assert p.m22 - REF.m22 == pytest.approx(2 * 2e-6 * 29**2, rel=1e-12)
    assert p.m33 - REF.m33 == pytest.approx(2 * 2e-6 * 900 * k2, rel=1e-12)
    assert p.m12c == pytest.approx(2 * 2e-6 * 30 * (1 - 30), rel=1e-15)
    assert p.m12 == REF.m12 and p.Ibl == REF.Ibl and p.Gb == REF.Gb
    # Direct drive: the rotor turns with the wheel, so it only adds wheel inertia.
    d = REF.replace(rotor_inertia=1e-4, gear_ratio=1.0)
    assert d.m12c == 0.0 and d.m22 == REF.m22
    assert d.m11 == pytest.approx(REF.m11 + 2e-4, rel=1e-15)


def test_layout_appends_rotor_fields():
    """The first 19 slots of the packed array are where they always were."""
    assert PARAM_LAYOUT[:19] == (
        "mb", "mw", "r", "b", "l", "g", "Ixx", "Iyy", "Izz", "Iwa", "Iwd", "Dw", "Db",
        "m11", "m12", "m22", "m33", "Ibl", "Gb",
    )  # fmt: skip
    assert PARAM_LAYOUT[19:] == ("rotor_inertia", "gear_ratio", "m12c")
    p = REF.replace(rotor_inertia=3e-6, gear_ratio=19.0)
    arr = p.to_array()
    assert arr[I_JM] == 3e-6 and arr[I_NG] == 19.0 and arr[I_M12C] == p.m12c


@pytest.mark.parametrize("gear_ratio", [1.0, 30.0, 0.25])
def test_zero_rotor_inertia_is_the_paper_model_bit_for_bit(gear_ratio):
    p = REF.replace(gear_ratio=gear_ratio)
    np.testing.assert_array_equal(p.to_array()[:19], REF.to_array()[:19])
    rng = np.random.default_rng(4)
    for slope in (0.0, math.radians(5.0)):
        for _ in range(20):
            s = rng.uniform(-2, 2, 8)
            u = rng.uniform(-1, 1, 2)
            tau = rng.uniform(-0.2, 0.2, 3)
            a = model.state_derivative(p, s, u, tau_ext=tau, slope=slope)
            b = model.state_derivative(REF, s, u, tau_ext=tau, slope=slope)
            assert np.array_equal(a, b)
            assert model.energy(p, s, slope=slope) == model.energy(REF, s, slope=slope)


def test_rotors_slow_the_fall_and_keep_mass_matrix_positive_definite():
    """Reflected rotor inertia resists the body's rotation relative to the wheels: with
    no torque the body falls more slowly; M stays positive definite at any tilt."""
    p = REF.replace(rotor_inertia=1.5e-6, gear_ratio=30.0)
    s = np.array([0.0, 0.2, 0.0, 0.0, 0.0, 0.0])
    th_dd_paper = model.state_derivative(REF, s, (0.0, 0.0))[4]
    th_dd_rotor = model.state_derivative(p, s, (0.0, 0.0))[4]
    assert 0.0 < th_dd_rotor < 0.8 * th_dd_paper
    for theta in np.linspace(-math.pi, math.pi, 13):
        assert np.all(np.linalg.eigvalsh(model.mass_matrix(p, theta)) > 0.0)


def test_rotor_fields_validated():
    with pytest.raises(ValueError, match=r"RobotParams.gear_ratio = 0.0: must be > 0"):
        REF.replace(gear_ratio=0.0)
    with pytest.raises(ValueError, match=r"RobotParams.rotor_inertia = -1e-06: must be >= 0"):
        REF.replace(rotor_inertia=-1e-6)
