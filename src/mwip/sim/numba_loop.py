"""The compiled loop for a :class:`mwip.control.numba_controller.NumbaController`.

The same sample as ``simulation._run_compiled`` (sense, step, clip, actuate, check),
built from the same stage helpers (``_sense``, ``_actuate``: sensors, IMU and estimators,
motors), with the user's step function in place of the
built-in kernels. Kept next to it deliberately small: a change to the loop's order of
operations must be made in both (``tests/control/test_numba_controller.py`` compares them bit
for bit).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from mwip.sim.batch import reduce_run
from mwip.sim.simulation import (
    _CODE_COMPLETED,
    _CODE_DIVERGED,
    _CODE_FELL,
    K_S,
    K_SIZE,
    K_UL,
    K_UR,
    _actuate,
    _finite,
    _loop_start,
    _sense,
    _with_run,
)

__all__ = ["run_numba", "run_batch_numba"]


@njit(nogil=True)
def run_numba(L, step, reset, params, carry, mem, states, ys, us):
    """The loop over the window of ``L`` with ``step(params, mem, y, mem_next)``; returns
    (samples done, status code). ``carry`` and ``mem`` continue across windows."""
    c = carry
    s = (c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7])
    for i in range(8):
        states[0, i] = s[i]
    mem_next = np.empty(mem.shape[0])
    limit = L.torque_limit
    n_done = L.n_steps
    status = _CODE_COMPLETED
    for j in range(L.n_steps):
        y = ys[j]
        _sense(L, c, s, j, y)
        if L.first_step + j == 0:
            reset(params, y, mem)
        ur, ul = step(params, mem, y, mem_next)
        ur = min(max(ur, -limit), limit)
        ul = min(max(ul, -limit), limit)
        mem[:] = mem_next
        us[j, 0] = ur
        us[j, 1] = ul
        s = _actuate(L, c, s, ur, ul, j)
        c[K_UR] = ur
        c[K_UL] = ul
        for i in range(8):
            states[j + 1, i] = s[i]
        if not _finite(s):
            n_done, status = j + 1, _CODE_DIVERGED
            break
        if abs(s[1]) > L.fall_angle:
            n_done, status = j + 1, _CODE_FELL
            break
    for i in range(8):
        c[K_S + i] = s[i]
    return n_done, status


@njit(nogil=True)
def run_batch_numba(R, L, step, reset, params, mem_size, out):
    """:func:`mwip.sim.batch.run_batch` for a numba controller: the metrics of every run
    ``i`` of ``R`` into ``out[i]`` (same columns and reductions)."""
    n_steps = L.n_steps
    states = np.empty((n_steps + 1, 8))
    ys = np.empty((n_steps, 5))
    us = np.empty((n_steps, 2))
    carry = np.empty(K_SIZE)
    mem = np.zeros(mem_size)
    for i in range(R.P.shape[0]):
        run = _with_run(L, R, i)
        _loop_start(run, carry)
        n_done, status = run_numba(run, step, reset, params, carry, mem, states, ys, us)
        reduce_run(run, states, us, n_done, status, out[i])
