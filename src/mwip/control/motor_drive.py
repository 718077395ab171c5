"""A torque controller driving voltage-controlled DC motors (docs/motor.md)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from mwip.errors import ParameterError
from mwip.plant.motor import MotorParams

__all__ = ["VoltageDrive"]


@dataclass(frozen=True)
class VoltageDrive:
    """A torque controller driving voltage-controlled motors.

    The firmware's torque-to-duty conversion (:func:`mwip.plant.motor.torque_to_duty`,
    docs/motor.md) turns the wrapped controller's torque into a duty.

    Every sample the wrapped controller's wheel torque (clipped to the torque limit) is
    turned into a PWM duty with the NOMINAL motor ``motor_nominal`` and the ESTIMATED
    wheel rate relative to the body; the duty is held over the period and drives the
    scenario's true motor (``Scenario.motor``). The controller is told the torque it
    asked for (the real one is not measured); the difference is a disturbance.
    """

    controller: Any
    motor_nominal: MotorParams

    def __post_init__(self) -> None:
        if not isinstance(self.motor_nominal, MotorParams):
            raise ParameterError(
                "VoltageDrive.motor_nominal must be a MotorParams, got "
                f"{type(self.motor_nominal).__name__}"
            )

    @property
    def name(self) -> str:
        """The wrapped controller's name."""
        return str(getattr(self.controller, "name", type(self.controller).__name__))

    @property
    def sampling_period(self) -> float | None:
        """The wrapped controller's sampling period (s), None if it has none."""
        return getattr(self.controller, "sampling_period", None)
