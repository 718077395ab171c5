"""Shared test set-up for the simulation loop's tests."""

from __future__ import annotations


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
