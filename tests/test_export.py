"""C export: the generated C99 code against the Python kernel, sample by sample.

Each built-in controller kind is exported, compiled with gcc into a shared library and
driven through ctypes with the measurements and applied torques of a closed-loop
simulation, alongside the Python kernel (``reset``/``step``/``applied``). Both are fed the
same inputs (an open-loop replay), so differences are the codes' own round-off.
"""

import ctypes
import math
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import mwip
from mwip.control import DSC, DSCNDO, LQR, NDO, ZeroController
from mwip.control import _kernels as k
from mwip.export import export_c

GCC = shutil.which("gcc")
needs_gcc = pytest.mark.skipif(GCC is None, reason="gcc is not on PATH")

# Double: the same operations in the same order; only libm may differ (by an ulp).
DOUBLE_RTOL = 1e-12
# Float: float32 rounding (6e-8) amplified by the step's cancellations (x4_bar - x4d over
# T11, 35^2 gains, z + X^-1 q' in the NDO); measured worst 2.2e-5 of a quantity's peak over
# the run (the observer estimate of LQR+NDO, chattering at the torque limit), so 1e-4
# leaves a margin of 4 while any algorithm error shows at the percent level.
FLOAT_RTOL = 1e-4

_NOMINAL = mwip.RobotParams.reference().replace(mb=1.8, l=0.095, Iyy=4.6e-3)

# name -> (controller factory, scenario overrides). The runs push the robot and, for the
# last one, clip the torque in the plant below the controller's own limit, so that the
# applied torque reported back differs from the command.
CONTROLLERS = {
    "zero": (ZeroController, {}),
    "lqr-paper": (LQR.paper, {}),
    "lqr-design": (LQR.design, {}),
    "dsc": (DSC, {}),
    "dscndo": (DSCNDO, {}),
    "lqr-paper+ndo": (lambda: NDO.paper().wrap(LQR.paper()), {}),
    "dscndo-nominal": (
        lambda: DSCNDO(_NOMINAL, sampling_period=0.004, torque_limit=0.8),
        {"torque_limit": 0.2},
    ),
}


def _closed_loop(controller, **changes):
    scenario = mwip.Scenario(
        duration=2.5,
        sampling_period=controller.sampling_period,
        initial_state=(0.0, 0.12, 0.05, 0.0, 0.0, 0.3),
        torque_limit=controller.torque_limit,
        disturbance=[mwip.Pulse(1.0, 1.1, (0.05, 0.3, 0.05))],
        seed=3,
    ).replace(**changes)
    return mwip.simulate(controller, scenario)


def _run_for(key):
    factory, changes = CONTROLLERS[key]
    controller = factory()
    # The zero controller falls within 0.4 s: drive it with a DSCNDO run's samples.
    source = DSCNDO() if key == "zero" else controller
    return controller, _closed_loop(source, **changes)


def _library(controller, folder: Path, precision: str, name: str = "ctl"):
    export_c(controller, folder, name=name, precision=precision)
    lib = folder / f"lib{name}.so"
    subprocess.run(
        [GCC, "-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-shared", "-fPIC",
         str(folder / f"{name}.c"), "-o", str(lib), "-lm"],
        check=True, capture_output=True, text=True,
    )  # fmt: skip
    real = ctypes.c_double if precision == "double" else ctypes.c_float

    class Mem(ctypes.Structure):
        _fields_ = [
            ("u_r_applied", real), ("u_l_applied", real), ("z", real * 3),
            ("x4d", real), ("x5d", real), ("prev_y", real * 5), ("count", ctypes.c_uint32),
        ]  # fmt: skip

    dll = ctypes.CDLL(str(lib))
    for fn in ("reset", "step", "applied"):
        getattr(dll, f"{name}_{fn}").restype = None
    dll.ctl_applied.argtypes = [ctypes.POINTER(Mem), real, real]
    return dll, Mem, real


def _as_array(mem) -> np.ndarray:
    """The C struct in the kernel's memory layout (M_UR, M_UL, M_Z, ...)."""
    out = np.empty(k.M_SIZE)
    out[k.M_UR] = mem.u_r_applied
    out[k.M_UL] = mem.u_l_applied
    out[k.M_Z : k.M_Z + 3] = list(mem.z)
    out[k.M_X4D] = mem.x4d
    out[k.M_X5D] = mem.x5d
    out[k.M_PREV : k.M_PREV + 5] = list(mem.prev_y)
    out[k.M_COUNT] = mem.count
    return out


def _replay(controller, result, precision, folder):
    """Torques, memories and signals of the Python kernel and the C code, per sample."""
    dll, Mem, real = _library(controller, folder, precision)
    ys = result.measurement
    applied = result.torque
    n = len(ys)
    py = {"torque": np.empty((n, 2)), "mem": np.empty((n, k.M_SIZE)), "sig": np.empty((n, 15))}
    c = {key: np.empty_like(v) for key, v in py.items()}

    mem = controller.reset(ys[0])
    cmem = Mem()
    y_c = (real * 5)(*ys[0])
    dll.ctl_reset(ctypes.byref(cmem), y_c)
    reset_py, reset_c = np.array(mem), _as_array(cmem)
    torque_c = (real * 2)()
    sig_c = (real * k.N_SIGNALS)()
    for i in range(n):
        # All 15 kernel signals (the controller's signals() returns only its named ones).
        k.ctrl_step(controller.config, mem, ys[i], np.empty(k.M_SIZE), py["sig"][i])
        torque, mem = controller.step(mem, ys[i])
        mem = controller.applied(mem, applied[i])
        py["torque"][i] = torque
        py["mem"][i] = mem

        y_c = (real * 5)(*ys[i])
        # in == out: the documented in-place use.
        dll.ctl_step(ctypes.byref(cmem), ctypes.byref(cmem), y_c, torque_c, sig_c)
        dll.ctl_applied(ctypes.byref(cmem), applied[i, 0], applied[i, 1])
        c["torque"][i] = list(torque_c)
        c["mem"][i] = _as_array(cmem)
        c["sig"][i] = list(sig_c)
    return py, c, (reset_py, reset_c)


def _rel_error(c: np.ndarray, py: np.ndarray) -> float:
    """max |c - py| over the run, per column relative to the column's peak |py|."""
    scale = np.max(np.abs(py), axis=0)
    err = np.max(np.abs(c - py), axis=0)
    zero = scale == 0.0
    assert np.all(err[zero] == 0.0), "a quantity that is exactly 0 in Python is not in C"
    return float(np.max(err[~zero] / scale[~zero], initial=0.0))


@needs_gcc
@pytest.mark.parametrize("precision", ["double", "float"])
@pytest.mark.parametrize("key", list(CONTROLLERS))
def test_c_code_matches_python_kernel(key, precision, tmp_path):
    controller, result = _run_for(key)
    n = len(result.measurement)
    assert n >= 500, result.message
    py, c, (reset_py, reset_c) = _replay(controller, result, precision, tmp_path)

    # The Python replay is the simulated loop itself: clipped to the plant's limit, its
    # torque is the applied torque of the run.
    limit = result.scenario.torque_limit
    if key != "zero":
        assert np.array_equal(np.clip(py["torque"], -limit, limit), result.torque)
    if key == "dscndo-nominal":  # the plant clipped the command: applied() mattered
        assert np.sum(np.abs(py["torque"]) > limit) >= 5

    rtol = DOUBLE_RTOL if precision == "double" else FLOAT_RTOL
    assert _rel_error(reset_c[None, :], reset_py[None, :]) <= rtol
    assert _rel_error(c["torque"], py["torque"]) <= rtol
    assert _rel_error(c["mem"], py["mem"]) <= rtol
    assert np.array_equal(c["mem"][:, k.M_COUNT], np.arange(1, n + 1))
    # Signals: the same ones are NaN (absent), the others agree.
    assert np.array_equal(np.isnan(c["sig"]), np.isnan(py["sig"]))
    present = ~np.isnan(py["sig"][0])
    assert _rel_error(c["sig"][:, present], py["sig"][:, present]) <= rtol
    if precision == "double":
        # Not vacuous: the runs exercise the saturation and (where present) the observer.
        assert np.max(np.abs(py["torque"])) > 0.0 or key == "zero"
        if controller.uses_ndo:
            assert np.max(np.abs(py["mem"][:, k.M_Z : k.M_Z + 3])) > 1e-3


class _CInTheLoop:
    """The compiled C controller behind the simulator's Python controller interface."""

    def __init__(self, dll, Mem, real):
        self.dll, self.Mem, self.real = dll, Mem, real

    def reset(self, y0):
        mem = self.Mem()
        self.dll.ctl_reset(ctypes.byref(mem), (self.real * 5)(*y0))
        return mem

    def step(self, memory, y):
        out = self.Mem()
        torque = (self.real * 2)()
        self.dll.ctl_step(ctypes.byref(memory), ctypes.byref(out), (self.real * 5)(*y), torque,
                          None)  # fmt: skip
        return np.array(list(torque)), out

    def applied(self, memory, torque):
        out = self.Mem.from_buffer_copy(memory)
        self.dll.ctl_applied(ctypes.byref(out), float(torque[0]), float(torque[1]))
        return out


@needs_gcc
def test_c_controller_in_the_closed_loop_gives_the_same_run(tmp_path):
    """C in the loop (double) flies the same trajectory as the compiled Python loop."""
    controller, reference = _run_for("dscndo-nominal")
    c_run = mwip.simulate(_CInTheLoop(*_library(controller, tmp_path, "double")),
                          reference.scenario)  # fmt: skip
    assert c_run.status == reference.status == "completed"
    scale = np.max(np.abs(reference.state), axis=0)
    assert np.max(np.abs(c_run.state - reference.state) / scale) <= 1e-9
    assert np.max(np.abs(c_run.torque - reference.torque)) <= 1e-9  # N m


@needs_gcc
def test_exports_compile_pedantic_and_link_together(tmp_path):
    """Every kind, both precisions, one program: no warnings, no clashing symbols."""
    sources = []
    for i, key in enumerate(CONTROLLERS):
        controller = CONTROLLERS[key][0]()
        for precision in ("double", "float"):
            name = f"ctl{i}_{precision}"
            _, source = export_c(controller, tmp_path, name=name, precision=precision)
            flags = ["-Wdouble-promotion", "-Wfloat-conversion"] if precision == "float" else []
            out = subprocess.run(
                [GCC, "-std=c99", "-O2", "-Wall", "-Wextra", "-Wpedantic", "-Wshadow",
                 "-Wconversion", "-Werror", *flags, "-c", str(source), "-o",
                 str(source.with_suffix(".o"))],
                capture_output=True, text=True, check=False,
            )  # fmt: skip
            assert out.returncode == 0, out.stderr
            assert out.stderr == ""
            sources.append(source.with_suffix(".o"))
    lib = tmp_path / "liball.so"
    out = subprocess.run([GCC, "-shared", *map(str, sources), "-o", str(lib), "-lm"],
                         capture_output=True, text=True, check=False)  # fmt: skip
    assert out.returncode == 0, out.stderr
    assert len(sources) == 2 * len(CONTROLLERS)


@pytest.mark.skipif(shutil.which("arm-none-eabi-gcc") is None, reason="no arm-none-eabi-gcc")
def test_float_export_cross_compiles_for_cortex_m4f(tmp_path):
    _, source = export_c(DSCNDO(), tmp_path, precision="float")
    out = subprocess.run(
        ["arm-none-eabi-gcc", "-std=c99", "-O2", "-mcpu=cortex-m4", "-mthumb",
         "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard", "-Wall", "-Wextra", "-Wpedantic",
         "-Wdouble-promotion", "-Werror", "-c", str(source), "-o", str(tmp_path / "c.o")],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr


def test_only_the_exported_kind_has_code_and_constants_are_exact(tmp_path):
    lqr_h, lqr_c = (p.read_text() for p in export_c(LQR.paper(), tmp_path, name="lqr"))
    dsc_h, dsc_c = (p.read_text() for p in export_c(DSCNDO(), tmp_path, name="dscndo"))
    assert "dsc_law" not in lqr_c and "ndo_update" not in lqr_c and "M11_HAT" not in lqr_c
    assert "dsc_law" in dsc_c and "ndo_update" in dsc_c and "K_LINEAR" not in dsc_c
    assert "#define LQR_KIND 1" in lqr_h and "#define LQR_USES_NDO 0" in lqr_h
    assert "#define DSCNDO_KIND 2" in dsc_h and "#define DSCNDO_USES_NDO 1" in dsc_h
    # The printed gains appear in the gain table, in y's column order.
    row = re.search(r"\{([^{}]*)\}, /\* u_r \*/", lqr_c).group(1)
    assert [float(v) for v in row.split(",")] == [10.1196, 1.0584, 0.3844, 0.0, -0.3177]
    # Every constant round-trips: m11^ of the reference robot, exp(-Ts/T11).
    m11 = float(re.search(r"M11_HAT = ([^;]+);", dsc_c).group(1))
    assert m11 == mwip.RobotParams.reference().m11
    a4 = float(re.search(r"FILTER_A4 = ([^;]+);", dsc_c).group(1))
    assert a4 == math.exp(-0.005 / 0.015)
    assert "#define DSCNDO_SAMPLING_PERIOD 0.005" in dsc_h
    _, f_c = (p.read_text() for p in export_c(DSCNDO(), tmp_path, name="f", precision="float"))
    assert "sinf(" in f_c and "sin(" not in f_c.replace("sinf(", "")
    assert float(re.search(r"M12_HAT = ([^;]+)f;", f_c).group(1)) == np.float32(0.006)


def test_export_errors(tmp_path):
    with pytest.raises(TypeError, match="built-in controller"):
        export_c(object(), tmp_path)
    with pytest.raises(ValueError, match="C identifier"):
        export_c(DSC(), tmp_path, name="2bad-name")
    with pytest.raises(ValueError, match="precision"):
        export_c(DSC(), tmp_path, precision="half")
    paths = export_c(DSC(), tmp_path / "new" / "robot.h")
    assert [p.name for p in paths] == ["robot.h", "robot.c"]
    with pytest.raises(FileExistsError, match="robot.h already exists"):
        export_c(DSC(), tmp_path / "new", name="robot")
    assert export_c(DSC(), tmp_path / "new", name="robot", overwrite=True) == paths


# --- CLI ---------------------------------------------------------------------------------

MWIP = [sys.executable, "-m", "mwip.cli"]


def _cli(*args, cwd=None):
    return subprocess.run([*MWIP, "export-c", *args], capture_output=True, text=True,
                          cwd=cwd, timeout=120, check=False)  # fmt: skip


def test_cli_export_writes_files_and_refuses_to_overwrite(tmp_path):
    out = _cli("--controller", "dscndo", "--out", str(tmp_path), "--name", "bot")
    assert out.returncode == 0, out.stderr
    header = tmp_path / "bot.h"
    assert header.exists() and (tmp_path / "bot.c").exists()
    assert "typedef double bot_real;" in header.read_text()
    assert f"wrote {header}" in out.stdout

    again = _cli("--controller", "dscndo", "--out", str(tmp_path), "--name", "bot")
    assert again.returncode == 2
    assert len(again.stderr.strip().splitlines()) == 1
    assert "bot.h already exists" in again.stderr and "--force" in again.stderr
    assert "Traceback" not in again.stderr

    forced = _cli("--controller", "lqr", "--out", str(tmp_path), "--name", "bot", "--float",
                  "--force")  # fmt: skip
    assert forced.returncode == 0, forced.stderr
    assert "typedef float bot_real;" in header.read_text()
    assert "#define BOT_KIND 1" in header.read_text()


def test_cli_unknown_controller_is_one_line(tmp_path):
    out = _cli("--controller", "pid", "--out", str(tmp_path))
    assert out.returncode == 2
    assert out.stderr.strip().splitlines() == [
        "mwip export-c: error: unknown controller 'pid'; choose one of: lqr-paper, lqr, dsc, dscndo"
    ]
    assert not list(tmp_path.iterdir())


def test_cli_uses_the_scenario_robot(tmp_path):
    root = Path(__file__).parents[1]
    out = _cli("--controller", "dsc", "--scenario", "scenarios/my_robot.toml", "--out",
               str(tmp_path), cwd=root)  # fmt: skip
    assert out.returncode == 0, out.stderr
    text = (tmp_path / "mwip_ctrl.h").read_text()
    # my_robot.toml: Ts 5 ms, limit 0.8 N m, nominal CoM height l = 0.09 m.
    assert "#define MWIP_CTRL_TORQUE_LIMIT 0.8" in text
    assert re.search(r"\bl 0\.09\b", text)
    assert "mb 2.2" in text


def test_export_c_fast_form_from_the_command_line(tmp_path):
    import subprocess
    import sys

    done = subprocess.run([sys.executable, "-m", "mwip.cli", "export-c", "--controller",
                           "dscndo", "--fast", "--out", str(tmp_path)], capture_output=True,
                          text=True, timeout=300)  # fmt: skip
    assert done.returncode == 0, done.stderr
    fast = (tmp_path / "mwip_ctrl.c").read_text()
    from mwip.control import DSCNDO
    from mwip.export import export_c

    export_c(DSCNDO(), tmp_path / "exact", name="mwip_ctrl")
    exact = (tmp_path / "exact" / "mwip_ctrl.c").read_text()
    assert fast != exact and "mwip_ctrl_step" in fast
