"""Processor-in-the-loop on emulated chips (mwip.firmware) and the fast C export.

The firmware tests need the cross toolchains and emulators; they skip, naming the
install command, when those are missing (.ci/run installs them).
"""

import ctypes
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.linalg import expm

import mwip
from mwip.codegen.exact import export_c
from mwip.codegen.fast import _sincos_float, ndo_series, render_fast
from mwip.control import DSC, DSCNDO, LQR, NDO
from mwip.control import _kernels as k
from mwip.control.catalog import CONTROLLERS, EXPORTABLE_CONTROLLERS
from mwip.errors import ControllerError, EmulationError
from mwip.firmware import build_firmware
from mwip.firmware._link import Link
from mwip.firmware.pil import PILController, agreement, run_pil
from mwip.plant.robots import get_robot
from mwip.sim.profiles import CommandProfile
from mwip.sim.protocol import make_controller

needs_m3 = pytest.mark.needs_target("cortex-m3")
needs_avr = pytest.mark.needs_target("atmega328p")
needs_gcc = pytest.mark.needs_tools("gcc")

_CASE = mwip.CASES["case0"]
GEARMOTOR = get_robot("reference-gearmotor").params  # m12c = 2 J_m N (1 - N) != 0


def _controller(name, protocol=None):
    return make_controller(name, _CASE, protocol or mwip.paper_protocol())


def _scenario(duration):
    return mwip.paper_protocol().replace(duration=duration).scenario(_CASE)


# The tracking controllers' PIL runs: the paper protocol (its pushes, noise and encoders)
# with a command: a speed ramp to 0.5 m/s, a 1 rad/s turn at speed, a ramp back to a stop.
_DRIVE_COMMAND = CommandProfile.from_segments([
    ("hold", 0.3, None, None), ("ramp", 0.7, 0.5, 0.0), ("step", 0.5, 0.5, 1.0),
    ("ramp", 0.5, 0.0, 0.0),
])  # fmt: skip
_DRIVE_PROTOCOL = mwip.paper_protocol().replace(duration=2.0, command=_DRIVE_COMMAND)


# --- the fast form on the host: per step against the Python kernel ----------------------


def _host_library(controller, folder: Path, precision: str, form: str):
    if form == "fast":  # the renderer itself: also for rotor coupling, which export_c refuses
        header, source = render_fast(controller, "ctl", precision)
        folder.mkdir(parents=True, exist_ok=True)
        (folder / "ctl.h").write_text(header)
        (folder / "ctl.c").write_text(source)
    else:
        export_c(controller, folder, name="ctl", precision=precision, form=form)
    lib = folder / "libctl.so"
    extra = ["-Wdouble-promotion", "-Wfloat-conversion"] if precision == "float" else []
    out = subprocess.run(
        ["gcc", "-std=c99", "-O2", "-Wall", "-Wextra", "-Wpedantic", "-Wshadow", "-Wconversion",
         "-Werror", *extra, "-shared", "-fPIC", str(folder / "ctl.c"), "-o", str(lib), "-lm"],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    real = ctypes.c_double if precision == "double" else ctypes.c_float
    fields = [("u_r_applied", real), ("u_l_applied", real), ("z", real * 3), ("x4d", real),
              ("x5d", real), ("prev_y", real * 5)]  # fmt: skip
    if form == "fast":
        fields += [("w_prev", real * 3)]
        fields += [(f, real) for f in ("mc_prev", "inv_det_prev", "inv_b_prev")]

    class Mem(ctypes.Structure):
        _fields_ = [*fields, ("count", ctypes.c_uint32)]

    dll = ctypes.CDLL(str(lib))
    for fn in ("reset", "step", "applied"):
        getattr(dll, f"ctl_{fn}").restype = None
    dll.ctl_applied.argtypes = [ctypes.POINTER(Mem), real, real]
    return dll, Mem, real


def _replay_host(controller, result, folder, precision="double", form="fast"):
    """(Python, C) per step: torque, memory (kernel layout), all 15 signals."""
    dll, Mem, real = _host_library(controller, folder, precision, form)
    ys, applied = result.measurement, result.torque
    n = len(ys)
    py = {"u": np.empty((n, 2)), "mem": np.empty((n, k.M_SIZE)), "sig": np.empty((n, 15))}
    c = {key: np.empty_like(v) for key, v in py.items()}
    mem = controller.reset(ys[0])
    cmem = Mem()
    dll.ctl_reset(ctypes.byref(cmem), (real * 5)(*ys[0]))
    torque, sig = (real * 2)(), (real * k.N_SIGNALS)()
    for i in range(n):
        k.ctrl_step(controller.config, mem, ys[i], np.empty(k.M_SIZE), py["sig"][i])
        py["u"][i], mem = controller.step(mem, ys[i])
        mem = controller.applied(mem, applied[i])
        py["mem"][i] = mem
        dll.ctl_step(ctypes.byref(cmem), ctypes.byref(cmem), (real * 5)(*ys[i]), torque, sig)
        dll.ctl_applied(ctypes.byref(cmem), applied[i, 0], applied[i, 1])
        c["u"][i] = list(torque)
        c["sig"][i] = list(sig)
        row = np.empty(k.M_SIZE)
        row[k.M_UR], row[k.M_UL] = cmem.u_r_applied, cmem.u_l_applied
        row[k.M_Z : k.M_Z + 3] = list(cmem.z)
        row[k.M_X4D], row[k.M_X5D] = cmem.x4d, cmem.x5d
        row[k.M_PREV : k.M_PREV + 5] = list(cmem.prev_y)
        row[k.M_COUNT] = cmem.count
        c["mem"][i] = row
    return py, c


def _rel(c, py):
    """max |c - py| per column over the peak |py| of the column (0 must stay 0)."""
    scale = np.max(np.abs(py), axis=0)
    err = np.max(np.abs(c - py), axis=0)
    assert np.all(err[scale == 0.0] == 0.0)
    return float(np.max(err[scale > 0] / scale[scale > 0], initial=0.0))


_FAST_CASES = {
    "lqr": lambda: _controller("lqr"),
    "dsc": lambda: _controller("dsc"),
    "dscndo": lambda: _controller("dscndo"),
    "lqr-paper+ndo": lambda: NDO.paper().wrap(LQR.paper()),
    # X^-1 = 0.5: ||L Ts|| about 1.6, higher polynomial degrees; Ts = 4 ms, limit 0.8 N m
    "dscndo-strong-observer": lambda: DSCNDO(x_inv=0.5, sampling_period=0.004, torque_limit=0.8),
    # rotor inertia in the nominal model: M12 = m12 cos(theta) + m12c (docs/rotor.md)
    "dscndo-gearmotor": lambda: DSCNDO(GEARMOTOR),
    "dsc-gearmotor": lambda: DSC(GEARMOTOR),
    "lqr-gearmotor+ndo": lambda: NDO.paper(GEARMOTOR).wrap(LQR.design(GEARMOTOR, discrete=True)),
}


@needs_gcc
@pytest.mark.parametrize("key", list(_FAST_CASES))
def test_fast_form_matches_python_kernel_per_step(key, tmp_path):
    controller = _FAST_CASES[key]()
    plant = {"params": GEARMOTOR} if "gearmotor" in key else {}
    scenario = mwip.Scenario(
        **plant, duration=2.0, sampling_period=controller.sampling_period,
        initial_state=(0.0, 0.12, 0.05, 0.0, 0.0, 0.3), torque_limit=controller.torque_limit,
        disturbance=[mwip.Pulse(1.0, 1.1, (0.05, 0.3, 0.05))], seed=3,
    )  # fmt: skip
    result = mwip.simulate(controller, scenario)
    assert len(result.measurement) >= 400, result.message
    py, c = _replay_host(controller, result, tmp_path)
    assert _rel(c["u"], py["u"]) <= 1e-12
    assert _rel(c["mem"], py["mem"]) <= 1e-12
    assert np.array_equal(np.isnan(c["sig"]), np.isnan(py["sig"]))
    present = ~np.isnan(py["sig"][0])
    assert _rel(c["sig"][:, present], py["sig"][:, present]) <= 1e-12
    if controller.uses_ndo:
        assert np.max(np.abs(py["mem"][:, k.M_Z : k.M_Z + 3])) > 1e-3  # the observer works


@needs_gcc
@pytest.mark.parametrize("key", ["dscndo", "dscndo-gearmotor"])
def test_fast_form_float_stays_close(key, tmp_path):
    if key == "dscndo":
        controller, scenario = _controller("dscndo"), _scenario(2.0)
    else:
        controller = _FAST_CASES[key]()
        scenario = mwip.Scenario(params=GEARMOTOR, duration=2.0,
                                 initial_state=(0.0, 0.05, 0.0, 0.0, 0.0, 0.0),
                                 disturbance=[mwip.Pulse(1.0, 1.2, (0.0, 0.3, 0.05))])  # fmt: skip
    result = mwip.simulate(controller, scenario)
    assert result.success, result.message
    py, c = _replay_host(controller, result, tmp_path, precision="float")
    assert _rel(c["u"], py["u"]) <= 1e-4  # the bound test_export holds the exact float to


@needs_gcc
@pytest.mark.parametrize("precision", ["double", "float"])
def test_fast_form_over_the_whole_paper_protocol(precision, tmp_path):
    """Every step of the full 10 s paper protocol (both pushes, the yaw one included),
    replayed through the fast form against the Python kernel: the sine/cosine, the NDO
    polynomials and the rearranged DSC law over the inputs of the whole run."""
    controller = _controller("dscndo")
    result = mwip.simulate(controller, mwip.paper_protocol().scenario(_CASE))
    assert result.success and len(result.measurement) == 2000, result.message
    assert np.max(np.abs(result.measurement[:, 4])) > 0.1  # the yaw channel is exercised
    py, c = _replay_host(controller, result, tmp_path, precision=precision)
    if precision == "double":
        assert _rel(c["u"], py["u"]) <= 1e-12
        assert _rel(c["mem"], py["mem"]) <= 1e-12
    else:
        assert _rel(c["u"], py["u"]) <= 1e-4  # the bound test_export holds the exact float to
        assert _rel(c["mem"][:, k.M_Z : k.M_Z + 3], py["mem"][:, k.M_Z : k.M_Z + 3]) <= 1e-4


def test_ndo_polynomials_against_scipy_expm():
    """exp(-L Ts) and exp(-l33 Ts) from the fast form's polynomials, over every tilt,
    within the stated bounds."""
    from mwip.codegen._common import Config

    for controller in (_controller("dscndo"), DSCNDO(x_inv=0.5, sampling_period=0.004),
                       DSCNDO(GEARMOTOR)):  # fmt: skip
        cfg = Config(controller)
        nom = cfg.nominal
        m11, m12, m22, m33, ibl = (nom[n] for n in ("m11", "m12", "m22", "m33", "Ibl"))
        xi = np.array(cfg.x_inv)
        ts = controller.sampling_period
        for precision in ("double", "float"):
            series = ndo_series(controller, precision)
            u = 2.0**-53 if precision == "double" else 2.0**-24
            # double: within the float64 resolution of the fit (a few 1e-16)
            assert series.bound_2x2 <= (4 * u if precision == "double" else u)
            assert series.bound_33 <= u
            # the C code's powers of g and ib: the float64 change of basis is well
            # conditioned (the polynomials are nearly constant over their ranges)
            assert series.conversion_error <= 1e-15
            worst = worst33 = 0.0
            for theta in np.linspace(-math.pi, math.pi, 181):
                mc = m12 * math.cos(theta) + nom["m12c"]
                det = m11 * m22 - mc * mc
                M_inv = np.array([[m22, -mc], [-mc, m11]]) / det
                exact = expm(-ts * np.diag(xi[:2]) @ M_inv)
                approx = series.expm(1.0 / det, mc, cfg)
                worst = max(worst, np.max(np.abs(approx - exact).sum(axis=0)))
                ib = 1.0 / (m33 + ibl * math.sin(theta) ** 2)
                worst33 = max(worst33, abs(series.e33(ib) - math.exp(-ts * xi[2] * ib)))
            # scipy's expm and the float64 evaluation add a few ulps to the bound
            assert worst <= series.bound_2x2 + 8 * 2.0**-53, (precision, worst)
            assert worst33 <= series.bound_33 + 4 * 2.0**-53, (precision, worst33)


def test_float_sincos_accuracy():
    x = np.concatenate([np.linspace(-7.0, 7.0, 40001), [0.0, 1e-6, math.pi / 4, 1.05]])
    s, c = _sincos_float(x)
    xd = x.astype(np.float32).astype(np.float64)
    assert np.max(np.abs(s - np.sin(xd))) <= 2.5e-7  # 2 ulp of 1 in float32
    assert np.max(np.abs(c - np.cos(xd))) <= 2.5e-7
    # on the polynomials' own range |x| <= pi/4 (no reduction): within 1 ulp of 1
    inner = np.abs(xd) <= math.pi / 4
    assert np.max(np.abs(s - np.sin(xd))[inner]) <= 1.2e-7
    assert np.max(np.abs(c - np.cos(xd))[inner]) <= 1.2e-7


def test_exact_form_is_the_default(tmp_path):
    exact = [p.read_text() for p in export_c(DSCNDO(), tmp_path / "a")]
    default = [p.read_text() for p in export_c(DSCNDO(), tmp_path / "b", form="exact")]
    fast = [p.read_text() for p in export_c(DSCNDO(), tmp_path / "c", form="fast")]
    assert exact == default and fast != exact
    assert "expm2" in exact[1] and "cosh" in exact[1]
    assert "cosh" not in fast[1] and "expm2" not in fast[1] and "w_prev" in fast[0]
    with pytest.raises(ValueError, match="form"):
        export_c(DSC(), tmp_path / "d", form="quick")


# --- builds --------------------------------------------------------------------------------


@needs_m3
@needs_avr
@pytest.mark.parametrize("form", ["exact", "fast"])
def test_every_controller_builds_for_both_targets_without_warnings(form, tmp_path):
    # The fast form knows the paper's controllers only (tests/codegen/test_export.py).
    for name in EXPORTABLE_CONTROLLERS if form == "exact" else CONTROLLERS:
        controller = _controller(name)
        for target, precision in (("cortex-m3", "double"), ("cortex-m3", "float"),
                                  ("atmega328p", "float")):  # fmt: skip
            fw = build_firmware(controller, target, tmp_path / f"{name}-{target}-{precision}",
                                precision=precision, form=form)  # fmt: skip
            # -Wall -Wextra -Werror: any warning would have failed the build
            assert fw.elf.exists() and fw.flash_bytes > 1000
            assert fw.markers[0] != fw.markers[1]


# --- counters ------------------------------------------------------------------------------


@needs_m3
def test_cortex_m3_instruction_count_of_a_known_loop(tmp_path):
    fw = build_firmware(LQR.paper(), "cortex-m3", tmp_path)
    with Link(fw, count_instructions=True) as link:
        for n in (1, 10, 1000, 5000):
            assert link.known_loop(n) == 0  # QEMU does not emulate the DWT cycle counter
    loops = link.instruction_counts["L"]
    assert len(loops) == 4
    # subs + bne per pass; the rest (calls, cbz, bx lr) is a fixed overhead
    assert [b - a for a, b in zip(loops, loops[1:], strict=False)] == [18, 1980, 8000]
    assert 0 < loops[0] - 2 <= 10


@needs_avr
def test_atmega328p_cycle_count_of_a_known_loop(tmp_path):
    fw = build_firmware(LQR.paper(), "atmega328p", tmp_path)
    with Link(fw) as link:
        counts = [link.known_loop(n) for n in (1, 10, 1000, 10000)]
    # subi, 3 sbci (1 cycle each) and a taken brne (2): 6 cycles a pass, under 2^16 cycles
    assert [b - a for a, b in zip(counts, counts[1:], strict=False)] == [54, 5940, 54000]
    assert 0 < counts[0] - 6 <= 40


# --- processor in the loop -----------------------------------------------------------------


@needs_m3
def test_pil_cortex_m3_double_matches_python(tmp_path):
    controller = _controller("dscndo")
    fw = build_firmware(controller, "cortex-m3", tmp_path)
    run = run_pil(controller, _scenario(2.0), fw)
    assert run.result.status == "completed" and len(run.result.measurement) == 400
    a = agreement(run, controller)
    assert a.torque_rel <= 1e-12
    assert a.tilt_abs_rad <= 1e-9
    assert a.same_outcome


@needs_m3
@pytest.mark.parametrize("name", ["dscndo-drive", "lqi"])
def test_pil_cortex_m3_tracking_double_matches_python(name, tmp_path):
    """The command travels with y in every 'S' frame; the chip tracks it like Python."""
    controller = _controller(name, _DRIVE_PROTOCOL)
    fw = build_firmware(controller, "cortex-m3", tmp_path)
    run = run_pil(controller, _DRIVE_PROTOCOL.scenario(_CASE), fw)
    assert run.result.status == "completed" and len(run.result.measurement) == 400
    a = agreement(run, controller)
    assert a.torque_rel <= 1e-12
    assert a.tilt_abs_rad <= 1e-9
    assert a.same_outcome
    # Not vacuous: the robot drove off (about 0.35 m) and turned.
    assert run.result.state[-1, 0] * _CASE.plant.r > 0.2
    assert run.result.state[-1, 2] > 0.3


@needs_m3
@needs_avr
@pytest.mark.parametrize("target", ["cortex-m3", "atmega328p"])
def test_pil_tracking_float_same_outcome_and_rms_tilt(target, tmp_path):
    controller = _controller("dscndo-drive", _DRIVE_PROTOCOL)
    fw = build_firmware(controller, target, tmp_path, precision="float")
    run = run_pil(controller, _DRIVE_PROTOCOL.scenario(_CASE), fw)
    a = agreement(run, controller)
    assert run.result.status == "completed" and a.same_outcome
    assert a.rms_tilt_rel <= 0.01
    assert 0.0 < a.torque_abs <= 1e-4  # N m, per step on the same inputs


@needs_m3
@needs_avr
@pytest.mark.parametrize("target", ["cortex-m3", "atmega328p"])
def test_pil_float_same_outcome_and_rms_tilt(target, tmp_path):
    controller = _controller("dscndo")
    fw = build_firmware(controller, target, tmp_path, precision="float", form="fast")
    run = run_pil(controller, _scenario(2.0), fw)
    a = agreement(run, controller)
    assert run.result.status == "completed" and a.same_outcome
    assert a.rms_tilt_rel <= 0.01
    assert 0.0 < a.torque_abs <= 1e-4  # N m; float rounding shows, but far below 1 mN m
    if target == "atmega328p":
        assert run.step_cost is not None and np.all(run.step_cost[1:] > 5000)


@needs_m3
@needs_avr
@pytest.mark.parametrize("target", ["cortex-m3", "atmega328p"])
def test_size_budget(target, tmp_path):
    """The largest image (DSCNDO, exact form, double where the chip has it) fits the chip:
    flash, and static RAM plus the measured peak stack."""
    controller = _controller("dscndo")
    precision = "double" if target == "cortex-m3" else "float"
    fw = build_firmware(controller, target, tmp_path, precision=precision)
    run = run_pil(controller, _scenario(0.2), fw)
    assert 0 < fw.flash_bytes <= fw.target.flash_bytes
    assert 0 < run.stack_bytes and run.ram_bytes <= fw.target.ram_bytes
    if target == "atmega328p":
        assert run.ram_bytes <= 0.5 * fw.target.ram_bytes  # room left for a builder's code


@needs_m3
def test_pil_controller_refuses_a_repeated_step(tmp_path):
    controller = LQR.paper()
    fw = build_firmware(controller, "cortex-m3", tmp_path)
    with Link(fw) as link:
        pil = PILController(link, controller)
        y = np.array([0.01, 0.0, 0.0, 0.0, 0.0])
        mem = pil.reset(y)
        u, mem1 = pil.step(mem, y)
        assert np.allclose(u, controller.step(controller.reset(y), y)[0], rtol=1e-12)
        with pytest.raises(ControllerError, match="chip's current state"):
            pil.step(mem, y)
        with pytest.raises(EmulationError, match="takes no command"):
            link.step(y, (0.5, 0.0))


# --- CLI -----------------------------------------------------------------------------------

MWIP = [sys.executable, "-m", "mwip"]


@needs_avr
def test_cli_build_reports_sizes(tmp_path):
    out = subprocess.run([*MWIP, "firmware", "build", "--target", "atmega328p", "--controller",
                          "dscndo", "--fast", "--out", str(tmp_path)],
                         capture_output=True, text=True, timeout=120, check=False)  # fmt: skip
    assert out.returncode == 0, out.stderr
    assert "flash" in out.stdout and "of 32 KiB" in out.stdout and "float precision" in out.stdout
    again = subprocess.run([*MWIP, "firmware", "build", "--target", "atmega328p",
                            "--controller", "dscndo", "--out", str(tmp_path)],
                           capture_output=True, text=True, timeout=120, check=False)  # fmt: skip
    assert again.returncode == 2 and len(again.stderr.strip().splitlines()) == 1
    assert "already exists" in again.stderr


def test_cli_missing_toolchain_is_one_line_with_the_install_command(tmp_path):
    env = {"PATH": str(tmp_path), "HOME": str(tmp_path)}
    out = subprocess.run([*MWIP, "firmware", "build", "--target", "cortex-m3", "--controller",
                          "lqr", "--out", str(tmp_path / "fw")],
                         capture_output=True, text=True, timeout=120, check=False,
                         env=env)  # fmt: skip
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in out.stderr
    assert "arm-none-eabi-gcc" in lines[0] and "apt-get install -y" in lines[0]
    assert not (tmp_path / "fw").exists()
