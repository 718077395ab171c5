"""Gymnasium environments on the simulator's compiled loop (extra ``mwip[rl]``).

Importing this module registers

- ``mwip/Balance-v0``: stay upright and hold position under the protocol's pushes
  (:class:`BalanceEnv`; ``gymnasium.make_vec(..., vectorization_mode="vector_entry_point")``
  gives :class:`BalanceVectorEnv`, N robots stepped in one compiled, threaded call).

``mwip/Drive-v0`` (tracking speed and yaw-rate commands) comes with the driving
controller. :class:`ControllerPolicy` runs any mwip controller as a policy::

    import gymnasium as gym
    import mwip.envs

    env = gym.make("mwip/Balance-v0")
    policy = mwip.envs.ControllerPolicy.from_name("dscndo", env)
    obs, info = env.reset(seed=0)
    done = False
    while not done:
        obs, reward, terminated, truncated, info = env.step(policy(obs))
        done = terminated or truncated
"""

from __future__ import annotations

try:
    import gymnasium as _gym
except ImportError as exc:  # pragma: no cover - depends on the environment
    raise ImportError(
        "mwip.envs needs gymnasium: pip install 'mwip[rl]' (or pip install gymnasium)"
    ) from exc

from .balance import RESET_OPTIONS, BalanceEnv
from .policy import ControllerPolicy
from .vector import BalanceVectorEnv

__all__ = ["BalanceEnv", "BalanceVectorEnv", "ControllerPolicy", "RESET_OPTIONS", "BALANCE_ID"]

BALANCE_ID = "mwip/Balance-v0"

if BALANCE_ID not in _gym.registry:
    _gym.register(
        id=BALANCE_ID,
        entry_point="mwip.envs.balance:BalanceEnv",
        vector_entry_point="mwip.envs.vector:BalanceVectorEnv",
    )
