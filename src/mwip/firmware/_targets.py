"""The two microcontrollers, their toolchains and their limits."""

from __future__ import annotations

import shutil
from dataclasses import dataclass

from mwip.errors import ParameterError, ToolchainError

__all__ = ["Target", "TARGETS", "get_target", "require_tools", "INSTALL_COMMAND"]

#: Every Debian package the firmware builds and runs need (both targets).
PACKAGES = (
    "gcc-arm-none-eabi", "libnewlib-arm-none-eabi", "qemu-system-arm",
    "gcc-avr", "avr-libc", "simavr", "libsimavr-dev", "gcc",
)  # fmt: skip
INSTALL_COMMAND = "apt-get update && apt-get install -y " + " ".join(PACKAGES)


@dataclass(frozen=True)
class Target:
    """A microcontroller the firmware is built for and run on in emulation.

    Attributes
    ----------
    name : str
        ``"cortex-m3"`` or ``"atmega328p"``.
    chip : str
        What is emulated.
    clock_hz : float
        The clock the budget is counted against, Hz: 25 MHz for the paper's LM3S2965,
        16 MHz for the Arduino Uno.
    flash_bytes, ram_bytes : int
        The chip's flash and SRAM, bytes.
    counter_unit : str
        What the step cost counts: ``"instructions"`` (QEMU is not cycle-accurate; a
        Cortex-M3 needs at least one cycle per instruction, loads and taken branches
        two or more) or ``"cycles"`` (simavr is cycle-exact).
    build_tools : tuple of (executable, Debian package)
        What building an image needs on PATH: the target's compiler and binutils (and, for
        the ATmega328P, the host gcc that builds the simavr link beside the image).
    run_tools : tuple of (executable, Debian package)
        What running the image needs on PATH besides (the emulator; the ATmega328P's
        simavr is a library linked into the host program at build time).
    float_only : bool
        ``double`` is 32 bits in avr-gcc: the double and float builds are the same code.
    """

    name: str
    chip: str
    clock_hz: float
    flash_bytes: int
    ram_bytes: int
    counter_unit: str
    build_tools: tuple[tuple[str, str], ...]
    run_tools: tuple[tuple[str, str], ...]
    float_only: bool
    code: int  # FW_TARGET_* of fw_link.h

    @property
    def tools(self) -> tuple[tuple[str, str], ...]:
        """Every tool of the target: those of the build, then those of the run."""
        return self.build_tools + self.run_tools

    def cycles_per_period(self, sampling_period: float) -> float:
        """Clock cycles in one sampling period (s) at :attr:`clock_hz`."""
        return self.clock_hz * sampling_period


TARGETS = {
    "cortex-m3": Target(
        name="cortex-m3",
        chip="TI Stellaris LM3S6965 (QEMU lm3s6965evb): Cortex-M3, no FPU, "
        "256 KiB flash, 64 KiB SRAM, like the paper's LM3S2965",
        clock_hz=25e6,
        flash_bytes=256 * 1024,
        ram_bytes=64 * 1024,
        counter_unit="instructions",
        build_tools=(("arm-none-eabi-gcc", "gcc-arm-none-eabi"),
                     ("arm-none-eabi-size", "binutils-arm-none-eabi"),
                     ("arm-none-eabi-nm", "binutils-arm-none-eabi")),
        run_tools=(("qemu-system-arm", "qemu-system-arm"),),
        float_only=False,
        code=1,
    ),
    "atmega328p": Target(
        name="atmega328p",
        chip="Microchip ATmega328P (simavr): 8-bit AVR, no FPU, 32 KiB flash, 2 KiB SRAM, "
        "the Arduino Uno's chip",
        clock_hz=16e6,
        flash_bytes=32 * 1024,
        ram_bytes=2 * 1024,
        counter_unit="cycles",
        build_tools=(("avr-gcc", "gcc-avr"), ("avr-size", "binutils-avr"),
                     ("avr-nm", "binutils-avr"), ("gcc", "gcc")),
        run_tools=(),
        float_only=True,
        code=2,
    ),
}  # fmt: skip


def get_target(name: str) -> Target:
    """Return the :class:`Target` called ``name``."""
    try:
        return TARGETS[name]
    except KeyError:
        raise ParameterError(f"target = {name!r}: choose one of {', '.join(TARGETS)}") from None


#: What each stage needs: a build its build tools, a run (which builds first) all of them.
_STAGES = {"build": "build_tools", "run": "tools"}


def require_tools(target: Target, stage: str = "build") -> None:
    """Raise :class:`~mwip.errors.ToolchainError` when a tool of ``stage`` is missing.

    A tool is missing when it is not on PATH; the error names the install command.

    Parameters
    ----------
    target : Target
        The chip.
    stage : {"build", "run"}
        ``"build"`` (default): :attr:`Target.build_tools` only (what
        :func:`mwip.firmware.build_firmware` checks, ``mwip firmware build``);
        ``"run"``: those and :attr:`Target.run_tools` (``mwip firmware pil``).
    """
    if stage not in _STAGES:
        raise ParameterError(f"stage = {stage!r}: choose one of {', '.join(_STAGES)}")
    needed = getattr(target, _STAGES[stage])
    missing = [exe for exe, _ in needed if shutil.which(exe) is None]
    if missing:
        to = "build for" if stage == "build" else "build for and run on"
        raise ToolchainError(
            f"target {target.name}: to {to} it needs {', '.join(missing)}, not found on "
            f"PATH; install the toolchains with: {INSTALL_COMMAND}"
        )
