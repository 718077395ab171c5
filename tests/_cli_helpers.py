"""What the command-line tests share: run ``mwip`` in a subprocess, and a folder's exact
contents (to assert that a refused command changed nothing)."""

import subprocess
import sys
from pathlib import Path

MWIP = [sys.executable, "-m", "mwip"]


def run(*args, cwd):
    """Run ``mwip ARGS`` in ``cwd``; return the completed process (text output)."""
    return subprocess.run([*MWIP, *map(str, args)], capture_output=True, text=True, cwd=cwd,
                          timeout=300, check=False)  # fmt: skip


def snapshot(folder: Path) -> dict:
    """Every path under ``folder`` with its bytes (or link target)."""
    out = {}
    for p in sorted(folder.rglob("*")):
        rel = str(p.relative_to(folder))
        if p.is_symlink():
            out[rel] = ("link", str(p.readlink()))
        elif p.is_file():
            out[rel] = p.read_bytes()
        else:
            out[rel] = "dir"
    return out
