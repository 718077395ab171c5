"""Every exception mwip raises on purpose, in one place (as python-control's
``control/exception.py``).

All derive from :class:`MwipError`. The ones about a bad value also derive from
:class:`ValueError`, and the output-folder one from :class:`FileExistsError`, so code
written against the standard exceptions keeps working. Messages name the field, the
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
    "LogError",
]


class MwipError(Exception):
    """Base class of the errors mwip raises on purpose."""


class ParameterError(MwipError, ValueError):
    """A parameter, option or argument has a value that is not allowed."""


class ScenarioFileError(ParameterError):
    """A scenario file could not be read or has a bad key or value."""


class OutputExistsError(MwipError, FileExistsError):
    """The output folder or file already holds results."""


class SchedulerError(ParameterError):
    """The Dask scheduler could not be reached or used."""


class ResourceError(ParameterError):
    """A run or study would need more memory (or time) than allowed."""


class ControllerError(MwipError, ValueError):
    """A controller returned something the loop cannot use (wrong shape, not a number)."""


class LogError(ParameterError):
    """An identification log (CSV + TOML) is missing, malformed or cannot identify the
    parameters asked for: bad columns, non-uniform time, too short, no excitation,
    saturated torque."""
