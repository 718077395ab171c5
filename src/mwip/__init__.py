"""mwip: the mobile wheeled inverted pendulum of Huang et al. (IEEE TCST 2015)."""
from .params import REFERENCE_LOAD, BodyPart, RobotParams, body_from_parts

__all__ = ["RobotParams", "BodyPart", "body_from_parts", "REFERENCE_LOAD"]
__version__ = "0.1.0"
