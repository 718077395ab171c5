"""Processor-in-the-loop runs.

The plant and sensors in Python, the controller on the emulated chip, y and u exchanged
every period over the emulated serial port.

:class:`PILController` is an ordinary controller for :func:`mwip.simulate` (``reset``,
``step``, ``applied``) whose every step is a round trip to the chip, so the loop, the
plant, the sensors and the protocol are exactly those of any other run. The chip holds
the one controller memory; the memory object the loop carries is only the step number,
checked on every call, so a step cannot silently be repeated or skipped.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mwip.control.base import CompiledController
from mwip.errors import ControllerError
from mwip.firmware._build import Firmware
from mwip.firmware._link import Link, closed_loop
from mwip.sim.inputs import loop_inputs
from mwip.sim.loop import simulate
from mwip.sim.metrics import run_metrics
from mwip.sim.result import SimulationResult
from mwip.sim.scenario import Scenario

__all__ = ["PILController", "PILRun", "Agreement", "run_pil", "replay_python", "agreement"]


class PILController:
    """The controller running on an emulated chip, as a controller for ``simulate``.

    Parameters
    ----------
    link : Link
        The running chip (its firmware holds the exported controller).
    reference : CompiledController
        The Python controller that was exported: supplies ``sampling_period``,
        ``torque_limit`` and the name.
    """

    def __init__(self, link: Link, reference: CompiledController):
        self.link = link
        self.reference = reference
        fw = link.firmware
        self.name = f"{reference.name} on {fw.target.name} ({fw.precision}, {fw.form})"
        self.sampling_period = reference.sampling_period
        self.torque_limit = reference.torque_limit
        # The loop hands the command (v_d, omega_d) to controllers that track one.
        self.accepts_command = bool(getattr(reference, "accepts_command", False))
        # Per step: the chip's counter; with the io block, one per section (a tuple).
        self.counters: list = []
        self._steps = 0

    def reset(self, y0) -> int:
        """Reset the chip's controller with the first measurement ``y0``; memory 0."""
        self.link.reset(np.asarray(y0, dtype=np.float64))
        self._steps = 0
        self.counters = []
        return 0

    def _check_continues(self, memory: int) -> None:
        """Check that a step continues from the last: the chip holds one controller memory."""
        if memory != self._steps:
            raise ControllerError(
                f"{type(self).__name__}.step: memory {memory!r} is not the chip's current "
                f"state (step {self._steps}); the chip holds one controller memory, so each "
                "step must continue from the memory the previous call returned"
            )

    def step(self, memory: int, y, command=None) -> tuple[np.ndarray, int]:
        """Run one step on the chip: return (torque (N m), the next step number)."""
        self._check_continues(memory)
        torque, counter = self.link.step(np.asarray(y, dtype=np.float64), command)
        self.counters.append(counter)
        self._steps += 1
        return np.array(torque, dtype=np.float64), self._steps

    def applied(self, memory: int, torque) -> int:
        """Tell the chip the torque (N m) actually applied; the memory is unchanged."""
        self.link.applied(np.asarray(torque, dtype=np.float64))
        return memory


@dataclass(frozen=True)
class PILRun:
    """A closed-loop run with the controller on the emulated chip.

    Attributes
    ----------
    result : SimulationResult
        The run (same plant, sensors and protocol as :func:`mwip.simulate`).
    firmware : Firmware
    step_cost : ndarray or None
        Per step: CPU cycles (ATmega328P, Timer1) or executed instructions (Cortex-M3,
        when counted); None when not counted.
    stack_bytes : int
        Peak stack use since reset (painted stack), bytes.
    wall_time_s : float
        Host time of the run, s.
    """

    result: SimulationResult
    firmware: Firmware
    step_cost: np.ndarray | None
    stack_bytes: int
    wall_time_s: float

    @property
    def ram_bytes(self) -> int:
        """Static RAM plus the measured peak stack, bytes."""
        return self.firmware.static_ram_bytes + self.stack_bytes


def run_pil(
    controller: CompiledController,
    scenario: Scenario,
    firmware: Firmware,
    *,
    count_instructions: bool = False,
) -> PILRun:
    """Run ``scenario`` with ``controller``'s firmware image in the loop.

    Parameters
    ----------
    controller : CompiledController
        The controller the firmware was built from.
    scenario : Scenario
        Plant, sensors, protocol (its sampling period must be the controller's).
    firmware : Firmware
        From :func:`~mwip.firmware.build_firmware`.
    count_instructions : bool
        Cortex-M3: count every step's executed instructions (QEMU single-step trace,
        about 30 times slower). The ATmega328P always reports cycles.

    Returns
    -------
    PILRun
    """
    pil, link, result, stack, wall = closed_loop(
        PILController, firmware, controller, scenario, count_instructions
    )
    if firmware.target.name == "atmega328p":
        cost = np.asarray(pil.counters, dtype=np.int64)
    elif count_instructions:
        cost = np.asarray(link.instruction_counts["S"], dtype=np.int64)
    else:
        cost = None
    return PILRun(result=result, firmware=firmware, step_cost=cost,
                  stack_bytes=stack, wall_time_s=wall)  # fmt: skip


def replay_python(
    controller: CompiledController, measurements: np.ndarray, applied: np.ndarray,
    commands: np.ndarray | None = None,
) -> np.ndarray:  # fmt: skip
    """Return the Python kernel's torque (N m) for given measurements and applied torques.

    Open loop: step ``i`` sees ``measurements[i]`` (and ``commands[i]``, (v_d, omega_d),
    for a controller that tracks a command) and is told ``applied[i]``, as the chip was,
    so the difference to the chip's commands is the codes' own round-off.
    """
    ys = np.asarray(measurements, dtype=np.float64)
    out = np.empty((len(ys), 2))
    mem = controller.reset(ys[0])
    # a classic (numba) controller has no applied(): its law uses its own clipped command
    report = getattr(controller, "applied", None)
    for i, y in enumerate(ys):
        if commands is None:
            out[i], mem = controller.step(mem, y)
        else:
            out[i], mem = controller.step(mem, y, commands[i])
        if report is not None:
            mem = report(mem, applied[i])
    return out


@dataclass(frozen=True)
class Agreement:
    """The chip against the Python kernel.

    Attributes
    ----------
    torque_rel : float
        Per step, same inputs (replay): max ``|u_chip - u_python|`` over the run, divided by
        the peak ``|u_python|`` of that wheel (the larger of the two wheels).
    torque_abs : float
        The same maximum in N m.
    tilt_abs_rad : float
        Closed loop: max ``|theta_chip_run - theta_python_run|`` over the common samples, rad.
    rms_tilt_rel : float
        ``|RMS tilt of the chip's run / RMS tilt of the Python run - 1|``.
    same_outcome : bool
        Both runs ended the same way (completed / fell).
    """

    torque_rel: float
    torque_abs: float
    tilt_abs_rad: float
    rms_tilt_rel: float
    same_outcome: bool


def agreement(run: PILRun, controller: CompiledController) -> Agreement:
    """Compare a PIL run with the Python kernel (double) on the same scenario."""
    res = run.result
    # The chip answered with the commanded torque before the plant's clip; replay the
    # same measurements and applied (clipped) torques through the kernel.
    n_steps = len(res.measurement)
    tracks = bool(getattr(controller, "accepts_command", False))
    commands = loop_inputs(res.scenario).command[:n_steps] if tracks else None
    py_cmd = replay_python(controller, res.measurement, res.torque, commands)
    limit = res.scenario.torque_limit
    chip_cmd = res.torque  # clipped by the loop, as is py_cmd below
    py_clipped = np.clip(py_cmd, -limit, limit)
    diff = np.abs(chip_cmd - py_clipped)
    scale = np.max(np.abs(py_clipped), axis=0)
    scale = np.where(scale > 0.0, scale, 1.0)
    reference = simulate(controller, res.scenario)
    n = min(len(reference.state), len(res.state))
    tilt = float(np.max(np.abs(reference.state[:n, 1] - res.state[:n, 1])))
    rms_ref = run_metrics(reference).rms_tilt
    rms = run_metrics(res).rms_tilt
    return Agreement(
        torque_rel=float(np.max(diff / scale)),
        torque_abs=float(np.max(diff)),
        tilt_abs_rad=tilt,
        rms_tilt_rel=abs(rms / rms_ref - 1.0) if rms_ref > 0 else float("nan"),
        same_outcome=reference.status == res.status,
    )
