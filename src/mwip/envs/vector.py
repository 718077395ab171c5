"""N robots of ``mwip/Balance-v0`` or ``mwip/Drive-v0`` stepped in one compiled call."""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

import gymnasium as gym
import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from mwip.envs import _kernel as kn
from mwip.envs._episodes import (
    CommandDistribution,
    Episode,
    EpisodeFacts,
    Episodes,
    checked_action,
)
from mwip.envs._random import STREAM_SIZE, set_generator, stream_of
from mwip.errors import ParameterError, ResourceError
from mwip.plant.cases import Case
from mwip.plant.motor import MotorParams
from mwip.sim.inputs import memory_limit
from mwip.sim.protocol import Protocol
from mwip.sim.scenario import SensorModel
from mwip.sim.slots import (
    CODE_COMPLETED,
    K_S,
    RNG_EPISODE,
    RNG_SEED,
    STATUS_NAMES,
    W_CARRY,
    W_STEP,
)

__all__ = [
    "BalanceVectorEnv",
    "DriveVectorEnv",
    "MIN_ROBOTS_PER_THREAD",
    "MAX_NUM_ENVS",
    "RESET_SECONDS_PER_ROBOT",
]

#: By default a thread is added per this many robots (up to the usable cores). Handing a
#: chunk to a pool thread and waiting for it costs about 170 us on the 2-core machine the
#: benchmarks ran on, as much as stepping some 150 robots; measured there, a second thread
#: is slower at 256 robots (0.6-0.8x), and faster from about 1024 (1.1x; 1.3x at 4096).
MIN_ROBOTS_PER_THREAD = 1024

#: Most robots a vector env takes. ``reset`` draws each robot's episode from its own
#: generator (so robot ``i`` is exactly a ``BalanceEnv`` seeded with ``s + i``): with
#: ``randomize``, a motor spread or Drive-v0's command a Scenario built and checked and its
#: loop inputs, about :data:`RESET_SECONDS_PER_ROBOT` of Python per robot; this bound keeps
#: such a full reset to about 20 s on the 2-core machine that measured it.
MAX_NUM_ENVS = 32768
#: Time a full ``reset`` takes per robot (s), measured on that machine: Balance-v0 with
#: ``randomize`` (10 s episodes) or Drive-v0, 0.5-0.9 ms of CPU; Balance-v0's own robot
#: (only the noise seed drawn) about 0.06 ms.
RESET_SECONDS_PER_ROBOT = 6e-4


def _check_num_envs(num_envs: int, episodes: Episodes) -> None:
    """Refuse a vector env too large to reset in reasonable time or to fit in memory.

    Raises
    ------
    ResourceError
        When ``num_envs`` exceeds :data:`MAX_NUM_ENVS`, or the robots' arrays
        (:meth:`Episodes.robot_bytes` each) exceed :func:`mwip.sim.inputs.memory_limit`.
    """
    per_robot = episodes.robot_bytes()
    need, limit = num_envs * per_robot, memory_limit()
    if need > limit:
        most = min(MAX_NUM_ENVS, limit // per_robot)
        raise ResourceError(
            f"num_envs = {num_envs}: {num_envs} robots of {episodes.n_steps} steps would need "
            f"about {need / 2**30:.3g} GiB, more than the {limit / 2**30:.3g} GiB allowed "
            f"(half the memory, or MWIP_MAX_MEMORY); at most num_envs = {most}"
        )
    if num_envs > MAX_NUM_ENVS:
        raise ResourceError(
            f"num_envs = {num_envs}: a reset would take about "
            f"{num_envs * RESET_SECONDS_PER_ROBOT:.0f} s (each robot's episode is drawn in "
            f"Python, about {RESET_SECONDS_PER_ROBOT * 1e3:.1g} ms a robot); at most "
            f"num_envs = {MAX_NUM_ENVS} (run several vector envs for more)"
        )


class BalanceVectorEnv(EpisodeFacts, VectorEnv):
    """``num_envs`` robots of :class:`BalanceEnv` as one ``gymnasium.vector.VectorEnv``.

    One ``step`` advances every robot by one sampling period: the robots are split into
    one contiguous chunk per thread, and each chunk is one compiled call
    (:func:`mwip.envs._kernel.batch_step`) that releases the GIL, so the chunks run in
    parallel (this thread steps the first, a thread pool the others). Robot ``i`` is
    exactly a :class:`BalanceEnv` with the same arguments (with ``lanes=False``; with
    the default SIMD lanes, to the polynomial sine and cosine of the plant, below):
    ``reset(seed=s)`` seeds robot ``i`` with ``s + i`` as ``SyncVectorEnv`` does.
    ``reset(options=...)`` applies the same options to every robot (plus ``reset_mask``).

    **Autoreset** (``metadata["autoreset_mode"]`` is Gymnasium's
    ``AutoresetMode.NEXT_STEP``, the default of ``SyncVectorEnv`` since Gymnasium 1.0):
    the step in which a robot's episode ends returns its last observation with
    ``terminated`` or ``truncated`` set and ``info["status"]`` (``"fell"``,
    ``"diverged"``, ``"completed"``); the NEXT step resets that robot instead of
    stepping it: its action is ignored, it returns the new episode's first observation,
    reward 0, ``terminated = truncated = False``, and the reset's infos (``run``,
    ``noise_seed``, ``slope``, each with its ``_key`` mask), as ``reset()`` of a
    :class:`BalanceEnv` would, from the robot's own ``np_random`` (no options). A
    policy's action for a robot in the step after its episode ended is thus wasted, as
    with every next-step vector env of Gymnasium. When the next episode is the robots'
    own with a new noise seed (no ``randomize``, no ``motor_spread``; Balance-v0), the
    compiled step resets the robot itself (:func:`mwip.envs._kernel.batch_step`: the
    noise seed drawn from the robot's ``np_random`` stream, bit for bit what
    ``np_random.integers`` draws), so frequent falls cost almost nothing; otherwise the
    robot is reset in Python after the compiled step. Both are tested step for step
    against single envs reset by hand (``tests/envs/test_envs_reset.py``) and against
    ``SyncVectorEnv``.

    **SIMD lanes** (``lanes=True``, the default): the plant's RK4 substeps of a block of
    four robots run in one AVX2 register's four lanes
    (:func:`mwip.envs._kernel.batch_step_lanes`, :mod:`mwip.plant._lanes`); everything
    else (the action's check and clip, the sensors and their noise, the reward, the end
    of an episode and the autoreset) runs robot by robot as before, so only the plant's
    sine and cosine differ: a polynomial within 4.5e-16 of libm's. The states,
    observations and rewards stay within 1e-12 of the scalar step's per step and the
    episodes end at the same steps (tested over 1500 random-action steps of 32 robots:
    every end agreed). Robots the lanes cannot take run the scalar step, decided robot
    by robot from its episode's rows: on a slope (the lanes are for flat ground), with
    the DC-motor model, or with an actuation delay. Balance-v0's and Drive-v0's robots,
    on flat ground with a torque source, take the lanes. ``lanes=False`` steps every
    robot with the scalar step, :func:`mwip.simulate`'s numbers bit for bit (robot ``i``
    is then exactly a single env, as tested).

    Parameters are those of :class:`BalanceEnv`, plus ``num_envs``, ``threads`` (how
    many threads step the robots; default one per :data:`MIN_ROBOTS_PER_THREAD` robots,
    at most one per usable core, since handing work to a thread has a fixed cost) and
    ``lanes`` (bool, default True: the plant in SIMD lanes; False: the scalar step).
    ``num_envs`` is at most :data:`MAX_NUM_ENVS` and what fits in
    :func:`mwip.sim.inputs.memory_limit` (a ResourceError before anything is allocated). A step
    waits for its slowest chunk, so threads pay only when the cores are free. ``render()``
    returns a frame per robot (``render_mode="rgb_array"``).
    """

    metadata = {
        "render_modes": ["rgb_array"],
        "render_fps": 200,
        "autoreset_mode": AutoresetMode.NEXT_STEP,
    }

    def __init__(
        self,
        num_envs: int = 1,
        *,
        case: str | Case | None = None,
        protocol: Protocol | None = None,
        randomize: bool = False,
        perturb: float = 0.2,
        slope_range_deg: float = 0.0,
        study_seed: int = 0,
        slope: float | None = None,
        sensors: SensorModel | None = None,
        motor: str | MotorParams | None = None,
        motor_spread: dict[str, float] | None = None,
        render_mode: str | None = None,
        threads: int | None = None,
        lanes: bool = True,
    ) -> None:
        if not isinstance(lanes, bool):
            raise ParameterError(
                f"lanes = {lanes!r}: must be True (the plant in SIMD lanes) "
                "or False (the scalar step, simulate's numbers bit for bit)"
            )
        if threads is not None and (
            isinstance(threads, bool) or not isinstance(threads, (int, np.integer)) or threads < 1
        ):
            raise ParameterError(
                f"threads = {threads!r}: must be None (one per usable core) or a whole number >= 1"
            )
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)):
            raise ParameterError(f"num_envs = {num_envs!r}: must be a whole number >= 1")
        if num_envs < 1:
            raise ParameterError(f"num_envs = {num_envs!r}: must be a whole number >= 1")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ParameterError(f"render_mode = {render_mode!r}: choose rgb_array or None")
        self._episodes = Episodes(
            case, protocol, randomize, perturb, slope_range_deg, study_seed, slope, sensors,
            motor, motor_spread, self._commands,
        )  # fmt: skip
        n = int(num_envs)
        _check_num_envs(n, self._episodes)  # before allocating the robots' arrays
        self.num_envs = n
        self.render_mode = render_mode
        ts = self._episodes.sampling_period
        self.metadata = {**self.metadata, "render_fps": round(1.0 / ts)}
        size = self._episodes.obs_size
        self.single_observation_space = gym.spaces.Box(-np.inf, np.inf, (size,), np.float64)
        self.single_action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float64)
        self.observation_space = batch_space(self.single_observation_space, n)
        self.action_space = batch_space(self.single_action_space, n)
        self._robots = self._episodes.robots(n)
        self._W = self._robots.W
        self._obs = self._robots.obs
        self._rewards = np.zeros(n)
        self._status = np.zeros(n, dtype=np.int64)
        self._rngs: list[np.random.Generator | None] = [None] * n
        # Each robot's episode; None: one the compiled step started (the episodes' own
        # robot, noise seed in G[i, RNG_SEED]).
        self._current = np.full(n, None, dtype=object)
        self._status_names = np.array(STATUS_NAMES, dtype=object)
        self._autoreset = np.zeros(n, dtype=bool)
        self._started = False
        if threads is None:
            cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else 1
            threads = min(cores, max(1, n // MIN_ROBOTS_PER_THREAD))
        # Contiguous chunks of robots, one per thread; this thread steps the first.
        n_chunks = max(1, min(int(threads), n))
        edges = np.linspace(0, n, n_chunks + 1).round().astype(int)
        self._chunks = [(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:], strict=True)]
        self._pool = ThreadPoolExecutor(n_chunks - 1) if n_chunks > 1 else None
        self.lanes = lanes
        self._batch_step = kn.batch_step_lanes if lanes else kn.batch_step

    # --- one robot ---------------------------------------------------------------------
    def _reset_one(self, i: int, seed: int | None, options: dict | None) -> dict:
        # The robot's np_random lives in G[i, RNG_EPISODE:] (the compiled step draws from
        # it when it resets the robot); the Generator is its Python face.
        stream = self._robots.G[i, RNG_EPISODE : RNG_EPISODE + STREAM_SIZE]
        rng = self._rngs[i]
        if seed is not None or rng is None:
            rng, _ = seeding.np_random(seed)
            self._rngs[i] = rng
        else:
            set_generator(rng, stream)
        episode = self._episodes.draw(rng, options)
        stream_of(rng, stream)
        self._episodes.load(episode, self._robots, i)
        self._current[i] = episode
        return episode.info

    def _episode(self, i: int) -> Episode:
        episode = self._current[i]
        if episode is None:  # started by the compiled step: the episodes' own robot
            seed = int(self._robots.G[i, RNG_SEED])
            info = {"run": -1, "noise_seed": seed, "slope": self._episodes.slope_of_rows}
            episode = Episode(self._episodes, info, seed, None, None)
            self._current[i] = episode
        return episode

    # --- Gymnasium API -----------------------------------------------------------------
    def reset(self, *, seed=None, options: dict | None = None):
        """Start an episode of the robots of ``reset_mask`` (all by default; Gymnasium API)."""
        n = self.num_envs
        if seed is None:
            seeds: list[int | None] = [None] * n
        elif isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
            seeds = [int(seed) + i for i in range(n)]
        else:
            seeds = list(seed)
            if len(seeds) != n:
                raise ParameterError(
                    f"seed has {len(seeds)} entries: give one per robot (num_envs = {n}), "
                    "one int, or None"
                )
        options = dict(options) if options else {}
        mask = options.pop("reset_mask", None)
        if mask is None:
            mask = np.ones(n, dtype=bool)
        else:
            mask = np.asarray(mask)
            if mask.shape != (n,) or mask.dtype != np.bool_ or not mask.any():
                raise ParameterError(
                    f"reset_mask must be a bool array of shape ({n},) with a True entry"
                )
        infos: dict = {}
        for i in np.flatnonzero(mask):
            infos = self._add_info(
                infos, self._reset_one(int(i), seeds[i], options or None), int(i)
            )
        self._autoreset[mask] = False
        self._started = True
        return self._obs.copy(), infos

    def step(self, actions):
        """Apply ``actions``, shape (num_envs, 2), over one sampling period (Gymnasium API)."""
        if not self._started:
            raise ParameterError("step() called before reset(): call reset()")
        a = checked_action(actions, self.num_envs, "actions")
        autoreset = self._autoreset
        e, r = self._episodes, self._robots
        P0, K0, X0, W0 = e.rows
        args = (
            r.P, r.K, r.X, r.W, e.disturbance, r.G, r.noise, r.imu_noise, r.command,
            np.ascontiguousarray(a), autoreset, r.obs, self._rewards, self._status,
            P0, K0, X0, W0, e.seed_only,
        )  # fmt: skip
        batch_step = self._batch_step
        with kn.compile_watch(batch_step):
            others = [self._pool.submit(batch_step, *args, lo, hi) for lo, hi in self._chunks[1:]]
            batch_step(*args, *self._chunks[0])
            for future in others:
                future.result()
        active = ~autoreset
        terminated = active & (self._status != CODE_COMPLETED)
        truncated = active & (self._W[:, W_STEP] >= e.n_steps)
        ended = terminated | truncated
        infos: dict = {}
        if ended.any():
            names = np.full(self.num_envs, None, dtype=object)
            names[ended] = self._status_names[self._status[ended]]
            infos = {"status": names, "_status": ended.copy()}
        if autoreset.any():
            restarted = np.flatnonzero(autoreset)
            if e.seed_only:  # started in the compiled step
                self._current[restarted] = None
                r.own_robot[restarted] = True
                # The reset infos, as SyncVectorEnv gathers them.
                infos |= {
                    "run": np.where(autoreset, -1, 0), "_run": autoreset.copy(),
                    "noise_seed": np.where(autoreset, r.G[:, RNG_SEED].astype(np.int64), 0),
                    "_noise_seed": autoreset.copy(),
                    "slope": np.where(autoreset, e.slope_of_rows, 0.0), "_slope": autoreset,
                }  # fmt: skip
            else:
                for i in restarted:
                    infos = self._add_info(infos, self._reset_one(int(i), None, None), int(i))
                    self._rewards[i] = 0.0
        self._autoreset = ended
        return self._obs.copy(), self._rewards.copy(), terminated, truncated, infos

    def close_extras(self, **kwargs) -> None:
        """Shut the worker threads down."""
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None

    def render(self):
        """Return every robot's current frame, a tuple of RGB arrays."""
        if self.render_mode is None:
            gym.logger.warn("render() without a render_mode: make the env with render_mode=...")
            return None
        return tuple(self._frame(self._W[i], self._episode(i).scenario)
                     for i in range(self.num_envs))  # fmt: skip

    # --- what the episodes are (and case, protocol, ...: EpisodeFacts) ------------------
    @property
    def scenarios(self) -> tuple:
        """Each robot's current episode as a :class:`mwip.Scenario`."""
        return tuple(self._episode(i).scenario for i in range(self.num_envs))

    @property
    def states(self) -> np.ndarray:
        """True 8-states of the robots, shape (num_envs, 8)."""
        return self._W[:, W_CARRY + K_S : W_CARRY + K_S + 8].copy()


class DriveVectorEnv(BalanceVectorEnv):
    """``num_envs`` robots of :class:`~mwip.envs.DriveEnv` as one vector environment.

    A ``gymnasium.vector.VectorEnv``: :class:`BalanceVectorEnv` with Drive-v0's command,
    observation and reward (robot ``i`` is exactly a ``DriveEnv`` seeded with ``s + i``).

    Parameters: ``commands`` (:class:`~mwip.envs.CommandDistribution`) and those of
    :class:`BalanceVectorEnv`.
    """

    def __init__(
        self, num_envs: int = 1, *, commands: CommandDistribution | None = None, **kwargs
    ) -> None:
        self._commands = CommandDistribution() if commands is None else commands
        super().__init__(num_envs, **kwargs)
