"""The robot-as-built variant of Table IV (mwip reproduce's table4_asbuilt)."""

from __future__ import annotations

import numpy as np

from mwip.control.motor_drive import VoltageDrive
from mwip.sim.protocol import asbuilt_protocol, paper_protocol
from mwip.studies.reproduce import run_asbuilt


def test_asbuilt_protocol_is_the_paper_protocol_on_the_preset():
    p = asbuilt_protocol()
    q = paper_protocol()
    assert p.pushes == q.pushes and p.seed == q.seed and p.duration == q.duration
    assert p.motor is not None and p.imu is not None and p.estimator.tilt == "kalman"
    assert p.rotor_inertia == 3e-6 and p.gear_ratio == 30.0
    assert p.sensors.encoder_on_motor_shaft and p.sensors.encoder_cpr == 64


def test_asbuilt_study_table():
    ab = run_asbuilt(asbuilt_protocol().replace(duration=2.0))
    assert len(ab.table.rows) == 9
    for (case, ctrl), res in ab.results.items():
        assert res.scenario.motor is not None and res.scenario.params.rotor_inertia == 3e-6
        f = ab.drive_limit(case, ctrl)
        assert 0.0 <= f <= 1.0
        assert np.all(np.isfinite(res.aux["duty_r"]))
    csv = ab.to_csv().splitlines()
    assert csv[0].startswith("case,controller,rms_tilt_deg") and "drive_limit_pct" in csv[0]
    assert len(csv) == 10
    md = ab.to_markdown()
    assert "at voltage or current limit" in md and md.count("\n") == 11
    assert isinstance(ab.protocol.motor_drive(object()), VoltageDrive)
