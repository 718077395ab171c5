"""Check the arguments that the plant's numpy wrappers share.

The wrappers are :mod:`mwip.plant.model` and :mod:`mwip.plant.sensors`; the checks
cover the packed parameters, a state and a vector of given length.
"""

from __future__ import annotations

import numpy as np

from mwip.errors import ParameterError
from mwip.plant.params import RobotParams


def params_array(params: RobotParams) -> np.ndarray:
    """``params`` packed for the kernels (:meth:`RobotParams.to_array`)."""
    if not isinstance(params, RobotParams):
        raise ParameterError(f"params must be a RobotParams, got {type(params).__name__}")
    return params.to_array()


def vector(value, n: int, name: str) -> np.ndarray:
    """``value`` as a float64 vector of ``n`` entries, or a ValueError naming ``name``."""
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (n,):
        raise ParameterError(f"{name} must have shape ({n},), got {arr.shape}")
    return arr


def state_array(state) -> np.ndarray:
    """Return a model state of 6 entries, or 8 with the axle position, as float64."""
    arr = np.asarray(state, dtype=np.float64)
    if arr.shape not in ((6,), (8,)):
        raise ParameterError(
            f"state must have 6 entries [psi, theta, alpha, psi_dot, theta_dot, alpha_dot] "
            f"or 8 (plus x, y); got shape {arr.shape}"
        )
    return arr
