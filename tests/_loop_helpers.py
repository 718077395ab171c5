"""Shared test set-up for the simulation loop's tests."""

from __future__ import annotations

from numba import njit


class PyWrap:
    """A built-in controller driven through the Python loop (its sampling period kept)."""

    def __init__(self, inner):
        self.inner = inner
        self.sampling_period = inner.sampling_period

    def reset(self, y0):
        return self.inner.reset(y0)

    def step(self, memory, y):
        return self.inner.step(memory, y)

    def applied(self, memory, u):
        return self.inner.applied(memory, u)


@njit(cache=True)
def linear_step(params, mem, y, mem_next):
    """A user's numba controller: torque = K y with K = params reshaped (2, 5).

    Counts its steps in mem[0] (memory_size=1), so that a test sees its memory carried.
    """
    ur = 0.0
    ul = 0.0
    for i in range(5):
        ur += params[i] * y[i]
        ul += params[5 + i] * y[i]
    mem_next[0] = mem[0] + 1.0
    return ur, ul
