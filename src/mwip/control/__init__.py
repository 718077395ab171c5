"""Controllers: the paper's NDO, DSC and DSCNDO, the LQR baseline, and simple feedbacks.

All are discrete-time controllers behind the simulator's interface
(``reset(y0) -> memory``, ``step(memory, y) -> (torque, memory)``), built from NOMINAL
parameters, never from the plant's true ones.
"""

from mwip.control.base import MEASUREMENT_NAMES, CompiledController, StateFeedback, ZeroController
from mwip.control.dsc import DSC, DSCNDO, DSCGains, StabilityMargins, stability_margins
from mwip.control.lqr import (
    LQR,
    LQR_STATE_NAMES,
    PAPER_LQR_GAIN,
    LinearModel,
    asbuilt_loop_eigenvalues,
    linearize,
    lqr_gain,
    sampled_loop_eigenvalues,
)
from mwip.control.ndo import NDO, PAPER_X_INV, ndo_gain, ndo_rate, observer_rates, sigma2
from mwip.control.tracking import LQI, DriveDSCNDO, DriveGains

__all__ = [
    "CompiledController", "StateFeedback", "ZeroController", "MEASUREMENT_NAMES",
    "DriveDSCNDO", "DriveGains", "LQI",
    "DSC", "DSCNDO", "DSCGains", "StabilityMargins", "stability_margins",
    "LQR", "LQR_STATE_NAMES", "PAPER_LQR_GAIN", "LinearModel", "linearize", "lqr_gain",
    "sampled_loop_eigenvalues",
    "asbuilt_loop_eigenvalues",
    "NDO", "PAPER_X_INV", "ndo_gain", "ndo_rate", "observer_rates", "sigma2",
]  # fmt: skip
