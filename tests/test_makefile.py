"""The set-up targets install once: a second ``make`` reinstalls nothing."""

import os
import shutil
import subprocess
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.needs_tools("make")


def _plan(folder: Path, target: str) -> str:
    out = subprocess.run(["make", "-n", target], cwd=folder, capture_output=True, text=True,
                         check=True)  # fmt: skip
    return out.stdout


@pytest.fixture
def checkout(tmp_path):
    shutil.copy(ROOT / "Makefile", tmp_path / "Makefile")
    shutil.copy(ROOT / "pyproject.toml", tmp_path / "pyproject.toml")
    (tmp_path / ".venv" / "bin").mkdir(parents=True)
    (tmp_path / ".venv" / "bin" / "python").write_text("")
    time.sleep(0.01)
    return tmp_path


def test_the_main_jobs_reuse_the_test_install(checkout):
    (checkout / ".venv" / ".installed-test").touch()
    out = subprocess.run(["make", ".venv/.installed"], cwd=checkout, capture_output=True,
                         text=True, check=True)  # fmt: skip
    assert "is installed in .venv (with the test tools)" in out.stdout
    assert "pip" not in out.stdout
    assert "pip install" not in _plan(checkout, "reproduce")


def test_nothing_is_reinstalled_once_installed(checkout):
    for stamp in (".installed", ".installed-test", ".installed-lint", ".installed-bench",
                  ".installed-release", ".installed-docs"):  # fmt: skip
        (checkout / ".venv" / stamp).touch()
    for target in ("reproduce", "drive", "test", "bench", "lint", "docs", "dist"):
        # make dist installs its builds into a fresh environment, never into .venv
        assert ".venv/bin/python -m pip install" not in _plan(checkout, target), target


def test_a_changed_pyproject_reinstalls(checkout):
    for stamp in (".installed", ".installed-test"):
        (checkout / ".venv" / stamp).touch()
    time.sleep(0.01)
    os.utime(checkout / "pyproject.toml")
    assert "pip install" in _plan(checkout, "test")
