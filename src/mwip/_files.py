"""Writing results safely: whole files or nothing, and never through a symbolic link.

Every result file is written to a fresh temporary file beside it (created exclusively,
so no planted file or link is ever opened for writing) and then renamed over the
destination. A rename replaces a link at the destination, not its target, so a link
planted in an output folder cannot redirect a write elsewhere; an interrupted write
leaves the previous file, never half a file. Subfolders of an output folder that are
links are refused.

A folder whose output set is being written holds an ``INCOMPLETE`` marker
(:func:`mark_incomplete`) until the set is whole (:func:`mark_complete`).

A result file gets the permissions any new file of the process gets (``0o666`` less the
umask), although the temporary file is created private (``0o600``) until it is complete.
A failed write (a full disk, a read-only folder) names the file it was writing.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path

from mwip.errors import ParameterError

__all__ = [
    "write_file",
    "save_with",
    "check_subfolder",
    "OUTPUT_ERRORS",
    "INCOMPLETE",
    "mark_incomplete",
    "mark_complete",
    "is_incomplete",
]

#: What a failed write raises; the CLI reports these in one line.
OUTPUT_ERRORS = (OSError,)


def _umask() -> int:
    """Return the process's umask, read without changing it where the system says it (Linux)."""
    try:
        with open("/proc/self/status", encoding="ascii") as status:
            for line in status:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def save_with(path: str | Path, write: Callable[[Path], object]) -> Path:
    """Call ``write(tmp)`` to write a temporary file, then rename it to ``path``.

    The temporary name keeps the destination's extension (``.x.tmp123.png``), so writers
    that choose a format by extension (matplotlib, numpy's ``savez``) keep working.
    """
    path = Path(path)
    folder = path.parent
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=f".tmp{path.suffix}",
                                   dir=folder)  # fmt: skip
    except OSError as exc:
        raise OSError(exc.errno, f"cannot write {str(path)!r}: {exc.strerror}") from exc
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        write(tmp_path)
        os.chmod(tmp_path, 0o666 & ~_umask())
        os.replace(tmp_path, path)
    except OSError as exc:
        tmp_path.unlink(missing_ok=True)
        if exc.filename in (None, str(tmp_path), tmp):
            raise OSError(exc.errno, f"cannot write {str(path)!r}: {exc.strerror}") from exc
        raise
    except BaseException:
        tmp_path.unlink(missing_ok=True)
        raise
    return path


def write_file(path: str | Path, data: str | bytes) -> Path:
    """Write text (UTF-8) or bytes to ``path`` atomically (see the module docstring)."""
    raw = data.encode("utf-8") if isinstance(data, str) else data
    return save_with(path, lambda tmp: tmp.write_bytes(raw))


def check_subfolder(folder: Path, name: str) -> Path:
    """``folder / name`` created if missing; a link there is refused, not followed."""
    sub = folder / name
    if sub.is_symlink():
        raise ParameterError(
            f"{str(sub)!r} is a symbolic link; results are never written through links: "
            "remove it or choose another output folder"
        )
    sub.mkdir(exist_ok=True)
    return sub


#: The marker file of an output folder whose files are partial: written before the first
#: file of an output set changes and removed when the whole set is written, so that a
#: folder always says whether its tables are complete, whenever it is interrupted.
INCOMPLETE = "INCOMPLETE"


def mark_incomplete(folder: str | Path, message: str) -> Path:
    """Write ``folder/INCOMPLETE`` saying why the folder's files are partial and what to do.

    Write it before the first output of a set is written or replaced; remove it with
    :func:`mark_complete` when the last one is written.
    """
    return write_file(Path(folder) / INCOMPLETE, message.rstrip("\n") + "\n")


def mark_complete(folder: str | Path) -> None:
    """Remove ``folder/INCOMPLETE``: every file of the folder's output set is written."""
    (Path(folder) / INCOMPLETE).unlink(missing_ok=True)


def is_incomplete(folder: str | Path) -> bool:
    """Whether ``folder`` holds an ``INCOMPLETE`` marker (:func:`mark_incomplete`)."""
    marker = Path(folder) / INCOMPLETE
    return marker.is_file() or marker.is_symlink()
