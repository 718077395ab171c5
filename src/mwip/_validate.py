"""The one check of user-given numbers: a real, finite number (not a bool), in a range.

Every dataclass and function that takes numbers from a user (parameters, scenarios,
sensors, protocols, gains, studies) checks them here, so they all accept the same types
(Python and numpy integers and floats), reject the same ones (bool, str, complex, None),
and raise the same error, :class:`mwip.errors.ParameterError`, with a message that names
the owner, the field, the value and what is allowed.
"""

from __future__ import annotations

import math
import numbers

import numpy as np

from mwip.errors import ParameterError

__all__ = ["is_real", "real_number", "whole_number"]


def is_real(value) -> bool:
    """A real number that is not a bool (Python or numpy)."""
    if isinstance(value, (bool, np.bool_)):
        return False
    return isinstance(value, (numbers.Real, np.integer, np.floating))


def _bound_text(lo, hi, lo_open: bool, hi_open: bool, unit: str) -> str:
    u = f" {unit}" if unit else ""
    parts = []
    if lo is not None:
        parts.append(f"{'>' if lo_open else '>='} {lo:g}")
    if hi is not None:
        parts.append(f"{'<' if hi_open else '<='} {hi:g}")
    return " and ".join(parts) + u if parts else ""


def real_number(
    owner: str,
    name: str,
    value,
    *,
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = False,
    hi_open: bool = False,
    finite: bool = True,
    unit: str = "",
    why: str = "",
) -> float:
    """``value`` as a float, or a ParameterError naming ``owner.name``, the value and the rule.

    ``lo``/``hi`` bound the value (open bounds with ``lo_open``/``hi_open``); ``finite=False``
    allows +-inf (never NaN). ``why`` is appended to the message (e.g. the reason for a
    plausible range).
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
            interval = f"{'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"
            raise ParameterError(f"{where} = {value!r}: must lie in {interval}{u}{tail}")
        rule = _bound_text(lo, hi, lo_open, hi_open, unit)
        kind = "a finite value" if finite else "a value"
        rule = f" {rule}" if rule else ""
        raise ParameterError(f"{where} = {value!r}: must be {kind}{rule}{tail}")
    return v


def whole_number(
    owner: str,
    name: str,
    value,
    *,
    minimum: int | None = None,
    maximum: int | None = None,
    why: str = "",
) -> int:
    """``value`` as an int (a Python or numpy integer, not a bool), within the bounds."""
    where = f"{owner}.{name}" if owner else name
    tail = f" ({why})" if why else ""
    ok = isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))
    if ok:
        v = int(value)
        ok = (minimum is None or v >= minimum) and (maximum is None or v <= maximum)
    if not ok:
        rule = []
        if minimum is not None:
            rule.append(f">= {minimum}")
        if maximum is not None:
            rule.append(f"<= {maximum}")
        text = " and ".join(rule)
        raise ParameterError(
            f"{where} = {value!r}: must be a whole number{' ' + text if text else ''}{tail}"
        )
    return v
