"""``mwip/Drive-v0``: track random forward-speed and yaw-rate commands."""

from __future__ import annotations

from mwip.envs._episodes import CommandDistribution
from mwip.envs.balance import BalanceEnv

__all__ = ["DriveEnv", "CommandDistribution"]


class DriveEnv(BalanceEnv):
    """Drive the MWIP: track a random forward-speed and yaw-rate command.

    Everything of :class:`BalanceEnv` (the simulator's compiled loop, the protocol's
    pushes, sensors and actuator, the options, ``randomize``, the motor model and its
    randomisation, termination and truncation) except what the task changes:

    **Command**: each episode draws a piecewise-linear :class:`mwip.sim.profiles.CommandProfile`
    of forward speed ``v_d`` (m/s, along the heading) and yaw rate ``omega_d`` (rad/s)
    from the env's ``np_random`` (after the robot and the motor), as ``commands`` says
    (:class:`CommandDistribution`; default: ramps of 0.5 s to targets uniform in
    +-0.5 m/s and +-1 rad/s, held 1-3 s); ``reset(options={"command": profile})`` gives
    a profile of your own. The episode's :attr:`scenario` carries it (``Scenario.command``),
    so ``simulate`` hands the same command to a tracking controller.

    **Observation** (``Box(-inf, inf, (7,), float64)``): the measurement ``y`` (5, as in
    Balance-v0) and the command at the same sampling instant, ``[v_d, omega_d]``: what
    the tracking controllers (``dscndo-drive``, ``lqi``) read in ``simulate``. Nothing of
    the true state: speed and yaw rate are those the encoders and the gyro measure, and
    position (which the controllers integrate from the encoders) is left to the policy's
    own memory.

    **Reward** per step, from the true state after the step and the command at that
    instant (the one in the returned observation)::

        r = 1 - 0.35 min(|v - v_d| / 0.5 m/s, 1)^2 - 0.25 min(|alpha' - omega_d| / 1 rad/s, 1)^2
              - 0.3 min(|theta| / 0.2 rad, 1)^2 - 0.1 (u_r^2 + u_l^2) / (2 U^2)

    with ``v`` the axle's forward speed over the ground and ``alpha'`` the yaw rate: a
    point for staying up, less for missing the speed, the yaw rate, for leaning and for
    effort. As in Balance-v0 each penalty is bounded and the weights sum to 1, so a step
    pays between 0 and 1 and falling early never pays. Constants in
    :mod:`mwip.envs._kernel` (``SPEED_*``, ``YAW_RATE_*``, ``DRIVE_TILT_WEIGHT``,
    ``TILT_SCALE``, ``EFFORT_WEIGHT``).

    Parameters
    ----------
    commands : CommandDistribution, optional
        How commands are drawn (maximum speed and yaw rate, hold and ramp durations).
    **kwargs
        Those of :class:`BalanceEnv`.
    """

    def __init__(self, *, commands: CommandDistribution | None = None, **kwargs) -> None:
        self._commands = CommandDistribution() if commands is None else commands
        super().__init__(**kwargs)
