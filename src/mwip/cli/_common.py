"""What the command modules share.

The user error, progress display, output-file checks, the scenario's protocol with
``--gain`` settings, the ``--gain`` help, and the one way a command turns a controller
argument (a built-in name or ``MODULE:ATTR``) into a controller.
"""

from __future__ import annotations

import math
import os
import sys
import time
from pathlib import Path

__all__ = [
    "CliError",
    "Progress",
    "Outputs",
    "output_file",
    "same_file",
    "scenario_protocol",
    "GAIN_HELP",
    "controller_help",
    "controller_entry",
    "controller_entries",
    "build_controller",
    "compiled_controller",
]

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

    def note(self, message: str) -> None:
        """Write ``message`` as one line of its own, after the label."""
        if self.shown:  # end the bar's line first
            self.stream.write("\n")
            self.shown = False
        self.stream.write(f"{self.label}: {message}\n")
        self.stream.flush()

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


class Outputs:
    """The files one command will write, checked together before any work.

    Each file is refused, as a :class:`CliError` naming its option, when it

    - is one of the command's ``inputs`` (even with --force: an output never replaces an
      input; paths are compared resolved, links followed, so ``./a.toml``, ``a.toml`` and a
      link to it are one file);
    - is a file another output of the same command already claimed (one command never
      writes two outputs to one path);
    - exists and ``force`` is false.

    Parameters
    ----------
    force : bool
        Whether ``--force`` was given: an existing output may be replaced.
    inputs : dict of str to str or Path or None, optional
        The command's input files by option (``{"--scenario": args.scenario}``); None
        values (options not given) are skipped.
    """

    def __init__(self, force: bool, inputs: dict | None = None):
        self.force = force
        self.inputs = [(opt, Path(p)) for opt, p in (inputs or {}).items() if p]
        self.claimed: list[tuple[Path, str]] = []

    def file(self, value: str, option: str, suffixes: tuple[str, ...] = ()) -> Path:
        """Claim the file named by an option's value, checking its name and folder too.

        Its folder exists, it is not a folder, it has an allowed suffix, plus the rules of
        :meth:`add`.

        Parameters
        ----------
        value : str
            The path given.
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
        return self.add(path, option, value)

    def add(self, path: str | Path, option: str, value: str | None = None,
            fix: str | None = None) -> Path:  # fmt: skip
        """Claim ``path``, an output of ``option``, under the rules of the class.

        Parameters
        ----------
        path : str or Path
            The file the command will write.
        option : str
            The option that makes it (``"--log"``, ``"--io"``).
        value : str, optional
            The option's value as given, when ``path`` is derived from it (the TOML
            beside a ``--log``); shown in the error.
        fix : str, optional
            What the user should do when ``path`` is an input or another output's file
            (default: give ``option`` another path).

        Returns
        -------
        Path
            ``path``.
        """
        path = Path(path)
        label = option if value is None else f"{option} {value}"
        head = f"{label}:" if value is not None and str(path) == value else f"{label}: {path}"
        fix = fix or f"give {option} another path"
        for in_option, in_path in self.inputs:
            if same_file(path, in_path):
                raise CliError(
                    f"{head} is the {in_option} file {str(in_path)!r} of this command; an "
                    f"output never replaces an input: {fix}"
                )
        for other, other_label in self.claimed:
            if same_file(path, other):
                raise CliError(
                    f"{head} is also written by {other_label}; one command writes each "
                    f"file once: {fix}"
                )
        if (path.exists() or path.is_symlink()) and not self.force:
            raise CliError(f"{head} already exists; use --force to replace it")
        self.claimed.append((path, label))
        return path


def same_file(a: Path, b: Path) -> bool:
    """Whether ``a`` and ``b`` name one file: resolved (links followed), or one inode."""
    if os.path.normcase(a.resolve()) == os.path.normcase(b.resolve()):
        return True
    try:
        return os.path.samefile(a, b)  # hard links, case-insensitive folders
    except OSError:  # one of them does not exist (yet)
        return False


def output_file(value: str, force: bool, option: str, suffixes: tuple[str, ...] = ()) -> Path:
    """Return ``value`` as a file to write, checked before any work.

    The check of :meth:`Outputs.file` for a command with one output and no input.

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
    return Outputs(force).file(value, option, suffixes)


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
        from mwip.control.gains import TUNABLE, apply_gains

        default = controller if controller in TUNABLE else None
        protocol = protocol.replace(controllers=apply_gains(protocol.controllers, gains, default))
    return protocol


def controller_help(what: str) -> str:
    """Return the help of a controller argument: every built-in name, and ``MODULE:ATTR``.

    The names come from :data:`mwip.control.catalog.ALL_CONTROLLERS`, so a controller added
    to the catalogue appears in every command's ``--help``.

    Parameters
    ----------
    what : str
        What the argument is for (``"the controller to run"``).

    Returns
    -------
    str
    """
    from mwip.control.catalog import ALL_CONTROLLERS
    from mwip.studies.entries import REFERENCE_FORMS

    return (f"{what}: a built-in name ({', '.join(ALL_CONTROLLERS)}) or MODULE:ATTR, "
            f"{REFERENCE_FORMS} (the current folder is on the import path)")  # fmt: skip


def _user_modules_importable() -> None:
    # ``mwip`` run as a console script has its bin folder, not the current folder, on
    # sys.path; a MODULE:ATTR beside the user's scenario file should import as with
    # ``python -m mwip``.
    if "" not in sys.path and os.getcwd() not in sys.path:
        sys.path.insert(0, os.getcwd())


def _option_error(option: str, value: str, exc: Exception) -> CliError:
    text = " ".join(str(exc).split())
    own = f"controller {value.strip()!r}: "
    return CliError(f"{option} {value}: {text.removeprefix(own)}")


def controller_entry(value: str, option: str = "--controller"):
    """Return the controller argument ``value`` as a checked study entry.

    Through :func:`mwip.studies.entries.study_controller`, the one classification of
    controllers: a built-in name, or ``MODULE:ATTR`` naming a controller object, a factory
    or a class. Every command's controller argument goes through here.

    Parameters
    ----------
    value : str
        The argument as given.
    option : str
        The option, for the error (``"--controller"``).

    Returns
    -------
    StudyController
        Its :meth:`~mwip.studies.entries.StudyController.build` makes the controller.
    """
    from mwip.studies.entries import study_controller

    _user_modules_importable()
    try:
        return study_controller(value)
    except ValueError as exc:
        raise _option_error(option, value, exc) from None


def controller_entries(value: str, option: str = "--controllers"):
    """Return a comma-separated controller argument as checked study entries.

    Each item as :func:`controller_entry` takes it; names unique
    (:func:`mwip.studies.entries.study_controllers`).

    Parameters
    ----------
    value : str
        The argument as given (``"dscndo,mypkg.ctrl:MyController"``).
    option : str
        The option, for the error.

    Returns
    -------
    tuple of StudyController
    """
    from mwip.studies.entries import study_controllers

    _user_modules_importable()
    try:
        return study_controllers(value)
    except ValueError as exc:
        raise _option_error(option, value, exc) from None


def build_controller(entry, case, protocol, option: str = "--controller"):
    """Return the controller of ``entry`` for ``case`` under ``protocol``.

    A built-in is designed as :func:`mwip.sim.protocol.make_controller` designs it; a
    user's factory or class is called with ``(case.nominal, protocol)``, and whatever it
    raises becomes one line naming the argument, as does a user's controller made for
    another sampling period than the protocol's.

    Parameters
    ----------
    entry : StudyController
        From :func:`controller_entry`.
    case : Case
        The case run.
    protocol : Protocol
        The command's protocol.
    option : str
        The option, for the error.

    Returns
    -------
    controller
    """
    from mwip.errors import MwipError
    from mwip.studies.entries import KIND_BUILTIN, KIND_FACTORY

    if entry.kind == KIND_BUILTIN:
        return entry.build(case, protocol)
    try:
        controller = entry.build(case, protocol)
    except MwipError as exc:  # what it returned is not a controller, or mwip refused it
        raise _option_error(option, entry.name, exc) from None
    except Exception as exc:  # the user's code: report what it raised, in one line
        if entry.kind != KIND_FACTORY:
            raise
        why = " ".join(str(exc).split()) or "no message"
        raise CliError(
            f"{option} {entry.name}: calling it with (params, protocol) raised "
            f"{type(exc).__name__}: {why}"
        ) from None
    ts = getattr(controller, "sampling_period", None)
    if ts is not None and not math.isclose(ts, protocol.sampling_period, rel_tol=1e-9):
        raise CliError(
            f"{option} {entry.name}: built for a sampling period of {ts:g} s, but the protocol "
            f"(--scenario, or the paper's) samples every {protocol.sampling_period:g} s; build "
            "it for protocol.sampling_period (a factory or a class is given the protocol)"
        )
    return controller


def compiled_controller(controller, entry, what: str, option: str = "--controller"):
    """Return ``controller`` when it is compiled, else say in one line why it must be.

    Parameters
    ----------
    controller : controller
        What :func:`build_controller` made.
    entry : StudyController
        Its entry (for the error).
    what : str
        What needs a compiled controller (``"export-c writes C"``).
    option : str
        The option, for the error.

    Returns
    -------
    CompiledController or ClassicController
        ``controller`` (a classic one when :mod:`mwip.codegen.classic` writes it as C).
    """
    from mwip.codegen.classic import exports_classic
    from mwip.control.base import CompiledController
    from mwip.control.numba_controller import NumbaController

    if not (isinstance(controller, CompiledController) or exports_classic(controller)):
        kind = "a numba controller" if isinstance(controller, NumbaController) else (
            "a Python controller"
        )  # fmt: skip
        raise CliError(
            f"{option} {entry.name}: is a {type(controller).__name__}, {kind}; "
            f"{what} from compiled ones only (a built-in name, or MODULE:ATTR naming a "
            "mwip.control.CompiledController, or a factory or class that returns one)"
        )
    return controller
