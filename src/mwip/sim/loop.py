"""The sampled-data loop: :func:`simulate`, its runners and its engines.

:func:`simulate` runs a controller in closed loop on a
:class:`~mwip.sim.scenario.Scenario`, window by window (:func:`mwip.sim.inputs.windows`),
and records the result (:class:`~mwip.sim.result.SimulationResult`). One sample of the
loop is written once, in :mod:`mwip.sim._kernels` (sensing, the controller, the clip to
the actuator limit, the actuation and the RK4 integration over the period, the check for
a fall or a divergence); the runners below differ only in the controller they plug in:

- a built-in controller (:class:`mwip.control.CompiledController`): the whole loop runs
  compiled (:func:`mwip.sim._kernels.run_loop`);
- a user's numba controller (:class:`mwip.control.numba_controller.NumbaController`):
  the same compiled loop with its step function;
- any other object with ``reset``/``step``: a Python loop that calls the loop's two
  compiled halves (:func:`~mwip.sim._kernels.sample_start` before the controller,
  :func:`~mwip.sim._kernels.sample_end` after it) around the Python controller.

With sampling jitter (``SensorModel.sampling_jitter``) sample k is taken at
``k Ts + e_k`` and the period is integrated in the substep grid's pieces between the
jittered instants and the switching instant (docs/asbuilt.md).

A robot whose tilt leaves ``fall_angle`` has fallen: the run ends there and the result
says so. Non-finite states end the run the same way, with a message.

Other engines than mwip's own model register with the loop (:data:`PLANTS`,
:func:`register_plant`), from above it, so the loop imports none of them.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from mwip._validate import whole_number
from mwip.control._kernels import ALL_SIGNAL_NAMES, M_SIZE_TRACK, N_SIGNALS_ALL
from mwip.control.base import CompiledController
from mwip.control.motor_drive import VoltageDrive
from mwip.errors import ControllerError, ParameterError
from mwip.sim._kernels import (
    clip_torque,
    loop_start,
    run_loop,
    run_loop_numba,
    sample_end,
    sample_start,
    variant,
)
from mwip.sim.inputs import check_memory, windows
from mwip.sim.metrics import TOTALS_START, TOTALS_STOP
from mwip.sim.result import SimulationResult, status_message
from mwip.sim.scenario import Scenario
from mwip.sim.slots import (
    AUX_NAMES,
    CODE_COMPLETED,
    K_E,
    K_IL,
    K_IR,
    K_PREV_L,
    K_PREV_R,
    K_S,
    K_SIZE,
    RAW_ACCEL_X,
    RAW_ACCEL_Z,
    RAW_COUNT_L,
    RAW_COUNT_R,
    RAW_GYRO,
    RAW_NAMES,
    RAW_SIZE,
    STATUS_NAMES,
    X_ACCEL_X,
    X_ACCEL_Z,
    X_GYRO_PITCH,
)

__all__ = ["simulate", "PLANTS", "register_plant", "unwrap_drive", "RAW_NAMES"]

#: Engines other than mwip's own model that :func:`simulate` runs the loop on, by the
#: name of its ``plant`` argument: each takes ``(controller, scenario, **changes)`` and
#: returns a :class:`SimulationResult`. An engine registers itself from above the loop
#: (:func:`register_plant`), so the loop imports none of them.
PLANTS: dict[str, Callable[..., SimulationResult]] = {}


def register_plant(name: str, run: Callable[..., SimulationResult]) -> None:
    """Make ``simulate(..., plant=name)`` run the loop on ``run``'s engine."""
    if name == "mwip":
        raise ParameterError("plant 'mwip' is the built-in model and cannot be replaced")
    PLANTS[name] = run


def simulate(
    controller,
    scenario: Scenario | None = None,
    /,
    *,
    record_every: int = 1,
    plant: str = "mwip",
    **changes,
) -> SimulationResult:
    """Run ``controller`` in closed loop on ``scenario``.

    Parameters
    ----------
    controller
        A built-in controller from :mod:`mwip.control`, or any object with
        ``reset(y0)`` and ``step(memory, y)`` (see :mod:`mwip.control.base`).
    scenario : Scenario, optional
        The plant, sensors and protocol; defaults to ``Scenario()`` (the reference robot).
    record_every : int
        Keep every k-th sample in the result (and the last one), for long soak runs whose
        full record would not fit in memory. The run itself is the same, and so are its
        metrics (:func:`mwip.run_metrics`), which the loop accumulates on every sample.
    plant : str
        ``"mwip"`` (the model (1)-(4), compiled) or another engine registered in
        :data:`PLANTS` (:func:`register_plant`): ``"mujoco"`` is the robot in MuJoCo
        (:func:`mwip.mujoco.plant.simulate_mujoco`; needs ``mwip[mujoco]``; keeps every
        sample).
    **changes
        Fields of :class:`Scenario` to override, e.g. ``duration=3.0``.

    Returns
    -------
    SimulationResult
        A robot that falls is a result (``status == "fell"``), not an exception.

    Raises
    ------
    ResourceError
        When the record would not fit in memory (:func:`mwip.sim.inputs.memory_limit`);
        the message says
        which ``record_every`` would.
    """
    if plant != "mwip":
        if plant not in PLANTS:
            known = ", ".join(repr(p) for p in ("mwip", *PLANTS))
            raise ParameterError(f"plant = {plant!r}: choose one of {known}")
        if record_every != 1:
            raise ParameterError("record_every applies to plant='mwip' only")
        return PLANTS[plant](controller, scenario, **changes)
    scenario = scenario or Scenario()
    if changes:
        scenario = scenario.replace(**changes)
    record_every = whole_number("simulate", "record_every", record_every, minimum=1)
    ts = getattr(controller, "sampling_period", None)
    if ts is not None and not math.isclose(ts, scenario.sampling_period, rel_tol=1e-9):
        raise ParameterError(
            f"controller {getattr(controller, 'name', controller)!r} was built for a sampling "
            f"period of {ts!r} s but the scenario samples every {scenario.sampling_period!r} s; "
            "build the controller with sampling_period equal to the scenario's"
        )
    check_memory(scenario, record_every)
    controller, motor_nominal = unwrap_drive(controller, scenario)
    compiled = isinstance(controller, CompiledController)
    if compiled:
        signal_names = controller.signal_names
        run_window = _compiled_runner(controller)
    elif _is_numba(controller):
        signal_names, run_window = (), _numba_runner(controller)
    else:
        signal_names, run_window = _python_runner(controller)
    record = _Record(record_every)
    carry = np.empty(K_SIZE)
    status = CODE_COMPLETED
    n_done = 0
    aux_parts = []
    for index, L in enumerate(windows(scenario, motor_nominal)):
        if index == 0:
            loop_start(L, carry)
        states = np.full((L.n_steps + 1, 8), np.nan)
        ys = np.full((L.n_steps, 5), np.nan)
        us = np.full((L.n_steps, 2), np.nan)
        sigs = np.full((L.n_steps, N_SIGNALS_ALL), np.nan)
        done, status = run_window(L, carry, states, ys, us, sigs)
        record.add(L.first_step, done, states, ys, us, sigs, L.jitter)
        if L.aux.shape[0]:
            j = np.arange(done)
            aux_parts.append(L.aux[j[(L.first_step + j) % record_every == 0]])
        n_done = L.first_step + done
        if status != CODE_COMPLETED:
            break
    name = getattr(controller, "name", type(controller).__name__)
    kept, state, ys, us, sigs = record.arrays()
    time = kept * scenario.sampling_period
    if record.offsets:  # sampling jitter: the instants the samples were taken at
        time = time + np.concatenate(record.offsets + [record.final_offset])
    if compiled:
        signals = {n: sigs[:, ALL_SIGNAL_NAMES.index(n)].copy() for n in signal_names}
    else:
        steps = kept[:-1]
        signals = {n: np.asarray(v)[steps] for n, v in run_window.collected.items()}
    return SimulationResult(
        time=time,
        state=state,
        measurement=ys,
        torque=us,
        signals=signals,
        status=STATUS_NAMES[status],
        message=status_message(status, n_done, scenario, carry[K_S : K_S + 8]),
        scenario=scenario,
        controller=str(name),
        aux=_aux_columns(aux_parts, scenario, carry),
        totals=carry[TOTALS_START:TOTALS_STOP].copy(),
    )


def unwrap_drive(controller, scenario: Scenario):
    """Return the torque controller and the nominal motor (or None) of ``controller``.

    On ``scenario``, a :class:`~mwip.control.motor_drive.VoltageDrive` drives the
    scenario's motors with its torque controller through the firmware's conversion at its
    nominal motor; any other controller outputs torque (or, ``raw_io``, the duties
    itself). A controller that does not fit the scenario's actuators is refused, saying
    why.
    """
    if getattr(controller, "raw_io", False):
        if scenario.motor is None or scenario.imu is None or scenario.sensors.encoder_cpr == 0:
            raise ParameterError(
                f"controller {getattr(controller, 'name', controller)!r} reads the raw IMU and "
                "encoder counts and returns PWM duties: the scenario needs motors "
                "(Scenario.motor), an IMU (Scenario.imu) and encoders (encoder_cpr > 0)"
            )
        return controller, None
    if isinstance(controller, VoltageDrive):
        if scenario.motor is None:
            raise ParameterError(
                f"controller {controller.name!r} drives voltage (VoltageDrive) but the "
                "scenario has no motor (Scenario.motor / [motor] table)"
            )
        return controller.controller, controller.motor_nominal
    if scenario.motor is not None:
        raise ParameterError(
            f"the scenario has DC motors (Scenario.motor) but controller "
            f"{getattr(controller, 'name', controller)!r} outputs torque; wrap it: "
            "VoltageDrive(controller, motor_nominal)"
        )
    return controller, None


def _aux_columns(parts, scenario: Scenario, carry) -> dict[str, np.ndarray]:
    if not parts:
        return {}
    a = np.concatenate(parts)
    out = {n: a[:, i].copy() for i, n in enumerate(AUX_NAMES)}  # one entry per slot
    if scenario.motor is not None:
        out["final_energies"] = carry[K_E : K_E + 4].copy()
        out["final_currents"] = carry[K_IR : K_IL + 1].copy()  # states when L > 0
    return out


class _Record:
    """Collects the kept samples of consecutive windows."""

    def __init__(self, every: int):
        self.every = every
        self.index: list[np.ndarray] = []
        self.parts: list[tuple[np.ndarray, ...]] = []
        self.final: tuple | None = None
        self.whole: np.ndarray | None = None  # the window's states, when one holds all
        self.offsets: list[np.ndarray] = []  # jitter of the kept instants
        self.final_offset = np.zeros(0)

    def add(self, first, done, states, ys, us, sigs, jitter):
        j = np.arange(done)
        # Every sample kept: slices (views of this window's fresh arrays), not copies.
        keep = slice(0, done) if self.every == 1 else j[(first + j) % self.every == 0]
        self.index.append(first + j[keep])
        self.parts.append((states[keep], ys[keep], us[keep], sigs[keep]))
        self.final = (first + done, states[done])
        self.whole = states[: done + 1] if self.every == 1 else None
        if jitter.shape[0]:
            self.offsets.append(jitter[keep])
            self.final_offset = jitter[done : done + 1]

    def arrays(self):
        n_final, s_final = self.final
        kept = np.concatenate(self.index)
        if len(self.parts) == 1 and self.whole is not None:  # one window, every sample
            _, ys, us, sigs = self.parts[0]
            return np.append(kept, n_final), self.whole, ys, us, sigs
        state = np.concatenate([p[0] for p in self.parts] + [s_final[None, :]])
        return (
            np.concatenate([kept, [n_final]]),
            state,
            np.concatenate([p[1] for p in self.parts]),
            np.concatenate([p[2] for p in self.parts]),
            np.concatenate([p[3] for p in self.parts]),
        )


def _compiled_runner(controller):
    """Return the compiled loop with a built-in controller's configuration."""
    C = controller.config
    mem = np.zeros(M_SIZE_TRACK)

    def run_window(L, carry, states, ys, us, sigs):
        return run_loop(L, C, None, None, carry, mem, states, ys, us, sigs, *variant(L, C))

    return run_window


def _is_numba(controller) -> bool:
    from mwip.control.numba_controller import NumbaController

    return isinstance(controller, NumbaController)


def _numba_runner(controller):
    """Return the compiled loop with a user's numba step."""
    mem = np.zeros(controller.memory_size)
    c = controller

    def run_window(L, carry, states, ys, us, sigs):
        return run_loop_numba(L, c.params, c.step_fn, c.reset_fn, carry, mem, states, ys, us,
                              sigs, *variant(L))  # fmt: skip

    run_window.collected = {}
    return run_window


def _python_runner(controller):
    """Return the loop for controllers written in Python.

    The loop's two compiled halves (:func:`~mwip.sim._kernels.sample_start`,
    :func:`~mwip.sim._kernels.sample_end`) run around the controller's ``step``, so every
    sample is the compiled loop's.

    A controller with ``raw_io = True`` is firmware with its own sensing and actuation
    (:mod:`mwip.firmware`, :mod:`mwip.codegen.io`): it is reset with the encoder counts
    one period before t = 0 and stepped with the raw readings (:data:`RAW_NAMES`) in
    place of y; it is told the applied (clipped) torque at once, and then its
    ``duty(memory)`` gives the PWM duties that drive the motors (the loop's own
    torque-to-duty conversion is not used). The measurement the run records is the
    loop's own estimate from the same readings.
    """
    for attr in ("reset", "step"):
        if not callable(getattr(controller, attr, None)):
            raise ParameterError(
                f"controller {controller!r} has no {attr}() method; a controller needs "
                "reset(y0) -> memory and step(memory, y) -> (torque, memory)"
            )
    applied = getattr(controller, "applied", None)
    takes_command = bool(getattr(controller, "accepts_command", False))
    raw_io = bool(getattr(controller, "raw_io", False))
    names = tuple(getattr(controller, "signal_names", ()))
    box: dict[str, Any] = {"memory": None}
    collected: dict[str, list] = {n: [] for n in names}

    def run_window(L, carry, states, ys, us, sigs):
        c = carry
        s = tuple(c[K_S : K_S + 8])
        states[0] = s
        memory = box["memory"]
        n_done, status = L.n_steps, CODE_COMPLETED
        for j in range(L.n_steps):
            step = L.first_step + j
            y = ys[j]
            if raw_io and step == 0:
                memory = controller.reset(_counts(L, c))  # the counts one period before t = 0
            sample_start(L, c, s, j, y)
            y_view = y.copy()
            if raw_io:
                y_view = _raw_readings(L, c, j)
            elif step == 0:
                memory = controller.reset(y_view)
            if names:
                for n, v in controller.signals(memory, y_view).items():
                    collected[n].append(v)
            command = L.command[j].copy() if takes_command else None
            torque, memory = _step_output(controller, memory, y_view, step, command)
            duty = None
            if raw_io:  # the firmware's duties come from the torque it applied
                u = np.array(clip_torque(L.torque_limit, torque[0], torque[1]))
                if applied is not None:
                    memory = applied(memory, u)
                duty = tuple(_duty_output(controller, memory, step))
            s, ur, ul, status = sample_end(L, c, s, j, torque[0], torque[1], duty)
            u = np.array([ur, ul])
            if applied is not None and not raw_io:
                memory = applied(memory, u)
            us[j] = u
            states[j + 1] = s
            if status != CODE_COMPLETED:
                n_done = j + 1
                break
        box["memory"] = memory
        return n_done, status

    run_window.collected = collected
    return names, run_window


def _raw_readings(L, c, j: int) -> np.ndarray:
    """Sample ``j``'s raw readings (:data:`RAW_NAMES`), as the loop's sensors took them."""
    raw = np.empty(RAW_SIZE)
    raw[RAW_GYRO] = L.aux[j, X_GYRO_PITCH]
    raw[RAW_ACCEL_X] = L.aux[j, X_ACCEL_X]
    raw[RAW_ACCEL_Z] = L.aux[j, X_ACCEL_Z]
    raw[RAW_COUNT_R], raw[RAW_COUNT_L] = _counts(L, c)
    return raw


def _counts(L, c) -> np.ndarray:
    """Return the encoder readings of the carried state as whole counts.

    Exact: a reading is ``floor(phi / res) res``, and |count| < 2^51.
    """
    return np.array([round(c[K_PREV_R] / L.enc_res), round(c[K_PREV_L] / L.enc_res)], dtype=float)


def _duty_output(controller, memory, step: int) -> np.ndarray:
    """Return a raw-io controller's PWM duties of this step: 2 finite floats.

    Anything else raises a ControllerError.
    """
    try:
        d = np.asarray(controller.duty(memory), dtype=np.float64)
        ok = d.shape == (2,) and bool(np.all(np.isfinite(d)))
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise ControllerError(
            f"controller duty() must return 2 finite PWM duties [d_r, d_l] at step {step}"
        )
    return d


def _step_output(controller, memory, y, step: int, command=None):
    """``controller.step``'s torque as 2 finite floats, or a ControllerError saying why.

    ``command`` ([v_d, omega_d]) is passed only to controllers that declare
    ``accepts_command = True``; the others are called ``step(memory, y)`` as always.
    """
    out = controller.step(memory, y) if command is None else controller.step(memory, y, command)
    if not isinstance(out, tuple) or len(out) != 2:
        got = f"{len(out)} values" if isinstance(out, tuple) else type(out).__name__
        raise ControllerError(
            f"controller step() must return (torque, memory); got {got} at step {step}"
        )
    torque, memory = out
    try:
        u = np.asarray(torque)
        ok = u.shape == (2,) and u.dtype.kind in "iuf"
    except Exception:  # noqa: BLE001 - anything numpy cannot read is reported below
        ok = False
    if not ok:
        raise ControllerError(
            f"controller step() returned torque {torque!r} at step {step}: must be 2 real "
            "numbers [u_r, u_l] (N m)"
        )
    u = u.astype(np.float64)
    if not np.all(np.isfinite(u)):
        raise ControllerError(
            f"controller step() returned a non-finite torque {torque!r} at step {step}"
        )
    return u, memory
