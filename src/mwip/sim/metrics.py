"""Performance metrics of a run (the paper's Table IV and what a reader needs beside it).

All values are SI/radians; tables convert to degrees for people.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from mwip.sim.result import SimulationResult

__all__ = ["RunMetrics", "run_metrics", "METRIC_UNITS"]


@dataclass(frozen=True)
class RunMetrics:
    """Scalar summary of one run.

    ``rms_tilt`` and ``rms_yaw`` are the paper's Table IV errors (RMS of theta and alpha
    about zero over the run, at the sampling instants). A fallen run is summarised over
    the part before the fall.
    """

    rms_tilt: float  # rad
    rms_yaw: float  # rad
    peak_tilt: float  # rad, max |theta|
    rms_torque: float  # N m, over both wheels
    final_speed: float  # m/s, forward speed at the end
    distance: float  # m, axle midpoint from its start
    saturation: float  # fraction of samples where a wheel was at the limit
    fell: bool
    status: str
    duration: float  # s, simulated before the end or the fall

    @property
    def saturated(self) -> bool:
        """Whether a wheel was at the torque limit in any sample."""
        return self.saturation > 0.0

    def as_dict(self) -> dict:
        """Return the metrics as a ``{name: value}`` dict (units: :data:`METRIC_UNITS`)."""
        return asdict(self)


METRIC_UNITS = {
    "rms_tilt": "rad",
    "rms_yaw": "rad",
    "peak_tilt": "rad",
    "rms_torque": "N m",
    "final_speed": "m/s",
    "distance": "m",
    "saturation": "1",
    "duration": "s",
}


def _rms(values: np.ndarray) -> float:
    return float(math.sqrt(np.mean(np.square(values)))) if values.size else math.nan


def run_metrics(result: SimulationResult) -> RunMetrics:
    """Compute the metrics of ``result``.

    Parameters
    ----------
    result : SimulationResult
        A finished run.

    Returns
    -------
    RunMetrics
        Its metrics (units: :data:`METRIC_UNITS`).
    """
    theta = result.state[:, 1]
    alpha = result.state[:, 2]
    at_limit = result.at_limit
    return RunMetrics(
        rms_tilt=_rms(theta),
        rms_yaw=_rms(alpha),
        peak_tilt=float(np.max(np.abs(theta))),
        rms_torque=_rms(result.torque),
        final_speed=float(result.forward_speed[-1]),
        distance=result.distance,
        saturation=float(np.mean(at_limit)) if at_limit.size else 0.0,
        fell=result.fell,
        status=result.status,
        duration=float(result.time[-1]),
    )
