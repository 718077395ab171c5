"""The discrete-time controller interface and the compiled built-in controllers.

A controller is any object with

- ``reset(y0) -> memory``: the memory for the first measurement,
- ``step(memory, y) -> (torque, memory)``: one sample; must not modify ``memory``,
- optionally ``applied(memory, torque) -> memory``: told the torque actually applied
  (after the actuator limits) before the next step,
- optionally ``signal_names``: names of internal signals returned by ``signals(memory, y)``.

``y = [theta, theta_dot, psi_dot, alpha, alpha_dot]`` (rad, rad/s), ``torque = [u_r, u_l]``.
The built-in controllers keep their configuration in a float64 array and run their
per-sample code compiled, so the simulator can run the whole loop compiled.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mwip.control import _kernels as k
from mwip.control._config import as_measurement, config_array, read_only
from mwip.errors import ParameterError

__all__ = ["CompiledController", "ZeroController", "StateFeedback", "MEASUREMENT_NAMES"]

MEASUREMENT_NAMES = ("theta", "theta_dot", "psi_dot", "alpha", "alpha_dot")


def _command(command) -> tuple[float, float]:
    if command is None:
        return 0.0, 0.0
    arr = np.asarray(command, dtype=np.float64)
    if arr.shape != (2,) or not np.all(np.isfinite(arr)):
        raise ParameterError(
            f"command must be 2 finite values [v_d (m/s), omega_d (rad/s)], got {command!r}"
        )
    return float(arr[0]), float(arr[1])


@dataclass(frozen=True, eq=False)
class CompiledController:
    """A built-in controller: a configuration array run by compiled per-sample code.

    Use the subclasses' constructors; ``config`` is read-only.
    """

    config: np.ndarray
    name: str = "controller"
    signal_names: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.config.shape != (k.C_SIZE,):
            raise ParameterError(f"config must have {k.C_SIZE} entries")
        if not np.all(np.isfinite(np.delete(self.config, k.C_LIMIT))):
            raise ParameterError(
                f"controller {self.name!r}: its configuration (gains, nominal parameters "
                "and the constants derived from them) is not finite"
            )
        read_only(self.config)

    # --- interface -----------------------------------------------------------------
    def reset(self, y0) -> np.ndarray:
        """Return the memory for the first measurement ``y0`` (read-only)."""
        mem = np.empty(self.memory_size)
        k.ctrl_reset(self.config, as_measurement(y0), mem)
        return read_only(mem)

    def step(self, memory: np.ndarray, y, command=None) -> tuple[np.ndarray, np.ndarray]:
        """Run one sample: return (torque (N m), next memory).

        ``command`` = [v_d (m/s), omega_d (rad/s)] (default zeros) is read by the tracking
        controllers only.
        """
        torque, mem, _ = self._step(memory, y, command)
        return torque, mem

    def applied(self, memory: np.ndarray, torque) -> np.ndarray:
        """Return ``memory`` told the torque (N m) actually applied over the next period."""
        mem = np.array(memory, dtype=np.float64)
        u = np.asarray(torque, dtype=np.float64)
        k.ctrl_applied(mem, float(u[0]), float(u[1]))
        return read_only(mem)

    def signals(self, memory: np.ndarray, y, command=None) -> dict[str, float]:
        """Return the internal signals of the step from ``memory`` with measurement ``y``."""
        _, _, sig = self._step(memory, y, command)
        return {n: float(sig[k.ALL_SIGNAL_NAMES.index(n)]) for n in self.signal_names}

    def _step(self, memory, y, command=None):
        mem = np.asarray(memory, dtype=np.float64)
        n = self.memory_size
        if mem.shape != (n,):
            raise ParameterError(f"memory must come from reset()/step() ({n} entries)")
        out = np.empty(n)
        sig = np.empty(k.N_SIGNALS_ALL)
        v_d, omega_d = _command(command)
        ur, ul = k.ctrl_step(self.config, mem, as_measurement(y), out, sig, v_d, omega_d)
        return np.array([ur, ul]), read_only(out), sig

    # --- properties ----------------------------------------------------------------
    @property
    def memory_size(self) -> int:
        """Entries of this controller's memory array."""
        tracking = self.config[k.C_KIND] in k.TRACKING_KINDS
        return k.M_SIZE_TRACK if tracking else k.M_SIZE

    @property
    def accepts_command(self) -> bool:
        """Whether the controller tracks the loop's command (v_d, omega_d)."""
        return self.config[k.C_KIND] in k.TRACKING_KINDS

    @property
    def torque_limit(self) -> float:
        """Output saturation per wheel (N m; inf for none)."""
        return float(self.config[k.C_LIMIT])

    @property
    def sampling_period(self) -> float:
        """The period Ts (s) the controller was designed for."""
        return float(self.config[k.C_TS])

    @property
    def uses_ndo(self) -> bool:
        """Whether the NDO compensation (22)-(23) is added to the law."""
        return bool(self.config[k.C_NDO])

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.name!r}>"


class ZeroController(CompiledController):
    """Applies no torque (open loop)."""

    def __init__(self, *, sampling_period: float = 0.005, torque_limit: float = math.inf):
        super().__init__(
            config_array(k.KIND_ZERO, nominal=None, sampling_period=sampling_period,
                         torque_limit=torque_limit),
            name="zero",
        )  # fmt: skip


class StateFeedback(CompiledController):
    """Linear feedback on the measurement, ``torque = K y``, K of shape (2, 5)."""

    def __init__(
        self,
        K,
        *,
        sampling_period: float = 0.005,
        torque_limit: float = 1.5,
        name: str = "state-feedback",
    ):
        K = np.asarray(K, dtype=np.float64)
        if K.shape != (2, 5) or not np.all(np.isfinite(K)):
            raise ParameterError(f"K must be a finite (2, 5) array on y = {MEASUREMENT_NAMES}")
        super().__init__(
            config_array(k.KIND_LINEAR, nominal=None, sampling_period=sampling_period,
                         torque_limit=torque_limit, gains=K),
            name=name,
        )  # fmt: skip

    @property
    def K(self) -> np.ndarray:
        """The (2, 5) gain of ``torque = K y`` (a copy)."""
        return self.config[k.C_GAIN : k.C_GAIN + 10].reshape(2, 5).copy()
