"""Compiled step of the environments: the simulator's plant, sensors and actuator.

This module is the ONLY place in :mod:`mwip.envs` that uses the simulator's private
kernels (``mwip.simulation._measure``, ``_initial_encoders``, ``_advance``, ``_finite``,
and the loop inputs of :func:`mwip.simulation.loop_inputs`). One environment step is one sample of
:func:`mwip.simulate`'s loop, cut where the controller sits:

- :func:`env_reset` does what ``simulate`` does before its first sample: the encoders'
  readings one period before t = 0 and the measurement of the initial state;
- :func:`env_step` takes the action as the controller's torque (clipped to the actuator
  limit), integrates the plant over one period with ``_advance`` (zero-order hold,
  actuation delay, external pushes), checks for a fall or divergence exactly as the
  simulator does, and measures the new state for the next observation.

So an environment driven with a controller's torques gives ``simulate``'s numbers bit for
bit (``tests/test_envs.py``). :func:`batch_step` runs :func:`env_step` for a range of
robots in one compiled call that releases the GIL, so threads can share a batch.

Arrays are read and written through the named slots below, never bare indices:

- ``P``: the plant, :meth:`mwip.RobotParams.to_array` layout;
- ``K``: a robot's configuration (``K_*`` slots);
- ``W``: a robot's loop memory (``W_*`` slots), changed only by these kernels;
- ``D``: external torques at the RK4 stage times, as ``loop_inputs(scenario).D``;
- ``noise``: the sensor noise of each sample, one row per observation.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..simulation import (
    Scenario,
    _advance,
    _finite,
    _initial_encoders,
    _measure,
    _NoiseStream,
    loop_inputs,
)

# Slots of the configuration row K (float64; counts stored as whole numbers).
(
    K_SLOPE,  # ground slope (rad)
    K_RES,  # encoder resolution (rad per count); 0 = ideal encoders
    K_TS,  # sampling period Ts (s)
    K_H,  # RK4 substep (s)
    K_NSUB,  # substeps per period
    K_NDELAY,  # actuation delay (substeps)
    K_LIMIT,  # actuator limit per wheel (N m); action 1 is this torque
    K_FALL,  # fall angle (rad)
    K_NSTEPS,  # steps per episode (truncation)
) = range(9)
K_SIZE = 9

# Slots of the loop memory W (float64).
W_STATE = 0  # true 8-state [psi, theta, alpha, psi_dot, theta_dot, alpha_dot, x, y]
W_ENC_R = 8  # encoder readings at the last sample (rad of motor angle)
W_ENC_L = 9
W_U_R = 10  # torque applied over the last period (N m)
W_U_L = 11
W_STEP = 12  # steps taken since reset
W_X0 = 13  # axle position at reset (m)
W_Y0 = 14
W_SIZE = 15

# Status codes returned by env_step.
ST_RUNNING = 0
ST_FELL = 1
ST_DIVERGED = 2
ST_BAD_ACTION = -1  # non-finite action: nothing was changed

# Reward (documented in BalanceEnv's docstring): each penalty is bounded and the weights
# sum to 1, so a step's reward lies in [0, 1] and falling early never pays.
#   r = 1 - TILT_WEIGHT min(|theta| / TILT_SCALE, 1)^2 - DRIFT_WEIGHT min(d / DRIFT_SCALE, 1)^2
#         - YAW_WEIGHT min(|alpha| / YAW_SCALE, 1)^2 - EFFORT_WEIGHT (u_r^2 + u_l^2) / (2 U^2)
# The heading term is there because without it a learned policy held "position" by
# driving in small circles.
TILT_SCALE = 0.2  # rad
TILT_WEIGHT = 0.4
DRIFT_SCALE = 1.0  # m
DRIFT_WEIGHT = 0.3
YAW_SCALE = 0.5  # rad
YAW_WEIGHT = 0.2
EFFORT_WEIGHT = 0.1


def configuration(scenario: Scenario) -> np.ndarray:
    """The configuration row ``K`` of ``scenario`` (see the ``K_*`` slots)."""
    L = loop_inputs(scenario, count=0)  # the loop's scalars; no samples needed
    K = np.empty(K_SIZE)
    K[K_SLOPE] = L.slope
    K[K_RES] = L.enc_res
    K[K_TS] = L.Ts
    K[K_H] = L.h
    K[K_NSUB] = L.n_sub
    K[K_NDELAY] = L.n_delay
    K[K_LIMIT] = L.torque_limit
    K[K_FALL] = L.fall_angle
    K[K_NSTEPS] = scenario.n_steps
    return K


def disturbance_table(scenario: Scenario) -> np.ndarray:
    """External torques at the RK4 stage times of the whole episode (simulate's table)."""
    return loop_inputs(scenario).D


def noise_table(scenario: Scenario) -> np.ndarray:
    """Sensor noise of the episode's ``n_steps + 1`` observations, shape (n_steps + 1, 2).

    The first ``n_steps`` rows are ``simulate``'s (the same generator, drawn in order);
    the last one is for the observation after the final step, which ``simulate`` does not
    take.
    """
    return _NoiseStream(scenario).take(scenario.n_steps + 1)


def initial_memory(scenario: Scenario) -> np.ndarray:
    """The loop memory ``W`` before :func:`env_reset`: the initial state, nothing else."""
    W = np.zeros(W_SIZE)
    s0 = scenario.initial_state
    W[W_STATE : W_STATE + len(s0)] = s0
    W[W_X0] = W[W_STATE + 6]
    W[W_Y0] = W[W_STATE + 7]
    return W


@njit(cache=True, nogil=True)
def _state(W):
    return (W[0], W[1], W[2], W[3], W[4], W[5], W[6], W[7])


@njit(cache=True, nogil=True)
def env_reset(P, K, W, noise, obs):
    """Start an episode from the state in ``W``: encoders, first measurement into ``obs``."""
    s = _state(W)
    res = K[K_RES]
    Ts = K[K_TS]
    enc_r, enc_l = _initial_encoders(P, s, res, Ts)
    enc_r, enc_l = _measure(P, K[K_SLOPE], s, res, Ts, noise[0, 0], noise[0, 1], enc_r, enc_l, obs)
    W[W_ENC_R] = enc_r
    W[W_ENC_L] = enc_l
    W[W_U_R] = 0.0
    W[W_U_L] = 0.0
    W[W_STEP] = 0.0


@njit(cache=True, nogil=True)
def env_step(P, K, W, D, noise, action, obs):
    """One sample: ``action`` (fractions of the limit) over one period; returns
    ``(reward, status)``, status one of the ``ST_*`` codes.

    The new measurement goes into ``obs``; after a divergence ``obs`` keeps the last one.
    """
    a_r = action[0]
    a_l = action[1]
    if not (math.isfinite(a_r) and math.isfinite(a_l)):
        return 0.0, ST_BAD_ACTION
    limit = K[K_LIMIT]
    u_r = min(max(a_r, -1.0), 1.0) * limit
    u_l = min(max(a_l, -1.0), 1.0) * limit
    slope = K[K_SLOPE]
    n_sub = int(K[K_NSUB])
    step = int(W[W_STEP])
    s = _advance(
        P, slope, _state(W), W[W_U_R], W[W_U_L], u_r, u_l, int(K[K_NDELAY]), D, step * n_sub,
        n_sub, K[K_H],
    )  # fmt: skip
    for i in range(8):
        W[W_STATE + i] = s[i]
    W[W_U_R] = u_r
    W[W_U_L] = u_l
    W[W_STEP] = step + 1
    if not _finite(s):
        return 0.0, ST_DIVERGED
    enc_r, enc_l = _measure(
        P, slope, s, K[K_RES], K[K_TS], noise[step + 1, 0], noise[step + 1, 1], W[W_ENC_R],
        W[W_ENC_L], obs,
    )  # fmt: skip
    W[W_ENC_R] = enc_r
    W[W_ENC_L] = enc_l
    tilt = min(abs(s[1]) / TILT_SCALE, 1.0)
    drift = min(math.hypot(s[6] - W[W_X0], s[7] - W[W_Y0]) / DRIFT_SCALE, 1.0)
    yaw = min(abs(s[2]) / YAW_SCALE, 1.0)
    effort = (u_r * u_r + u_l * u_l) / (2.0 * limit * limit)
    reward = (
        1.0
        - TILT_WEIGHT * tilt * tilt
        - DRIFT_WEIGHT * drift * drift
        - YAW_WEIGHT * yaw * yaw
        - EFFORT_WEIGHT * effort
    )
    status = ST_FELL if abs(s[1]) > K[K_FALL] else ST_RUNNING
    return reward, status


@njit(cache=True, nogil=True)
def batch_step(P, K, W, D, noise, actions, active, obs, reward, status, lo, hi):
    """:func:`env_step` for every robot ``i`` in ``lo <= i < hi`` with ``active[i]``.

    ``P``, ``K``, ``W``, ``noise``, ``actions``, ``obs`` have one row (block) per robot;
    ``D`` is shared. Inactive robots are left untouched. The GIL is released, so threads
    can step disjoint ranges of robots at the same time.
    """
    for i in range(lo, hi):
        if active[i]:
            r, st = env_step(P[i], K[i], W[i], D, noise[i], actions[i], obs[i])
            reward[i] = r
            status[i] = st
