"""Processor-in-the-loop: the exported controller on emulated microcontrollers."""

from mwip.firmware._build import Firmware, build_firmware
from mwip.firmware._targets import INSTALL_COMMAND, TARGETS, Target, get_target

__all__ = ["Firmware", "build_firmware", "INSTALL_COMMAND", "TARGETS", "Target", "get_target"]
