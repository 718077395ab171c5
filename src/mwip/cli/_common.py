"""What the command modules share.

The user error, progress display, output-file check, the scenario's protocol with
``--gain`` settings, and the ``--gain`` help.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

__all__ = ["CliError", "Progress", "output_file", "scenario_protocol", "GAIN_HELP"]

GAIN_HELP = (
    "set a gain, NAME.KEY=VALUE (e.g. dscndo.k11_per_s=40, dscndo.x_inv=0.05, "
    "lqr.Q=[1,1,1,1]); repeatable; overrides the --scenario's [controller.NAME]"
)


class CliError(Exception):
    """A user error: printed as one line, exit status 2."""


class Progress:
    """A one-line progress display on stderr, shown only for runs longer than ~1 s.

    Called as ``progress(done, total, message)``, the studies' progress callback.

    Parameters
    ----------
    label : str
        Shown before the bar (the command's name).
    stream : file, optional
        Where to write (default ``sys.stderr``).
    """

    def __init__(self, label: str, stream=None):
        self.label = label
        self.stream = stream or sys.stderr
        self.start = time.perf_counter()
        self.shown = False

    def __call__(self, done: int, total: int, message: str = "") -> None:
        elapsed = time.perf_counter() - self.start
        if elapsed < 1.0 and done < total:
            return
        if not self.shown and done == total and elapsed < 1.0:
            return
        self.shown = True
        width = 28
        filled = int(width * done / max(total, 1))
        bar = "#" * filled + "." * (width - filled)
        end = "\n" if done >= total else ""
        self.stream.write(
            f"\r{self.label} [{bar}] {done}/{total} {elapsed:5.1f} s {message[:40]:<40}{end}"
        )
        self.stream.flush()


def output_file(value: str, force: bool, option: str, suffixes: tuple[str, ...] = ()) -> Path:
    """Return ``value`` as a file to write, checked before any work.

    Its folder exists, it is not a folder, it has an allowed suffix, and an existing file
    is replaced only with --force; otherwise a :class:`CliError` names ``option``.

    Parameters
    ----------
    value : str
        The path given.
    force : bool
        Whether ``--force`` was given.
    option : str
        The option's name, for the error (``"--csv"``).
    suffixes : tuple of str
        Allowed suffixes, lower case (``(".csv",)``); empty: any.

    Returns
    -------
    Path
        The path.
    """
    path = Path(value)
    if suffixes and path.suffix.lower() not in suffixes:
        raise CliError(f"{option} {value}: must end in {' or '.join(suffixes)}")
    if not path.parent.is_dir():
        raise CliError(f"{option} {value}: there is no folder {str(path.parent)!r}")
    if path.is_dir():
        raise CliError(f"{option} {value}: is a folder; give a file name")
    if (path.exists() or path.is_symlink()) and not force:
        raise CliError(f"{option} {value}: already exists; use --force to replace it")
    return path


def scenario_protocol(path: str | None, gains=None, controller: str | None = None):
    """Return the scenario file's protocol with the ``--gain`` settings applied.

    Parameters
    ----------
    path : str or None
        The scenario file (``--scenario``); None: the paper's protocol.
    gains : list of str, optional
        The ``--gain`` values, ``NAME.KEY=VALUE``.
    controller : str, optional
        The command's ``--controller``: the NAME of a ``--gain KEY=VALUE`` (when it is
        one whose gains can be set).

    Returns
    -------
    Protocol
        The protocol, its gains overridden by ``gains``.
    """
    from mwip.sim.protocol import load_protocol, paper_protocol

    protocol = load_protocol(path) if path else paper_protocol()
    if gains:
        from mwip.control.gains import apply_gains

        default = controller if controller in ("dsc", "dscndo", "lqr") else None
        protocol = protocol.replace(controllers=apply_gains(protocol.controllers, gains, default))
    return protocol
