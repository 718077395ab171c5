"""``mwip/Balance-v0``: stay upright and hold position under the protocol's pushes."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from mwip.envs import _kernel as kn
from mwip.envs import _render
from mwip.envs._episodes import RESET_OPTIONS, Episode, EpisodeFacts, Episodes, checked_action
from mwip.errors import ParameterError
from mwip.plant.cases import Case
from mwip.plant.motor import MotorParams
from mwip.sim.protocol import Protocol
from mwip.sim.scenario import Scenario, SensorModel
from mwip.sim.slots import CODE_COMPLETED, K_S, STATUS_NAMES, W_CARRY, W_STEP

__all__ = ["BalanceEnv", "RESET_OPTIONS"]


class BalanceEnv(EpisodeFacts, gym.Env):
    """Balance the MWIP and hold its position: the simulator's loop as an environment.

    The plant, sensors and actuator are those of :func:`mwip.simulate`, compiled (one
    ``step`` is one sampling period of its loop). The episode is a run of the protocol
    (by default the reproduction study's, :func:`mwip.paper_protocol`): 10 s at
    Ts = 5 ms (2000 steps) from a 0.05 rad tilt, with its pushes (+0.3 N m on the tilt row
    at 3.0-3.2 s, +0.05 N m on the yaw row at 6.0-6.2 s), IMU noise, quantised encoders,
    and the per-wheel torque limit (1.5 N m).

    **Observation** (``Box(-inf, inf, (5,), float64)``): what a controller sees, the
    noisy, quantised measurement ``y = [theta, theta_dot, psi_dot, alpha, alpha_dot]``
    (rad, rad/s) of :class:`mwip.SensorModel` (or of the protocol's IMU and estimators),
    not the true state. (``mwip/Drive-v0``, :class:`mwip.envs.DriveEnv`, appends its
    speed and yaw-rate command.)

    **Action** (``Box(-1, 1, (2,), float64)``): the wheel torques ``[u_r, u_l]`` as
    fractions of the torque limit U; values outside [-1, 1] are clipped, as the actuator
    clips a controller's torque. With the DC-motor model (``motor=``, or a protocol with
    a ``[motor]`` table) the action stays a torque REQUEST: the firmware turns it into a
    PWM duty (:func:`mwip.plant.motor.torque_to_duty`, with the NOMINAL motor and the
    encoder-estimated wheel rate), and the duty drives the TRUE motors through the
    period (current, back-EMF, friction, supply sag: docs/motor.md), as
    :class:`mwip.control.motor_drive.VoltageDrive` does in ``simulate``. A policy
    therefore learns on the same interface as the controllers and the firmware, and meets
    the gap between the nominal and the true motor (``motor_spread``) as a real robot
    would; what the wheels
    get can differ from the request (back-EMF at speed, the supply's limit).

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
    (:func:`mwip.studies.montecarlo.draw_run`: parameters scaled by up to +-``perturb``, a payload,
    a slope in +-``slope_range_deg``, the noise seed) for a random ``i``; with
    ``motor_spread`` the true motor, each named parameter scaled by a factor uniform in
    [1 - f, 1 + f] around the nominal one (drawn after the robot, in the order of
    :data:`mwip.envs.MOTOR_SPREAD_KEYS`).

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
        Sensor model for every episode, replacing the protocol's (without sampling
        jitter: the envs step at exact multiples of Ts, and refuse it).
    motor : str or MotorParams, optional
        The DC-motor actuator model: a robot preset's name (:data:`mwip.plant.robots.ROBOTS`,
        e.g. ``"reference-gearmotor"``: its motor, rotor inertia and gear ratio on the
        robot) or a :class:`mwip.plant.motor.MotorParams` (the protocol's gear ratio). Default: the
        protocol's (``[motor]``; none in the paper's protocol: an ideal torque source).
        The firmware's nominal motor is this motor (:attr:`motor_nominal`).
    motor_spread : dict, optional
        Domain randomisation of the true motor: relative half-ranges ``f`` (0 to 0.5) of
        ``"resistance"``, ``"torque_constant"`` (K_t and K_b together),
        ``"coulomb_friction"``, ``"supply_voltage"``; needs the motor model.
    render_mode : {"rgb_array", "human"}, optional

    ``reset(options=...)`` takes ``run`` (the Monte Carlo run index: that run's robot,
    slope and noise seed), ``slope`` (rad), ``sensors`` (SensorModel), ``noise_seed``;
    the reset info reports ``run`` (-1 when none), ``noise_seed`` and ``slope``, and
    :attr:`scenario` is the episode as a :class:`mwip.Scenario`, so
    ``mwip.simulate(env.protocol.motor_drive(controller), env.scenario)`` reruns it
    (``protocol.motor_drive`` adds the firmware conversion when there are motors).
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
        motor: str | MotorParams | None = None,
        motor_spread: dict[str, float] | None = None,
        render_mode: str | None = None,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ParameterError(
                f"render_mode = {render_mode!r}: choose one of "
                f"{', '.join(self.metadata['render_modes'])} or None"
            )
        self._episodes = Episodes(
            case, protocol, randomize, perturb, slope_range_deg, study_seed, slope, sensors,
            motor, motor_spread, self._commands,
        )  # fmt: skip
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": round(1.0 / self.sampling_period)}
        size = self._episodes.obs_size
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(size,), dtype=np.float64)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float64)
        self._robots = self._episodes.robots(1)
        self._row = self._robots.row(0)
        self._W = self._robots.W[0]
        self._obs = self._robots.obs[0]
        self._episode: Episode | None = None
        self._ended = True
        self._window = None

    # --- Gymnasium API -----------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict | None = None
    ) -> tuple[np.ndarray, dict]:
        """Start an episode (Gymnasium API); ``options`` as the class docstring lists them."""
        super().reset(seed=seed)
        episode = self._episodes.draw(self.np_random, options)
        self._episodes.load(episode, self._robots, 0)
        self._episode = episode
        self._ended = False
        if self.render_mode == "human":
            self.render()
        return self._obs.copy(), dict(episode.info)

    def step(self, action) -> tuple[np.ndarray, float, bool, bool, dict]:
        """Apply ``action`` over one sampling period (Gymnasium API)."""
        if self._ended:
            raise ParameterError(
                "step() called before reset() or after the episode ended: call reset()"
            )
        a = checked_action(action)
        P, K, X, W, G, noise, imu_noise, command = self._row
        with kn.compile_watch(kn.env_step):
            reward, status = kn.env_step(
                P, K, X, W, self._episodes.disturbance, G, noise, imu_noise, command, a, self._obs
            )
        if status == kn.CODE_BAD_ACTION:
            raise ParameterError(f"action = {action!r}: must be 2 finite numbers in [-1, 1]")
        terminated = status != CODE_COMPLETED
        truncated = self._W[W_STEP] >= self._episodes.n_steps
        info: dict = {}
        if terminated or truncated:
            self._ended = True
            info["status"] = STATUS_NAMES[status]
        if self.render_mode == "human":
            self.render()
        return self._obs.copy(), reward, terminated, bool(truncated), info

    def render(self):
        """Return the current frame, or show it in a window (``render_mode="human"``)."""
        if self.render_mode is None:
            gym.logger.warn("render() without a render_mode: make the env with render_mode=...")
            return None
        image = self._frame(self._W, None if self._episode is None else self._episode.scenario)
        if self.render_mode == "rgb_array":
            return image
        self._window = _render.show(self._window, image, self.metadata["render_fps"])
        return None

    def close(self) -> None:
        """Close the render window, if one is open."""
        if self._window is not None:
            self._window.close()
            self._window = None

    # --- what the episode is (and case, protocol, ...: EpisodeFacts) --------------------
    @property
    def scenario(self) -> Scenario:
        """The current episode as a :class:`mwip.Scenario` (rerun it with ``simulate``)."""
        if self._episode is None:
            raise ParameterError("the environment has no episode yet: call reset()")
        return self._episode.scenario

    @property
    def state(self) -> np.ndarray:
        """True 8-state now ``[psi, theta, alpha, psi_dot, theta_dot, alpha_dot, x, y]``."""
        return self._W[W_CARRY + K_S : W_CARRY + K_S + 8].copy()

    @property
    def time(self) -> float:
        """Time since the episode started (s)."""
        return self._W[W_STEP] * self.sampling_period
