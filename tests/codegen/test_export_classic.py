"""C export of the classic controllers: the generated C99 against their numba steps.

Each classic controller (docs/controllers/) is designed for the paper's protocol, run in
closed loop over the protocol (10 s, case0 and, for the MPC, case2, whose pushes drive
it into the torque limit), and the run's measurements are replayed through the numba
step (``ClassicController.replay``) and through the C step compiled with the host's gcc
and driven by ctypes. Same inputs, so the differences are the codes' own.
"""

import ctypes
import math
import shutil
import subprocess
import sys
from functools import cache

import numpy as np
import pytest

import mwip
from mwip.codegen.classic import CLASSIC_KINDS, exports_classic, memory_fields
from mwip.codegen.exact import export_c
from mwip.control.catalog import CLASSIC_CONTROLLERS, EXPORTABLE_CONTROLLERS, REGISTRY
from mwip.errors import ParameterError
from mwip.sim.protocol import make_controller

GCC = shutil.which("gcc")
needs_gcc = pytest.mark.needs_tools("gcc")

#: The classic controllers that are numba controllers (poleplace is a StateFeedback).
NUMBA_CLASSIC = tuple(n for n in CLASSIC_CONTROLLERS if n != "poleplace")
# Float: float32 rounding (6e-8) of the inputs and constants, amplified by the laws' gains
# and carried by the memory from step to step (the integrators, the observers). Measured
# worst over the 10 s runs, as a fraction of each quantity's peak: PID 1.0e-5 (its
# tilt-error integral), ADRC 3.5e-6, LQG 2.1e-6, MPC 1.4e-6 (u_0), backstepping 2.0e-7,
# SMC 1.9e-7. A bound of 1e-4 leaves a margin of 10; an algorithm error (a wrong sign,
# index or constant) shows at the 1e-1 level.
FLOAT_RTOL = 1e-4


@cache
def _design_and_run(name: str, case: str):
    proto = mwip.paper_protocol()
    c = make_controller(name, mwip.CASES[case], proto)
    result = mwip.simulate(c, proto.scenario(mwip.CASES[case]))
    return c, result


def _library(controller, folder, precision: str, name: str = "ctl"):
    export_c(controller, folder, name=name, precision=precision)
    lib = folder / f"lib{name}.so"
    flags = ["-Wdouble-promotion", "-Wfloat-conversion"] if precision == "float" else []
    subprocess.run(
        [GCC, "-std=c99", "-O2", "-ffp-contract=off", "-Wall", "-Wextra", "-Wpedantic",
         "-Wshadow", "-Wconversion", "-Werror", *flags,
         "-shared", "-fPIC", str(folder / f"{name}.c"), "-o", str(lib), "-lm"],
        check=True, capture_output=True, text=True,
    )  # fmt: skip
    real = ctypes.c_double if precision == "double" else ctypes.c_float
    state = memory_fields(controller)

    class Mem(ctypes.Structure):
        _fields_ = [
            *[(f, real * n) if n > 1 else (f, real) for f, n in state],
            ("u_r_applied", real), ("u_l_applied", real), ("count", ctypes.c_uint32),
        ]  # fmt: skip

    dll = ctypes.CDLL(str(lib))
    for fn in ("reset", "step", "applied"):
        getattr(dll, f"{name}_{fn}").restype = None
    dll.ctl_applied.argtypes = [ctypes.POINTER(Mem), real, real]
    return dll, Mem, real, state


def _state(mem, state) -> list[float]:
    out: list[float] = []
    for f, n in state:
        v = getattr(mem, f)
        out += list(v) if n > 1 else [v]
    return out


def _replay_c(controller, measurement, precision, folder):
    """Torques and state of the C step over ``measurement`` (same inputs as the replay)."""
    dll, Mem, real, state = _library(controller, folder, precision)
    mem = Mem()
    n = len(measurement)
    width = sum(c for _, c in state)
    torque = np.empty((n, 2))
    memory = np.empty((n, width))
    y = (real * 5)()
    u = (real * 2)()
    for j, row in enumerate(measurement):
        y[:] = [float(v) for v in row]
        if j == 0:
            dll.ctl_reset(ctypes.byref(mem), y)
        dll.ctl_step(ctypes.byref(mem), ctypes.byref(mem), y, u, None)
        torque[j] = (u[0], u[1])
        memory[j] = _state(mem, state)
        dll.ctl_applied(ctypes.byref(mem), u[0], u[1])
    return torque, memory, width


def _cases(name):
    return ("case0", "case2") if name == "mpc" else ("case0",)


@needs_gcc
@pytest.mark.parametrize("name", NUMBA_CLASSIC)
def test_double_c_equals_the_numba_step_bit_for_bit(name, tmp_path):
    for case in _cases(name):
        controller, result = _design_and_run(name, case)
        py = controller.replay(result.measurement, full=True)
        torque, memory, width = _replay_c(controller, result.measurement, "double",
                                          tmp_path / case)  # fmt: skip
        np.testing.assert_array_equal(torque, py["torque"])
        np.testing.assert_array_equal(memory, py["memory"][:, :width])
        # the replay is the run: the loop got these torques
        np.testing.assert_array_equal(torque, result.torque)
        assert np.any(np.abs(torque) > 1e-3), "the run must exercise the law"


@needs_gcc
@pytest.mark.parametrize("name", NUMBA_CLASSIC)
def test_float_c_is_the_same_algorithm_within_the_bound(name, tmp_path):
    for case in _cases(name):
        controller, result = _design_and_run(name, case)
        py = controller.replay(result.measurement, full=True)
        torque, memory, width = _replay_c(controller, result.measurement, "float",
                                          tmp_path / case)  # fmt: skip
        ref = np.column_stack([py["torque"], py["memory"][:, :width]])
        got = np.column_stack([torque, memory])
        if name == "mpc":  # U beyond u_0 and the iteration count: the solver's own path
            ref, got = ref[:, :2], got[:, :2]
        scale = np.max(np.abs(ref), axis=0)
        scale = np.where(scale > 0.0, scale, 1.0)
        err = float(np.max(np.abs(got - ref) / scale))
        assert err < FLOAT_RTOL, f"{name} {case}: float off by {err:.3g} of the peak"


@needs_gcc
@pytest.mark.parametrize("precision", ["double", "float"])
def test_mpc_c_meets_the_torque_limit_exactly_where_it_is_active(precision, tmp_path):
    controller, result = _design_and_run("mpc", "case2")
    py = controller.replay(result.measurement, full=True)
    constrained = py["memory"][:, 0] > 0.0
    assert constrained.sum() >= 5, "case2's pushes must drive the MPC into its limit"
    torque, memory, _ = _replay_c(controller, result.measurement, precision, tmp_path)
    limit = controller.torque_limit
    assert np.max(np.abs(torque)) <= limit
    at_limit = np.abs(torque) == limit  # exactly the limit, not a rounding below it
    assert at_limit[constrained].any()
    # where the QP was solved, the C solution was certified optimal (KKT) as often as the
    # numba one (double: the same steps)
    if precision == "double":
        np.testing.assert_array_equal(memory[:, 1], py["memory"][:, 1])


def test_every_classic_controller_exports_and_fast_is_refused(tmp_path):
    assert set(NUMBA_CLASSIC) == {
        n for n in CLASSIC_CONTROLLERS if exports_classic(make_controller(
            n, mwip.CASES["case0"], mwip.paper_protocol()))
    }  # fmt: skip
    assert set(EXPORTABLE_CONTROLLERS) == set(REGISTRY)
    assert len(set(CLASSIC_KINDS.values())) == len(CLASSIC_KINDS)
    assert min(CLASSIC_KINDS.values()) > 4  # apart from mwip.control._kernels' kinds
    c = make_controller("pid", mwip.CASES["case0"], mwip.paper_protocol())
    with pytest.raises(ParameterError, match=r"'pid'.*no separate fast form.*form='exact'"):
        export_c(c, tmp_path, form="fast")
    assert not list(tmp_path.iterdir())
    paths = export_c(c, tmp_path, name="pid_ctl")
    header = paths[0].read_text()
    assert "#define PID_CTL_KIND 16" in header
    assert "pid_ctl_real tilt_error_integral;" in header
    source = paths[1].read_text()
    assert f"static const real KI = {float(c.params[3])!r};" in source
    assert math.isclose(float(c.params[3]), c.design["ki_Nm_per_rad_s"])


def _cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "mwip", *args], capture_output=True,
                          text=True, cwd=cwd, timeout=300, check=False)  # fmt: skip


def test_cli_exports_a_classic_controller_and_refuses_fast(tmp_path):
    out = _cli("export-c", "--controller", "mpc", "--out", str(tmp_path), "--float")
    assert out.returncode == 0, out.stderr
    header = (tmp_path / "mwip_ctrl.h").read_text()
    assert "typedef float mwip_ctrl_real;" in header
    assert f"#define MWIP_CTRL_KIND {CLASSIC_KINDS['mpc_step']}" in header
    assert "mwip_ctrl_real U[10];" in header  # the reference robot's horizon: 5 periods
    fast = _cli("export-c", "--controller", "smc", "--out", str(tmp_path / "f"), "--fast")
    assert fast.returncode == 2
    assert fast.stderr.strip().splitlines() == [
        "mwip export-c: error: form = 'fast': controller 'smc' is a classic controller, which "
        "has no separate fast form (mwip.codegen.classic); allowed: form='exact' (the "
        "default; without --fast)"
    ]
    assert not (tmp_path / "f").exists()
    helptext = _cli("export-c", "--help").stdout
    assert all(n in " ".join(helptext.split()) for n in EXPORTABLE_CONTROLLERS)
