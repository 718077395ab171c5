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
from mwip.codegen.exact import export_c
from mwip.control import DSC, DSCNDO, LQI, LQR, NDO, DriveDSCNDO, DriveGains, ZeroController
from mwip.control import _kernels as k
from mwip.errors import ParameterError
from mwip.plant._kernels import I_M12C
from mwip.plant.robots import get_robot
from mwip.sim.inputs import loop_inputs
from mwip.sim.profiles import CommandProfile

GCC = shutil.which("gcc")
needs_gcc = pytest.mark.needs_tools("gcc")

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


# The tracking controllers (docs/drive.md) over whole closed-loop runs with commands:
# a speed ramp 0 -> 0.5 m/s with a 1 rad/s turn and back to a stop; position hold on a
# 5 degree slope (uphill, then across) with a push; and designs on the "reference-
# gearmotor" robot, whose rotors couple psi and theta (m12c != 0), driven on that robot.
RAMP_TURN = CommandProfile.from_segments([
    ("hold", 0.5, None, None), ("ramp", 1.5, 0.5, 0.0), ("hold", 0.5, None, None),
    ("step", 1.5, 0.5, 1.0), ("ramp", 1.0, 0.0, 0.0), ("hold", 1.0, None, None),
])  # fmt: skip
_SLOPE = math.radians(5.0)
_ROTOR = get_robot("reference-gearmotor").params
DRIVE_AND_ROTOR = {
    "drive-ramp-turn": (DriveDSCNDO, {"command": RAMP_TURN}),
    "drive-slope-hold": (DriveDSCNDO, {"slope": _SLOPE}),
    "drive-slope-across": (
        DriveDSCNDO,
        {"slope": _SLOPE, "initial_state": (0.0, 0.05, math.pi / 2, 0.0, 0.0, 0.0)},
    ),
    "drive-no-lean-ff": (
        lambda: DriveDSCNDO(drive=DriveGains(lean_feedforward=False)),
        {"slope": _SLOPE, "command": RAMP_TURN},
    ),
    "lqi-ramp-turn": (LQI.design, {"command": RAMP_TURN}),
    "lqi-slope-hold": (LQI.design, {"slope": _SLOPE}),
    "drive-rotor": (lambda: DriveDSCNDO(_ROTOR), {"params": _ROTOR, "command": RAMP_TURN}),
    "dscndo-rotor": (lambda: DSCNDO(_ROTOR), {"params": _ROTOR}),
    "lqi-rotor": (lambda: LQI.design(_ROTOR), {"params": _ROTOR, "slope": _SLOPE}),
}
_TRACK_SECONDS = 7.0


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
    factory, changes = CONTROLLERS[key] if key in CONTROLLERS else DRIVE_AND_ROTOR[key]
    controller = factory()
    if key in DRIVE_AND_ROTOR:
        changes = {"duration": _TRACK_SECONDS, **changes}
    # The zero controller falls within 0.4 s: drive it with a DSCNDO run's samples.
    source = DSCNDO() if key == "zero" else controller
    return controller, _closed_loop(source, **changes)


def _library(controller, folder: Path, precision: str, name: str = "ctl"):
    export_c(controller, folder, name=name, precision=precision)
    tracking = controller.accepts_command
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
            ("x4d", real), ("x5d", real), ("prev_y", real * 5),
            *([(f, real) for f in _TRACK_FIELDS] if tracking else []),
            ("count", ctypes.c_uint32),
        ]  # fmt: skip

    dll = ctypes.CDLL(str(lib))
    for fn in ("reset", "step", "applied"):
        getattr(dll, f"{name}_{fn}").restype = None
    dll.ctl_applied.argtypes = [ctypes.POINTER(Mem), real, real]
    return dll, Mem, real


#: The tracking kinds' C memory fields and their kernel slots.
_TRACK_FIELDS = {"e_x": k.M_EPOS, "alpha_d": k.M_AREF, "theta_d": k.M_THF, "xi": k.M_XI}


def _as_array(mem) -> np.ndarray:
    """The C struct in the kernel's memory layout (M_UR, M_UL, M_Z, ...)."""
    tracking = hasattr(mem, "e_x")
    out = np.empty(k.M_SIZE_TRACK if tracking else k.M_SIZE)
    if tracking:
        for field, slot in _TRACK_FIELDS.items():
            out[slot] = getattr(mem, field)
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
    tracking = controller.accepts_command
    n_mem = controller.memory_size
    n_sig = k.N_SIGNALS_ALL if tracking else k.N_SIGNALS
    # The command the loop handed to the controller at each sample (zeros without one).
    command = loop_inputs(result.scenario).command[:n]
    py = {"torque": np.empty((n, 2)), "mem": np.empty((n, n_mem)), "sig": np.empty((n, n_sig))}
    c = {key: np.empty_like(v) for key, v in py.items()}

    mem = controller.reset(ys[0])
    cmem = Mem()
    y_c = (real * 5)(*ys[0])
    dll.ctl_reset(ctypes.byref(cmem), y_c)
    reset_py, reset_c = np.array(mem), _as_array(cmem)
    torque_c = (real * 2)()
    sig_c = (real * n_sig)()
    for i in range(n):
        # All kernel signals (the controller's signals() returns only its named ones).
        sig = np.empty(k.N_SIGNALS_ALL)
        k.ctrl_step(controller.config, mem, ys[i], np.empty(n_mem), sig, *command[i])
        py["sig"][i] = sig[:n_sig]
        torque, mem = controller.step(mem, ys[i], command[i] if tracking else None)
        mem = controller.applied(mem, applied[i])
        py["torque"][i] = torque
        py["mem"][i] = mem

        y_c = (real * 5)(*ys[i])
        # in == out: the documented in-place use.
        args = (real(command[i, 0]), real(command[i, 1])) if tracking else ()
        dll.ctl_step(ctypes.byref(cmem), ctypes.byref(cmem), y_c, *args, torque_c, sig_c)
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
@pytest.mark.parametrize("key", list(CONTROLLERS) + list(DRIVE_AND_ROTOR))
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
    if controller.accepts_command and precision == "float" and present[k.S_S12]:
        # S12 = alpha - alpha_d cancels two headings of up to 2 rad (the turn); its float
        # error is that of the headings (measured 1.8e-4 of S12's own 8e-3 rad peak, 7e-7
        # of the headings'), so it is measured against the headings' peak.
        err = np.max(np.abs(c["sig"][:, k.S_S12] - py["sig"][:, k.S_S12]))
        heading = max(np.max(np.abs(py["sig"][:, k.S_ALPHA_D])),
                      np.max(np.abs(result.measurement[:, 3])))  # fmt: skip
        assert err / heading <= rtol
        present[k.S_S12] = False
    assert _rel_error(c["sig"][:, present], py["sig"][:, present]) <= rtol
    if precision == "double":
        # Not vacuous: the runs exercise the saturation and (where present) the observer.
        assert np.max(np.abs(py["torque"])) > 0.0 or key == "zero"
        if controller.uses_ndo:
            assert np.max(np.abs(py["mem"][:, k.M_Z : k.M_Z + 3])) > 1e-3
    if precision == "double" and key in DRIVE_AND_ROTOR:
        # Bit for bit: the same operations in the same order, the same libm.
        assert np.array_equal(c["torque"], py["torque"])
        assert np.array_equal(c["mem"], py["mem"])
        assert np.array_equal(c["sig"], py["sig"], equal_nan=True)
        assert result.status == "completed", result.message
        _assert_exercised(key, controller, py["sig"])


def _assert_exercised(key, controller, sig):
    """The tracking runs use what they are meant to test: the command (speed, turn),
    the slope's lean and the rotors' coupling."""
    if "ramp-turn" in key or key == "drive-rotor":
        assert np.max(np.abs(sig[:, k.S_ALPHA_D])) > 2.0  # rad: turned
        assert np.max(np.abs(sig[:, k.S_POS_ERR])) > 1e-3  # m: tracked a moving reference
    if controller.config[k.C_KIND] == k.KIND_DRIVE and "slope" in key:
        assert np.max(np.abs(sig[:, k.S_THETA_FF])) > 0.05  # rad: leaned against the slope
    if key == "drive-no-lean-ff":
        assert np.all(sig[:, k.S_THETA_FF] == 0.0)
    if "rotor" in key:
        assert controller.config[k.C_NOM + I_M12C] < -1e-3


class _CInTheLoop:
    """The compiled C controller behind the simulator's Python controller interface."""

    def __init__(self, dll, Mem, real):
        self.dll, self.Mem, self.real = dll, Mem, real

    def reset(self, y0):
        mem = self.Mem()
        self.dll.ctl_reset(ctypes.byref(mem), (self.real * 5)(*y0))
        return mem

    def step(self, memory, y, command=None):
        out = self.Mem()
        torque = (self.real * 2)()
        cmd = () if command is None else (self.real(command[0]), self.real(command[1]))
        self.dll.ctl_step(ctypes.byref(memory), ctypes.byref(out), (self.real * 5)(*y), *cmd,
                          torque, None)  # fmt: skip
        return np.array(list(torque)), out

    def applied(self, memory, torque):
        out = self.Mem.from_buffer_copy(memory)
        self.dll.ctl_applied(ctypes.byref(out), float(torque[0]), float(torque[1]))
        return out


class _CTrackingInTheLoop(_CInTheLoop):
    accepts_command = True  # the loop hands it the command (v_d, omega_d)


@needs_gcc
@pytest.mark.parametrize("key", ["dscndo-nominal", "drive-rotor", "lqi-ramp-turn"])
def test_c_controller_in_the_closed_loop_gives_the_same_run(key, tmp_path):
    """C in the loop (double) flies the same trajectory as the compiled Python loop."""
    controller, reference = _run_for(key)
    loop = _CTrackingInTheLoop if controller.accepts_command else _CInTheLoop
    c_run = mwip.simulate(loop(*_library(controller, tmp_path, "double")),
                          reference.scenario)  # fmt: skip
    assert c_run.status == reference.status == "completed"
    scale = np.max(np.abs(reference.state), axis=0)
    assert np.max(np.abs(c_run.state - reference.state) / scale) <= 1e-9
    assert np.max(np.abs(c_run.torque - reference.torque)) <= 1e-9  # N m


@needs_gcc
def test_exports_compile_pedantic_and_link_together(tmp_path):
    """Every kind, both precisions, one program: no warnings, no clashing symbols."""
    sources = []
    kinds = {**CONTROLLERS, **DRIVE_AND_ROTOR}
    for i, key in enumerate(kinds):
        controller = kinds[key][0]()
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
    assert len(sources) == 2 * len(kinds)


@pytest.mark.needs_tools("arm-none-eabi-gcc")
@pytest.mark.parametrize("factory", [DSCNDO, DriveDSCNDO, LQI.design])
def test_float_export_cross_compiles_for_cortex_m4f(factory, tmp_path):
    _, source = export_c(factory(), tmp_path, precision="float")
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


def test_tracking_export_takes_the_command_and_carries_the_rotors(tmp_path):
    drv_h, drv_c = (p.read_text() for p in export_c(DriveDSCNDO(), tmp_path, name="drv"))
    assert "#define DRV_KIND 3" in drv_h and "#define DRV_TAKES_COMMAND 1" in drv_h
    assert "#define DRV_N_SIGNALS 19" in drv_h and "DRV_SIG_THETA_FF = 18" in drv_h
    assert re.search(r"const drv_real y\[5\],\s+drv_real v_d, drv_real omega_d, "
                     r"drv_real torque\[2\],", drv_h)  # fmt: skip
    assert "drive_law" in drv_c and "asin(" in drv_c and "K_LINEAR" not in drv_c
    a_th = float(re.search(r"FILTER_ATH = ([^;]+);", drv_c).group(1))
    assert a_th == math.exp(-0.005 / DriveGains().T_theta)
    # The paper's kinds keep their API: no command, 15 signals.
    dsc_h = export_c(DSCNDO(), tmp_path, name="dscndo")[0].read_text()
    assert "TAKES_COMMAND" not in dsc_h and "#define DSCNDO_N_SIGNALS 15" in dsc_h
    assert "const dscndo_real y[5], dscndo_real torque[2]," in dsc_h

    lqi = LQI.design()
    lqi_h, lqi_c = (p.read_text() for p in export_c(lqi, tmp_path, name="lqi"))
    assert "#define LQI_KIND 4" in lqi_h and "#define LQI_USES_NDO 0" in lqi_h
    row = re.search(r"\{([^{}]*)\}, /\* u_l \*/", lqi_c).group(1)
    assert [float(v) for v in row.split(",")] == list(lqi.K[1])
    assert "dsc_inner" not in lqi_c and "drive_law" not in lqi_c

    # Rotor coupling: m12c^ is a constant of the exact form, with (33)'s general yaw term.
    rot_c = export_c(DSCNDO(_ROTOR), tmp_path, name="rot")[1].read_text()
    assert float(re.search(r"M12C_HAT = ([^;]+);", rot_c).group(1)) == _ROTOR.m12c
    assert rot_c.count("+ M12C_HAT") == 4  # NDO's M, (26), (33) and the compensation (23)
    assert "(Mc12 * IBL_HAT * s * c - M22_HAT * Ms12) * x5 * x5" in rot_c
    assert "rotor_inertia 3e-06, gear_ratio 30.0" in rot_c
    plain_c = export_c(DSCNDO(), tmp_path, name="plain")[1].read_text()
    assert "M12C_HAT" not in plain_c and "rotor_inertia" not in plain_c

    # The fast form does not know the tracking kinds; it carries the rotor coupling
    # (tests/firmware/test_firmware.py compares it with the kernel step by step).
    for controller in (DriveDSCNDO(), lqi):
        with pytest.raises(ParameterError, match="form = 'fast'.*tracks a command"):
            export_c(controller, tmp_path / "fast", form="fast")
    assert not (tmp_path / "fast").exists()
    fast_c = export_c(DSCNDO(_ROTOR), tmp_path / "fast", form="fast")[1].read_text()
    assert float(re.search(r"M12C_HAT = ([^;]+);", fast_c).group(1)) == _ROTOR.m12c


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

MWIP = [sys.executable, "-m", "mwip"]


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
    from mwip.control.catalog import ALL_CONTROLLERS

    out = _cli("--controller", "nope", "--out", str(tmp_path))
    assert out.returncode == 2
    assert out.stderr.strip().splitlines() == [
        "mwip export-c: error: --controller nope: unknown controller 'nope'; choose from: "
        f"{', '.join(ALL_CONTROLLERS)}, or give MODULE:ATTR naming a controller object, a "
        "factory(params, protocol) or a class called so"
    ]
    assert not list(tmp_path.iterdir())


def test_cli_exports_the_tracking_controllers(tmp_path):
    from mwip.sim.protocol import make_controller

    out = _cli("--controller", "dscndo-drive", "--out", str(tmp_path), "--name", "drv")
    assert out.returncode == 0, out.stderr
    assert "dscndo-drive for" in out.stdout
    header = (tmp_path / "drv.h").read_text()
    assert "#define DRV_KIND 3" in header and "#define DRV_TAKES_COMMAND 1" in header
    # The same code as export_c of the catalogue's design on the paper protocol's robot.
    own = make_controller("dscndo-drive", mwip.CASES["case0"], mwip.paper_protocol())
    export_c(own, tmp_path / "py", name="drv")
    for ext in (".h", ".c"):
        assert (tmp_path / f"drv{ext}").read_text() == (tmp_path / "py" / f"drv{ext}").read_text()

    lqi = _cli("--controller", "lqi", "--out", str(tmp_path), "--name", "lqi", "--float")
    assert lqi.returncode == 0, lqi.stderr
    assert "#define LQI_KIND 4" in (tmp_path / "lqi.h").read_text()

    fast = _cli("--controller", "lqi", "--fast", "--out", str(tmp_path / "fast"))
    assert fast.returncode == 2
    assert len(fast.stderr.strip().splitlines()) == 1 and "exact form" in fast.stderr
    assert not (tmp_path / "fast").exists()


def test_cli_uses_the_scenario_robot(tmp_path):
    root = Path(__file__).parents[2]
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

    done = subprocess.run([sys.executable, "-m", "mwip", "export-c", "--controller",
                           "dscndo", "--fast", "--out", str(tmp_path)], capture_output=True,
                          text=True, timeout=300)  # fmt: skip
    assert done.returncode == 0, done.stderr
    fast = (tmp_path / "mwip_ctrl.c").read_text()
    from mwip.codegen.exact import export_c
    from mwip.control import DSCNDO

    export_c(DSCNDO(), tmp_path / "exact", name="mwip_ctrl")
    exact = (tmp_path / "exact" / "mwip_ctrl.c").read_text()
    assert fast != exact and "mwip_ctrl_step" in fast
