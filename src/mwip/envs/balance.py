"""``mwip/Balance-v0``: stay upright and hold position under the protocol's pushes."""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from ..cases import CASES, Case, get_case
from ..errors import ParameterError
from ..montecarlo import draw_run
from ..protocol import Protocol, paper_protocol
from ..simulation import STATUS_COMPLETED, STATUS_DIVERGED, STATUS_FELL, Scenario, SensorModel
from . import _kernel as kn
from . import _render

__all__ = ["BalanceEnv", "RESET_OPTIONS"]

#: Keys ``reset(options=...)`` accepts.
RESET_OPTIONS = ("run", "slope", "sensors", "noise_seed")
_STATUS_TEXT = {kn.ST_FELL: STATUS_FELL, kn.ST_DIVERGED: STATUS_DIVERGED}
_INT64_MAX = int(np.iinfo(np.int64).max)


def _whole(name: str, value, minimum: int = 0) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ParameterError(f"{name} = {value!r}: must be a whole number >= {minimum}")
    return int(value)


class _Episodes:
    """Builds each episode's :class:`~mwip.Scenario`; shared by the single and the vector
    environment, so that one robot of a vector env is the same as a single env."""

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
    ) -> None:
        protocol = paper_protocol() if protocol is None else protocol
        if not isinstance(protocol, Protocol):
            raise ParameterError(f"protocol must be a Protocol, got {type(protocol).__name__}")
        if not math.isfinite(protocol.torque_limit):
            raise ParameterError(
                f"protocol.torque_limit = {protocol.torque_limit!r}: must be finite for an "
                "environment (an action of 1 is the limit's torque)"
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
        base = self._apply(protocol.scenario(case), slope, sensors)
        self.n_steps = base.n_steps
        self.sampling_period = base.sampling_period
        self.torque_limit = base.torque_limit
        # The pushes, timing and actuator are the protocol's in every episode.
        self.disturbance = kn.disturbance_table(base)

    @staticmethod
    def _apply(scenario: Scenario, slope, sensors) -> Scenario:
        changes: dict[str, Any] = {}
        if slope is not None:
            changes["slope"] = slope
        if sensors is not None:
            changes["sensors"] = sensors
        return scenario.replace(**changes) if changes else scenario

    def draw(self, rng: np.random.Generator, options: dict | None) -> tuple[Scenario, dict]:
        """The next episode's scenario and the reset info, drawing from ``rng``."""
        options = {} if options is None else dict(options)
        unknown = sorted(set(options) - set(RESET_OPTIONS))
        if unknown:
            raise ParameterError(
                f"reset options {', '.join(map(repr, unknown))} unknown; allowed: "
                f"{', '.join(RESET_OPTIONS)}"
            )
        sensors = options.get("sensors", self.sensors)
        if sensors is not None and not isinstance(sensors, SensorModel):
            raise ParameterError(
                f"reset option sensors must be a SensorModel, got {type(sensors).__name__}"
            )
        run = options.get("run")
        if run is None and self.randomize:
            run = int(rng.integers(0, _INT64_MAX))
        if run is not None:
            run = _whole("reset option run", run)
            d = draw_run(
                run, seed=self.study_seed, perturb=self.perturb, slope_range=self.slope_range_deg
            )
            scenario = d.scenario(self.protocol)
        else:
            noise_seed = int(rng.integers(0, _INT64_MAX))
            scenario = self.protocol.scenario(self.case, seed=noise_seed)
        if "noise_seed" in options:
            seed = _whole("reset option noise_seed", options["noise_seed"])
            scenario = scenario.replace(seed=seed)
        scenario = self._apply(scenario, options.get("slope", self.slope), sensors)
        info = {"run": -1 if run is None else run, "noise_seed": scenario.seed,
                "slope": scenario.slope}  # fmt: skip
        return scenario, info

    def load(self, scenario: Scenario, P, K, W, noise, obs) -> None:
        """Fill one robot's arrays for ``scenario`` and take the first measurement."""
        P[:] = scenario.params.to_array()
        K[:] = kn.configuration(scenario)
        W[:] = kn.initial_memory(scenario)
        noise[:] = kn.noise_table(scenario)
        kn.env_reset(P, K, W, noise, obs)


def _action(action) -> np.ndarray:
    a = np.asarray(action, dtype=np.float64)
    if a.shape != (2,):
        raise ParameterError(
            f"action has shape {a.shape}: must be 2 numbers [u_r, u_l] in [-1, 1] "
            "(fractions of the torque limit)"
        )
    return a


class _EpisodeFacts:
    """What a single and a vector environment say alike about their episodes
    (``self._episodes``) and how they draw one robot (loop memory ``W``)."""

    @property
    def case(self) -> Case:
        """The robot of episodes that are not randomised."""
        return self._episodes.case

    @property
    def protocol(self) -> Protocol:
        return self._episodes.protocol

    @property
    def sampling_period(self) -> float:
        """Ts (s): the time one step covers."""
        return self._episodes.sampling_period

    @property
    def torque_limit(self) -> float:
        """U (N m per wheel): the torque of an action of 1."""
        return self._episodes.torque_limit

    def _frame(self, W: np.ndarray, scenario: Scenario | None) -> np.ndarray:
        """The robot of loop memory ``W`` in episode ``scenario`` (None: the default case)."""
        params = scenario.params if scenario is not None else self.case.plant
        slope = scenario.slope if scenario is not None else self.case.slope
        return _render.frame(W[kn.W_STATE : kn.W_STATE + 8], params, slope,
                             torque=(W[kn.W_U_R], W[kn.W_U_L]),
                             torque_limit=self.torque_limit)  # fmt: skip


class BalanceEnv(_EpisodeFacts, gym.Env):
    """Balance the MWIP and hold its position: the simulator's loop as an environment.

    The plant, sensors and actuator are those of :func:`mwip.simulate`, compiled (one
    ``step`` is one sampling period of its loop). The episode is a run of the protocol
    (by default the reproduction study's, :func:`mwip.paper_protocol`): 10 s at
    Ts = 5 ms (2000 steps) from a 0.05 rad tilt, with its pushes (+0.3 N m on the tilt row
    at 3.0-3.2 s, +0.05 N m on the yaw row at 6.0-6.2 s), IMU noise, quantised encoders,
    and the per-wheel torque limit (1.5 N m).

    **Observation** (``Box(-inf, inf, (5,), float64)``): what a controller sees, the
    noisy, quantised measurement ``y = [theta, theta_dot, psi_dot, alpha, alpha_dot]``
    (rad, rad/s) of :class:`mwip.SensorModel`, not the true state. (The speed and
    yaw-rate commands of ``mwip/Drive-v0`` will be appended there.)

    **Action** (``Box(-1, 1, (2,), float64)``): the wheel torques ``[u_r, u_l]`` as
    fractions of the torque limit U; values outside [-1, 1] are clipped, as the actuator
    clips a controller's torque.

    **Reward** per step, from the true state after the step::

        r = 1 - 0.4 min(|theta| / 0.2 rad, 1)^2 - 0.3 min(d / 1 m, 1)^2
              - 0.2 min(|alpha| / 0.5 rad, 1)^2 - 0.1 (u_r^2 + u_l^2) / (2 U^2)

    with ``d`` the distance of the axle from where the episode started and ``alpha`` the
    heading (0 at the start): a point for staying up, less for leaning, for drifting away,
    for turning and for effort. Each penalty is bounded and the weights sum to 1, so every
    step pays between 0 and 1 and falling early never pays. Constants in
    :mod:`mwip.envs._kernel` (``TILT_*``, ``DRIFT_*``, ``YAW_*``, ``EFFORT_WEIGHT``).

    **Termination**: the robot fell, ``|theta|`` beyond the protocol's fall angle
    (60 deg), or the state became non-finite; ``info["status"]`` says which
    (``"fell"``/``"diverged"``). **Truncation**: after the protocol's duration
    (``"completed"``). The terminating step is rewarded as usual (0 for a divergence);
    falling costs the points of the steps not lived.

    **Starting state**: the protocol's (tilt 0.05 rad, everything else 0). What varies
    between episodes is drawn from the env's ``np_random`` (so ``reset(seed=...)``
    reproduces an episode): the sensor-noise seed, and with ``randomize=True`` the whole
    robot, drawn exactly as run ``i`` of a Monte Carlo study
    (:func:`mwip.montecarlo.draw_run`: parameters scaled by up to +-``perturb``, a payload,
    a slope in +-``slope_range_deg``, the noise seed) for a random ``i``.

    Parameters
    ----------
    case : str or Case, optional
        The robot when not randomised (default ``"case0"``, or the protocol's own robot).
    protocol : Protocol, optional
        Timing, sensors, actuator, pushes, fall angle (default :func:`mwip.paper_protocol`).
    randomize : bool
        Draw a Monte Carlo robot at every reset.
    perturb, slope_range_deg, study_seed
        The Monte Carlo study's ``perturb``, ``slope_range`` (deg) and ``seed``.
    slope : float, optional
        Ground slope (rad) for every episode, replacing the case's or the draw's.
    sensors : SensorModel, optional
        Sensor model for every episode, replacing the protocol's.
    render_mode : {"rgb_array", "human"}, optional

    ``reset(options=...)`` takes ``run`` (the Monte Carlo run index: that run's robot,
    slope and noise seed), ``slope`` (rad), ``sensors`` (SensorModel), ``noise_seed``;
    the reset info reports ``run`` (-1 when none), ``noise_seed`` and ``slope``, and
    :attr:`scenario` is the episode as a :class:`mwip.Scenario`, so
    ``mwip.simulate(controller, env.scenario)`` reruns it.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 200}

    def __init__(
        self,
        *,
        case: str | Case | None = None,
        protocol: Protocol | None = None,
        randomize: bool = False,
        perturb: float = 0.2,
        slope_range_deg: float = 0.0,
        study_seed: int = 0,
        slope: float | None = None,
        sensors: SensorModel | None = None,
        render_mode: str | None = None,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ParameterError(
                f"render_mode = {render_mode!r}: choose one of "
                f"{', '.join(self.metadata['render_modes'])} or None"
            )
        self._episodes = _Episodes(
            case, protocol, randomize, perturb, slope_range_deg, study_seed, slope, sensors
        )
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": round(1.0 / self.sampling_period)}
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(5,), dtype=np.float64)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float64)
        self._P = np.zeros(len(self.case.plant.to_array()))
        self._K = np.zeros(kn.K_SIZE)
        self._W = np.zeros(kn.W_SIZE)
        self._noise = np.zeros((self._episodes.n_steps + 1, 2))
        self._obs = np.zeros(5)
        self._scenario: Scenario | None = None
        self._ended = True
        self._window = None

    # --- Gymnasium API -----------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict | None = None
    ) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        scenario, info = self._episodes.draw(self.np_random, options)
        self._episodes.load(scenario, self._P, self._K, self._W, self._noise, self._obs)
        self._scenario = scenario
        self._ended = False
        if self.render_mode == "human":
            self.render()
        return self._obs.copy(), info

    def step(self, action) -> tuple[np.ndarray, float, bool, bool, dict]:
        if self._ended:
            raise ParameterError(
                "step() called before reset() or after the episode ended: call reset()"
            )
        a = _action(action)
        reward, status = kn.env_step(
            self._P, self._K, self._W, self._episodes.disturbance, self._noise, a, self._obs
        )
        if status == kn.ST_BAD_ACTION:
            raise ParameterError(f"action = {action!r}: must be 2 finite numbers in [-1, 1]")
        terminated = status != kn.ST_RUNNING
        truncated = self._W[kn.W_STEP] >= self._episodes.n_steps
        info: dict = {}
        if terminated or truncated:
            self._ended = True
            info["status"] = _STATUS_TEXT.get(status, STATUS_COMPLETED)
        if self.render_mode == "human":
            self.render()
        return self._obs.copy(), reward, terminated, bool(truncated), info

    def render(self):
        if self.render_mode is None:
            gym.logger.warn("render() without a render_mode: make the env with render_mode=...")
            return None
        image = self._frame(self._W, self._scenario)
        if self.render_mode == "rgb_array":
            return image
        self._window = _render.show(self._window, image, self.metadata["render_fps"])
        return None

    def close(self) -> None:
        if self._window is not None:
            self._window.close()
            self._window = None

    # --- what the episode is (and case, protocol, ...: _EpisodeFacts) --------------------
    @property
    def scenario(self) -> Scenario:
        """The current episode as a :class:`mwip.Scenario` (rerun it with ``simulate``)."""
        if self._scenario is None:
            raise ParameterError("the environment has no episode yet: call reset()")
        return self._scenario

    @property
    def state(self) -> np.ndarray:
        """True 8-state now ``[psi, theta, alpha, psi_dot, theta_dot, alpha_dot, x, y]``."""
        return self._W[kn.W_STATE : kn.W_STATE + 8].copy()

    @property
    def time(self) -> float:
        """Time since the episode started (s)."""
        return self._W[kn.W_STEP] * self.sampling_period
