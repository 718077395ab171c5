"""Any mwip controller as a policy of the environments (measurement in, action out)."""

from __future__ import annotations

import math

import numpy as np

from mwip.control.motor_drive import VoltageDrive
from mwip.errors import ControllerError, ParameterError
from mwip.sim.protocol import make_controller

__all__ = ["ControllerPolicy"]


def _action_for(u: float, limit: float) -> float:
    """Return the action ``a`` in [-1, 1] whose torque ``a * limit`` is ``u``.

    Exactly where a float64 can do it (``u / limit * limit`` can miss ``u`` by one unit of
    round-off).
    """
    a = u / limit
    if a * limit != u:
        for b in (math.nextafter(a, math.inf), math.nextafter(a, -math.inf)):
            if b * limit == u:
                return b
    return a


class ControllerPolicy:
    """A discrete-time mwip controller acting in a Balance or a Drive environment.

    The environment is a :class:`~mwip.envs.BalanceEnv` or a :class:`~mwip.envs.DriveEnv`.

    Each call is one sample of :func:`mwip.simulate`'s loop: the controller's ``step``
    on the observation's measurement y (and, for a controller that tracks commands,
    ``accepts_command``, the observation's command [v_d, omega_d] in Drive-v0; zeros in
    Balance-v0, as ``simulate`` hands without a command), the torque clipped to the limit,
    the controller told the applied torque (``applied``), and the torque returned as an
    action (a fraction of the limit). The first call of an episode (or after
    :meth:`reset`) starts the controller's memory from that observation, as ``simulate``
    does at t = 0.

    Parameters
    ----------
    controller
        A built-in controller (:mod:`mwip.control`) or any object with
        ``reset(y0)``/``step(memory, y)`` (and optionally ``applied``).
    torque_limit : float
        The environment's U (N m per wheel), ``env.torque_limit``.

    With the DC-motor model the env itself does the firmware's torque-to-duty conversion,
    so the policy runs the torque controller (:meth:`from_name` unwraps the protocol's
    :class:`~mwip.control.motor_drive.VoltageDrive`; rerun an episode with
    ``simulate(env.protocol.motor_drive(policy.controller), env.scenario)``).

    Also usable with vectorised observations, shape (n, 5) or (n, 7): one memory per
    robot, and
    :meth:`predict` follows stable-baselines3's ``predict(obs, state, episode_start)``.
    """

    def __init__(self, controller, torque_limit: float) -> None:
        for attr in ("reset", "step"):
            if not callable(getattr(controller, attr, None)):
                raise ParameterError(
                    f"controller {controller!r} has no {attr}() method; a controller needs "
                    "reset(y0) -> memory and step(memory, y) -> (torque, memory)"
                )
        limit = float(torque_limit)
        if not (math.isfinite(limit) and limit > 0.0):
            raise ParameterError(f"torque_limit = {torque_limit!r}: must be finite and > 0 N m")
        ts = getattr(controller, "sampling_period", None)
        self.controller = controller
        self.torque_limit = limit
        self.sampling_period = ts
        self._applied = getattr(controller, "applied", None)
        self._tracks = bool(getattr(controller, "accepts_command", False))
        self._memory: list = []

    @classmethod
    def from_name(cls, name: str, env) -> ControllerPolicy:
        """Design controller ``name`` for ``env``.

        ``name`` is one of :func:`mwip.sim.protocol.make_controller` (``"dscndo"``,
        ``"dsc"``, ``"lqr"``, ``"lqr-paper"``, the tracking ``"dscndo-drive"``, ``"lqi"``),
        designed on the env's case's nominal robot (as built), for its protocol's sampling
        period and torque limit.
        """
        env = getattr(env, "unwrapped", env)
        controller = make_controller(name, env.case, env.protocol)
        if isinstance(controller, VoltageDrive):  # the env converts torque to duty
            controller = controller.controller
        policy = cls(controller, env.torque_limit)
        ts = policy.sampling_period
        if ts is None or not math.isclose(ts, env.sampling_period, rel_tol=1e-9):
            raise ParameterError(  # pragma: no cover - make_controller uses the protocol's Ts
                f"controller {name!r} samples every {policy.sampling_period} s, the env every "
                f"{env.sampling_period} s"
            )
        return policy

    @property
    def name(self) -> str:
        """The controller's name (its ``name`` attribute, else its class name)."""
        return str(getattr(self.controller, "name", type(self.controller).__name__))

    def reset(self) -> None:
        """Forget the controller's memory: the next call starts a new episode."""
        self._memory = []

    def _one(self, i: int, obs: np.ndarray, start: bool) -> np.ndarray:
        y = obs[:5].copy()
        if start:
            self._memory[i] = self.controller.reset(y)
        if self._tracks:
            command = obs[5:7].copy() if obs.size == 7 else np.zeros(2)
            torque, memory = self.controller.step(self._memory[i], y, command)
        else:
            torque, memory = self.controller.step(self._memory[i], y)
        u = np.asarray(torque, dtype=np.float64).reshape(-1)
        if u.shape != (2,) or not np.all(np.isfinite(u)):
            raise ControllerError(
                f"controller {self.name!r} returned torque {torque!r}: must be 2 finite numbers"
            )
        lim = self.torque_limit
        ur = min(max(float(u[0]), -lim), lim)
        ul = min(max(float(u[1]), -lim), lim)
        if self._applied is not None:
            memory = self._applied(memory, np.array([ur, ul]))
        self._memory[i] = memory
        return np.array([_action_for(ur, lim), _action_for(ul, lim)])

    def __call__(self, observation, episode_start=None) -> np.ndarray:
        """Return the action for ``observation``.

        ``observation`` has shape (5,) or (n, 5); Drive-v0: 7 columns, the measurement then the
        command.

        ``episode_start`` (bool, or one per robot) marks a first observation; without it
        a robot starts when it has no memory yet (first call, after :meth:`reset`).
        """
        obs = np.asarray(observation, dtype=np.float64)
        single = obs.ndim == 1
        batch = obs.reshape(1, -1) if single else obs
        if batch.ndim != 2 or batch.shape[1] not in (5, 7):
            raise ParameterError(
                f"observation has shape {obs.shape}: must be (5,) or (n, 5) measurements, "
                "or (7,) or (n, 7) measurements and commands"
            )
        n = batch.shape[0]
        if len(self._memory) != n:
            self._memory = [None] * n
        if episode_start is None:
            starts = [m is None for m in self._memory]
        else:
            starts = np.broadcast_to(np.asarray(episode_start, dtype=bool), (n,)).tolist()
        actions = np.empty((n, 2))
        for i in range(n):
            actions[i] = self._one(i, batch[i], bool(starts[i] or self._memory[i] is None))
        return actions[0] if single else actions

    def predict(self, observation, state=None, episode_start=None, deterministic: bool = True):
        """stable-baselines3's policy interface: ``(action, state)``."""
        return self(observation, episode_start), state
