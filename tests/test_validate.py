"""The one validation helper: what it accepts, what it rejects, and that every owner of
user numbers uses it (same types accepted and refused, same error everywhere)."""

import math

import numpy as np
import pytest

from mwip import RobotParams, Scenario, SensorModel
from mwip._validate import real_number, whole_number
from mwip.control import NDO, DSCGains
from mwip.control import _kernels as k
from mwip.errors import MwipError, ParameterError

GOOD = [1, 1.5, np.float32(1.5), np.float64(2.0), np.int64(3), np.int8(2)]
BAD = [True, np.bool_(True), "1", None, 1 + 0j, [1.0]]


@pytest.mark.parametrize("value", GOOD, ids=repr)
def test_real_accepts_python_and_numpy_numbers(value):
    out = real_number("X", "f", value)
    assert type(out) is float and out == float(value)


@pytest.mark.parametrize("value", BAD, ids=repr)
def test_real_rejects_everything_else(value):
    with pytest.raises(ParameterError, match=r"X\.f = .*: must be a real number"):
        real_number("X", "f", value)


def test_bounds_and_messages():
    assert real_number("X", "f", 0.0, lo=0.0) == 0.0
    with pytest.raises(ParameterError, match=r"X\.f = 0\.0: must be a finite value > 0 s"):
        real_number("X", "f", 0.0, lo=0.0, lo_open=True, unit="s")
    with pytest.raises(ParameterError, match=r"must lie in \[0, 1\)"):
        real_number("X", "f", 1.0, lo=0.0, hi=1.0, hi_open=True)
    with pytest.raises(ParameterError, match="finite"):
        real_number("X", "f", math.nan)
    assert real_number("X", "f", math.inf, lo=0.0, finite=False) == math.inf
    with pytest.raises(ParameterError):
        real_number("X", "f", math.nan, lo=0.0, finite=False)


def test_whole_numbers():
    assert whole_number("X", "n", np.int64(4), minimum=1) == 4
    for bad in (True, 1.0, "2", -1):
        with pytest.raises(ParameterError, match=r"X\.n = .*: must be a whole number"):
            whole_number("X", "n", bad, minimum=0)


def test_parameter_errors_are_value_and_type_errors():
    err = ParameterError("x")
    assert isinstance(err, ValueError) and isinstance(err, TypeError)
    assert isinstance(err, MwipError)


OWNERS = [
    ("RobotParams.mb", lambda v: RobotParams.reference().replace(mb=v)),
    ("SensorModel.tilt_noise", lambda v: SensorModel(tilt_noise=v)),
    ("Scenario.duration", lambda v: Scenario(duration=v)),
    ("DSCGains.k11", lambda v: DSCGains(k11=v)),
    ("x_inv", lambda v: NDO(RobotParams.reference(), v)),
]


@pytest.mark.parametrize(("where", "build"), OWNERS, ids=[o[0] for o in OWNERS])
def test_every_owner_accepts_numpy_and_rejects_bool_the_same_way(where, build):
    build(np.float32(0.5))
    with pytest.raises(ParameterError, match=rf"{where} = True: must be a real number"):
        build(True)


@pytest.mark.parametrize(
    ("field", "value"),
    [("r", 1e-300), ("mb", 1e308), ("l", 1e308), ("g", 1e3), ("Dw", 1e9), ("Ixx", 1e6)],
)
def test_implausible_robots_are_refused_with_the_range(field, value):
    p = RobotParams.reference()
    kw = {field: value}
    if field == "Ixx":
        kw.update(Iyy=1e6, Izz=1e6)
    with pytest.raises(ParameterError, match=rf"RobotParams\.{field} = .*plausible range"):
        p.replace(**kw)


def test_plausible_extremes_give_finite_controllers():
    from mwip.control import DSCNDO, LQR

    tiny = RobotParams(
        mb=1e-3, mw=1e-4, r=1e-3, b=2e-3, l=2e-3, g=9.81, Ixx=2e-9, Iyy=2e-9, Izz=1e-9,
        Iwa=5e-11, Iwd=2.5e-11, Dw=0.0, Db=0.0,
    )  # fmt: skip
    for nominal in (tiny, RobotParams.reference()):
        assert np.all(np.isfinite(DSCNDO(nominal).config))
        assert np.all(np.isfinite(LQR.design(nominal).gain))


def test_kernel_signal_slots_match_the_names():
    for name in k.SIGNAL_NAMES:
        slot = "S_" + name.upper().replace("TAU_HAT_", "TAU").replace("U_D_", "UD_")
        slot = slot.replace("U_RAW_", "URAW_")
        assert getattr(k, slot) == k.SIGNAL_NAMES.index(name), name
    assert (k.G_K11, k.G_T12) == (k.C_GAIN, k.C_GAIN + 5)


def test_bounds_are_printed_exactly():
    """Short where that is exact (0, 0.5, 1e-06), the full repr where it is not."""
    with pytest.raises(ParameterError, match=r"X\.f = 1\.0: must be a finite value <= 1e-06$"):
        real_number("X", "f", 1.0, hi=1e-6)
    with pytest.raises(ParameterError, match=r"must lie in \[0, 0\.30000000000000004\) V$"):
        real_number("X", "f", 1.0, lo=0.0, hi=0.1 + 0.2, hi_open=True, unit="V")
    with pytest.raises(ParameterError, match=r"X\.n = 0: must be a whole number >= 1 and <= 9$"):
        whole_number("X", "n", 0, minimum=1, maximum=9)
