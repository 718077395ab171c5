"""What the built-in controllers share.

Their configuration array and the checks of the controller interface (sampling period,
torque limit, measurement).

:mod:`mwip.control.base` (the interface and the simple feedbacks), :mod:`~mwip.control.ndo`,
:mod:`~mwip.control.dsc`, :mod:`~mwip.control.tracking` and
:mod:`~mwip.control.numba_controller` build on these. The array's slots are named in
:mod:`mwip.control._kernels` (``C_KIND``, ``C_LIMIT``, ...).
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from mwip._validate import real_number
from mwip.control import _kernels as k
from mwip.errors import ParameterError
from mwip.plant.params import RobotParams

__all__ = [
    "as_measurement",
    "check_sampling_period",
    "check_torque_limit",
    "config_array",
    "read_only",
]


def check_torque_limit(torque_limit: object) -> float:
    """Check the torque limit per wheel (N m): > 0, inf for none; return it as a float."""
    return real_number("", "torque_limit", torque_limit, lo=0.0, lo_open=True, finite=False,
                       unit="N m per wheel (inf for none)")  # fmt: skip


def check_sampling_period(sampling_period: object) -> float:
    """Check the sampling period (s): finite and > 0; return it as a float."""
    return real_number("", "sampling_period", sampling_period, lo=0.0, lo_open=True, unit="s")


def as_measurement(y: object) -> np.ndarray:
    """Return the measurement ``y`` as a float64 array of its 5 entries, or raise."""
    arr = np.asarray(y, dtype=np.float64)
    if arr.shape != (5,):
        raise ParameterError(
            "measurement y must have 5 entries [theta, theta_dot, psi_dot, alpha, alpha_dot], "
            f"got shape {arr.shape}"
        )
    return arr


def read_only(arr: np.ndarray) -> np.ndarray:
    """Make ``arr`` (a controller's configuration or memory) read-only and return it."""
    arr.flags.writeable = False
    return arr


def config_array(
    kind: int,
    *,
    nominal: RobotParams | None,
    sampling_period: float,
    torque_limit: float,
    x_inv: Iterable[float] = (0.0, 0.0, 0.0),
    ndo: bool = False,
    gains: Iterable[float] | np.ndarray = (),
) -> np.ndarray:
    """Build the configuration array of a built-in controller of ``kind`` (``KIND_*``).

    ``nominal`` None is the reference robot; ``gains`` fill the gain slots from
    ``C_GAIN`` on (flattened); ``sampling_period`` and ``torque_limit`` are checked.
    """
    C = np.zeros(k.C_SIZE)
    C[k.C_KIND] = kind
    C[k.C_LIMIT] = check_torque_limit(torque_limit)
    C[k.C_TS] = check_sampling_period(sampling_period)
    C[k.C_NDO] = 1.0 if ndo else 0.0
    C[k.C_XINV : k.C_XINV + 3] = tuple(x_inv)
    nom = nominal if nominal is not None else RobotParams.reference()
    C[k.C_NOM : k.C_GAIN] = nom.to_array()
    flat = np.asarray(gains, dtype=np.float64).ravel()
    C[k.C_GAIN : k.C_GAIN + flat.size] = flat
    return C
