"""Compiled step of the environments: the simulator's sample, cut where the controller sits.

One environment step is one sample of :func:`mwip.simulate`'s loop, written once in
:mod:`mwip.sim._kernels` and cut where the controller sits:

- :func:`env_reset` does what ``simulate`` does before its first sample
  (``loop_start``: encoders one period before t = 0, no torque, the gyro bias) and
  takes the first observation with the loop's ``sample_start`` (the sensors);
- :func:`env_step` takes the action as the controller's torque and runs the loop's
  ``sample_end`` (the clip to the actuator limit, the plant over one period with the
  zero-order hold, actuation delay, external pushes, with DC motors the firmware's
  torque-to-duty conversion and the voltage-driven motors; the check for a fall or a
  divergence), then ``sample_start`` of the next sample for the new observation
  (today's tilt sensor, or the IMU and its estimators).

So an environment driven with a controller's torques gives ``simulate``'s numbers bit for
bit (``tests/envs/test_envs.py``). :func:`batch_step` runs :func:`env_step` for a range of
robots in one compiled call that releases the GIL, so threads can share a batch;
:func:`batch_step_lanes` does the same with the plant's period of every block of four
robots in SIMD lanes (:mod:`mwip.plant._lanes`), the sample's other parts robot by robot
(its end with the loop's ``sample_finish``), and the robots the lanes cannot take
(:func:`lane_ready`) through :func:`env_step`'s path. A step
ends with the loop's status codes (``CODE_*`` of :mod:`mwip.sim.slots`), or
:data:`CODE_BAD_ACTION`.

Arrays are read and written through named slots, never bare indices: a robot's loop
packed into rows is laid out in :mod:`mwip.sim.slots` (tables ``CONFIG``, ``DEVICES``,
``MEMORY``, ``OBSERVATION``), with the loop's own slots inside:

- ``P``: the plant, :meth:`mwip.RobotParams.to_array` layout;
- ``K``: a robot's configuration (``CFG_*`` slots);
- ``X``: a robot's devices (``DEV_*``): the loop's ``LoopInputs.act`` (``A_*``),
  ``.sense`` (``Z_*``) and ``.imu``;
- ``W``: a robot's loop memory (``W_*``): the loop's carried state (its ``K_*`` slots,
  from ``W_CARRY``) then the episode's step count and start; changed only by these
  kernels;
- ``D``: external torques at the RK4 stage times, the simulator's table over
  ``n_steps + 1`` periods (shared by all robots: the pushes are the protocol's);
- ``G``: a robot's random streams (``RNG_*``, uint64): the generators of the episode's
  sensor noise and IMU normals, seeded from the episode's noise seed as
  :class:`mwip.sim.inputs.NoiseStream` and :class:`~mwip.sim.inputs.IMUNoiseStream` seed
  theirs, and drawn here one observation at a time (:mod:`mwip.envs._random`, NumPy's
  numbers bit for bit), so a reset draws nothing and an episode only the noise of the
  steps it lives; in a vector env also the robot's ``np_random``, which draws the next
  episode's noise seed when :func:`batch_step` resets a robot itself;
- ``noise``, ``imu_noise``: the noise of the current observation, one row (no row of
  ``imu_noise`` without an IMU);
- ``command``: the episode's command, one row per observation (``n_steps + 1``; no rows
  in Balance, which reads none);
- ``obs``: the observation (``OBS_*``): the measurement, in Drive then the command.

Each step hands the loop a window of one sample starting at the episode's step (the
loop's ``first_step``), so the noise rows drawn for that sample are its whole table.
"""

from __future__ import annotations

import contextlib
import math

import gymnasium as gym
import numpy as np
from numba import njit

from mwip._numba_cache import compile_notice, on_first_compile
from mwip.envs._random import (
    STREAM_SIZE,
    bounded_int64,
    seed_stream,
    standard_normal,
    stream_of,
)
from mwip.plant._kernels import forward_speed
from mwip.plant._lanes import B_D, B_P, B_S, B_U, D_ROWS, LANES, lane_state, period_lanes
from mwip.sim import inputs as sim_inputs
from mwip.sim._kernels import (
    borrowed,
    carried_state,
    clip_torque,
    loop_start,
    sample_end,
    sample_finish,
    sample_start,
)
from mwip.sim.inputs import IMU_SPAWN_KEY, LoopInputs, loop_inputs
from mwip.sim.scenario import Scenario
from mwip.sim.slots import (
    A_MODE,
    CFG_FALL,
    CFG_GYRO_NOISE,
    CFG_H,
    CFG_LIMIT,
    CFG_NDELAY,
    CFG_NSTEPS,
    CFG_NSUB,
    CFG_RES,
    CFG_SIZE,
    CFG_SLOPE,
    CFG_TASK,
    CFG_TILT_NOISE,
    CFG_TS,
    CODE_COMPLETED,
    CODE_DIVERGED,
    DEV_ACT,
    DEV_IMU,
    DEV_SENSE,
    DEV_SIZE,
    K_S,
    K_SIZE,
    OBS_OMEGA_D,
    OBS_V_D,
    OBS_Y,
    RNG_EPISODE,
    RNG_IMU,
    RNG_NOISE,
    RNG_SEED,
    W_CARRY,
    W_SIZE,
    W_STEP,
    W_X0,
    W_Y0,
    X_SIZE,
)

TASK_BALANCE = 0.0
TASK_DRIVE = 1.0

#: What :func:`env_step` returns for a non-finite action (nothing was changed); outside
#: the loop's status codes, which are all >= 0.
CODE_BAD_ACTION = -1

#: The noise seeds an episode draws: ``np_random.integers(0, NOISE_SEED_END)``.
NOISE_SEED_END = int(np.iinfo(np.int64).max)

#: Said once per process, as a Gymnasium warning (``gymnasium.logger.warn``), when an
#: environment's kernels compile, which only a cold numba cache makes them do (a fresh
#: install, or after an edit to the package): the first reset and step of a vector env
#: then take about this long of CPU on a shared 2-core EPYC; later processes load them.
COMPILING = compile_notice("the environment's reset and step", 35)

_told: list[bool] = []
# The kernels called in this process (compiled or loaded): nothing to listen for.
_called: set = set()
_NOT_LISTENING = contextlib.nullcontext()


def _tell_compiling() -> None:
    if not _told:
        _told.append(True)
        gym.logger.warn(COMPILING)


@contextlib.contextmanager
def _first_call(kernel):
    with on_first_compile(_tell_compiling):
        yield
    _called.add(kernel)


def compile_watch(kernel):
    """Return the context to call ``kernel`` in: it says :data:`COMPILING` if a kernel compiles.

    The notice of :func:`mwip._numba_cache.on_first_compile`, said once per process.
    After ``kernel``'s first call in this process nothing is listened for, so a step
    pays nothing for it.

    Parameters
    ----------
    kernel : Dispatcher
        The compiled function about to be called.

    Returns
    -------
    context manager
        Listens for compilations of mwip's kernels during ``kernel``'s first call.
    """
    return _NOT_LISTENING if kernel in _called else _first_call(kernel)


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
    """Return the simulator's loop inputs of ``scenario`` without samples.

    Its scalars and device arrays: ``act`` with the true and the nominal motor, ``sense``
    and ``imu``.
    """
    return loop_inputs(scenario, count=0, motor_nominal=motor_nominal)


def configuration(scenario: Scenario, L: LoopInputs, task: float) -> np.ndarray:
    """Return the configuration row ``K`` (the ``CFG_*`` slots) of an episode.

    The episode is ``scenario``, with loop inputs ``L`` (:func:`loop_scalars`).
    """
    K = np.empty(CFG_SIZE)
    K[CFG_SLOPE] = L.slope
    K[CFG_RES] = L.enc_res
    K[CFG_TS] = L.Ts
    K[CFG_H] = L.h
    K[CFG_NSUB] = L.n_sub
    K[CFG_NDELAY] = L.n_delay
    K[CFG_LIMIT] = L.torque_limit
    K[CFG_FALL] = L.fall_angle
    K[CFG_NSTEPS] = scenario.n_steps
    K[CFG_TASK] = task
    K[CFG_TILT_NOISE] = scenario.sensors.tilt_noise
    K[CFG_GYRO_NOISE] = scenario.sensors.gyro_noise
    return K


def devices(L: LoopInputs) -> np.ndarray:
    """Return the device row ``X`` of loop inputs ``L``.

    Actuator (true and nominal motor), sensing and IMU configuration, as the simulator's
    ``loop_inputs`` builds them.
    """
    X = np.empty(DEV_SIZE)
    X[DEV_ACT:DEV_SENSE] = L.act
    X[DEV_SENSE:DEV_IMU] = L.sense
    X[DEV_IMU:DEV_SIZE] = L.imu
    return X


def disturbance_table(scenario: Scenario) -> np.ndarray:
    """Tabulate the external torques at the RK4 stage times of the episode and one period more.

    This is ``simulate``'s table for the first ``n_steps`` periods; the sensors of the
    observation after the last step read the row after them.
    """
    return sim_inputs.disturbance_table(scenario, 0, scenario.n_steps + 1)


def command_table(scenario: Scenario) -> np.ndarray:
    """Tabulate the command at the ``n_steps + 1`` observation instants (zeros without one)."""
    return sim_inputs.command_table(scenario, 0, scenario.n_steps + 1)


def seed_streams(G: np.ndarray, seed: int) -> None:
    """Seed the noise streams of ``G`` with NumPy, for a seed beyond :func:`start_episode`'s.

    ``G[RNG_SEED]`` is left as it is (it holds seeds below 2**63 only).
    """
    stream_of(np.random.default_rng(seed), G[RNG_NOISE : RNG_NOISE + STREAM_SIZE])
    seq = np.random.SeedSequence(seed, spawn_key=(IMU_SPAWN_KEY,))
    stream_of(np.random.default_rng(seq), G[RNG_IMU : RNG_IMU + STREAM_SIZE])


def initial_memory(scenario: Scenario) -> np.ndarray:
    """Return the loop memory ``W`` before :func:`env_reset`: the initial state, nothing else."""
    W = np.zeros(W_SIZE)
    s0 = scenario.initial_state
    state = W_CARRY + K_S
    W[state : state + len(s0)] = s0
    W[W_X0] = W[state + 6]
    W[W_Y0] = W[state + 7]
    return W


@njit(cache=True, nogil=True)
def _carry(W):
    """Return the loop's carried state inside the memory ``W`` (a view)."""
    return W[W_CARRY : W_CARRY + K_SIZE]


@njit(cache=True, nogil=True)
def _loop(P, K, X, D, noise, imu_noise, command, W, step, none):
    """Assemble the simulator's loop inputs of one robot: a window of sample ``step`` alone.

    ``noise`` and ``imu_noise`` hold that sample's rows (:func:`_draw_noise`); ``D`` and
    ``command`` are the episode's tables, of which the window starts at ``step``.
    ``none`` is :func:`_nothing`'s. A step takes the inputs borrowed
    (:func:`mwip.sim._kernels.borrowed`), so that the loop's pieces inlined with them count
    no references: their arrays are views of the step's arguments, which its caller holds.
    """
    aux, jitter, pieces, switch = none
    rows = int(K[CFG_NSUB])
    return LoopInputs(
        P=P,
        slope=K[CFG_SLOPE],
        s0=W[W_CARRY + K_S : W_CARRY + K_S + 8],
        first_step=step,
        n_steps=1,
        n_sub=rows,
        h=K[CFG_H],
        Ts=K[CFG_TS],
        D=D[step * rows :],
        noise=noise,
        enc_res=K[CFG_RES],
        torque_limit=K[CFG_LIMIT],
        fall_angle=K[CFG_FALL],
        n_delay=int(K[CFG_NDELAY]),
        act=X[DEV_ACT:DEV_SENSE],
        sense=X[DEV_SENSE:DEV_IMU],
        imu=X[DEV_IMU:DEV_SIZE],
        imu_noise=imu_noise,
        aux=aux,
        command=command[step:],
        jitter=jitter,
        pieces=pieces,
        switch=switch,
    )


@njit(cache=True, nogil=True)
def _nothing():
    """Return the loop inputs the envs leave empty (made once a call, not once a window)."""
    return (np.empty((0, X_SIZE)),  # nothing recorded
            np.empty(0),  # no sampling jitter (refused by the envs)
            np.empty((0, 0)), np.empty(0, dtype=np.int64))  # fmt: skip


@njit(cache=True, nogil=True)
def _draw_noise(K, G, noise, imu_noise):
    """Draw the next observation's sensor noise (and IMU normals) from the streams in ``G``.

    As ``NoiseStream.take`` and ``IMUNoiseStream.take`` give a row: the draws in order,
    the noise scaled by the sensors' standard deviations.
    """
    st = G[RNG_NOISE : RNG_NOISE + STREAM_SIZE]
    noise[0, 0] = standard_normal(st) * K[CFG_TILT_NOISE]
    noise[0, 1] = standard_normal(st) * K[CFG_GYRO_NOISE]
    if imu_noise.shape[0] > 0:
        st = G[RNG_IMU : RNG_IMU + STREAM_SIZE]
        for k in range(imu_noise.shape[1]):
            imu_noise[0, k] = standard_normal(st)


@njit(cache=True, nogil=True, inline="always")
def _observe(L, K, c, s, obs):
    """Write the observation at the window's sample into ``obs``.

    The loop's start of that sample: the measurement, carried state ``c``, and in Drive
    the command. Inlined: a call would copy the whole of ``L`` (as ``sample_start`` is
    inlined in the loop), a fifth of a Balance step's time.
    """
    sample_start(L, c, s, 0, obs[OBS_Y:OBS_V_D])
    if K[CFG_TASK] == TASK_DRIVE:
        obs[OBS_V_D] = L.command[0, 0]
        obs[OBS_OMEGA_D] = L.command[0, 1]


@njit(cache=True, nogil=True)
def env_reset(P, K, X, W, D, G, noise, imu_noise, command, obs):
    """Start an episode from the state in ``W``: the loop's start, first observation.

    The noise streams of ``G`` must be seeded for the episode (:func:`start_episode`).
    """
    _draw_noise(K, G, noise, imu_noise)
    L = _loop(P, K, X, D, noise, imu_noise, command, W, 0, _nothing())
    c = _carry(W)
    loop_start(L, c)
    W[W_STEP] = 0.0
    _observe(L, K, c, carried_state(c), obs)


@njit(cache=True, nogil=True)
def start_episode(P, K, X, W, W0, D, G, noise, imu_noise, command, obs, seed):
    """Start an episode with noise seed ``seed`` (0 <= seed < 2**63) from loop memory ``W0``.

    A negative ``seed``: the streams of ``G`` are already seeded (:func:`seed_streams`).
    """
    W[:] = W0
    if seed >= 0:
        seed_stream(seed, -1, G[RNG_NOISE : RNG_NOISE + STREAM_SIZE])
        seed_stream(seed, IMU_SPAWN_KEY, G[RNG_IMU : RNG_IMU + STREAM_SIZE])
        G[RNG_SEED] = seed
    env_reset(P, K, X, W, D, G, noise, imu_noise, command, obs)


@njit(cache=True, nogil=True)
def _reward(P, K, W, s, command, step, u_r, u_l):
    limit = K[CFG_LIMIT]
    effort = (u_r * u_r + u_l * u_l) / (2.0 * limit * limit)
    tilt = min(abs(s[1]) / TILT_SCALE, 1.0)
    if K[CFG_TASK] == TASK_DRIVE:
        v = forward_speed(P, K[CFG_SLOPE], s[2], s[3], s[5])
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
def env_step(P, K, X, W, D, G, noise, imu_noise, command, action, obs):
    """Advance one robot by one sample under ``action`` (fractions of the limit).

    Returns ``(reward, status)``, status one of the loop's ``CODE_*`` or
    :data:`CODE_BAD_ACTION`.

    The end of the loop's sample with the action's torque (``sample_end``), then the
    start of the next one (``sample_start``, with its noise drawn) for the new
    observation, which goes into ``obs``; after a divergence ``obs`` keeps the last one.
    """
    return _step_with(P, K, X, W, D, G, noise, imu_noise, command, action, obs, _nothing())


@njit(cache=True, nogil=True)
def _torques(K, action):
    """Return ``(finite, u_r, u_l)``: the action's wheel torques (N m), before the clip.

    The fractions clipped to [-1, 1] times the limit; ``finite`` is False (and the
    torques 0) for a non-finite action.
    """
    a_r = action[0]
    a_l = action[1]
    if not (math.isfinite(a_r) and math.isfinite(a_l)):
        return False, 0.0, 0.0
    limit = K[CFG_LIMIT]
    return True, min(max(a_r, -1.0), 1.0) * limit, min(max(a_l, -1.0), 1.0) * limit


@njit(cache=True, nogil=True)
def _step_with(P, K, X, W, D, G, noise, imu_noise, command, action, obs, none):
    """:func:`env_step` with the empty loop inputs ``none`` (:func:`_nothing`) given."""
    finite, u_r, u_l = _torques(K, action)
    if not finite:
        return 0.0, CODE_BAD_ACTION
    step = int(W[W_STEP])
    L = borrowed(_loop(P, K, X, D, noise, imu_noise, command, W, step, none))
    c = _carry(W)
    s, u_r, u_l, status = sample_end(L, c, carried_state(c), 0, u_r, u_l, None)
    return _next(P, K, X, W, D, G, noise, imu_noise, command, obs, none, step, s, u_r, u_l,
                 status)  # fmt: skip


@njit(cache=True, nogil=True)
def _next(P, K, X, W, D, G, noise, imu_noise, command, obs, none, step, s, u_r, u_l, status):
    """Finish a step after the end of sample ``step``: the next observation, the reward.

    ``s`` is the state the sample ended in, ``u_r``, ``u_l`` the torques it applied and
    ``status`` how it ended (``sample_end``'s). Returns ``(reward, status)``.
    """
    W[W_STEP] = step + 1
    if status == CODE_DIVERGED:
        return 0.0, status
    _draw_noise(K, G, noise, imu_noise)
    L = borrowed(_loop(P, K, X, D, noise, imu_noise, command, W, step + 1, none))
    _observe(L, K, _carry(W), s, obs)
    reward = _reward(P, K, W, s, command, step + 1, u_r, u_l)
    return reward, status


@njit(cache=True, nogil=True)
def _restart(i, P, K, X, W, D, G, noise, imu_noise, command, obs, reward, status, P0, K0, X0,
             W0):  # fmt: skip
    """Start robot ``i``'s next episode in the compiled step (:func:`batch_step`)."""
    P[i] = P0
    K[i] = K0
    X[i] = X0
    seed = bounded_int64(G[i, RNG_EPISODE : RNG_EPISODE + STREAM_SIZE], NOISE_SEED_END)
    start_episode(P[i], K[i], X[i], W[i], W0, D, G[i], noise[i], imu_noise[i], command[i],
                  obs[i], seed)  # fmt: skip
    reward[i] = 0.0
    status[i] = CODE_COMPLETED


@njit(cache=True, nogil=True)
def batch_step(P, K, X, W, D, G, noise, imu_noise, command, actions, autoreset, obs, reward,
               status, P0, K0, X0, W0, reset_here, lo, hi):  # fmt: skip
    """:func:`env_step` for every robot ``i`` in ``lo <= i < hi``; reset those of ``autoreset``.

    ``P``, ``K``, ``X``, ``W``, ``G``, ``noise``, ``imu_noise``, ``command``, ``actions``,
    ``obs`` have one row (block) per robot; ``D`` is shared. A robot of ``autoreset``
    (its episode ended at the previous step) is not stepped: with ``reset_here`` it
    starts its next episode here, reward 0, status completed (the episodes' robot
    ``P0``, ``K0``, ``X0``, ``W0``, the noise seed drawn from its ``np_random`` stream
    as ``np_random.integers(0, NOISE_SEED_END)`` draws it); without, it is left to the
    caller. The GIL is released, so threads can step disjoint ranges of robots at the
    same time.
    """
    none = _nothing()  # once for the range, not once a robot
    for i in range(lo, hi):
        if autoreset[i]:
            if reset_here:
                _restart(i, P, K, X, W, D, G, noise, imu_noise, command, obs, reward, status,
                         P0, K0, X0, W0)  # fmt: skip
            continue
        r, st = _step_with(P[i], K[i], X[i], W[i], D, G[i], noise[i], imu_noise[i],
                           command[i], actions[i], obs[i], none)  # fmt: skip
        reward[i] = r
        status[i] = st


# --------------------------------------------------------------------------------------
# The same step with the plant in lanes


@njit(cache=True, nogil=True)
def lane_ready(K, X, K0):
    """Whether a robot's period can run in lanes (:func:`batch_step_lanes`).

    The robot's rows ``K``, ``X`` (they change only when an episode starts): flat ground,
    a torque source (no DC motors), no actuation delay, and the substeps of the
    episodes' own robot ``K0`` (the protocol's, which every episode shares).
    """
    return (
        K[CFG_SLOPE] == 0.0
        and K[CFG_NDELAY] == 0.0
        and X[DEV_ACT + A_MODE] == 0.0
        and K[CFG_NSUB] == K0[CFG_NSUB]
        and K[CFG_H] == K0[CFG_H]
    )


@njit(cache=True, nogil=True)
def batch_step_lanes(P, K, X, W, D, G, noise, imu_noise, command, actions, autoreset, obs,
                     reward, status, P0, K0, X0, W0, reset_here, lo, hi):  # fmt: skip
    """:func:`batch_step` with the plant's substeps of every block of LANES robots in lanes.

    The same arguments and results. The robots ``lo <= i < hi`` go in blocks of
    :data:`~mwip.plant._lanes.LANES` (the last one short, its empty lanes idle); in each
    block, robot by robot: the reset of those of ``autoreset`` (as :func:`batch_step`),
    the whole scalar step (:func:`env_step`) for a robot that is not
    :func:`lane_ready`, else the action's check and clip (``clip_torque``) and the
    robot's state, torques, parameters and external torques packed into its lane. Then
    one call advances the lanes over the period (:func:`mwip.plant._lanes.period_lanes`:
    the RK4 substeps of ``sample_end`` without a delay, with the polynomial sine and
    cosine), and each lane's robot ends its sample as ``sample_end`` does
    (``sample_finish``) and takes its observation and reward (as :func:`env_step`).
    The numbers differ from :func:`batch_step`'s only by the polynomial sine and cosine
    in the plant (``tests/envs/test_envs_lanes.py`` bounds the difference).
    """
    none = _nothing()
    n_sub = int(K0[CFG_NSUB])
    h = K0[CFG_H]
    n_p = P0.shape[0]
    B = np.zeros((B_D + D_ROWS * n_sub) * LANES)  # period_rows(n_sub) rows
    for lane in range(LANES):  # idle lanes run the episodes' robot at rest
        for k in range(n_p):
            B[(B_P + k) * LANES + lane] = P0[k]
    robot = np.empty(LANES, dtype=np.int64)
    for b in range(lo, hi, LANES):
        active = False
        for lane in range(LANES):
            i = b + lane
            robot[lane] = -1
            if i < hi and autoreset[i]:
                if reset_here:
                    _restart(i, P, K, X, W, D, G, noise, imu_noise, command, obs, reward,
                             status, P0, K0, X0, W0)  # fmt: skip
            elif i < hi and not lane_ready(K[i], X[i], K0):
                r, st = _step_with(P[i], K[i], X[i], W[i], D, G[i], noise[i], imu_noise[i],
                                   command[i], actions[i], obs[i], none)  # fmt: skip
                reward[i] = r
                status[i] = st
            elif i < hi:
                finite, u_r, u_l = _torques(K[i], actions[i])
                if finite:
                    u_r, u_l = clip_torque(K[i, CFG_LIMIT], u_r, u_l)
                    _pack(B, lane, P[i], W[i], D, n_sub, u_r, u_l)
                    robot[lane] = i
                    active = True
                else:
                    reward[i] = 0.0
                    status[i] = CODE_BAD_ACTION
            if robot[lane] < 0:
                for k in range(8):  # an idle lane: at rest, finite
                    B[(B_S + k) * LANES + lane] = 0.0
        if not active:
            continue
        period_lanes(B, h, n_sub)
        for lane in range(LANES):
            i = robot[lane]
            if i < 0:
                continue
            step = int(W[i, W_STEP])
            L = borrowed(
                _loop(P[i], K[i], X[i], D, noise[i], imu_noise[i], command[i], W[i], step, none)
            )
            s = lane_state(B, lane)
            s, u_r, u_l, st = sample_finish(L, _carry(W[i]), s, B[B_U * LANES + lane],
                                            B[(B_U + 1) * LANES + lane])  # fmt: skip
            r, st = _next(P[i], K[i], X[i], W[i], D, G[i], noise[i], imu_noise[i], command[i],
                          obs[i], none, step, s, u_r, u_l, st)  # fmt: skip
            reward[i] = r
            status[i] = st


@njit(cache=True, nogil=True)
def _pack(B, lane, P, W, D, n_sub, u_r, u_l):
    """Put a robot in lane ``lane`` of the period block ``B`` for its next sample.

    Its state (loop memory ``W``), held torques ``u_r``, ``u_l`` (N m, clipped),
    parameters and the external torques of the sample's substeps (rows of ``D`` from
    the sample's first, as ``sample_end`` reads them).
    """
    for k in range(8):
        B[(B_S + k) * LANES + lane] = W[W_CARRY + K_S + k]
    B[B_U * LANES + lane] = u_r
    B[(B_U + 1) * LANES + lane] = u_l
    for k in range(P.shape[0]):
        B[(B_P + k) * LANES + lane] = P[k]
    first = int(W[W_STEP]) * n_sub
    for m in range(n_sub):
        d = D[first + m]
        row = B_D + D_ROWS * m
        for k in range(D_ROWS):
            B[(row + k) * LANES + lane] = d[k]
