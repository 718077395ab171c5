"""Shared set-up of the test suite, which mirrors the package: ``tests/plant/`` tests
``mwip.plant``, ``tests/sim/`` tests ``mwip.sim``, and so on.

The helpers shared by several test folders (``_loop_helpers``, ``_env_helpers``, the
golden recordings under ``data/``) live beside this file and are importable from every
folder.

The skip markers, defined once here (a test that cannot run says what to install):

- ``@pytest.mark.needs_tools("gcc", ...)``: programs on PATH (``install="..."``: the
  command that installs them, named in the skip; default the firmware toolchains);
- ``@pytest.mark.needs_target("cortex-m3")``: a firmware target's toolchain and emulator
  (``mwip.firmware.TARGETS``; the ATmega328P also needs simavr's headers).
"""

import shutil
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))

_SIMAVR_HEADER = Path("/usr/include/simavr/sim_avr.h")


def pytest_configure(config):
    config.addinivalue_line("markers", "needs_tools(*programs): skip unless they are on PATH")
    config.addinivalue_line(
        "markers", "needs_target(name): skip unless the firmware target's tools are installed"
    )


def _missing_target_tools(name: str) -> list[str]:
    from mwip.firmware import TARGETS

    missing = [exe for exe, _ in TARGETS[name].tools if shutil.which(exe) is None]
    if name == "atmega328p" and not _SIMAVR_HEADER.exists():
        missing.append("libsimavr-dev")
    return missing


def pytest_runtest_setup(item):
    from mwip.firmware import INSTALL_COMMAND

    for mark in item.iter_markers("needs_tools"):
        missing = [p for p in mark.args if shutil.which(p) is None]
        if missing:
            install = mark.kwargs.get("install", INSTALL_COMMAND)
            pytest.skip(f"needs {', '.join(missing)} on PATH: {install}")
    for mark in item.iter_markers("needs_target"):
        missing = [m for name in mark.args for m in _missing_target_tools(name)]
        if missing:
            pytest.skip(f"needs {', '.join(missing)}: {INSTALL_COMMAND}")
