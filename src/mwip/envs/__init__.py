"""Gymnasium environments on the simulator's compiled loop (extra ``mwip[rl]``).

Importing this module registers

- ``mwip/Balance-v0``: stay upright and hold position under the protocol's pushes
  (:class:`BalanceEnv`; ``gymnasium.make_vec(..., vectorization_mode="vector_entry_point")``
  gives :class:`BalanceVectorEnv`, N robots stepped in one compiled, threaded call);
- ``mwip/Drive-v0``: track random forward-speed and yaw-rate commands
  (:class:`DriveEnv`, :class:`DriveVectorEnv`; the command is drawn as
  :class:`CommandDistribution` says and appended to the observation).

Both take the DC-motor actuator model and its randomisation (``motor=``,
``motor_spread=``). :class:`ControllerPolicy` runs any mwip controller as a policy (the
tracking controllers read Drive-v0's command from the observation)::

    import gymnasium as gym
    import mwip.envs

    env = gym.make("mwip/Drive-v0")
    policy = mwip.envs.ControllerPolicy.from_name("dscndo-drive", env)
    obs, info = env.reset(seed=0)
    done = False
    while not done:
        obs, reward, terminated, truncated, info = env.step(policy(obs))
        done = terminated or truncated
"""

from __future__ import annotations

try:
    import gymnasium  # noqa: F401  (a clear error when the extra is missing)
except ImportError as exc:  # pragma: no cover - depends on the environment
    raise ImportError(
        "mwip.envs needs gymnasium: pip install 'mwip[rl]' (or pip install gymnasium)"
    ) from exc

from mwip._gym import register
from mwip.envs._episodes import MOTOR_SPREAD_KEYS, CommandDistribution
from mwip.envs.balance import RESET_OPTIONS, BalanceEnv
from mwip.envs.policy import ControllerPolicy
from mwip.envs.tracking import DriveEnv
from mwip.envs.vector import BalanceVectorEnv, DriveVectorEnv

__all__ = [
    "BalanceEnv",
    "BalanceVectorEnv",
    "DriveEnv",
    "DriveVectorEnv",
    "CommandDistribution",
    "ControllerPolicy",
    "RESET_OPTIONS",
    "MOTOR_SPREAD_KEYS",
    "BALANCE_ID",
    "DRIVE_ID",
]

BALANCE_ID = "mwip/Balance-v0"
DRIVE_ID = "mwip/Drive-v0"

register()
