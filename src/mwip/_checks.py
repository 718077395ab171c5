"""Validation of the fields of the frozen parameter dataclasses (motor, IMU, estimators).

One rule per call, one message format: ``Owner.field = value: must be ...``, raised as
:class:`mwip.errors.ParameterError` (a ``ValueError``).
"""

from __future__ import annotations

import math

import numpy as np

from mwip.errors import ParameterError

_REAL = (int, float, np.integer, np.floating)


def real(owner: str, name: str, value, *, low: float | None = None, strict: bool = False,
         high: float | None = None, high_strict: bool = False,
         allow_inf: bool = False) -> float:  # fmt: skip
    """``value`` as a float, checked to be a real number in the given range.

    ``low``/``high`` bound it (``strict``: exclusive); ``allow_inf`` admits +inf (a limit
    that is off).
    """
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, _REAL):
        raise ParameterError(f"{owner}.{name} = {value!r}: must be a real number")
    v = float(value)
    if math.isnan(v) or (math.isinf(v) and not (allow_inf and v > 0)):
        allowed = "finite or inf (off)" if allow_inf else "finite"
        raise ParameterError(f"{owner}.{name} = {value!r}: must be {allowed}")
    if low is not None and (v <= low if strict else v < low):
        raise ParameterError(
            f"{owner}.{name} = {value!r}: must be {'>' if strict else '>='} {low!r}"
        )
    if high is not None and (v >= high if high_strict else v > high):
        op = "<" if high_strict else "<="
        raise ParameterError(f"{owner}.{name} = {value!r}: must be {op} {high!r}")
    return v


def whole(owner: str, name: str, value, *, low: int = 0) -> int:
    """``value`` as an int >= ``low``."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise ParameterError(f"{owner}.{name} = {value!r}: must be a whole number")
    if value < low:
        raise ParameterError(f"{owner}.{name} = {value!r}: must be >= {low}")
    return int(value)
