"""One robot run live: the simulator's compiled loop advanced a window at a time.

:class:`LiveRun` is :func:`mwip.simulate` cut at the page's frames. Each call of
:meth:`LiveRun.advance` builds the loop's inputs of the next few samples
(:func:`mwip.sim.inputs.loop_inputs`, with the noise, IMU and jitter streams carried from
window to window exactly as :func:`mwip.sim.inputs.windows` carries them) and runs them
through the same compiled loop (:data:`mwip.sim._kernels.run_loop`, or
``run_loop_numba`` for a user's numba controller), carrying the loop state and the
controller memory. A run cut into windows of any sizes is the run in one piece, bit for
bit, so a live run whose scenario did not change is what ``mwip simulate`` computes from
its scenario file.

What the page changes between windows (the scenario: slope, payload, noise, delay, torque
limit; the controller's configuration: gains) takes effect at the next window's first
sample.
"""

from __future__ import annotations

import math

import numpy as np

from mwip.control._kernels import ALL_SIGNAL_NAMES, M_SIZE_TRACK, N_SIGNALS_ALL
from mwip.control.base import CompiledController
from mwip.control.numba_controller import NumbaController
from mwip.errors import ParameterError
from mwip.plant._kernels import forward_speeds
from mwip.plant.model import bias_vector, input_matrix, mass_matrix, state_derivative
from mwip.plant.params import RobotParams
from mwip.sim._kernels import lengthen_delay, loop_start, run_loop, run_loop_numba
from mwip.sim.inputs import IMUNoiseStream, JitterStream, NoiseStream, loop_inputs
from mwip.sim.loop import unwrap_drive
from mwip.sim.result import SimulationResult, status_message
from mwip.sim.scenario import Scenario, SensorModel, delay_split, sample_disturbance
from mwip.sim.slots import CODE_COMPLETED, K_S, K_SIZE, STATUS_NAMES

__all__ = ["LiveRun", "RECORD_LIMIT_S", "MAX_WINDOW_S"]

#: The run's record keeps its last this many seconds (older samples are dropped; the
#: scenario file of a run needs none of them).
RECORD_LIMIT_S = 600.0
#: Most simulated time one window may cover (s): a slow page catches up in pieces.
MAX_WINDOW_S = 0.5

_TAU_HAT = tuple(ALL_SIGNAL_NAMES.index(f"tau_hat_{i}") for i in (1, 2, 3))


class LiveRun:
    """One controller on one scenario, advanced window by window.

    Parameters
    ----------
    controller : CompiledController, NumbaController or VoltageDrive of one
        The controller, designed for ``scenario``'s sampling period.
    scenario : Scenario
        The run; its ``duration`` is not used (a live run lasts until it is stopped).
    nominal : RobotParams, optional
        The controller's model, for the true lumped disturbance tau_d that the NDO
        estimates (default: the scenario's plant).
    label : str
        The name shown on the page.
    """

    def __init__(self, controller, scenario: Scenario, *, nominal: RobotParams | None = None,
                 label: str = "") -> None:  # fmt: skip
        ts = getattr(controller, "sampling_period", None)
        if ts is not None and not math.isclose(ts, scenario.sampling_period, rel_tol=1e-9):
            raise ParameterError(
                f"controller {label or controller!r} was built for Ts = {ts!r} s but the "
                f"scenario samples every {scenario.sampling_period!r} s"
            )
        inner, self.motor_nominal = unwrap_drive(controller, scenario)
        if isinstance(inner, CompiledController):
            self.config = inner.config
            self.memory = np.zeros(M_SIZE_TRACK)
        elif isinstance(inner, NumbaController):
            self.config = inner.params
            self.memory = np.zeros(inner.memory_size)
        else:
            raise ParameterError(
                f"controller {label or inner!r}: the live app runs compiled controllers (the "
                "catalogue's, a CompiledController or a NumbaController); a Python "
                "controller runs in mwip.simulate"
            )
        self.controller = inner
        self.label = label or str(getattr(inner, "name", "controller"))
        self.scenario = scenario
        self.nominal = nominal if nominal is not None else scenario.params
        # The sensor noise as unit normals times the scale in force: the numbers of
        # NoiseStream(scenario) while the scale is the scenario's, and the scale may change.
        unit = SensorModel(tilt_noise=1.0, gyro_noise=1.0)
        self._unit_noise = NoiseStream(scenario.replace(sensors=unit))
        self._imu_noise = IMUNoiseStream(scenario)
        self._jitter = JitterStream(scenario)
        self.carry = np.empty(K_SIZE)
        self.step = 0
        self.status = CODE_COMPLETED
        self._parts: list[dict[str, np.ndarray]] = []
        self._kept = 0
        self.first_kept = 0
        s0 = np.zeros(8)
        s0[: len(scenario.initial_state)] = scenario.initial_state
        self.state = s0

    # --- the loop ------------------------------------------------------------------
    @property
    def time(self) -> float:
        """Simulated time of the next sample (s)."""
        return self.step * self.scenario.sampling_period

    @property
    def running(self) -> bool:
        """Whether the run goes on (it has not fallen or diverged)."""
        return self.status == CODE_COMPLETED

    def set_scenario(self, scenario: Scenario) -> None:
        """Run the next samples on ``scenario`` (same sampling period and substep)."""
        old = self.scenario
        if (scenario.sampling_period, scenario.substep) != (old.sampling_period, old.substep):
            raise ParameterError("a live run keeps its sampling period and substep")
        before = delay_split(old.n_delay_substeps, old.n_substeps)[0]
        after = delay_split(scenario.n_delay_substeps, scenario.n_substeps)[0]
        if self.step > 0 and after > before:
            lengthen_delay(self.carry, before, after, scenario.motor is not None)
        self.scenario = scenario

    def set_controller(self, controller) -> None:
        """Run the next samples with ``controller``'s configuration, keeping the memory.

        ``controller`` is the same kind of controller (a new design of it: other gains,
        another torque limit).
        """
        inner, _ = unwrap_drive(controller, self.scenario)
        if type(inner) is not type(self.controller):
            raise ParameterError("a live gain change keeps the controller's kind")
        config = inner.config if isinstance(inner, CompiledController) else inner.params
        if config.shape != self.config.shape:
            raise ParameterError("a live gain change keeps the controller's configuration layout")
        self.controller = inner
        self.config = config

    def advance(self, n_steps: int) -> dict[str, np.ndarray]:
        """Run the next ``n_steps`` samples; return them (see :meth:`_window`).

        A run that has ended (fallen, diverged) does not advance.
        """
        sc = self.scenario
        limit = max(1, int(MAX_WINDOW_S / sc.sampling_period))
        n = int(min(max(n_steps, 0), limit))
        if n == 0 or not self.running:
            return self._empty()
        scale = np.array([sc.sensors.tilt_noise, sc.sensors.gyro_noise])
        jitter = self._jitter.take(n)
        L = loop_inputs(
            sc, self.step, n, noise=self._unit_noise.take(n) * scale,
            imu_noise=self._imu_noise.take(n), motor_nominal=self.motor_nominal,
            jitter=jitter, jitter_before=self._jitter.before,
        )  # fmt: skip
        if self.step == 0:
            loop_start(L, self.carry)
        states = np.full((n + 1, 8), np.nan)
        ys = np.full((n, 5), np.nan)
        us = np.full((n, 2), np.nan)
        sigs = np.full((n, N_SIGNALS_ALL), np.nan)
        if isinstance(self.controller, CompiledController):
            done, status = run_loop(L, self.config, None, None, self.carry, self.memory,
                                    states, ys, us, sigs)  # fmt: skip
        else:
            c = self.controller
            done, status = run_loop_numba(L, self.config, c.step_fn, c.reset_fn, self.carry,
                                          self.memory, states, ys, us, sigs)  # fmt: skip
        window = self._window(L, done, states, ys, us, sigs)
        self.step += done
        self.status = status
        self.state = states[done].copy()
        self._keep(window)
        return window

    def _window(self, L, done, states, ys, us, sigs) -> dict[str, np.ndarray]:
        """Return the samples of a window as named columns (SI units).

        ``t`` (s), ``state`` (8-state at the sample), ``y``, ``u`` (applied torque, N m),
        ``v`` (forward speed, m/s), ``command`` ([v_d, omega_d]), ``tau_hat`` (the NDO's
        estimates, N m), ``tau_true`` (the lumped disturbance they estimate, N m),
        ``tau_ext`` (the pushes, N m), ``sigs`` (every internal signal).
        """
        sc = self.scenario
        Ts = sc.sampling_period
        t = (self.step + np.arange(done)) * Ts
        st = states[:done]
        u = us[:done]
        tau_ext = sample_disturbance(sc.disturbance, t + 1e-9 * sc.substep) if done else (
            np.zeros((0, 3)))  # fmt: skip
        true = np.array([self._lumped(st[i], u[i], tau_ext[i]) for i in range(done)])
        return {
            "t": t,
            "state": st.copy(),
            "y": ys[:done].copy(),
            "u": u.copy(),
            "v": forward_speeds(L.P, L.slope, st) if done else np.zeros(0),
            "command": L.command[:done].copy(),
            "tau_hat": sigs[:done][:, list(_TAU_HAT)].copy(),
            "tau_true": true.reshape(done, 3),
            "tau_ext": tau_ext,
            "sigs": sigs[:done].copy(),
        }

    def _lumped(self, s, u, tau_ext) -> np.ndarray:
        """Return the true tau_d of (5)-(7) at state ``s`` under torque ``u`` (N m).

        ``tau_d = M^ q'' + N^ - Eu u``, with q'' the plant's own acceleration (slope and
        pushes included) and the hats the controller's model: what makes the NDO's model
        hold exactly (:func:`mwip.plant.model.lumped_disturbance`, here on a slope too).
        """
        sc = self.scenario
        nom = self.nominal
        q_dd = state_derivative(sc.params, s, u, tau_ext=tau_ext, slope=sc.slope)[3:6]
        theta, q_dot = s[1], s[3:6]
        return (mass_matrix(nom, theta) @ q_dd + bias_vector(nom, theta, q_dot)
                - input_matrix(nom) @ u)  # fmt: skip

    def _empty(self) -> dict[str, np.ndarray]:
        z = np.zeros(0)
        return {"t": z, "state": np.zeros((0, 8)), "y": np.zeros((0, 5)), "u": np.zeros((0, 2)),
                "v": z, "command": np.zeros((0, 2)), "tau_hat": np.zeros((0, 3)),
                "tau_true": np.zeros((0, 3)), "tau_ext": np.zeros((0, 3)),
                "sigs": np.zeros((0, N_SIGNALS_ALL))}  # fmt: skip

    # --- the record ----------------------------------------------------------------
    def _keep(self, window: dict[str, np.ndarray]) -> None:
        self._parts.append(window)
        self._kept += window["t"].size
        limit = int(RECORD_LIMIT_S / self.scenario.sampling_period)
        while self._parts and self._kept - self._parts[0]["t"].size >= limit:
            self._kept -= self._parts[0]["t"].size
            self.first_kept += self._parts[0]["t"].size
            self._parts.pop(0)

    def record(self) -> dict[str, np.ndarray]:
        """Return the kept samples as one set of columns (see :meth:`_window`)."""
        if not self._parts:
            return self._empty()
        return {k: np.concatenate([p[k] for p in self._parts]) for k in self._parts[0]}

    def result(self, scenario: Scenario | None = None) -> SimulationResult:
        """Return the kept record as a :class:`~mwip.sim.result.SimulationResult`.

        ``scenario`` is the run's scenario file's (default: the scenario in force).
        """
        rec = self.record()
        sc = scenario or self.scenario
        time = np.concatenate([rec["t"], [self.time]])
        names = getattr(self.controller, "signal_names", ())
        signals = {n: rec["sigs"][:, ALL_SIGNAL_NAMES.index(n)].copy() for n in names}
        return SimulationResult(
            time=time, state=np.concatenate([rec["state"], self.state[None, :]]),
            measurement=rec["y"], torque=rec["u"], signals=signals,
            status=STATUS_NAMES[self.status],
            message=status_message(self.status, self.step, sc.replace(duration=max(
                self.time, sc.sampling_period)), self.carry[K_S : K_S + 8]),
            scenario=sc, controller=self.label,
        )  # fmt: skip
