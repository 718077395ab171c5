"""Share what the single and the vector environments have in common.

Each episode's scenario (the robot, the motors, the command), the compiled arrays of
the robots, and what the envs report about their episodes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from mwip._validate import real_number
from mwip.envs import _kernel as kn
from mwip.envs import _render
from mwip.errors import ParameterError
from mwip.plant.cases import CASES, Case, get_case
from mwip.plant.motor import MotorParams
from mwip.plant.robots import ROBOTS, get_robot
from mwip.sim.profiles import CommandProfile
from mwip.sim.protocol import Protocol, paper_protocol
from mwip.sim.scenario import Scenario, SensorModel
from mwip.sim.slots import (
    CFG_SIZE,
    DEV_SIZE,
    K_S,
    K_SIZE,
    K_UL,
    K_UR,
    OBS_SIZE,
    OBS_V_D,
    RNG_SIZE,
    W_CARRY,
    W_SIZE,
)
from mwip.studies.montecarlo.draws import draw_run

#: Keys ``reset(options=...)`` accepts (Drive-v0 also takes ``command``).
RESET_OPTIONS = ("run", "slope", "sensors", "noise_seed")
#: Motor parameters ``motor_spread`` may randomise (relative half-ranges).
MOTOR_SPREAD_KEYS = ("resistance", "torque_constant", "coulomb_friction", "supply_voltage")
#: Largest relative half-range of ``motor_spread``.
MAX_MOTOR_SPREAD = 0.5


def _whole(name: str, value, minimum: int = 0) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ParameterError(f"{name} = {value!r}: must be a whole number >= {minimum}")
    return int(value)


@dataclass(frozen=True)
class CommandDistribution:
    """How ``mwip/Drive-v0`` draws each episode's command.

    The command is a :class:`mwip.sim.profiles.CommandProfile`.

    From rest (``v_d = omega_d = 0`` at t = 0), segment after segment until the episode
    is covered: a ramp over ``ramp_s`` to a target drawn uniformly, ``v_d`` in
    [-``max_speed_m_per_s``, ``max_speed_m_per_s``] and ``omega_d`` in
    [-``max_yaw_rate_rad_per_s``, ``max_yaw_rate_rad_per_s``], then a hold of a duration
    drawn uniformly in ``hold_s = (shortest, longest)``. All draws come from the env's
    ``np_random``, so ``reset(seed=...)`` reproduces the command.

    Parameters
    ----------
    max_speed_m_per_s : float
        Largest commanded forward speed (m/s), >= 0 (0: yaw commands only).
    max_yaw_rate_rad_per_s : float
        Largest commanded yaw rate (rad/s), >= 0.
    hold_s : (float, float)
        Shortest and longest hold of a segment's target (s), 0 < shortest <= longest.
    ramp_s : float
        Duration of the ramp to each new target (s), >= 0 (0: steps).
    """

    max_speed_m_per_s: float = 0.5
    max_yaw_rate_rad_per_s: float = 1.0
    hold_s: tuple[float, float] = (1.0, 3.0)
    ramp_s: float = 0.5

    def __post_init__(self) -> None:
        o = "CommandDistribution"
        for name, unit in (("max_speed_m_per_s", "m/s"), ("max_yaw_rate_rad_per_s", "rad/s"),
                           ("ramp_s", "s")):  # fmt: skip
            object.__setattr__(self, name, real_number(o, name, getattr(self, name), lo=0.0,
                                                       unit=unit))  # fmt: skip
        hold = self.hold_s
        if isinstance(hold, (str, bytes)) or not hasattr(hold, "__len__") or len(hold) != 2:
            raise ParameterError(
                f"{o}.hold_s = {hold!r}: must be 2 durations (shortest, longest) in s"
            )
        lo = real_number(o, "hold_s[0]", hold[0], lo=0.0, lo_open=True, unit="s")
        hi = real_number(o, "hold_s[1]", hold[1], lo=lo, unit="s (>= hold_s[0])")
        object.__setattr__(self, "hold_s", (lo, hi))

    def draw(self, rng: np.random.Generator, duration: float) -> CommandProfile:
        """Draw a command covering ``duration`` (s) from ``rng``."""
        segments: list[tuple[str, float, Any, Any]] = []
        t = 0.0
        v_max, w_max = self.max_speed_m_per_s, self.max_yaw_rate_rad_per_s
        lo, hi = self.hold_s
        while t < duration:
            v = float(rng.uniform(-v_max, v_max))
            w = float(rng.uniform(-w_max, w_max))
            hold = float(rng.uniform(lo, hi))
            segments += [("ramp", self.ramp_s, v, w), ("hold", hold, None, None)]
            t += self.ramp_s + hold
        return CommandProfile.from_segments(segments)


def _check_motor_spread(spread) -> dict[str, float]:
    if spread is None:
        return {}
    if not isinstance(spread, dict):
        raise ParameterError(
            f"motor_spread = {spread!r}: must be a dict of relative half-ranges, keys among "
            f"{', '.join(MOTOR_SPREAD_KEYS)}"
        )
    unknown = sorted(set(spread) - set(MOTOR_SPREAD_KEYS))
    if unknown:
        raise ParameterError(
            f"motor_spread key(s) {', '.join(map(repr, unknown))} unknown; allowed: "
            f"{', '.join(MOTOR_SPREAD_KEYS)}"
        )
    return {
        key: real_number("", f"motor_spread[{key!r}]", spread[key], lo=0.0,
                         hi=MAX_MOTOR_SPREAD, unit="(relative)")
        for key in MOTOR_SPREAD_KEYS
        if key in spread
    }  # fmt: skip


def _check_no_jitter(sensors: SensorModel, where: str) -> None:
    if sensors.sampling_jitter > 0.0:
        raise ParameterError(
            f"{where}.sampling_jitter = {sensors.sampling_jitter!r}: the environments step "
            "at exact multiples of Ts; use 0 (simulate and the studies model the jitter)"
        )


def _with_motor(protocol: Protocol, motor) -> Protocol:
    """Return ``protocol`` with the motor option applied.

    The option is a preset's name (its motor, rotor inertia and gear ratio) or a
    MotorParams (with the protocol's gear ratio).
    """
    if motor is None:
        return protocol
    if isinstance(motor, str):
        p = get_robot(motor)
        return protocol.replace(motor=p.motor, rotor_inertia=p.params.rotor_inertia,
                                gear_ratio=p.params.gear_ratio)  # fmt: skip
    if isinstance(motor, MotorParams):
        return protocol.replace(motor=motor)
    raise ParameterError(
        f"motor must be a MotorParams, a robot preset ({', '.join(ROBOTS)}) or None, got "
        f"{type(motor).__name__}"
    )


def spread_motor(nominal: MotorParams, spread: dict[str, float], rng) -> MotorParams:
    """Draw a motor around ``nominal``.

    Each parameter of ``spread`` is scaled by a factor uniform in [1 - f, 1 + f], in
    :data:`MOTOR_SPREAD_KEYS` order; ``torque_constant`` scales the back-EMF constant by
    the same factor (one constant of the motor).
    """
    changes = {}
    for key in MOTOR_SPREAD_KEYS:
        if key in spread:
            f = spread[key]
            scale = 1.0 + float(rng.uniform(-f, f))
            changes[key] = getattr(nominal, key) * scale
            if key == "torque_constant":
                changes["back_emf_constant"] = nominal.back_emf_constant * scale
    return nominal.replace(**changes)


#: Allowance for the Python objects each robot keeps besides its arrays (its episode's
#: record and Scenario, its random generator, its infos), bytes; measured about 1.3 kB for
#: Balance-v0 and 2.5 kB for Drive-v0.
ROBOT_OBJECT_BYTES = 4096


class _Robots:
    """The compiled arrays of ``n`` robots (:mod:`mwip.envs._kernel`), one row each."""

    def __init__(self, n: int, n_params: int, command_rows: int, imu: bool, obs_size: int):
        self.P = np.zeros((n, n_params))
        self.K = np.zeros((n, CFG_SIZE))
        self.X = np.zeros((n, DEV_SIZE))
        self.W = np.zeros((n, W_SIZE))
        self.G = np.zeros((n, RNG_SIZE), dtype=np.uint64)
        self.noise = np.zeros((n, 1, 2))
        self.imu_noise = np.zeros((n, 1 if imu else 0, 9))
        self.command = np.zeros((n, command_rows, 2))
        self.obs = np.zeros((n, obs_size))
        #: Whether robot i's P, K, X rows hold the episodes' own robot (Episodes.rows).
        self.own_robot = np.zeros(n, dtype=bool)

    def row(self, i: int) -> tuple[np.ndarray, ...]:
        """Return robot ``i``'s arrays in :func:`~mwip.envs._kernel.env_step`'s order.

        The order is P, K, X, W, G, noise, imu_noise, command; D goes between W and G.
        """
        return (self.P[i], self.K[i], self.X[i], self.W[i], self.G[i], self.noise[i],
                self.imu_noise[i], self.command[i])  # fmt: skip


class Episode:
    """One drawn episode: its reset info, noise seed and command; its Scenario on demand.

    An episode of the episodes' own robot (no ``run``, randomisation, motor draw,
    ``slope`` or ``sensors`` option) is started from :attr:`Episodes.rows` and builds its
    :class:`~mwip.Scenario` only when asked (:attr:`scenario`); the others carry theirs.
    """

    __slots__ = ("info", "seed", "command", "own_robot", "_episodes", "_scenario")

    def __init__(self, episodes: Episodes, info: dict, seed: int, command, scenario) -> None:
        self._episodes = episodes
        self.info = info
        self.seed = seed
        self.command = command
        self.own_robot = scenario is None
        self._scenario = scenario

    @property
    def scenario(self) -> Scenario:
        """The episode as a :class:`~mwip.Scenario` (built at the first call)."""
        if self._scenario is None:
            e = self._episodes
            base = e.protocol.scenario(e.case, seed=self.seed)
            self._scenario = e.finish(base, e.slope, e.sensors, None, self.command)
        return self._scenario


class Episodes:
    """The builder of each episode's :class:`~mwip.Scenario`.

    Shared by the single and the vector environment, so that one robot of a vector env is
    the same as a single env.

    What does not change between episodes is built once, here: the pushes' table, and the
    compiled rows of the episodes' own robot (:attr:`rows`), with which every episode
    without a run, a randomised robot, a motor draw or a ``slope``/``sensors`` option
    starts (only its noise seed and command differ).
    """

    def __init__(
        self,
        case: str | Case | None,
        protocol: Protocol | None,
        randomize: bool,
        perturb: float,
        slope_range_deg: float,
        study_seed: int,
        slope: float | None,
        sensors: SensorModel | None,
        motor: MotorParams | str | None = None,
        motor_spread: dict[str, float] | None = None,
        commands: CommandDistribution | None = None,
    ) -> None:
        protocol = paper_protocol() if protocol is None else protocol
        if not isinstance(protocol, Protocol):
            raise ParameterError(f"protocol must be a Protocol, got {type(protocol).__name__}")
        if not math.isfinite(protocol.torque_limit):
            raise ParameterError(
                f"protocol.torque_limit = {protocol.torque_limit!r}: must be finite for an "
                "environment (an action of 1 is the limit's torque)"
            )
        protocol = _with_motor(protocol, motor)
        self.motor_spread = _check_motor_spread(motor_spread)
        if self.motor_spread and protocol.motor is None:
            raise ParameterError(
                "motor_spread needs the motor model: pass motor= (a MotorParams or a robot "
                f"preset: {', '.join(ROBOTS)}) or a protocol with a [motor] table"
            )
        if commands is not None and not isinstance(commands, CommandDistribution):
            raise ParameterError(
                f"commands must be a CommandDistribution, got {type(commands).__name__}"
            )
        if case is None:
            case = protocol.robot if protocol.robot is not None else CASES["case0"]
        elif isinstance(case, str):
            case = get_case(case)
        elif not isinstance(case, Case):
            raise ParameterError(f"case must be a case name or a Case, got {type(case).__name__}")
        if not isinstance(randomize, bool):
            raise ParameterError(f"randomize = {randomize!r}: must be True or False")
        if sensors is not None and not isinstance(sensors, SensorModel):
            raise ParameterError(f"sensors must be a SensorModel, got {type(sensors).__name__}")
        _check_no_jitter(protocol.sensors, "protocol.sensors")
        if sensors is not None:
            _check_no_jitter(sensors, "sensors")
        if randomize and protocol.robot is not None:
            raise ParameterError(
                "randomize=True with a protocol that has a [robot] table: the Monte Carlo "
                "draws are around the reference robot; remove [robot]/[nominal] or do not "
                "randomise"
            )
        self.study_seed = _whole("study_seed", study_seed)
        try:  # validates perturb and the slope range with the Monte Carlo study's rules
            draw_run(0, seed=self.study_seed, perturb=perturb, slope_range=slope_range_deg)
        except ValueError as exc:
            raise ParameterError(str(exc).replace("slope_range =", "slope_range_deg =")) from None
        self.case = case
        self.protocol = protocol
        self.randomize = randomize
        self.perturb = float(perturb)
        self.slope_range_deg = float(slope_range_deg)
        self.slope = slope
        self.sensors = sensors
        self.commands = commands
        self.task = kn.TASK_BALANCE if commands is None else kn.TASK_DRIVE
        self.obs_size = OBS_V_D if commands is None else OBS_SIZE  # y, then the command
        self.reset_options = RESET_OPTIONS + (() if commands is None else ("command",))
        base = self._apply(protocol.scenario(case), slope, sensors)
        self.n_steps = base.n_steps
        self.sampling_period = base.sampling_period
        self.torque_limit = base.torque_limit
        self.duration = base.n_steps * base.sampling_period
        # The pushes, timing and actuator are the protocol's in every episode.
        self.disturbance = kn.disturbance_table(base)
        #: The compiled rows (P, K, X, W0) of the episodes' own robot.
        self.rows = self._rows(base)
        self.slope_of_rows = base.slope
        self.obs_times = np.arange(self.n_steps + 1) * self.sampling_period
        # The command at every observation instant; Balance-v0 has none (and reads none).
        self.command_rows = 0 if commands is None else self.n_steps + 1
        #: Whether every episode a reset without options draws starts from :attr:`rows`,
        #: its noise seed drawn by ``np_random.integers(0, NOISE_SEED_END)`` alone (so a
        #: compiled step can start it: :func:`mwip.envs._kernel.batch_step`).
        self.seed_only = not randomize and not self.motor_spread and commands is None

    @staticmethod
    def _apply(scenario: Scenario, slope, sensors) -> Scenario:
        changes: dict[str, Any] = {}
        if slope is not None:
            changes["slope"] = slope
        if sensors is not None:
            changes["sensors"] = sensors
        return scenario.replace(**changes) if changes else scenario

    def finish(self, scenario: Scenario, slope, sensors, motor, command) -> Scenario:
        """Apply an episode's slope, sensors, drawn motor and command to ``scenario``."""
        scenario = self._apply(scenario, slope, sensors)
        changes: dict[str, Any] = {}
        if motor is not None:
            changes["motor"] = motor
        if self.commands is not None:
            changes["command"] = command
        elif scenario.command is not None:
            changes["command"] = None  # Balance-v0 holds position: no command
        return scenario.replace(**changes) if changes else scenario

    def _rows(self, scenario: Scenario) -> tuple[np.ndarray, ...]:
        """Return the compiled rows P, K, X and the loop memory W0 of ``scenario``."""
        L = kn.loop_scalars(scenario, self.protocol.motor)
        return (L.P, kn.configuration(scenario, L, self.task), kn.devices(L),
                kn.initial_memory(scenario))  # fmt: skip

    def robots(self, n: int) -> _Robots:
        """Arrays for ``n`` robots of these episodes."""
        n_params = len(self.case.plant.to_array())
        imu = self.protocol.imu is not None
        return _Robots(n, n_params, self.command_rows, imu, self.obs_size)

    def robot_bytes(self) -> int:
        """Estimate the memory one robot of these episodes takes in a vector env (bytes).

        Its rows of the compiled arrays (:meth:`robots`; in Drive-v0 the command table of
        ``n_steps + 1`` observations dominates), the vector env's per-robot buffers
        (reward, status, the returned observation) and :data:`ROBOT_OBJECT_BYTES`.
        """
        n_params = len(self.case.plant.to_array())
        floats = n_params + CFG_SIZE + DEV_SIZE + W_SIZE + RNG_SIZE + 2 + self.command_rows * 2
        floats += 9 if self.protocol.imu is not None else 0
        floats += 2 * self.obs_size + 3  # obs and its returned copy; reward, status, flag
        return 8 * floats + ROBOT_OBJECT_BYTES

    def draw(self, rng: np.random.Generator, options: dict | None) -> Episode:
        """Draw the next episode from ``rng``: its scenario's seed, robot and command.

        The draws from ``rng`` are, in order: the Monte Carlo run (with ``randomize``)
        or the noise seed, the motor (with ``motor_spread``), the command (Drive-v0).
        """
        options = {} if options is None else dict(options)
        unknown = sorted(set(options) - set(self.reset_options))
        if unknown:
            raise ParameterError(
                f"reset options {', '.join(map(repr, unknown))} unknown; allowed: "
                f"{', '.join(self.reset_options)}"
            )
        sensors = options.get("sensors", self.sensors)
        if sensors is not None and not isinstance(sensors, SensorModel):
            raise ParameterError(
                f"reset option sensors must be a SensorModel, got {type(sensors).__name__}"
            )
        if sensors is not None:
            _check_no_jitter(sensors, "reset option sensors")
        command = options.get("command")
        if command is not None and not isinstance(command, CommandProfile):
            raise ParameterError(
                f"reset option command must be a CommandProfile, got {type(command).__name__}"
            )
        run = options.get("run")
        if run is None and self.randomize:
            run = int(rng.integers(0, kn.NOISE_SEED_END))
        scenario = None
        if run is not None:
            run = _whole("reset option run", run)
            d = draw_run(
                run, seed=self.study_seed, perturb=self.perturb, slope_range=self.slope_range_deg
            )
            scenario = d.scenario(self.protocol)
            seed = scenario.seed
        else:
            seed = int(rng.integers(0, kn.NOISE_SEED_END))
        if "noise_seed" in options:
            seed = _whole("reset option noise_seed", options["noise_seed"])
        motor = self.protocol.motor  # not None with a motor_spread (__init__ checks)
        drawn_motor = None
        if self.motor_spread and motor is not None:
            drawn_motor = spread_motor(motor, self.motor_spread, rng)
        if self.commands is not None:
            command = command or self.commands.draw(rng, self.duration)
        else:
            command = None
        if scenario is None and (
            "slope" in options or "sensors" in options or drawn_motor is not None
        ):
            scenario = self.protocol.scenario(self.case, seed=seed)
        if scenario is not None:
            if scenario.seed != seed:
                scenario = scenario.replace(seed=seed)
            slope = options.get("slope", self.slope)
            scenario = self.finish(scenario, slope, sensors, drawn_motor, command)
        info = {"run": -1 if run is None else run, "noise_seed": seed,
                "slope": self.slope_of_rows if scenario is None else scenario.slope}  # fmt: skip
        return Episode(self, info, seed, command, scenario)

    def load(self, episode: Episode, robots: _Robots, i: int) -> None:
        """Fill robot ``i``'s arrays for ``episode`` and take the first observation."""
        P, K, X, W, G, noise, imu_noise, command = robots.row(i)
        if episode.own_robot:
            P0, K0, X0, W0 = self.rows
            if not robots.own_robot[i]:
                P[:], K[:], X[:] = P0, K0, X0
                robots.own_robot[i] = True
        else:
            P[:], K[:], X[:], W0 = self._rows(episode.scenario)
            robots.own_robot[i] = False
        if episode.command is not None:
            command[:] = episode.command.sample(self.obs_times)
        seed = episode.seed
        with kn.compile_watch(kn.start_episode):
            if seed >= kn.NOISE_SEED_END:  # beyond the compiled seeding (int64)
                kn.seed_streams(G, seed)
                seed = -1
            kn.start_episode(P, K, X, W, W0, self.disturbance, G, noise, imu_noise, command,
                             robots.obs[i], seed)  # fmt: skip


def checked_action(action, rows: int | None = None, name: str = "action") -> np.ndarray:
    """Return ``action`` as float64 wheel-torque fractions, or refuse it saying why.

    The one check of every environment's actions: real numbers (not complex, not
    boolean, not text), finite, of shape ``(2,)`` (``rows`` None) or ``(rows, 2)`` (a
    vector environment); values outside [-1, 1] are clipped later, as the actuator does.

    Parameters
    ----------
    action : array_like
        What ``step`` was given.
    rows : int, optional
        The number of robots of a vector environment; None: one robot.
    name : str
        What the error calls it (``"action"``, ``"actions"``).

    Returns
    -------
    numpy.ndarray
        The action, float64.
    """
    shape = (2,) if rows is None else (rows, 2)
    allowed = (
        f"must be {'2' if rows is None else f'{rows} x 2'} finite real numbers [u_r, u_l], "
        "fractions of the torque limit (values outside [-1, 1] are clipped)"
    )
    try:
        raw = np.asarray(action)
    except Exception:  # noqa: BLE001 - anything numpy cannot read is reported below
        raw = np.asarray(None)
    if raw.dtype.kind not in "iuf":
        kind = {"c": "complex", "b": "boolean", "U": "text", "S": "bytes"}.get(
            raw.dtype.kind, f"{type(action).__name__} of dtype {raw.dtype}"
        )
        raise ParameterError(f"{name} = {action!r} is {kind}: {allowed}")
    if raw.shape != shape:
        raise ParameterError(f"{name} has shape {raw.shape}, {shape} needed: {allowed}")
    a = raw.astype(np.float64)
    if not np.all(np.isfinite(a)):
        if rows is not None:
            i = int(np.flatnonzero(~np.all(np.isfinite(a), axis=1))[0])
            name, a = f"{name}[{i}]", a[i]
        raise ParameterError(f"{name} = {a!r} is not finite: {allowed}")
    return a


class EpisodeFacts:
    """What a single and a vector environment report alike about their episodes.

    The episodes are ``self._episodes``; the mixin also draws one robot (loop memory ``W``).
    """

    _episodes: Episodes  # set by the environment's __init__

    #: The command distribution of Drive-v0 (None: Balance-v0), set before __init__ runs.
    _commands: CommandDistribution | None = None

    @property
    def case(self) -> Case:
        """The robot of episodes that are not randomised."""
        return self._episodes.case

    @property
    def protocol(self) -> Protocol:
        """The protocol of every episode (with the ``motor`` option applied)."""
        return self._episodes.protocol

    @property
    def sampling_period(self) -> float:
        """Ts (s): the time one step covers."""
        return self._episodes.sampling_period

    @property
    def torque_limit(self) -> float:
        """U (N m per wheel): the torque of an action of 1."""
        return self._episodes.torque_limit

    @property
    def motor_nominal(self) -> MotorParams | None:
        """The motor of the firmware's torque-to-duty conversion (None: torque source)."""
        return self._episodes.protocol.motor

    @property
    def commands(self) -> CommandDistribution | None:
        """How commands are drawn (Drive-v0), None for Balance-v0."""
        return self._episodes.commands

    def _frame(self, W: np.ndarray, scenario: Scenario | None) -> np.ndarray:
        """Draw the robot of loop memory ``W`` in episode ``scenario`` (None: the default case)."""
        params = scenario.params if scenario is not None else self.case.plant
        slope = scenario.slope if scenario is not None else self.case.slope
        c = W[W_CARRY : W_CARRY + K_SIZE]
        return _render.frame(c[K_S : K_S + 8], params, slope, torque=(c[K_UR], c[K_UL]),
                             torque_limit=self.torque_limit)  # fmt: skip
