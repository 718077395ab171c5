"""The outcome of a run: :class:`SimulationResult`.

What the loop recorded (time, true state, measurement, applied torque, the controller's
signals, the actuator and estimator record), how the run ended (``status``, with a
message that says why and what to do) and the scenario it ran. A robot that falls is a
result, not an exception.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from mwip.control._kernels import ALL_SIGNAL_NAMES, ALL_SIGNAL_UNITS
from mwip.control.base import MEASUREMENT_NAMES
from mwip.plant._kernels import forward_speeds
from mwip.plant.model import STATE_NAMES
from mwip.sim.scenario import AT_LIMIT, Scenario
from mwip.sim.slots import CODE_DIVERGED, CODE_FELL, STATUS_COMPLETED, STATUS_FELL

__all__ = ["SimulationResult", "status_message", "column_name"]

#: How a unit is written into a column name (``theta_rad``, ``u_r_Nm``, ...).
UNIT_SUFFIX = {"": "", "rad": "_rad", "rad/s": "_rad_s", "m": "_m", "m/s": "_mps",
               "s": "_s", "N m": "_Nm", "1": ""}  # fmt: skip


def column_name(name: str, unit: str) -> str:
    """Return the name of column ``name`` with its unit, as a CSV of a run writes it.

    Parameters
    ----------
    name : str
        The column (:meth:`SimulationResult.columns`).
    unit : str
        Its unit (:meth:`SimulationResult.column_units`).

    Returns
    -------
    str
        ``theta_rad``, ``u_r_Nm``, ``time_s``, ...
    """
    suffix = UNIT_SUFFIX.get(unit)
    if suffix is None:
        suffix = "_" + unit.replace(" ", "").replace("/", "_per_")
    return name + suffix


@dataclass(frozen=True, eq=False)
class SimulationResult:
    """Outcome of :func:`mwip.simulate`.

    ``time`` has one entry per recorded sample plus the final instant; ``state`` is the
    true 8-state at those instants (see :mod:`mwip.plant.model`); ``measurement``, ``torque``
    (applied, after the actuator limit) and ``signals`` have one row per controller
    sample, at ``time[:-1]``. A run that ended early (fall, divergence) is shorter.
    ``totals`` holds the sums the loop accumulated on every sample for the run's metrics
    (:mod:`mwip.sim.metrics`; None from an engine that records every sample instead).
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
    aux: dict[str, np.ndarray] = field(default_factory=dict)
    totals: np.ndarray | None = None

    units = {
        "psi": "rad", "theta": "rad", "alpha": "rad", "psi_dot": "rad/s",
        "theta_dot": "rad/s", "alpha_dot": "rad/s", "x": "m", "y": "m",
        "u_r": "N m", "u_l": "N m",
    }  # fmt: skip

    @property
    def fell(self) -> bool:
        """Whether the robot fell."""
        return self.status == STATUS_FELL

    @property
    def success(self) -> bool:
        """Whether the run completed its duration."""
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
        sc = self.scenario
        return forward_speeds(sc.params.to_array(), sc.slope, self.state)

    def to_dataframe(self):
        """Return the samples as a pandas DataFrame (needs pandas)."""
        try:
            import pandas as pd
        except ImportError as exc:  # pragma: no cover - depends on the environment
            raise ImportError("to_dataframe() needs pandas: pip install pandas") from exc
        return pd.DataFrame(self.columns())

    def column_units(self) -> dict[str, str]:
        """Return the unit of every column of :meth:`columns` ("" where none is known)."""
        y_units = ("rad", "rad/s", "rad/s", "rad", "rad/s")
        units = {"time": "s"}
        units.update({n: self.units[n] for n in STATE_NAMES})
        units.update({f"meas_{n}": u for n, u in zip(MEASUREMENT_NAMES, y_units, strict=True)})
        units.update(u_r="N m", u_l="N m")
        known = dict(zip(ALL_SIGNAL_NAMES, ALL_SIGNAL_UNITS, strict=True))
        units.update({n: known.get(n, "") for n in self.signals})
        if self.scenario.command is not None:
            units.update(v_d="m/s", omega_d="rad/s")
        return units

    def columns(self) -> dict[str, np.ndarray]:
        """Flat named columns, one row per controller sample (the final state dropped).

        With a command (``scenario.command``), ``v_d`` (m/s) and ``omega_d`` (rad/s) at
        the sampling instants close the columns.
        """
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
        if self.scenario.command is not None:  # what the controller was commanded
            command = self.scenario.command.sample(self.time[:n])
            cols["v_d"] = command[:, 0]
            cols["omega_d"] = command[:, 1]
        return cols


def status_message(status: int, n_done: int, scenario: Scenario, state: np.ndarray) -> str:
    """Return the message of a run that ended with status code ``status``.

    The run ended after ``n_done`` samples, ``state`` its last state (what the fall or the
    divergence reads).
    """
    t = n_done * scenario.sampling_period
    if status == CODE_FELL:
        return (
            f"the robot fell: |theta| = {math.degrees(abs(state[1])):.1f} deg passed the fall "
            f"angle {math.degrees(scenario.fall_angle):.1f} deg at t = {t:.3f} s"
        )
    if status == CODE_DIVERGED:
        return (
            f"the state became non-finite at t = {t:.3f} s: the run diverged; check the "
            "controller gains and torque limit, or reduce the substep"
        )
    if math.isclose(t, scenario.duration, rel_tol=1e-9, abs_tol=0.0):
        return f"completed {t:g} s"
    return (
        f"completed {t:g} s, {n_done} sampling periods of {scenario.sampling_period:g} s: "
        f"the requested duration {scenario.duration:g} s is not a whole number of periods"
    )
