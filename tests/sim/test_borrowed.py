"""The loop's uncounted array views (:func:`mwip.sim._kernels.borrowed`) are the arrays.

The compiled loop borrows its inputs so that numba does not count references at every
inlined piece; a borrowed view must read and write the very memory of the array it views,
and borrowing a tuple must leave its other members as they were.
"""

import numpy as np
from numba import njit

import mwip
from mwip.sim._kernels import borrowed
from mwip.sim.inputs import loop_inputs


@njit
def _write_through(a, b):
    v = borrowed(a)
    w, x, n, name = borrowed((b, 2.5, 7, "counted"))  # a string stays counted
    for i in range(v.shape[0]):
        v[i] = 10.0 * i
    w[1, 0] = x * n
    w[0, 2] = len(name)
    return v[v.shape[0] - 1] + w[1, 0], v[1:].sum()


@njit
def _fields(L):
    """Every scalar of ``L`` and the sum of each of its arrays, read through ``L``."""
    out = [L.slope, float(L.first_step), float(L.n_steps), float(L.n_sub), L.h, L.Ts,
           L.enc_res, L.torque_limit, L.fall_angle, float(L.n_delay)]  # fmt: skip
    for a in (L.P, L.s0, L.act, L.sense, L.imu, L.jitter):
        out.append(a.sum())
    for b in (L.D, L.noise, L.imu_noise, L.aux, L.command, L.pieces):
        out.append(b.sum())
    out.append(float(L.switch.sum()))
    return out


@njit
def _borrowed_fields(L):
    return _fields(borrowed(L))


def test_a_borrowed_view_reads_and_writes_the_array():
    a = np.zeros(5)
    b = np.zeros((2, 3))
    last, tail = _write_through(a, b)
    np.testing.assert_array_equal(a, 10.0 * np.arange(5))  # written through the view
    assert b[1, 0] == 2.5 * 7  # the tuple's float, int and string came through unchanged
    assert b[0, 2] == len("counted")
    assert (last, tail) == (40.0 + 17.5, 100.0)
    assert b.sum() == 17.5 + 7


def test_borrowed_loop_inputs_are_the_loop_inputs():
    scenario = mwip.paper_protocol().replace(duration=3.5).scenario(mwip.CASES["case1"])
    L = loop_inputs(scenario)
    assert np.any(L.noise) and np.any(L.D)  # the arrays compared are not all zeros
    assert _borrowed_fields(L) == _fields(L)
