"""Build a firmware image around an exported controller."""

from __future__ import annotations

import re
import subprocess
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from mwip.codegen.exact import export_c
from mwip.codegen.io import check_io, export_io
from mwip.control.base import CompiledController
from mwip.errors import OutputExistsError, ParameterError, ToolchainError
from mwip.firmware._targets import INSTALL_COMMAND, Target, get_target, require_tools
from mwip.plant.motor import MotorParams
from mwip.sim.scenario import Scenario

__all__ = ["Firmware", "build_firmware", "WARNING_FLAGS"]

#: The firmware and the generated controller compile without a warning under these.
WARNING_FLAGS = ("-Wall", "-Wextra", "-Werror")
_CTRL = "mwip_ctrl"  # the C prefix fw_main.c calls
_IO = "mwip_io"  # the C prefix of the sensing and actuation block (fw_io_frames.h)
_FORMS = ("exact", "fast")


@dataclass(frozen=True)
class Firmware:
    """A built firmware image.

    Attributes
    ----------
    elf : Path
        The linked image.
    target : Target
    precision : str
        ``"double"`` or ``"float"`` (the C type of the controller).
    form : str
        ``"exact"`` (the export that matches Python bit for bit on the host) or ``"fast"``.
    controller : str
        Name of the exported controller.
    sampling_period : float
        s.
    flash_bytes : int
        Code and constants (.text, .rodata, .ARM.exidx) plus the initial values of .data.
    static_ram_bytes : int
        .data + .bss; the stack comes on top (measured by ``Link.stack_peak`` of the serial link).
    markers : tuple of int
        Addresses of ``fw_mark_begin`` and ``fw_mark_end`` (the counted section).
    link_program : Path or None
        The host program that runs the ATmega328P image in simavr (None for Cortex-M3).
    io : bool
        Whether the image has the sensing and actuation block (``mwip_io``,
        :mod:`mwip.codegen.io`): raw readings in, duties out (frames 'I' and 'T').
    """

    elf: Path
    target: Target
    precision: str
    form: str
    controller: str
    sampling_period: float
    flash_bytes: int
    static_ram_bytes: int
    markers: tuple[int, int]
    link_program: Path | None
    io: bool = False

    @property
    def real_size(self) -> int:
        """Bytes of the controller's scalar type on the chip."""
        return 8 if self.precision == "double" else 4


def _source(*parts: str) -> Path:
    return Path(str(resources.files("mwip.firmware").joinpath("c", *parts)))


def _run(cmd: list[str], what: str) -> str:
    out = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if out.returncode != 0:
        first = (out.stderr or out.stdout).strip().splitlines()
        detail = next((ln for ln in first if "error" in ln), first[0] if first else "")
        raise ToolchainError(f"{what} failed: {detail.strip()} (command: {' '.join(cmd)})")
    return out.stdout


def _compile_cmd(target: Target, out: Path, elf: Path, io: bool = False) -> list[str]:
    c = _source()
    common = ["-O2", *WARNING_FLAGS, "-ffunction-sections", "-fdata-sections",
              f"-DFW_TARGET={target.code}u", f"-I{out}", f"-I{c}"]  # fmt: skip
    ctrl = [str(out / f"{_CTRL}.c")]
    if io:
        common.append("-DFW_IO")
        ctrl.append(str(out / f"{_IO}.c"))
    main = str(c / "fw_main.c")
    if target.name == "cortex-m3":
        return [
            "arm-none-eabi-gcc", "-std=c99", "-mcpu=cortex-m3", "-mthumb", "-ffreestanding",
            "-nostartfiles", *common, "-T", str(c / "cortex_m3" / "lm3s6965.ld"),
            str(c / "cortex_m3" / "startup.c"), str(c / "cortex_m3" / "hal.c"), main, *ctrl,
            "-Wl,--gc-sections", "-o", str(elf), "-lm", "-lc", "-lgcc",
        ]  # fmt: skip
    return [
        "avr-gcc", "-std=c99", "-mmcu=atmega328p", "-DF_CPU=16000000UL", *common,
        str(c / "atmega328p" / "hal.c"), main, *ctrl, "-Wl,--gc-sections", "-o", str(elf), "-lm",
    ]  # fmt: skip


def _sizes(target: Target, elf: Path) -> tuple[int, int]:
    """(flash, static RAM) in bytes from the section table."""
    tool = "arm-none-eabi-size" if target.name == "cortex-m3" else "avr-size"
    text = _run([tool, "-A", str(elf)], "reading the image size")
    sections = {}
    for line in text.splitlines():
        parts = line.split()
        if len(parts) >= 2 and parts[0].startswith(".") and parts[1].isdigit():
            sections[parts[0]] = int(parts[1])
    in_flash = (".text", ".rodata", ".ARM.exidx", ".data")
    in_ram = (".data", ".bss", ".noinit")
    return (sum(sections.get(s, 0) for s in in_flash),
            sum(sections.get(s, 0) for s in in_ram))  # fmt: skip


def _markers(target: Target, elf: Path) -> tuple[int, int]:
    tool = "arm-none-eabi-nm" if target.name == "cortex-m3" else "avr-nm"
    text = _run([tool, str(elf)], "reading the image symbols")
    found = {name: addr for addr, name in re.findall(
        r"^([0-9a-fA-F]+) [Tt] (fw_mark_begin|fw_mark_end)$", text, re.M)}  # fmt: skip
    if len(found) != 2:
        raise ToolchainError(f"{elf}: the markers fw_mark_begin/fw_mark_end are missing")
    # Thumb function symbols carry bit 0 set in the symbol table of some tools.
    return (int(found["fw_mark_begin"], 16) & ~1, int(found["fw_mark_end"], 16) & ~1)


def _link_program(out: Path) -> Path:
    """Compile the simavr host program (needs gcc and libsimavr-dev)."""
    program = out / "simavr_link"
    cmd = ["gcc", "-O2", *WARNING_FLAGS, str(_source("host", "simavr_link.c")), "-o",
           str(program), "-lsimavr"]  # fmt: skip
    out_ = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if out_.returncode != 0:
        missing = "No such file" in out_.stderr or "cannot find" in out_.stderr
        if "simavr" in out_.stderr and missing:
            raise ToolchainError(
                "the ATmega328P link needs simavr's library and headers (libsimavr-dev); "
                f"install the toolchains with: {INSTALL_COMMAND}"
            )
        raise ToolchainError(f"compiling the simavr link failed: {out_.stderr.strip()[:300]}")
    return program


def build_firmware(
    controller: CompiledController,
    target: str | Target,
    out_dir: str | Path,
    *,
    precision: str = "double",
    form: str = "exact",
    overwrite: bool = False,
    io: Scenario | None = None,
    motor_nominal: MotorParams | None = None,
) -> Firmware:
    """Export ``controller`` and link it into a firmware image for ``target``.

    Parameters
    ----------
    controller : CompiledController
        A built-in controller (see :func:`mwip.codegen.exact.export_c`).
    target : {"cortex-m3", "atmega328p"} or Target
    out_dir : str or Path
        Receives ``mwip_ctrl.h``, ``mwip_ctrl.c``, ``firmware.elf`` (and, for the
        ATmega328P, the host program ``simavr_link``).
    precision : {"double", "float"}
        Forced to ``"float"`` on the ATmega328P, whose ``double`` is 32 bits.
    form : {"exact", "fast"}
        The generated step: the exact form (same operations as the Python kernel) or the
        fast one (:mod:`mwip.codegen.exact`).
    overwrite : bool
        Replace an existing ``firmware.elf``.
    io : Scenario, optional
        A scenario of the robot as built: the image then also has its sensing and
        actuation (:func:`mwip.codegen.io.export_io`, ``mwip_io.h``/``.c``), so the chip
        takes raw readings and returns duties.
    motor_nominal : MotorParams, optional
        The io block's nominal motor (default ``io.motor``).

    Returns
    -------
    Firmware
    """
    tgt = target if isinstance(target, Target) else get_target(target)
    if precision not in ("double", "float"):
        raise ParameterError(f"precision = {precision!r}: must be 'double' or 'float'")
    if form not in _FORMS:
        raise ParameterError(f"form = {form!r}: must be one of {', '.join(_FORMS)}")
    if tgt.float_only:
        precision = "float"
    if io is not None:
        check_io(io, motor_nominal)
    require_tools(tgt)
    out = Path(out_dir)
    elf = out / "firmware.elf"
    if elf.exists() and not overwrite:
        raise OutputExistsError(
            f"{elf} already exists; pass overwrite=True (--force) to replace it"
        )
    extra = {"form": form} if form != "exact" else {}
    export_c(controller, out, name=_CTRL, precision=precision, overwrite=True, **extra)
    if io is not None:
        export_io(io, out, name=_IO, precision=precision, overwrite=True,
                  motor_nominal=motor_nominal)  # fmt: skip
    _run(_compile_cmd(tgt, out, elf, io is not None), f"building the {tgt.name} firmware")
    flash, ram = _sizes(tgt, elf)
    markers = _markers(tgt, elf)
    link = _link_program(out) if tgt.name == "atmega328p" else None
    return Firmware(
        elf=elf, target=tgt, precision=precision, form=form,
        controller=getattr(controller, "name", type(controller).__name__),
        sampling_period=controller.sampling_period, flash_bytes=flash,
        static_ram_bytes=ram, markers=markers, link_program=link, io=io is not None,
    )  # fmt: skip
