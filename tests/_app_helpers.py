"""What the app's tests share: a controller factory importable as ``module:attr``."""

from mwip.control.base import ZeroController


def zero_controller(params, protocol):
    """Open loop: no torque (the robot falls)."""
    return ZeroController(sampling_period=protocol.sampling_period)
