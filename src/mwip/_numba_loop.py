"""The compiled loop for a :class:`mwip.control.numba_controller.NumbaController`.

The same sample as ``simulation._run_compiled`` (sense, step, clip, actuate, check),
built from the same stage helpers (``_sense``, ``_actuate``: sensors, IMU and estimators,
motors), with the user's step function in place of the
built-in kernels. Kept next to it deliberately small: a change to the loop's order of
operations must be made in both (``tests/test_numba_controller.py`` compares them bit
for bit).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .model import _forward_speed
from .simulation import (
    _CODE_COMPLETED,
    _CODE_DIVERGED,
    _CODE_FELL,
    AT_LIMIT,
    K_S,
    K_SIZE,
    K_UL,
    K_UR,
    _actuate,
    _finite,
    _loop_start,
    _sense,
    _with_plant,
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
def run_batch_numba(Ps, slopes, noises, L, step, reset, params, mem_size, out):
    """:func:`mwip._batch.run_batch` for a numba controller: the metrics of every plant
    ``Ps[i]`` into ``out[i]`` (same columns and reductions)."""
    n_steps = L.n_steps
    states = np.empty((n_steps + 1, 8))
    ys = np.empty((n_steps, 5))
    us = np.empty((n_steps, 2))
    carry = np.empty(K_SIZE)
    mem = np.zeros(mem_size)
    for i in range(Ps.shape[0]):
        run = _with_plant(L, Ps[i], slopes[i], noises[i])
        _loop_start(run, carry)
        n_done, status = run_numba(run, step, reset, params, carry, mem, states, ys, us)
        _reduce(run, states, us, n_done, status, out[i])


@njit(nogil=True)
def _reduce(run, states, us, n_done, status, o):
    # The reductions of mwip._batch.run_batch, in the same order.
    sq_tilt = 0.0
    sq_yaw = 0.0
    peak = 0.0
    any_nan = False
    for j in range(n_done + 1):
        th = states[j, 1]
        al = states[j, 2]
        sq_tilt += th * th
        sq_yaw += al * al
        a = abs(th)
        if a > peak:
            peak = a
        elif math.isnan(a):
            any_nan = True
    if any_nan:
        peak = math.nan
    sq_u = 0.0
    n_limit = 0
    limit = run.torque_limit * AT_LIMIT
    for j in range(n_done):
        ur = us[j, 0]
        ul = us[j, 1]
        sq_u += ur * ur + ul * ul
        if abs(ur) >= limit or abs(ul) >= limit:
            n_limit += 1
    fin = states[n_done]
    o[0] = status
    o[1] = math.sqrt(sq_tilt / (n_done + 1))
    o[2] = math.sqrt(sq_yaw / (n_done + 1))
    o[3] = peak
    o[4] = math.sqrt(sq_u / (2 * n_done)) if n_done > 0 else math.nan
    o[5] = _forward_speed(run.P, run.slope, fin[2], fin[3], fin[5])
    dx = states[n_done, 6] - states[0, 6]
    dy = states[n_done, 7] - states[0, 7]
    o[6] = math.hypot(dx, dy)
    o[7] = n_limit / n_done if n_done > 0 else 0.0
    o[8] = n_done * run.Ts
