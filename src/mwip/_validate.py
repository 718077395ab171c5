"""The checks of user-given numbers: a real or whole number (not a bool), in a range.

Every dataclass and function that takes numbers from a user (parameters, motors, IMUs,
estimators, scenarios, sensors, protocols, gains, controllers, studies) checks them here,
so they all accept the same types (Python and numpy integers and floats), reject the same
ones (bool, str, complex, None), and raise the same error,
:class:`mwip.errors.ParameterError` (a ``ValueError`` and a ``TypeError``), with one
message format, ``owner.field = value: must be ...``, that names the field, the value and
what is allowed.
"""

from __future__ import annotations

import math
import numbers
from typing import TypeGuard

import numpy as np

from mwip.errors import ParameterError

__all__ = ["is_real", "real_number", "whole_number"]


def is_real(value: object) -> TypeGuard[numbers.Real | np.integer | np.floating]:
    """Whether ``value`` is a real number that is not a bool (Python or numpy).

    Parameters
    ----------
    value : object
        Anything.

    Returns
    -------
    bool
        True for Python and numpy integers and floats (NaN and inf included).
    """
    if isinstance(value, (bool, np.bool_)):
        return False
    return isinstance(value, (numbers.Real, np.integer, np.floating))


def _number_text(x: float) -> str:
    """``x`` short (``0``, ``0.5``, ``1e-06``) where that is exact, else its repr."""
    short = f"{x:g}"
    return short if float(short) == x else repr(float(x))


def _bound_text(lo, hi, lo_open: bool, hi_open: bool, unit: str) -> str:
    u = f" {unit}" if unit else ""
    parts = []
    if lo is not None:
        parts.append(f"{'>' if lo_open else '>='} {_number_text(lo)}")
    if hi is not None:
        parts.append(f"{'<' if hi_open else '<='} {_number_text(hi)}")
    return " and ".join(parts) + u if parts else ""


def real_number(
    owner: str,
    name: str,
    value: object,
    *,
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = False,
    hi_open: bool = False,
    finite: bool = True,
    unit: str = "",
    why: str = "",
) -> float:
    """``value`` as a float, checked to be a real number within the bounds.

    Parameters
    ----------
    owner : str
        What the value belongs to (``"MotorParams"``); empty for a bare argument name.
    name : str
        The field or argument (``"resistance"``).
    value : object
        The value to check.
    lo, hi : float, optional
        Lower and upper bounds (in the value's unit); None for none.
    lo_open, hi_open : bool
        Whether the bound itself is excluded (``> lo`` rather than ``>= lo``).
    finite : bool
        False admits +-inf (within the bounds); NaN is never admitted.
    unit : str
        The value's unit, printed after the bounds (``"s"``, ``"N m"``).
    why : str
        Appended to the message in parentheses (the reason for a range, what inf means).

    Returns
    -------
    float
        ``float(value)``.

    Raises
    ------
    ParameterError
        ``owner.name = value: must be ...``, naming what is allowed: not a real number
        (bool, str, complex, None, arrays), NaN, inf where not admitted, out of bounds.
    """
    where = f"{owner}.{name}" if owner else name
    tail = f" ({why})" if why else ""
    if not is_real(value):
        raise ParameterError(f"{where} = {value!r}: must be a real number{tail}")
    v = float(value)
    below = lo is not None and (v <= lo if lo_open else v < lo)
    above = hi is not None and (v >= hi if hi_open else v > hi)
    if math.isnan(v) or (finite and math.isinf(v)) or below or above:
        if lo is not None and hi is not None:  # an interval: finite by its bounds
            u = f" {unit}" if unit else ""
            interval = (
                f"{'(' if lo_open else '['}{_number_text(lo)}, "
                f"{_number_text(hi)}{')' if hi_open else ']'}"
            )
            raise ParameterError(f"{where} = {value!r}: must lie in {interval}{u}{tail}")
        rule = _bound_text(lo, hi, lo_open, hi_open, unit)
        kind = "a finite value" if finite else "a value"
        rule = f" {rule}" if rule else ""
        raise ParameterError(f"{where} = {value!r}: must be {kind}{rule}{tail}")
    return v


def whole_number(
    owner: str,
    name: str,
    value: object,
    *,
    minimum: int | None = None,
    maximum: int | None = None,
    why: str = "",
) -> int:
    """``value`` as an int, checked to be a whole number within the bounds.

    Parameters
    ----------
    owner : str
        What the value belongs to; empty for a bare argument name.
    name : str
        The field or argument.
    value : object
        The value to check: a Python or numpy integer, not a bool (``2.0`` is refused).
    minimum, maximum : int, optional
        Inclusive bounds; None for none.
    why : str
        Appended to the message in parentheses.

    Returns
    -------
    int
        ``int(value)``.

    Raises
    ------
    ParameterError
        ``owner.name = value: must be a whole number >= minimum and <= maximum``.
    """
    where = f"{owner}.{name}" if owner else name
    tail = f" ({why})" if why else ""
    if isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_)):
        v = int(value)
        if (minimum is None or v >= minimum) and (maximum is None or v <= maximum):
            return v
    rule = []
    if minimum is not None:
        rule.append(f">= {minimum}")
    if maximum is not None:
        rule.append(f"<= {maximum}")
    text = " and ".join(rule)
    raise ParameterError(
        f"{where} = {value!r}: must be a whole number{' ' + text if text else ''}{tail}"
    )
