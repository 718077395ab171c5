"""mwip's sampled-data loop as python-control systems (needs the ``control`` extra).

:func:`plant_nlsys` is the robot with its sensors and actuators, :func:`controller_nlsys`
a controller, both discrete-time ``nlsys`` at the sampling period Ts; :func:`closed_loop`
connects them with ``interconnect`` and gives the initial state and sample times that
reproduce :func:`mwip.simulate`'s run::

    from mwip.analysis.pycontrol import closed_loop

    loop = closed_loop(DSCNDO(case.nominal), protocol.scenario(case))
    response = loop.simulate()           # control.input_output_response
    theta = response.states[1]           # the plant's tilt at loop.timepts (rad)

One sample of the python-control loop is one sample of :mod:`mwip.sim.loop`: the plant's
outputs are the measurement ``y`` (noise, quantised encoders differenced over Ts, read by
the same compiled sensor code), the controller's outputs the torque it asks for, and the
plant's update clips it to the torque limit, holds it over Ts (after the actuation delay)
and integrates RK4 at the scenario's substep with the same external torques. So the
states at ``timepts`` equal the run's (``tests/analysis/test_pycontrol.py`` checks them).

What python-control does not do here: stop at a fall. ``input_output_response`` runs to
the end; a tilt beyond the scenario's fall angle is where :func:`mwip.simulate` stops.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np

from mwip.control.base import MEASUREMENT_NAMES, CompiledController
from mwip.errors import ParameterError
from mwip.plant.model import STATE_NAMES

__all__ = [
    "plant_nlsys",
    "plant_initial_state",
    "controller_nlsys",
    "closed_loop",
    "ClosedLoop",
    "PLANT_STATE_NAMES",
    "OUTPUT_NAMES",
    "INPUT_NAMES",
]

#: The plant's states: mwip's 8-state, the encoder readings of the previous sample
#: (rad, motor angle) and the torques applied over the previous period (N m, for the
#: actuation delay).
PLANT_STATE_NAMES = (*STATE_NAMES, "enc_r_prev", "enc_l_prev", "u_r_prev", "u_l_prev")
#: The plant's outputs, the controller's inputs: the measurement y (rad, rad/s).
OUTPUT_NAMES = tuple(f"meas_{n}" for n in MEASUREMENT_NAMES)
#: The plant's inputs, the controller's outputs: the commanded wheel torques (N m).
INPUT_NAMES = ("u_r", "u_l")

Rhs = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]


def _control():
    try:
        import control
    except ImportError as exc:
        raise ImportError(
            "mwip.analysis.pycontrol needs python-control: pip install 'mwip[control]'"
        ) from exc
    return control


def _loop_data(scenario):
    # The scenario's external torques at the RK4 stage times and its sensor noise, as
    # mwip.simulate draws them.
    from mwip.sim.inputs import loop_inputs
    from mwip.sim.scenario import require_exact_grid

    require_exact_grid(scenario, "the python-control plant")
    inputs = loop_inputs(scenario)
    return inputs.D, inputs.noise, inputs.enc_res


def plant_initial_state(scenario) -> np.ndarray:
    """Return the plant's state at t = 0 (:data:`PLANT_STATE_NAMES`).

    The scenario's initial state, encoders read one period earlier (extrapolated with the
    initial rates, as :func:`mwip.simulate` does) and no torque applied before.
    """
    from mwip.sim._kernels import initial_encoders

    _, _, resolution = _loop_data(scenario)
    s0 = np.zeros(8)
    s0[: len(scenario.initial_state)] = scenario.initial_state
    P = scenario.params.to_array()
    enc = initial_encoders(P, tuple(s0), resolution, scenario.sampling_period)
    return np.concatenate([s0, enc, [0.0, 0.0]])


def plant_nlsys(scenario, *, rhs: Rhs | None = None, name: str = "plant"):
    """Build the robot of ``scenario``, with its sensors and actuators, in python-control.

    A discrete-time ``nlsys`` with period ``scenario.sampling_period``.

    Parameters
    ----------
    scenario : mwip.Scenario
        True plant, slope, sensors (noise drawn from its seed), torque limit, pushes,
        actuation delay (at most one sampling period: the system's state holds one
        previous torque), sampling period and RK4 substep.
    rhs : callable(state, torque, tau_ext) -> state derivative, optional
        The right-hand side to integrate, with the 8-state (SI units), ``[u_r, u_l]``
        (N m) and the external torques on the rows of (1) (N m); e.g.
        ``lambda s, u, tau: mwip.plant.model.state_derivative(p, s, u, tau_ext=tau,
        slope=scenario.slope)``. Integrated by RK4 in Python. Default: mwip's compiled RK4
        step of eqs. (1)-(4) with the slope, the one :func:`mwip.simulate` uses.
    name : str
        The system's name.

    Returns
    -------
    control.NonlinearIOSystem
        Inputs :data:`INPUT_NAMES` (commanded torques, N m; clipped to the scenario's
        limit inside), outputs :data:`OUTPUT_NAMES` (the measurement), states
        :data:`PLANT_STATE_NAMES`; start it from :func:`plant_initial_state`.
    """
    if scenario.actuation_delay > scenario.sampling_period:
        raise ParameterError(
            f"plant_nlsys: scenario.actuation_delay = {scenario.actuation_delay!r} s: the "
            "python-control plant holds one previous torque, so at most sampling_period = "
            f"{scenario.sampling_period!r} s (mwip.simulate runs longer delays)"
        )
    ct = _control()
    from mwip.sim import _kernels as loop_kernels

    P = scenario.params.to_array()
    slope = scenario.slope
    D, noise, resolution = _loop_data(scenario)
    Ts, n_sub, h = scenario.sampling_period, scenario.n_substeps, scenario.substep
    n_steps, n_delay = scenario.n_steps, scenario.n_delay_substeps
    limit = scenario.torque_limit

    def sample(t) -> int:
        return int(round(t / Ts))

    def measure(t, x):
        k = min(sample(t), n_steps - 1)
        y = np.empty(5)
        enc = loop_kernels.measure(P, slope, tuple(x[:8]), resolution, Ts, noise[k, 0],
                                   noise[k, 1], x[8], x[9], y)  # fmt: skip
        return y, enc

    def output(t, x, u, params):
        return measure(t, x)[0]

    def advance_rhs(s, u_prev, u, i0):
        s = np.asarray(s, dtype=np.float64)
        for j in range(n_sub):
            d = D[i0 + j]
            a = u_prev if j < n_delay else u
            k1 = np.asarray(rhs(s, a, d[0:3]))
            k2 = np.asarray(rhs(s + 0.5 * h * k1, a, d[3:6]))
            k3 = np.asarray(rhs(s + 0.5 * h * k2, a, d[3:6]))
            k4 = np.asarray(rhs(s + h * k3, a, d[6:9]))
            s = s + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        return s

    def update(t, x, u, params):
        k = sample(t)
        if k >= n_steps:  # input_output_response also updates at the last time point
            return np.asarray(x, dtype=np.float64)
        _, enc = measure(t, x)
        torque = np.clip(np.asarray(u, dtype=np.float64), -limit, limit)
        u_prev = np.asarray(x[10:12], dtype=np.float64)
        if rhs is None:
            s = loop_kernels.advance(P, slope, tuple(x[:8]), u_prev[0], u_prev[1], torque[0],
                                     torque[1], n_delay, D, k * n_sub, n_sub, h)  # fmt: skip
        else:
            s = advance_rhs(x[:8], u_prev, torque, k * n_sub)
        return np.concatenate([s, enc, torque])

    return ct.nlsys(
        update, output, inputs=list(INPUT_NAMES), outputs=list(OUTPUT_NAMES),
        states=list(PLANT_STATE_NAMES), dt=Ts, name=name,
    )  # fmt: skip


def controller_nlsys(
    controller,
    *,
    torque_limit: float = math.inf,
    memory_size: int | None = None,
    sampling_period: float | None = None,
    name: str | None = None,
):
    """Wrap a controller with explicit memory as a python-control system.

    The controller (``reset``/``step``/``applied``) becomes a discrete-time ``nlsys``
    whose states are its memory.

    Parameters
    ----------
    controller
        A built-in controller of :mod:`mwip.control`, or any object whose memory is a
        1-D float array (``step(memory, y) -> (torque, memory)``; ``applied(memory,
        torque)`` is called when present).
    torque_limit : float
        The actuator's limit (N m): the controller is told the torque clipped to it, as in
        :func:`mwip.simulate`. Use the scenario's.
    memory_size : int, optional
        Number of memory entries; known for the built-in controllers.
    sampling_period : float, optional
        Period (s); default the controller's ``sampling_period``.
    name : str, optional
        Default the controller's name.

    Returns
    -------
    control.NonlinearIOSystem
        Inputs :data:`OUTPUT_NAMES` (the measurement), outputs :data:`INPUT_NAMES` (the
        torque it asks for, N m). Its initial state is ``controller.reset(y0)``. The
        output and the update each call ``step`` (python-control evaluates them
        separately), which is safe because memory is never changed in place.
    """
    ct = _control()

    if memory_size is None:
        if not isinstance(controller, CompiledController):
            raise ParameterError(
                "controller_nlsys: give memory_size (the number of memory entries) for a "
                "controller that is not one of mwip's built-in ones"
            )
        memory_size = controller.memory_size
    Ts = sampling_period if sampling_period is not None else controller.sampling_period
    applied = getattr(controller, "applied", None)

    def update(t, m, y, params):
        torque, memory = controller.step(m, y)
        if applied is not None:
            memory = applied(memory, np.clip(np.asarray(torque, float), -torque_limit,
                                             torque_limit))  # fmt: skip
        return np.asarray(memory, dtype=np.float64)

    def output(t, m, y, params):
        torque, _ = controller.step(m, y)
        return np.asarray(torque, dtype=np.float64)

    return ct.nlsys(
        update, output, inputs=list(OUTPUT_NAMES), outputs=list(INPUT_NAMES),
        states=memory_size, dt=Ts, name=name or str(getattr(controller, "name", "controller")),
    )  # fmt: skip


class ClosedLoop(NamedTuple):
    """The interconnected loop, its initial state and the sample times of the run.

    ``system`` has no inputs; its outputs are :data:`INPUT_NAMES` then
    :data:`OUTPUT_NAMES`; its states are the plant's (:data:`PLANT_STATE_NAMES`) then the
    controller's memory.
    """

    system: Any
    x0: np.ndarray
    timepts: np.ndarray

    def simulate(self):
        """``control.input_output_response`` over ``timepts`` from ``x0`` (states kept)."""
        ct = _control()
        return ct.input_output_response(self.system, self.timepts, 0.0, self.x0,
                                        return_states=True)  # fmt: skip


def closed_loop(controller, scenario, *, rhs: Rhs | None = None, memory_size: int | None = None):
    """Close the loop of ``controller`` on ``scenario`` in python-control.

    The plant of :func:`plant_nlsys` and the controller of :func:`controller_nlsys`,
    ``interconnect``-ed by signal name.

    Parameters
    ----------
    controller
        As for :func:`controller_nlsys`; built for the scenario's sampling period.
    scenario : mwip.Scenario
    rhs : callable, optional
        The plant's right-hand side (see :func:`plant_nlsys`).
    memory_size : int, optional
        See :func:`controller_nlsys`.

    Returns
    -------
    ClosedLoop
        ``loop.simulate()`` runs it; ``response.states[:8]`` is the plant's state
        (``mwip.plant.model.STATE_NAMES``) at ``loop.timepts``, the samples of
        :func:`mwip.simulate`'s run (which ends early at a fall; this does not).
    """
    ct = _control()
    ts = getattr(controller, "sampling_period", None)
    if ts is not None and not math.isclose(ts, scenario.sampling_period, rel_tol=1e-9):
        raise ParameterError(
            f"controller built for a sampling period of {ts!r} s, scenario samples every "
            f"{scenario.sampling_period!r} s"
        )
    plant = plant_nlsys(scenario, rhs=rhs)
    ctrl = controller_nlsys(
        controller, torque_limit=scenario.torque_limit, memory_size=memory_size,
        sampling_period=scenario.sampling_period,
    )  # fmt: skip
    x_plant = plant_initial_state(scenario)
    y0 = plant.output(0.0, x_plant, np.zeros(2))
    x0 = np.concatenate([x_plant, np.asarray(controller.reset(y0), dtype=np.float64)])
    system = ct.interconnect(
        [plant, ctrl], inputs=[], outputs=[*INPUT_NAMES, *OUTPUT_NAMES], name="loop"
    )
    timepts = np.arange(scenario.n_steps + 1) * scenario.sampling_period
    return ClosedLoop(system, x0, timepts)
