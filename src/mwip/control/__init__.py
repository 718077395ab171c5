"""Controllers: the paper's NDO, DSC and DSCNDO, the LQR baseline, and simple feedbacks."""
from .base import MEASUREMENT_NAMES, CompiledController, StateFeedback, ZeroController

__all__ = ["CompiledController", "StateFeedback", "ZeroController", "MEASUREMENT_NAMES"]
