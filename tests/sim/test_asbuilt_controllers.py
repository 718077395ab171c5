"""The controllers' nominal model with rotor inertia (m12c != 0, docs/rotor.md section 4):
NDO, DSC and the LQR linearisation carry the constant coupling; at J_m = 0 nothing
changes (the reproduction and export tests check that bit for bit)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mwip.codegen.exact import export_c
from mwip.control import DSCNDO, LQR
from mwip.control.lqr import linearize
from mwip.control.ndo import sigma2
from mwip.plant._kernels import I_M12C
from mwip.plant.model import mass_matrix
from mwip.plant.params import RobotParams
from mwip.sim.loop import simulate
from mwip.sim.scenario import Pulse, Scenario, SensorModel

ROTOR = RobotParams.reference().replace(rotor_inertia=3e-6, gear_ratio=30.0, Dw=0.0, Db=0.0)
TAU = (0.02, -0.02, 0.01)


def test_rotor_robot_has_a_large_coupling():
    assert ROTOR.m12c < 0 and abs(ROTOR.m12c) > 0.1 * ROTOR.m12


def test_sigma2_with_rotors_is_the_sup_of_the_mass_matrix_norm():
    grid = np.linspace(-math.pi, math.pi, 20001)
    numeric = max(np.linalg.norm(mass_matrix(ROTOR, th), 2) for th in grid)
    assert sigma2(ROTOR) == pytest.approx(numeric, rel=1e-9)


def test_ndo_estimate_is_the_external_torque_with_rotors():
    """Plant = nominal (rotors, no friction), ideal sensors, a constant external torque
    whose psi and theta rows cancel: the lumped disturbance IS the external torque, and
    the estimate converges to it (in steady state the mass matrix drops out, so this
    checks the kernels run consistently with rotors, not the m12c term itself)."""
    sc = Scenario(params=ROTOR, duration=15.0, sensors=SensorModel.ideal(),
                  disturbance=(Pulse(0.0, 100.0, TAU),), torque_limit=math.inf)  # fmt: skip
    r = simulate(DSCNDO(ROTOR), sc)
    assert r.success
    est = np.array([r.signals[f"tau_hat_{i}"][-1] for i in (1, 2, 3)])
    np.testing.assert_allclose(est, TAU, rtol=1e-4, atol=1e-7)
    assert abs(r.theta[-1]) < 1e-4


def test_lqr_linearisation_uses_the_rotor_coupling():
    lin = linearize(ROTOR)
    lin0 = linearize(ROTOR.replace(rotor_inertia=0.0))
    assert not np.allclose(lin.A, lin0.A)
    LQR.design(ROTOR, discrete=True)  # designs without error


def test_both_export_forms_carry_the_rotor_coupling(tmp_path):
    """The exact form carries m12c bit for bit (tests/codegen/test_export.py), the fast form up to
    rounding (tests/firmware/test_firmware.py); both write the constant."""
    for form in ("exact", "fast"):
        _, source = export_c(DSCNDO(ROTOR), tmp_path / form, form=form)
        assert "M12C_HAT" in source.read_text()


def test_tracking_virtual_controls_are_the_papers_with_rotors_at_zero_references():
    """docs/drive.md: with theta_d = theta_d' = omega_d = alpha_d = 0 the tracking DSC's
    virtual controls are (26); with rotors both must use Mc12 = m12 cos + m12c."""
    from mwip.control import DriveDSCNDO
    from mwip.control import _kernels as k

    C = DriveDSCNDO(ROTOR).config
    for y in ([0.1, 0.5, -2.0, 0.3, 0.4], [-0.3, -1.0, 4.0, -0.2, 1.0]):
        y = np.array(y)
        drive = k._drive_virtual(C, y, 0.0, 0.0, 0.0, 0.0)
        paper = k._dsc_virtual(C, y)
        np.testing.assert_allclose(drive, paper, rtol=1e-14)
        # and the rotor term matters at this size: without it x4_bar differs by percent
        C0 = C.copy()
        C0[k.C_NOM + I_M12C] = 0.0
        assert abs(k._dsc_virtual(C0, y)[0] / paper[0] - 1.0) > 1e-2
