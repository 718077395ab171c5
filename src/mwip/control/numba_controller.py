"""Your own controller at built-in speed: a numba step function run in the compiled loop.

Recipe::

    import numpy as np
    from numba import njit
    from mwip.control.numba_controller import NumbaController

    @njit(cache=True)
    def pd_step(params, mem, y, mem_next):
        # params: your float64 array; mem: your memory (read only); y: the measurement
        # [theta, theta_dot, psi_dot, alpha, alpha_dot] (rad, rad/s); write the next
        # memory into mem_next; return the torques (u_r, u_l) in N m.
        u = -(params[0] * y[0] + params[1] * y[1])
        mem_next[0] = mem[0] + 1.0
        return u, u

    ctrl = NumbaController(pd_step, np.array([-3.0, -0.25]), memory_size=1,
                           sampling_period=0.005, torque_limit=1.5, name="pd")
    result = mwip.simulate(ctrl, scenario)            # the compiled loop
    study = mwip.studies.montecarlo.MonteCarloSpec(n=1000, controllers=("dscndo", ctrl))
    table = mwip.studies.montecarlo.run(study)        # the batch kernel

Rules for the step function: ``@njit`` (nopython), arguments ``(params, mem, y, mem_next)``
as float64 arrays, returns two floats, uses only what numba compiles (numpy on arrays,
``math``), allocates nothing per call if it is to be fast. An optional
``reset(params, y0, mem)`` (also ``@njit``) fills the memory for the first measurement
(default: zeros). The loop clips the torques to the limit and hands nothing else back.

:func:`mwip.sim._kernels.run_loop_numba` runs a window: the simulator's one loop (the
sample written once, the built-in controllers' loop) with this step function in place of
the built-in kernels; a test checks that a numba state feedback gives trajectories
bit-identical to the built-in :class:`~mwip.control.StateFeedback`. numba compiles the
loop once per step function (first call only, a few seconds); the loop is not cached on
disk (numba cannot cache functions passed as arguments).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from mwip._validate import whole_number
from mwip.control._config import (
    as_measurement,
    check_sampling_period,
    check_torque_limit,
    read_only,
)
from mwip.errors import ParameterError

__all__ = ["NumbaController", "zero_reset"]


@njit(cache=True)
def zero_reset(params, y0, mem):
    """Reset the memory to all zeros (the default reset)."""
    for i in range(mem.shape[0]):
        mem[i] = 0.0


class NumbaController:
    """A controller whose per-sample code is a user's numba function (module docstring)."""

    def __init__(self, step, params, *, memory_size: int = 1, reset=None,
                 sampling_period: float = 0.005, torque_limit: float = 1.5,
                 name: str = "numba-controller"):  # fmt: skip
        if not hasattr(step, "py_func"):
            raise ParameterError(
                f"step = {step!r}: must be a numba @njit function step(params, mem, y, "
                "mem_next) -> (u_r, u_l)"
            )
        if reset is not None and not hasattr(reset, "py_func"):
            raise ParameterError(f"reset = {reset!r}: must be a numba @njit function")
        p = np.ascontiguousarray(np.asarray(params, dtype=np.float64).ravel())
        if not np.all(np.isfinite(p)):
            raise ParameterError("params: every entry must be finite")
        self.step_fn = step
        self.reset_fn = reset if reset is not None else zero_reset
        self.params = read_only(p)
        self.memory_size = whole_number("NumbaController", "memory_size", memory_size,
                                        minimum=1)  # fmt: skip
        self.sampling_period = check_sampling_period(sampling_period)
        self.torque_limit = check_torque_limit(torque_limit)
        self.name = str(name)
        self.signal_names = ()

    # --- the Python interface (slow path, e.g. for python-control) ---------------------
    def reset(self, y0) -> np.ndarray:
        """Return the memory for the first measurement ``y0`` (read-only)."""
        mem = np.zeros(self.memory_size)
        self.reset_fn(self.params, as_measurement(y0), mem)
        return read_only(mem)

    def step(self, memory, y) -> tuple[np.ndarray, np.ndarray]:
        """Run one sample: return (torque (N m), next memory)."""
        nxt = np.empty(self.memory_size)
        ur, ul = self.step_fn(self.params, np.asarray(memory, dtype=np.float64),
                              as_measurement(y), nxt)  # fmt: skip
        return np.array([ur, ul]), read_only(nxt)

    def identity(self) -> dict:
        """Return what a study's identity records of this controller.

        The kind and a hash of the parameters and of the step function's source (resume
        trusts the functions it calls).
        """
        import hashlib
        import inspect

        try:
            src = inspect.getsource(self.step_fn.py_func)
        except (OSError, TypeError):
            src = self.step_fn.py_func.__qualname__
        h = hashlib.sha256(self.params.tobytes() + src.encode()).hexdigest()[:16]
        return {"kind": "numba", "sha256": h}

    def __repr__(self) -> str:
        return f"<NumbaController {self.name!r}>"
