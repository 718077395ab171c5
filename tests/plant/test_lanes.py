"""The plant's RK4 over a block of lanes (mwip.plant._lanes): generated from the scalar
source, bit for bit with it under libm's trigonometry, bounded with the polynomial one."""

import math

import numpy as np
import pytest
from numba import njit

from mwip import RobotParams
from mwip.plant import _kernels as pk
from mwip.plant import _lanes

# Absolute error of the polynomial sine and cosine against libm, |x| <= 1e4 rad: the
# reduction's and Horner's rounding (a few ulp of 1), the truncation below 5e-17.
TRIG_BOUND = 4.5e-16


@njit
def _trig(x, s, c):
    for i in range(x.shape[0]):
        s[i] = _lanes.poly_sin(x[i])
        c[i] = _lanes.poly_cos(x[i])


def test_polynomial_trigonometry_is_within_its_bound():
    rng = np.random.default_rng(3)
    x = np.concatenate([
        np.linspace(-7.0, 7.0, 200_001),
        rng.uniform(-1e4, 1e4, 200_000),
        np.arange(-64, 65) * (math.pi / 4),  # the quadrants' edges
    ])  # fmt: skip
    s, c = np.empty_like(x), np.empty_like(x)
    _trig(x, s, c)
    assert np.max(np.abs(s - np.sin(x))) <= TRIG_BOUND
    assert np.max(np.abs(c - np.cos(x))) <= TRIG_BOUND
    # Most values are libm's to the last bit; the test would catch a wrong polynomial.
    assert np.mean(s == np.sin(x)) > 0.5


def _robots(seed=0):
    rng = np.random.default_rng(seed)
    p1 = RobotParams.reference().to_array()
    P = p1 * (1.0 + 0.2 * rng.uniform(-1.0, 1.0, (_lanes.LANES, p1.size)))
    s = np.zeros((_lanes.LANES, 8))
    s[:, 1] = rng.uniform(-0.1, 0.1, _lanes.LANES)  # tilt
    s[:, 2] = rng.uniform(-4.0, 4.0, _lanes.LANES)  # heading, beyond one quadrant
    s[:, 4] = rng.uniform(-0.5, 0.5, _lanes.LANES)
    s[:, 5] = rng.uniform(-1.0, 1.0, _lanes.LANES)  # turning
    u = rng.uniform(-0.05, 0.05, (_lanes.LANES, 2))
    return P, s, u


def _scalar(P, s, u, taus, h, n):
    out = s.copy()
    for lane in range(_lanes.LANES):
        x = tuple(out[lane])
        for _ in range(n):
            x = pk.rk4_step(P[lane], 0.0, x, u[lane, 0], u[lane, 1], *taus, h)
        out[lane] = x
    return out


def _lanes_state(B):
    return B[: 8 * _lanes.LANES].reshape(8, _lanes.LANES).T


TAUS = ((0.0, 0.01, 0.0), (0.0, 0.02, 0.001), (0.0, 0.03, 0.0))


def test_generated_from_the_scalar_source_is_the_scalar_kernel_bit_for_bit():
    P, s, u = _robots()
    exact = _lanes.make_rk4_lanes(_lanes.lane_kernels(polynomial=False))
    B = _lanes.pack(P, s, u)
    exact(B, *TAUS, 1e-3, 300)
    np.testing.assert_array_equal(_lanes_state(B), _scalar(P, s, u, TAUS, 1e-3, 300))


@pytest.mark.parametrize("seed", [0, 1])
def test_lane_kernel_stays_within_a_bound_of_the_scalar_kernel(seed):
    P, s, u = _robots(seed)
    B = _lanes.pack(P, s, u)
    _lanes.rk4_lanes(B, *TAUS, 1e-3, 1000)
    ref = _scalar(P, s, u, TAUS, 1e-3, 1000)
    got = _lanes_state(B)
    assert np.all(np.isfinite(ref))
    # One second of motion: the trigonometry's 4.5e-16 per evaluation, grown by the
    # dynamics, stays far below anything a table prints (the tables print 4-6 digits).
    assert np.max(np.abs(got - ref)) <= 1e-12
    assert not np.array_equal(got, s)  # the robots moved


def _period_block(P, s, u, D, n_sub):
    """A period block (mwip.plant._lanes.period_rows) of the robots, lane j's substeps'
    external torques from D[j] (rows of the simulator's disturbance table)."""
    B = np.zeros(_lanes.period_rows(n_sub) * _lanes.LANES)
    B[: _lanes.B_ROWS * _lanes.LANES] = _lanes.pack(P, s, u)
    for lane in range(_lanes.LANES):
        for m in range(n_sub):
            row = _lanes.B_D + _lanes.D_ROWS * m
            B[row * _lanes.LANES + lane : (row + _lanes.D_ROWS) * _lanes.LANES : _lanes.LANES] = D[
                lane, m
            ]
    return B


def test_the_period_in_lanes_is_the_simulators_advance_bit_for_bit_under_libm():
    from mwip.sim._kernels import advance

    P, s, u = _robots(2)
    n_sub = 5
    # Each lane its own external torques at every stage of every substep (the robots of a
    # vector env are at different steps of their episodes).
    D = np.random.default_rng(5).uniform(-0.05, 0.05, (_lanes.LANES, n_sub, _lanes.D_ROWS))
    exact = _lanes.make_period_lanes(_lanes.lane_kernels(polynomial=False))
    B = _period_block(P, s, u, D, n_sub)
    exact(B, 1e-3, n_sub)
    ref = np.array([
        advance(P[j], 0.0, tuple(s[j]), 0.0, 0.0, u[j, 0], u[j, 1], 0, D[j], 0, n_sub, 1e-3)
        for j in range(_lanes.LANES)
    ])  # fmt: skip
    np.testing.assert_array_equal(_lanes_state(B), ref)
    # The polynomial trigonometry: within the bound of the kernel above, not equal to it.
    B = _period_block(P, s, u, D, n_sub)
    _lanes.period_lanes(B, 1e-3, n_sub)
    assert np.max(np.abs(_lanes_state(B) - ref)) <= 1e-12
    assert not np.array_equal(_lanes_state(B), s)
