"""Compiled step of the environments: the simulator's plant, sensors and actuator.

This module is the ONLY place in :mod:`mwip.envs` that uses the simulator's private
kernels (``mwip.sim.simulation._loop_start``, ``_sense``, ``_actuate``, ``_finite``, the
noise streams and the command table). One environment step is one sample of
:func:`mwip.simulate`'s loop, cut where the controller sits:

- :func:`env_reset` does what ``simulate`` does before its first sample
  (``_loop_start``: encoders one period before t = 0, no torque, the gyro bias) and
  takes the first measurement (``_sense``);
- :func:`env_step` takes the action as the controller's torque (clipped to the actuator
  limit), moves the plant over one period with ``_actuate`` (zero-order hold, actuation
  delay, external pushes; with DC motors the firmware's torque-to-duty conversion and
  the voltage-driven motors), checks for a fall or divergence exactly as the simulator
  does, and measures the new state for the next observation (``_sense``: today's tilt
  sensor, or the IMU and its estimators).

So an environment driven with a controller's torques gives ``simulate``'s numbers bit for
bit (``tests/envs/test_envs.py``). :func:`batch_step` runs :func:`env_step` for a range of
robots in one compiled call that releases the GIL, so threads can share a batch.

Arrays are read and written through the named slots below, never bare indices:

- ``P``: the plant, :meth:`mwip.RobotParams.to_array` layout;
- ``K``: a robot's configuration (``K_*`` slots);
- ``X``: a robot's devices, ``LoopInputs.act`` (``A_*`` slots of :mod:`mwip.sim.simulation`),
  ``.sense`` (``Z_*``) and ``.imu`` one after the other (``X_ACT``, ``X_SENSE``,
  ``X_IMU``);
- ``W``: a robot's loop memory: the simulator's carried state (its ``K_*`` slots,
  ``K_SIZE`` of them) then the ``W_*`` slots; changed only by these kernels;
- ``D``: external torques at the RK4 stage times, the simulator's table over
  ``n_steps + 1`` periods (shared by all robots: the pushes are the protocol's);
- ``noise``, ``imu_noise``, ``command``: the episode's sensor noise, IMU standard normals
  (no rows without an IMU) and command, one row per observation (``n_steps + 1``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from mwip.plant.model import _forward_speed
from mwip.sim import simulation as _sim
from mwip.sim.simulation import (
    A_SIZE,
    X_SIZE,
    Z_SIZE,
    LoopInputs,
    Scenario,
    _actuate,
    _command_table,
    _disturbance_table,
    _finite,
    _IMUNoiseStream,
    _loop_start,
    _NoiseStream,
    _sense,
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
    K_TASK,  # TASK_BALANCE or TASK_DRIVE: the reward, and whether obs carries the command
) = range(10)
K_SIZE = 10

TASK_BALANCE = 0.0
TASK_DRIVE = 1.0

# Slots of the device row X: the simulator's act, sense and imu arrays, in that order.
X_ACT = 0
X_SENSE = X_ACT + A_SIZE
X_IMU = X_SENSE + Z_SIZE

# Slots of the loop memory W (float64): the simulator's carry first.
W_STATE = _sim.K_S  # true 8-state [psi, theta, alpha, psi_dot, theta_dot, alpha_dot, x, y]
W_ENC_R = _sim.K_PREV_R  # encoder readings at the last sample (rad of motor angle)
W_ENC_L = _sim.K_PREV_L
W_U_R = _sim.K_UR  # torque requested (after the limit) over the last period (N m)
W_U_L = _sim.K_UL
W_STEP = _sim.K_SIZE  # steps taken since reset
W_X0 = W_STEP + 1  # axle position at reset (m)
W_Y0 = W_STEP + 2
W_SIZE = W_STEP + 3

# Observation slots: the measurement y (5), then, in Drive, the command.
OBS_Y = 0
OBS_V_D = 5  # commanded forward speed (m/s)
OBS_OMEGA_D = 6  # commanded yaw rate (rad/s)

# Status codes returned by env_step.
ST_RUNNING = 0
ST_FELL = 1
ST_DIVERGED = 2
ST_BAD_ACTION = -1  # non-finite action: nothing was changed

# Balance reward (documented in BalanceEnv's docstring): each penalty is bounded and the
# weights sum to 1, so a step's reward lies in [0, 1] and falling early never pays.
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

# Drive reward (DriveEnv's docstring), the same structure, weights summing to 1:
#   r = 1 - SPEED_WEIGHT min(|v - v_d| / SPEED_SCALE, 1)^2
#         - YAW_RATE_WEIGHT min(|alpha' - omega_d| / YAW_RATE_SCALE, 1)^2
#         - DRIVE_TILT_WEIGHT min(|theta| / TILT_SCALE, 1)^2 - EFFORT_WEIGHT (...)
SPEED_SCALE = 0.5  # m/s
SPEED_WEIGHT = 0.35
YAW_RATE_SCALE = 1.0  # rad/s
YAW_RATE_WEIGHT = 0.25
DRIVE_TILT_WEIGHT = 0.3


def loop_scalars(scenario: Scenario, motor_nominal) -> LoopInputs:
    """The simulator's loop inputs of ``scenario`` without samples: its scalars and
    device arrays (``act`` with the true and the nominal motor, ``sense``, ``imu``)."""
    return loop_inputs(scenario, count=0, motor_nominal=motor_nominal)


def configuration(L: LoopInputs, n_steps: int, task: float) -> np.ndarray:
    """The configuration row ``K`` (see the ``K_*`` slots) of an episode of ``n_steps``
    steps whose loop inputs are ``L`` (:func:`loop_scalars`)."""
    K = np.empty(K_SIZE)
    K[K_SLOPE] = L.slope
    K[K_RES] = L.enc_res
    K[K_TS] = L.Ts
    K[K_H] = L.h
    K[K_NSUB] = L.n_sub
    K[K_NDELAY] = L.n_delay
    K[K_LIMIT] = L.torque_limit
    K[K_FALL] = L.fall_angle
    K[K_NSTEPS] = n_steps
    K[K_TASK] = task
    return K


def devices(L: LoopInputs) -> np.ndarray:
    """The device row ``X`` of loop inputs ``L``: actuator (true and nominal motor),
    sensing and IMU configuration, as the simulator's ``loop_inputs`` builds them."""
    return np.concatenate([L.act, L.sense, L.imu])


def disturbance_table(scenario: Scenario) -> np.ndarray:
    """External torques at the RK4 stage times of the episode and one period more
    (``simulate``'s table for the first ``n_steps`` periods; the sensors of the
    observation after the last step read the row after them)."""
    return _disturbance_table(scenario, 0, scenario.n_steps + 1)


def noise_table(scenario: Scenario) -> np.ndarray:
    """Sensor noise of the episode's ``n_steps + 1`` observations, shape (n_steps + 1, 2).

    The first ``n_steps`` rows are ``simulate``'s (the same generator, drawn in order);
    the last one is for the observation after the final step, which ``simulate`` does not
    take.
    """
    return _NoiseStream(scenario).take(scenario.n_steps + 1)


def imu_noise_table(scenario: Scenario) -> np.ndarray:
    """The IMU's standard normals of the ``n_steps + 1`` observations (no rows without
    an IMU), extending ``simulate``'s draws as :func:`noise_table` does."""
    if scenario.imu is None:
        return np.zeros((0, 9))
    return _IMUNoiseStream(scenario).take(scenario.n_steps + 1)


def command_table(scenario: Scenario) -> np.ndarray:
    """The command at the ``n_steps + 1`` observation instants (zeros without one)."""
    return _command_table(scenario, 0, scenario.n_steps + 1)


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
def _loop(P, K, X, D, noise, imu_noise, command, W):
    """The simulator's loop inputs of one robot's episode (one window from sample 0)."""
    return LoopInputs(
        P=P,
        slope=K[K_SLOPE],
        s0=W[W_STATE : W_STATE + 8],
        first_step=0,
        n_steps=int(K[K_NSTEPS]) + 1,
        n_sub=int(K[K_NSUB]),
        h=K[K_H],
        Ts=K[K_TS],
        D=D,
        noise=noise,
        enc_res=K[K_RES],
        torque_limit=K[K_LIMIT],
        fall_angle=K[K_FALL],
        n_delay=int(K[K_NDELAY]),
        act=X[X_ACT:X_SENSE],
        sense=X[X_SENSE:X_IMU],
        imu=X[X_IMU:],
        imu_noise=imu_noise,
        aux=np.empty((0, X_SIZE)),  # nothing recorded
        command=command,
        jitter=np.empty(0),  # no sampling jitter (refused by the envs)
        pieces=np.empty((0, 0)),
        switch=np.empty(0, dtype=np.int64),
    )


@njit(cache=True, nogil=True)
def _observe(L, K, W, s, step, obs):
    """The observation at sample ``step``: the measurement, and in Drive the command."""
    _sense(L, W, s, step, obs)
    if K[K_TASK] == TASK_DRIVE:
        obs[OBS_V_D] = L.command[step, 0]
        obs[OBS_OMEGA_D] = L.command[step, 1]


@njit(cache=True, nogil=True)
def env_reset(P, K, X, W, D, noise, imu_noise, command, obs):
    """Start an episode from the state in ``W``: the loop's start, first observation."""
    L = _loop(P, K, X, D, noise, imu_noise, command, W)
    _loop_start(L, W)
    W[W_STEP] = 0.0
    _observe(L, K, W, _state(W), 0, obs)


@njit(cache=True, nogil=True)
def _reward(P, K, W, s, command, step, u_r, u_l):
    limit = K[K_LIMIT]
    effort = (u_r * u_r + u_l * u_l) / (2.0 * limit * limit)
    tilt = min(abs(s[1]) / TILT_SCALE, 1.0)
    if K[K_TASK] == TASK_DRIVE:
        v = _forward_speed(P, K[K_SLOPE], s[2], s[3], s[5])
        speed = min(abs(v - command[step, 0]) / SPEED_SCALE, 1.0)
        turn = min(abs(s[5] - command[step, 1]) / YAW_RATE_SCALE, 1.0)
        return (
            1.0
            - SPEED_WEIGHT * speed * speed
            - YAW_RATE_WEIGHT * turn * turn
            - DRIVE_TILT_WEIGHT * tilt * tilt
            - EFFORT_WEIGHT * effort
        )
    drift = min(math.hypot(s[6] - W[W_X0], s[7] - W[W_Y0]) / DRIFT_SCALE, 1.0)
    yaw = min(abs(s[2]) / YAW_SCALE, 1.0)
    return (
        1.0
        - TILT_WEIGHT * tilt * tilt
        - DRIFT_WEIGHT * drift * drift
        - YAW_WEIGHT * yaw * yaw
        - EFFORT_WEIGHT * effort
    )


@njit(cache=True, nogil=True)
def env_step(P, K, X, W, D, noise, imu_noise, command, action, obs):
    """One sample: ``action`` (fractions of the limit) over one period; returns
    ``(reward, status)``, status one of the ``ST_*`` codes.

    The new observation goes into ``obs``; after a divergence ``obs`` keeps the last one.
    """
    a_r = action[0]
    a_l = action[1]
    if not (math.isfinite(a_r) and math.isfinite(a_l)):
        return 0.0, ST_BAD_ACTION
    limit = K[K_LIMIT]
    u_r = min(max(a_r, -1.0), 1.0) * limit
    u_l = min(max(a_l, -1.0), 1.0) * limit
    L = _loop(P, K, X, D, noise, imu_noise, command, W)
    step = int(W[W_STEP])
    s = _actuate(L, W, _state(W), u_r, u_l, step)
    for i in range(8):
        W[W_STATE + i] = s[i]
    W[W_U_R] = u_r
    W[W_U_L] = u_l
    W[W_STEP] = step + 1
    if not _finite(s):
        return 0.0, ST_DIVERGED
    _observe(L, K, W, s, step + 1, obs)
    reward = _reward(P, K, W, s, command, step + 1, u_r, u_l)
    status = ST_FELL if abs(s[1]) > K[K_FALL] else ST_RUNNING
    return reward, status


@njit(cache=True, nogil=True)
def batch_step(P, K, X, W, D, noise, imu_noise, command, actions, active, obs, reward, status,
               lo, hi):  # fmt: skip
    """:func:`env_step` for every robot ``i`` in ``lo <= i < hi`` with ``active[i]``.

    ``P``, ``K``, ``X``, ``W``, ``noise``, ``imu_noise``, ``command``, ``actions``,
    ``obs`` have one row (block) per robot; ``D`` is shared. Inactive robots are left
    untouched. The GIL is released, so threads can step disjoint ranges of robots at the
    same time.
    """
    for i in range(lo, hi):
        if active[i]:
            r, st = env_step(P[i], K[i], X[i], W[i], D, noise[i], imu_noise[i], command[i],
                             actions[i], obs[i])  # fmt: skip
            reward[i] = r
            status[i] = st
