"""Every exception mwip raises on purpose, in one place.

As python-control's ``control/exception.py``.

All derive from :class:`MwipError`. A bad argument, of a wrong value or of a wrong type,
is a :class:`ParameterError`, which derives from both :class:`ValueError` and
:class:`TypeError` (as numpy's ``AxisError`` derives from two), so code catching either
standard exception catches it; the output-folder error derives from
:class:`FileExistsError`. Messages name the field, the
value and what is allowed, in one line.
"""

from __future__ import annotations

__all__ = [
    "MwipError",
    "ParameterError",
    "ScenarioFileError",
    "OutputExistsError",
    "SchedulerError",
    "ResourceError",
    "ControllerError",
    "ToolchainError",
    "EmulationError",
    "LogError",
]


class MwipError(Exception):
    """Base class of the errors mwip raises on purpose."""


class ParameterError(MwipError, ValueError, TypeError):
    """A parameter, option or argument has a value or type that is not allowed."""


class ScenarioFileError(ParameterError):
    """A scenario file could not be read or has a bad key or value."""


class OutputExistsError(MwipError, FileExistsError):
    """The output folder or file already holds results."""


class SchedulerError(ParameterError):
    """The Dask scheduler could not be reached or used."""


class ResourceError(ParameterError):
    """A run or study would need more memory (or time) than allowed."""


class ControllerError(ParameterError):
    """A controller returned something the loop cannot use (wrong shape, not a number)."""


class ToolchainError(MwipError):
    """A compiler or emulator that a firmware build or run needs is missing or failed."""


class EmulationError(MwipError):
    """The emulated microcontroller stopped answering, crashed or answered out of turn."""


class LogError(ParameterError):
    """An identification log (CSV + TOML) is missing, malformed or cannot identify.

    Bad columns, non-uniform time, too short, no excitation, saturated torque: the log
    cannot identify the parameters asked for.
    """
