"""Sampled-data simulation: plant, sensors, actuator limits and a discrete controller.

One sample of the loop, every ``sampling_period`` (Ts):

1. the sensors read the plant (IMU tilt and gyro with Gaussian noise, quantised wheel
   encoders on the motor angles ``psi_i - theta``);
2. the controller computes a torque from the measurement;
3. the torque is clipped to the actuator limit per wheel and the controller is told the
   applied torque;
4. the plant is integrated over Ts with the torque held (zero-order hold) by classical
   RK4 at a substep that divides Ts, external torques evaluated at the RK4 stage times.

A robot whose tilt leaves ``fall_angle`` has fallen: the run ends there and the result
says so. Non-finite states end the run the same way, with a message.

With a built-in controller (:class:`mwip.control.CompiledController`) the whole loop runs
compiled; any other object with ``reset``/``step`` runs with a Python loop around the same
compiled plant and sensor code.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np
from numba import njit

from .control import _kernels as k
from .control.base import MEASUREMENT_NAMES, CompiledController
from .model import I_B, I_R, STATE_NAMES, _rk4_step, _slope_terms
from .params import RobotParams

__all__ = [
    "SensorModel",
    "Pulse",
    "Scenario",
    "SimulationResult",
    "simulate",
    "STATUS_COMPLETED",
    "STATUS_FELL",
    "STATUS_DIVERGED",
]

#: A wheel counts as at the torque limit from this fraction of the limit on (round-off).
AT_LIMIT = 1.0 - 1e-9

STATUS_COMPLETED = "completed"
STATUS_FELL = "fell"
STATUS_DIVERGED = "diverged"
_STATUS = (STATUS_COMPLETED, STATUS_FELL, STATUS_DIVERGED)


# --------------------------------------------------------------------------------------
# Inputs


@dataclass(frozen=True)
class SensorModel:
    """What the robot's sensors deliver to the controller.

    Parameters
    ----------
    tilt_noise : float
        Standard deviation of the IMU tilt estimate's additive noise (rad).
    gyro_noise : float
        Standard deviation of the pitch-rate gyro's additive noise (rad/s).
    encoder_cpr : int
        Wheel encoder counts per revolution of the motor shaft; 0 means ideal encoders
        (exact angles and rates).

    The tilt sensor reads theta; the gyro reads the body's pitch rate (theta_dot on flat
    ground). Wheel speed is the mean encoder rate (backward difference over Ts) plus the
    gyro rate, since the encoders measure the motor angle psi_i - theta; yaw and yaw rate
    come from the encoders' difference, alpha = r (phi_r - phi_l) / (2 b).
    """

    tilt_noise: float = 0.002
    gyro_noise: float = 0.01
    encoder_cpr: int = 1024

    def __post_init__(self) -> None:
        for name in ("tilt_noise", "gyro_noise"):
            value = getattr(self, name)
            real = isinstance(value, (int, float, np.integer, np.floating))
            if isinstance(value, bool) or not real or not math.isfinite(value) or value < 0:
                raise ValueError(f"SensorModel.{name} = {value!r}: must be a finite value >= 0")
            object.__setattr__(self, name, float(value))
        cpr = self.encoder_cpr
        if isinstance(cpr, bool) or not isinstance(cpr, (int, np.integer)) or cpr < 0:
            raise ValueError(
                f"SensorModel.encoder_cpr = {cpr!r}: must be a whole number >= 0 (0 = ideal)"
            )
        object.__setattr__(self, "encoder_cpr", int(cpr))

    @classmethod
    def ideal(cls) -> SensorModel:
        """Noise-free sensors and exact encoders."""
        return cls(tilt_noise=0.0, gyro_noise=0.0, encoder_cpr=0)

    @property
    def is_ideal(self) -> bool:
        return self.tilt_noise == 0 and self.gyro_noise == 0 and self.encoder_cpr == 0


@dataclass(frozen=True)
class Pulse:
    """A constant external torque ``torque = [tau_psi, tau_theta, tau_alpha]`` (N m) on the
    rows of (1), active for ``start <= t < stop`` (s)."""

    start: float
    stop: float
    torque: tuple[float, float, float]

    def __post_init__(self) -> None:
        torque = tuple(float(v) for v in self.torque)
        if len(torque) != 3 or not all(math.isfinite(v) for v in torque):
            raise ValueError(f"Pulse.torque = {self.torque!r}: must be 3 finite values (N m)")
        object.__setattr__(self, "torque", torque)
        if not (math.isfinite(self.start) and math.isfinite(self.stop)):
            raise ValueError(f"Pulse start/stop = {self.start!r}/{self.stop!r}: must be finite")
        if self.stop < self.start:
            raise ValueError(f"Pulse.stop = {self.stop!r}: must be >= start = {self.start!r}")

    def sample(self, t: np.ndarray) -> np.ndarray:
        on = (t >= self.start) & (t < self.stop)
        return on[:, None] * np.asarray(self.torque)[None, :]


def _sample_disturbance(disturbance, t: np.ndarray) -> np.ndarray:
    """External torques at the increasing times ``t``, shape (len(t), 3)."""
    out = np.zeros((t.size, 3))
    if disturbance is None:
        return out
    if callable(disturbance):
        try:
            values = np.asarray(disturbance(t), dtype=np.float64)
            vectorised = values.shape == (t.size, 3)
        except Exception:  # noqa: BLE001 - fall back to calling per time
            vectorised = False
        if not vectorised:
            values = np.array([np.asarray(disturbance(ti), dtype=np.float64) for ti in t])
        if values.shape != (t.size, 3) or not np.all(np.isfinite(values)):
            raise ValueError(
                "disturbance(t) must return 3 finite torques (N m) per time "
                f"(or an array of shape (len(t), 3)); got shape {values.shape}"
            )
        return values
    # Stage times increase monotonically, so each pulse covers one contiguous slice.
    for pulse in disturbance:
        i0, i1 = np.searchsorted(t, (pulse.start, pulse.stop), side="left")
        out[i0:i1] += pulse.torque
    return out


@dataclass(frozen=True)
class Scenario:
    """Everything about a run except the controller.

    Parameters
    ----------
    params : RobotParams
        TRUE plant parameters.
    slope : float
        Ground inclination (rad); > 0 rises ahead when alpha = 0.
    initial_state : sequence of 6 or 8 floats
        ``[psi, theta, alpha, psi_dot, theta_dot, alpha_dot]`` (+ ``[x, y]``), SI units.
    duration : float
        Simulated time (s).
    sampling_period : float
        Controller period Ts (s), zero-order hold.
    substep : float
        RK4 step (s); must divide ``sampling_period``.
    sensors : SensorModel
    torque_limit : float
        Actuator limit per wheel (N m).
    fall_angle : float
        |theta| beyond this ends the run as a fall (rad).
    disturbance : sequence of Pulse, or callable t -> (3,), or None
        External torques on the rows of (1), N m.
    seed : int
        Seed of the sensor noise.
    name : str
    actuation_delay : float
        Time (s) from sampling to the new torque taking effect (computation, bus, PWM
        update); the previous torque acts until then. A multiple of ``substep`` in
        [0, sampling_period]; 0 is the ideal zero-order hold.
    """

    params: RobotParams = field(default_factory=RobotParams.reference)
    slope: float = 0.0
    initial_state: tuple[float, ...] = (0.0, 0.05, 0.0, 0.0, 0.0, 0.0)
    duration: float = 10.0
    sampling_period: float = 0.005
    substep: float = 0.001
    sensors: SensorModel = field(default_factory=SensorModel)
    torque_limit: float = 1.5
    fall_angle: float = math.radians(60.0)
    disturbance: Sequence[Pulse] | Callable[[Any], Any] | None = ()
    seed: int = 0
    name: str = "scenario"
    actuation_delay: float = 0.0

    def __post_init__(self) -> None:
        if not isinstance(self.params, RobotParams):
            raise ValueError(
                f"Scenario.params must be a RobotParams, got {type(self.params).__name__}"
            )
        if not isinstance(self.sensors, SensorModel):
            raise ValueError(
                f"Scenario.sensors must be a SensorModel, got {type(self.sensors).__name__}"
            )
        checks = (
            ("slope", lambda v: math.isfinite(v) and abs(v) < math.pi / 2,
             "must be finite and lie in (-pi/2, pi/2) rad"),
            ("duration", lambda v: math.isfinite(v) and v > 0, "must be a finite value > 0 s"),
            ("sampling_period", lambda v: math.isfinite(v) and v > 0,
             "must be a finite value > 0 s"),
            ("substep", lambda v: math.isfinite(v) and v > 0, "must be a finite value > 0 s"),
            ("torque_limit", lambda v: v > 0, "must be > 0 N m (inf for none)"),
            ("fall_angle", lambda v: 0 < v <= math.pi, "must lie in (0, pi] rad"),
        )  # fmt: skip
        for name, rule, text in checks:
            value = getattr(self, name)
            ok = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(
                value, bool
            )
            if not ok or math.isnan(value) or not rule(float(value)):
                raise ValueError(f"Scenario.{name} = {value!r}: {text}")
            object.__setattr__(self, name, float(value))
        delay = self.actuation_delay
        if (
            isinstance(delay, bool)
            or not isinstance(delay, (int, float, np.integer, np.floating))
            or not math.isfinite(delay)
            or not 0.0 <= delay <= self.sampling_period * (1 + 1e-9)
            or abs(delay / self.substep - round(delay / self.substep)) > 1e-6
        ):
            raise ValueError(
                f"Scenario.actuation_delay = {delay!r}: must be a multiple of substep = "
                f"{self.substep!r} s in [0, sampling_period = {self.sampling_period!r} s]"
            )
        object.__setattr__(self, "actuation_delay", float(delay))
        ratio = self.sampling_period / self.substep
        if ratio < 1.0 - 1e-9 or abs(ratio - round(ratio)) > 1e-6:
            raise ValueError(
                f"Scenario.substep = {self.substep!r}: must divide sampling_period = "
                f"{self.sampling_period!r} a whole number of times"
            )
        state = np.asarray(self.initial_state, dtype=np.float64)
        if state.shape not in ((6,), (8,)) or not np.all(np.isfinite(state)):
            raise ValueError(
                f"Scenario.initial_state = {self.initial_state!r}: must be 6 finite values "
                "[psi, theta, alpha, psi_dot, theta_dot, alpha_dot], optionally + [x, y]"
            )
        object.__setattr__(self, "initial_state", tuple(float(v) for v in state))
        if self.disturbance is not None and not callable(self.disturbance):
            pulses = tuple(self.disturbance)
            for p in pulses:
                if not isinstance(p, Pulse):
                    raise ValueError(
                        "Scenario.disturbance must be Pulse objects, a callable t -> 3 torques, "
                        f"or None; got an item of type {type(p).__name__}"
                    )
            object.__setattr__(self, "disturbance", pulses)
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)):
            raise ValueError(f"Scenario.seed = {self.seed!r}: must be a whole number")

    @property
    def n_steps(self) -> int:
        return int(round(self.duration / self.sampling_period))

    @property
    def n_substeps(self) -> int:
        return int(round(self.sampling_period / self.substep))

    @property
    def n_delay_substeps(self) -> int:
        return int(round(self.actuation_delay / self.substep))

    def replace(self, **changes) -> Scenario:
        allowed = {f.name for f in fields(self)}
        unknown = set(changes) - allowed
        if unknown:
            raise ValueError(
                f"Scenario has no field(s) {sorted(unknown)}; allowed: {', '.join(sorted(allowed))}"
            )
        return replace(self, **changes)


# --------------------------------------------------------------------------------------
# Compiled loop


@njit(cache=True)
def _encoder_angles(P, s):
    k_ = P[I_B] / P[I_R]
    return s[0] + k_ * s[2] - s[1], s[0] - k_ * s[2] - s[1]


@njit(cache=True)
def _measure(P, slope, s, res, Ts, noise_tilt, noise_gyro, prev_r, prev_l, y):
    """Write the measurement of state ``s`` into ``y``; return the encoder readings."""
    _, d1, _ = _slope_terms(slope, s[2])
    gyro = s[4] + d1 * s[5] + noise_gyro  # body pitch rate about the axle
    y[0] = s[1] + noise_tilt
    y[1] = gyro
    phi_r, phi_l = _encoder_angles(P, s)
    half_track = P[I_R] / (2.0 * P[I_B])
    if res > 0.0:
        enc_r = math.floor(phi_r / res) * res
        enc_l = math.floor(phi_l / res) * res
        rate_r = (enc_r - prev_r) / Ts
        rate_l = (enc_l - prev_l) / Ts
    else:
        enc_r = phi_r
        enc_l = phi_l
        k_ = P[I_B] / P[I_R]
        psin_dot = s[3] + d1 * s[5]
        phi_dot = s[4] + d1 * s[5]
        rate_r = psin_dot + k_ * s[5] - phi_dot
        rate_l = psin_dot - k_ * s[5] - phi_dot
    y[2] = 0.5 * (rate_r + rate_l) + gyro
    y[3] = half_track * (enc_r - enc_l)
    y[4] = half_track * (rate_r - rate_l)
    return enc_r, enc_l


@njit(cache=True)
def _initial_encoders(P, s, res, Ts):
    """Encoder readings one period before t = 0, extrapolated with the initial rates."""
    phi_r, phi_l = _encoder_angles(P, s)
    k_ = P[I_B] / P[I_R]
    rate_r = s[3] + k_ * s[5] - s[4]
    rate_l = s[3] - k_ * s[5] - s[4]
    pr = phi_r - rate_r * Ts
    pl = phi_l - rate_l * Ts
    if res > 0.0:
        return math.floor(pr / res) * res, math.floor(pl / res) * res
    return pr, pl


@njit(cache=True)
def _advance(P, slope, s, ur_prev, ul_prev, ur, ul, n_delay, D, i0, n_sub, h):
    """Integrate over one sampling period: n_sub RK4 steps from global substep i0.

    The new torque (ur, ul) takes effect after ``n_delay`` substeps (actuation delay);
    until then the previous one still acts.
    """
    for j in range(n_sub):
        d = D[i0 + j]
        a = ur_prev if j < n_delay else ur
        b = ul_prev if j < n_delay else ul
        s = _rk4_step(
            P, slope, s, a, b, (d[0], d[1], d[2]), (d[3], d[4], d[5]), (d[6], d[7], d[8]), h
        )
    return s


@njit(cache=True)
def _finite(s):
    for v in s:
        if not math.isfinite(v):
            return False
    return True


@njit(cache=True)
def _run_compiled(
    P, slope, C, s0, n_steps, n_sub, h, Ts, D, noise, res, plant_limit, fall_angle, n_delay,
    states, ys, us, sigs,
):  # fmt: skip
    """The whole loop compiled; returns (samples recorded, status code 0/1/2)."""
    s = (s0[0], s0[1], s0[2], s0[3], s0[4], s0[5], s0[6], s0[7])
    for i in range(8):
        states[0, i] = s[i]
    mem = np.empty(k.M_SIZE)
    mem_next = np.empty(k.M_SIZE)
    prev_r, prev_l = _initial_encoders(P, s, res, Ts)
    ur_prev = 0.0
    ul_prev = 0.0
    for step in range(n_steps):
        y = ys[step]
        prev_r, prev_l = _measure(
            P, slope, s, res, Ts, noise[step, 0], noise[step, 1], prev_r, prev_l, y
        )
        if step == 0:
            k.ctrl_reset(C, y, mem)
        ur, ul = k.ctrl_step(C, mem, y, mem_next, sigs[step])
        ur = min(max(ur, -plant_limit), plant_limit)
        ul = min(max(ul, -plant_limit), plant_limit)
        k.ctrl_applied(mem_next, ur, ul)
        mem, mem_next = mem_next, mem
        us[step, 0] = ur
        us[step, 1] = ul
        s = _advance(P, slope, s, ur_prev, ul_prev, ur, ul, n_delay, D, step * n_sub, n_sub, h)
        ur_prev = ur
        ul_prev = ul
        for i in range(8):
            states[step + 1, i] = s[i]
        if not _finite(s):
            return step + 1, 2
        if abs(s[1]) > fall_angle:
            return step + 1, 1
    return n_steps, 0


# --------------------------------------------------------------------------------------
# Result


@dataclass(frozen=True, eq=False)
class SimulationResult:
    """Outcome of :func:`simulate`.

    ``time`` has one entry per recorded sample plus the final instant; ``state`` is the
    true 8-state at those instants (see :mod:`mwip.model`); ``measurement``, ``torque``
    (applied, after the actuator limit) and ``signals`` have one row per controller
    sample, at ``time[:-1]``. A run that ended early (fall, divergence) is shorter.
    """

    time: np.ndarray
    state: np.ndarray
    measurement: np.ndarray
    torque: np.ndarray
    signals: dict[str, np.ndarray]
    status: str
    message: str
    scenario: Scenario
    controller: str

    units = {
        "psi": "rad", "theta": "rad", "alpha": "rad", "psi_dot": "rad/s",
        "theta_dot": "rad/s", "alpha_dot": "rad/s", "x": "m", "y": "m",
        "u_r": "N m", "u_l": "N m",
    }  # fmt: skip

    @property
    def fell(self) -> bool:
        return self.status == STATUS_FELL

    @property
    def success(self) -> bool:
        return self.status == STATUS_COMPLETED

    def __getattr__(self, name: str) -> np.ndarray:
        # State components by name: result.theta, result.x, ...
        if name in STATE_NAMES:
            return self.state[:, STATE_NAMES.index(name)]
        raise AttributeError(name)

    @property
    def at_limit(self) -> np.ndarray:
        """Per controller sample: whether a wheel's applied torque was at the plant's limit."""
        return np.any(np.abs(self.torque) >= self.scenario.torque_limit * AT_LIMIT, axis=1)

    @property
    def saturated(self) -> bool:
        """Whether the applied torque reached the plant's limit at any sample."""
        return bool(np.any(self.at_limit))

    @property
    def distance(self) -> float:
        """Straight-line distance of the axle midpoint from its start (m)."""
        d = self.state[-1, 6:8] - self.state[0, 6:8]
        return float(np.hypot(d[0], d[1]))

    @property
    def forward_speed(self) -> np.ndarray:
        """Forward speed of the axle midpoint over the ground (m/s), at ``time``."""
        # psi_n' = psi' + delta'(alpha) alpha', delta' from model._slope_terms.
        t = math.tan(self.scenario.slope)
        alpha = self.state[:, 2]
        d1 = -t * np.sin(alpha) / (1.0 + t * t * np.cos(alpha) ** 2)
        return self.scenario.params.r * (self.state[:, 3] + d1 * self.state[:, 5])

    def to_dataframe(self):
        """The samples as a pandas DataFrame (needs pandas)."""
        try:
            import pandas as pd
        except ImportError as exc:  # pragma: no cover - depends on the environment
            raise ImportError("to_dataframe() needs pandas: pip install pandas") from exc
        return pd.DataFrame(self.columns())

    def columns(self) -> dict[str, np.ndarray]:
        """Flat named columns, one row per controller sample (the final state dropped)."""
        n = self.torque.shape[0]
        cols: dict[str, np.ndarray] = {"time": self.time[:n]}
        for i, name in enumerate(STATE_NAMES):
            cols[name] = self.state[:n, i]
        for i, name in enumerate(MEASUREMENT_NAMES):
            cols[f"meas_{name}"] = self.measurement[:, i]
        cols["u_r"] = self.torque[:, 0]
        cols["u_l"] = self.torque[:, 1]
        for name, values in self.signals.items():
            cols[name] = values
        return cols


# --------------------------------------------------------------------------------------
# Entry point


def _stage_times(scenario: Scenario) -> np.ndarray:
    """Times at which the external torque is sampled: (right limit of) the start, middle
    and (left limit of) the end of every RK4 substep, shape (n_total, 3)."""
    n_total = scenario.n_steps * scenario.n_substeps
    h = scenario.substep
    t0 = np.arange(n_total) * h
    t1 = np.arange(1, n_total + 1) * h
    # The limits are taken 1e-9 h inside the substep, not one ulp: k * h can round to
    # either side of the literal a pulse edge is written as (52 * 0.001 > 0.052,
    # 5 * 0.0003 < 0.0015), and a one-ulp step then puts the edge in the wrong substep.
    inset = 1e-9 * h
    return np.stack([t0 + inset, t0 + 0.5 * h, t1 - inset], axis=1)


def _disturbance_table(scenario: Scenario) -> np.ndarray:
    times = _stage_times(scenario)
    values = _sample_disturbance(scenario.disturbance, times.ravel())
    return np.ascontiguousarray(values.reshape(times.shape[0], 9))


def _noise(scenario: Scenario) -> np.ndarray:
    sens = scenario.sensors
    rng = np.random.default_rng(scenario.seed)
    draws = rng.standard_normal((scenario.n_steps, 2))
    return draws * np.array([sens.tilt_noise, sens.gyro_noise])


def _message(status: int, n_done: int, scenario: Scenario, state: np.ndarray) -> str:
    t = n_done * scenario.sampling_period
    if status == 1:
        return (
            f"the robot fell: |theta| = {math.degrees(abs(state[1])):.1f} deg passed the fall "
            f"angle {math.degrees(scenario.fall_angle):.1f} deg at t = {t:.3f} s"
        )
    if status == 2:
        return (
            f"the state became non-finite at t = {t:.3f} s: the run diverged; check the "
            "controller gains and torque limit, or reduce the substep"
        )
    return f"completed {scenario.duration:g} s"


def simulate(
    controller, scenario: Scenario | None = None, /, *, plant: str = "mwip", **changes
) -> SimulationResult:
    """Run ``controller`` in closed loop on ``scenario``.

    Parameters
    ----------
    controller
        A built-in controller from :mod:`mwip.control`, or any object with
        ``reset(y0)`` and ``step(memory, y)`` (see :mod:`mwip.control.base`).
    scenario : Scenario, optional
        The plant, sensors and protocol; defaults to ``Scenario()`` (the reference robot).
    plant : str
        ``"mwip"`` (the model (1)-(4), compiled) or ``"mujoco"`` (the robot in MuJoCo,
        :func:`mwip.mujoco_plant.simulate_mujoco`; needs ``mwip[mujoco]``).
    **changes
        Fields of :class:`Scenario` to override, e.g. ``duration=3.0``.

    Returns
    -------
    SimulationResult
        A robot that falls is a result (``status == "fell"``), not an exception.
    """
    if plant != "mwip":
        if plant != "mujoco":
            raise ValueError(f"plant = {plant!r}: choose 'mwip' or 'mujoco'")
        from .mujoco_plant import simulate_mujoco

        return simulate_mujoco(controller, scenario, **changes)
    scenario = scenario or Scenario()
    if changes:
        scenario = scenario.replace(**changes)
    ts = getattr(controller, "sampling_period", None)
    if ts is not None and not math.isclose(ts, scenario.sampling_period, rel_tol=1e-9):
        raise ValueError(
            f"controller {getattr(controller, 'name', controller)!r} was built for a sampling "
            f"period of {ts!r} s but the scenario samples every {scenario.sampling_period!r} s; "
            "build the controller with sampling_period equal to the scenario's"
        )
    P = scenario.params.to_array()
    n_steps = scenario.n_steps
    n_sub = scenario.n_substeps
    D = _disturbance_table(scenario)
    noise = _noise(scenario)
    cpr = scenario.sensors.encoder_cpr
    res = 2.0 * math.pi / cpr if cpr > 0 else 0.0
    s0 = np.zeros(8)
    s0[: len(scenario.initial_state)] = scenario.initial_state

    states = np.full((n_steps + 1, 8), np.nan)
    ys = np.full((n_steps, 5), np.nan)
    us = np.full((n_steps, 2), np.nan)
    sigs = np.full((n_steps, k.N_SIGNALS), np.nan)
    if isinstance(controller, CompiledController):
        n_done, status = _run_compiled(
            P, scenario.slope, controller.config, s0, n_steps, n_sub, scenario.substep,
            scenario.sampling_period, D, noise, res, scenario.torque_limit,
            scenario.fall_angle, scenario.n_delay_substeps, states, ys, us, sigs,
        )  # fmt: skip
        signal_names = controller.signal_names
        signals = {n: sigs[:n_done, k.SIGNAL_NAMES.index(n)].copy() for n in signal_names}
    else:
        n_done, status, signals = _run_python(
            controller, scenario, P, s0, D, noise, res, states, ys, us
        )
    name = getattr(controller, "name", type(controller).__name__)
    final = states[n_done]
    return SimulationResult(
        time=np.arange(n_done + 1) * scenario.sampling_period,
        state=states[: n_done + 1].copy(),
        measurement=ys[:n_done].copy(),
        torque=us[:n_done].copy(),
        signals=signals,
        status=_STATUS[status],
        message=_message(status, n_done, scenario, final),
        scenario=scenario,
        controller=str(name),
    )


def _run_python(controller, scenario, P, s0, D, noise, res, states, ys, us):
    """The loop for controllers written in Python (same plant and sensor code)."""
    for attr in ("reset", "step"):
        if not callable(getattr(controller, attr, None)):
            raise TypeError(
                f"controller {controller!r} has no {attr}() method; a controller needs "
                "reset(y0) -> memory and step(memory, y) -> (torque, memory)"
            )
    slope = scenario.slope
    Ts = scenario.sampling_period
    n_sub = scenario.n_substeps
    limit = scenario.torque_limit
    s = tuple(s0)
    states[0] = s
    prev_r, prev_l = _initial_encoders(P, s, res, Ts)
    applied = getattr(controller, "applied", None)
    names = tuple(getattr(controller, "signal_names", ()))
    signals: dict[str, list] = {n: [] for n in names}
    memory = None
    u_prev = np.zeros(2)
    n_done, status = scenario.n_steps, 0
    for step in range(scenario.n_steps):
        y = ys[step]
        prev_r, prev_l = _measure(
            P, slope, s, res, Ts, noise[step, 0], noise[step, 1], prev_r, prev_l, y
        )
        y_view = y.copy()
        if step == 0:
            memory = controller.reset(y_view)
        if names:
            for n, v in controller.signals(memory, y_view).items():
                signals[n].append(v)
        torque, memory = controller.step(memory, y_view)
        u = np.clip(np.asarray(torque, dtype=np.float64).reshape(2), -limit, limit)
        if not np.all(np.isfinite(u)):
            raise ValueError(f"controller returned a non-finite torque {torque!r} at step {step}")
        if applied is not None:
            memory = applied(memory, u)
        us[step] = u
        s = _advance(
            P, slope, s, u_prev[0], u_prev[1], u[0], u[1], scenario.n_delay_substeps, D,
            step * n_sub, n_sub, scenario.substep,
        )  # fmt: skip
        u_prev = u
        states[step + 1] = s
        if not _finite(s):
            n_done, status = step + 1, 2
            break
        if abs(s[1]) > scenario.fall_angle:
            n_done, status = step + 1, 1
            break
    return n_done, status, {n: np.asarray(v) for n, v in signals.items()}
