"""Processor-in-the-loop with the whole firmware on the chip.

Raw sensor readings in, PWM duties out.

The image holds the controller and its sensing and actuation (:mod:`mwip.codegen.io`):
every period the simulated robot's raw readings (pitch gyro, accelerometer, encoder
counts) go to the chip over the emulated serial port, which runs the tilt filter, the
wheel-speed estimator, the controller and the torque-to-duty conversion and answers with
the duties that drive the simulated motors. :class:`PILIOController` is a ``raw_io``
controller for :func:`mwip.simulate` (see :mod:`mwip.sim.loop`, the loop for controllers
in Python), so the plant, the sensors and the protocol are those of any other run.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mwip.codegen.io import io_replay
from mwip.control.base import CompiledController
from mwip.control.motor_drive import VoltageDrive
from mwip.errors import ControllerError, ParameterError
from mwip.firmware._build import Firmware
from mwip.firmware._link import Link, closed_loop
from mwip.firmware.pil import PILController, replay_python
from mwip.plant.motor import MotorParams
from mwip.sim.inputs import loop_inputs
from mwip.sim.loop import simulate
from mwip.sim.metrics import run_metrics
from mwip.sim.result import SimulationResult
from mwip.sim.scenario import Scenario

__all__ = ["PILIOController", "PILIORun", "IOAgreement", "run_pil_io", "io_agreement"]


class PILIOController(PILController):
    """The firmware with its io block on an emulated chip, as a ``raw_io`` controller.

    ``reset(counts)`` sends the encoder counts one period before the first sample,
    ``step(memory, raw)`` one sample of raw readings (``mwip.sim.slots.RAW_NAMES``) and
    returns the chip's torque command; ``duty(memory)`` the duties it answered with;
    ``applied`` is :class:`~mwip.firmware.pil.PILController`'s. The chip's y, duties and
    section counters are kept per step.
    """

    raw_io = True

    def __init__(self, link: Link, reference: CompiledController):
        super().__init__(link, reference)
        fw = link.firmware
        self.name = f"{reference.name} with io on {fw.target.name} ({fw.precision}, {fw.form})"
        self.raw: list = []
        self.y: list = []
        self.duties: list = []
        self.counts_before: np.ndarray | None = None
        self._duty: np.ndarray | None = None

    def reset(self, counts) -> int:
        """Reset the firmware with the encoder counts one period before the first sample."""
        self.link.io_reset(counts)
        self.counts_before = np.array(counts, dtype=np.float64)
        self._steps = 0
        return 0

    def step(self, memory: int, raw, command=None) -> tuple[np.ndarray, int]:
        """Run one sample on the chip from raw readings: (torque (N m), next step number)."""
        self._check_continues(memory)
        y, torque, duty, counters = self.link.io_step(raw, command)
        self.raw.append(np.array(raw, dtype=np.float64))
        self.y.append(y)
        self.duties.append(duty)
        self.counters.append(counters)
        self._duty = np.array(duty, dtype=np.float64)
        self._steps += 1
        return np.array(torque, dtype=np.float64), self._steps

    def duty(self, memory: int) -> np.ndarray:
        """Return the PWM duties [d_r, d_l] the chip computed at the last step."""
        if self._duty is None:
            raise ControllerError(f"{type(self).__name__}.duty: no step has run yet")
        return self._duty


@dataclass(frozen=True)
class PILIORun:
    """A closed-loop run with the whole firmware on the emulated chip.

    Attributes
    ----------
    result : SimulationResult
        The run; ``result.measurement`` is the loop's own estimate from the same readings.
    firmware : Firmware
    raw : ndarray, shape (n, 5)
        The readings sent to the chip (``mwip.sim.slots.RAW_NAMES``).
    counts_before : ndarray, shape (2,)
        The encoder counts sent with the reset.
    y_chip, duty_chip : ndarrays, shapes (n, 5) and (n, 2)
        What the chip computed.
    cost : dict of ndarray or None
        Per step, ``"sense"``, ``"controller"``, ``"duty"``: CPU cycles (ATmega328P) or
        executed instructions (Cortex-M3 when counted); None when not counted.
    stack_bytes : int
    wall_time_s : float
    """

    result: SimulationResult
    firmware: Firmware
    raw: np.ndarray
    counts_before: np.ndarray
    y_chip: np.ndarray
    duty_chip: np.ndarray
    cost: dict | None
    stack_bytes: int
    wall_time_s: float


def run_pil_io(
    controller: CompiledController,
    scenario: Scenario,
    firmware: Firmware,
    *,
    count_instructions: bool = False,
) -> PILIORun:
    """Run ``scenario`` (the robot as built) with the whole firmware in the loop.

    ``firmware`` must be built with ``io=``; ``controller`` is the torque law it was
    built from.
    """
    if not firmware.io:
        raise ParameterError(
            "run_pil_io: the firmware has no io block; build it with io=<scenario> (--io)"
        )
    pil, link, result, stack, wall = closed_loop(
        PILIOController, firmware, controller, scenario, count_instructions
    )
    sections = ("sense", "controller", "duty")
    if firmware.target.name == "atmega328p":
        c = np.asarray(pil.counters, dtype=np.int64)
        cost = {name: c[:, i] for i, name in enumerate(sections)}
    elif count_instructions:
        counts = link.instruction_counts
        cost = {name: np.asarray(counts[kind], dtype=np.int64)
                for name, kind in zip(sections, ("IS", "S", "ID"), strict=True)}  # fmt: skip
    else:
        cost = None
    return PILIORun(
        result=result, firmware=firmware, raw=np.array(pil.raw),
        counts_before=np.asarray(pil.counts_before), y_chip=np.array(pil.y),
        duty_chip=np.array(pil.duties), cost=cost, stack_bytes=stack,
        wall_time_s=wall,
    )  # fmt: skip


@dataclass(frozen=True)
class IOAgreement:
    """The chip against the simulator's loop and the Python controller (double).

    Per step, same inputs (the run's raw readings and the chip's clipped torques through
    :func:`mwip.codegen.io.io_replay`; the loop's y through the Python controller):
    ``y_abs`` max ``|y_chip - y_python|`` per component (5,); ``duty_abs`` max
    ``|duty difference|``; ``torque_abs`` max ``|torque difference|`` (N m). Closed loop against the
    run of the Python controller with the loop's own sensing and conversion
    (:class:`~mwip.control.motor_drive.VoltageDrive`): ``tilt_abs_rad`` max ``|theta difference|``,
    ``rms_tilt_rel`` ``|RMS tilt ratio - 1|``, ``same_outcome``.
    """

    y_abs: np.ndarray
    duty_abs: float
    torque_abs: float
    tilt_abs_rad: float
    rms_tilt_rel: float
    same_outcome: bool


def io_agreement(
    run: PILIORun, controller: CompiledController, motor_nominal: MotorParams | None = None
) -> IOAgreement:
    """Compare a :func:`run_pil_io` run with the Python loop on the same scenario."""
    res = run.result
    sc = res.scenario
    nominal = motor_nominal if motor_nominal is not None else sc.motor
    if nominal is None:
        raise ParameterError(
            "io_agreement: the scenario has no motor (Scenario.motor); pass motor_nominal"
        )
    y_py, duty_py = io_replay(sc, run.raw, res.torque, run.counts_before, motor_nominal=nominal)
    limit = sc.torque_limit
    commands = None
    if controller.accepts_command:
        commands = loop_inputs(sc, 0, len(res.torque)).command
    u_py = replay_python(controller, res.measurement, res.torque, commands)
    u_py = np.clip(u_py, -limit, limit)
    reference = simulate(VoltageDrive(controller, nominal), sc)
    n = min(len(reference.state), len(res.state))
    rms_ref = run_metrics(reference).rms_tilt
    return IOAgreement(
        y_abs=np.max(np.abs(run.y_chip - y_py), axis=0),
        duty_abs=float(np.max(np.abs(run.duty_chip - duty_py))),
        torque_abs=float(np.max(np.abs(res.torque - u_py))),
        tilt_abs_rad=float(np.max(np.abs(reference.state[:n, 1] - res.state[:n, 1]))),
        rms_tilt_rel=abs(run_metrics(res).rms_tilt / rms_ref - 1.0) if rms_ref > 0 else np.nan,
        same_outcome=reference.status == res.status,
    )
