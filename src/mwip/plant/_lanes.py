"""The plant's RK4 over a block of lanes (runs), generated from the scalar kernels' source.

SIMD across runs: the vector environment's step runs the plant's period of each block of
:data:`LANES` robots in lanes (:func:`period_lanes`, called by
:func:`mwip.envs._kernel.batch_step_lanes`); ``benchmarks/bench_simd.py`` measures
:func:`rk4_lanes` against the scalar RK4. One instruction advances :data:`LANES` robots:
the lane loop is innermost over one flat block ``B`` whose rows hold a quantity for every
lane (structure of arrays, :data:`BLOCK`), so that LLVM's loop vectoriser turns it into
packed AVX2 arithmetic. Two things make that possible, both checked by the benchmark with numba's
``inspect_asm``:

- one array with a compile-time row length: the row ``k`` of lane ``j`` is
  ``B[k * LANES + j]``, so LLVM proves that the lanes' loads and stores never overlap
  (separate arrays need run-time alias checks, and it refuses: "too many memory
  checks needed");
- sine and cosine without a libm call (a call is never vectorised; numba's SVML needs an
  llvmlite built with it, and llvmlite 0.50's wheel is not: ``has_svml()`` is False):
  :func:`poly_sin` and :func:`poly_cos`, a Cody-Waite reduction by pi/2 and the Taylor
  polynomials of degree 15 and 16 on [-pi/4, pi/4], whose truncation error is below
  5e-17; the tests bound the total error against libm.

The physics is not written again. :func:`lane_kernels` compiles the scalar kernels'
own Python source (:func:`mwip.plant._kernels.accel`, ``deriv8``, ``rk4_step``) a
second time with ``math`` bound to a module whose ``sin`` and ``cos`` are the
polynomials and ``slope_terms`` to flat ground (the slope's angles are zero; the block
is for flat runs only). Bound to the true ``math`` the same generation gives the scalar
kernel bit for bit (tested), so the lane kernel differs from the scalar one only by
the polynomial trigonometry. A period block (:func:`make_period_lanes`) adds each
lane's external torques of every substep, since the robots of a vector env are at
different steps of their episodes. ``error_model="numpy"``: a division by zero gives inf or
nan instead of raising, which removes a branch per division (a robot's mass matrix is
never singular). fastmath stays off: every operation is IEEE, in the source's order.
"""

from __future__ import annotations

import math
import types

import numpy as np
from numba import njit

from mwip.plant import _kernels as pk
from mwip.plant.params import PARAM_LAYOUT

__all__ = [
    "LANES",
    "BLOCK",
    "poly_sin",
    "poly_cos",
    "lane_kernels",
    "make_rk4_lanes",
    "make_period_lanes",
    "period_rows",
    "rk4_lanes",
    "period_lanes",
    "pack",
    "lane_state",
]

#: Robots advanced by one instruction: four doubles fill an AVX2 register.
LANES = 4

#: The rows of a lane block: the state (8), the torques held (2), the parameters.
BLOCK = (("s", 8), ("u", 2), ("p", len(PARAM_LAYOUT)))
B_S = 0
B_U = 8
B_P = 10
B_ROWS = B_P + len(PARAM_LAYOUT)

# pi/2 in three parts (fdlibm's), for a reduction exact to about 1e-30 for |x| < 1e5.
_PIO2_1 = 1.57079632673412561417e00
_PIO2_2 = 6.07710050650619224932e-11
_PIO2_3 = 2.02226624879595063154e-21
_TWO_OVER_PI = 0.63661977236758134308


# Sine and cosine are plain calls that LLVM inlines (the lane loop stays packed): numba's
# inline="always" on them made the period block compile in ~36 s of CPU instead of ~3 s.
@njit(error_model="numpy")
def _reduced(x):
    """Quadrant ``q`` (0-3, a float) and sin, cos of ``x - k pi/2`` in [-pi/4, pi/4]."""
    k = np.floor(x * _TWO_OVER_PI + 0.5)
    r = ((x - k * _PIO2_1) - k * _PIO2_2) - k * _PIO2_3
    z = r * r
    # Horner in z: sin r = r (1 - z/3! + z^2/5! - ... - z^7/15!), cos r = 1 - z/2! + ... + z^8/16!
    ps = -1.0 / 1307674368000.0
    for coef in (1.0 / 6227020800.0, -1.0 / 39916800.0, 1.0 / 362880.0, -1.0 / 5040.0,
                 1.0 / 120.0, -1.0 / 6.0):  # fmt: skip
        ps = coef + z * ps
    s = r + r * z * ps
    pc = 1.0 / 20922789888000.0
    for coef in (-1.0 / 87178291200.0, 1.0 / 479001600.0, -1.0 / 3628800.0, 1.0 / 40320.0,
                 -1.0 / 720.0, 1.0 / 24.0, -0.5):  # fmt: skip
        pc = coef + z * pc
    c = 1.0 + z * pc
    q = k - 4.0 * np.floor(k * 0.25)
    return q, s, c


@njit(error_model="numpy")
def poly_sin(x):
    """Return sin(x) without a library call (vectorisable); |x| < 1e5 rad."""
    q, s, c = _reduced(x)
    return s if q == 0.0 else (c if q == 1.0 else (-s if q == 2.0 else -c))


@njit(error_model="numpy")
def poly_cos(x):
    """Return cos(x) without a library call (vectorisable); |x| < 1e5 rad."""
    q, s, c = _reduced(x)
    return c if q == 0.0 else (-s if q == 1.0 else (-c if q == 2.0 else s))


@njit(inline="always")
def _flat_slope_terms(slope, alpha):
    """delta(alpha) and its derivatives on flat ground: zero."""
    return 0.0, 0.0, 0.0


def _polymath() -> types.ModuleType:
    """``math`` with the polynomial sine and cosine."""
    mod = types.ModuleType("mwip_polymath")
    for name in dir(math):
        if not name.startswith("_"):
            setattr(mod, name, getattr(math, name))
    mod.sin = poly_sin  # type: ignore[attr-defined]
    mod.cos = poly_cos  # type: ignore[attr-defined]
    return mod


def _recompiled(kernel, names):
    """Compile the scalar ``kernel``'s source again with the globals ``names`` replaced."""
    py = kernel.py_func
    scope = dict(py.__globals__)
    scope.update(names)
    fn = types.FunctionType(py.__code__, scope, py.__name__, py.__defaults__, py.__closure__)
    return njit(inline="always", error_model="numpy")(fn)


def lane_kernels(polynomial: bool = True):
    """Return ``rk4_step`` generated from the scalar source, for flat ground.

    Parameters
    ----------
    polynomial : bool
        True: ``sin`` and ``cos`` are :func:`poly_sin` and :func:`poly_cos` (the lane
        kernel); False: libm's, which gives the scalar kernel's numbers bit for bit.

    Returns
    -------
    Dispatcher
        ``rk4_step(P, slope, s, u_r, u_l, tau_a, tau_m, tau_b, h)`` of
        :mod:`mwip.plant._kernels` (``slope`` must be 0), inlined where it is called.
    """
    names = {"math": _polymath() if polynomial else math, "slope_terms": _flat_slope_terms}
    names["accel"] = _recompiled(pk.accel, names)
    names["deriv8"] = _recompiled(pk.deriv8, names)
    return _recompiled(pk.rk4_step, names)


#: External torque rows per substep: its RK4 stages' (start, middle, end; 3 each), the
#: layout of a row of the simulator's disturbance table.
D_ROWS = 9
#: A period block (:func:`make_period_lanes`): the rows of :data:`BLOCK`, the external
#: torques of the substep being taken (rows from ``B_T``), then those of every substep
#: of the period (rows from ``B_D``, :data:`D_ROWS` a substep). Each substep's are
#: copied to the fixed rows first, so that the lane loop reads rows at compile-time
#: offsets only (at an offset that depends on the substep, LLVM cannot prove that the
#: lanes' loads miss their stores, and does not vectorise).
B_T = B_ROWS
B_D = B_T + D_ROWS


def period_rows(n_sub: int) -> int:
    """Return the rows of a period block with ``n_sub`` substeps (each of LANES entries)."""
    return B_D + D_ROWS * n_sub


def _lane_source(per_lane_taus: bool) -> str:
    """Write the lane loop's source, the parameter and state tuples from :data:`BLOCK`.

    ``per_lane_taus``: the external torques of substep ``m`` are the lanes' own, in the
    block's rows from :data:`B_D` (a period block); else arguments shared by the lanes.
    """
    p = ", ".join(f"B[{B_P + i} * LANES + lane]" for i in range(len(PARAM_LAYOUT)))
    s = ", ".join(f"B[{B_S + i} * LANES + lane]" for i in range(8))
    store = "".join(f"            B[{B_S + i} * LANES + lane] = out[{i}]\n" for i in range(8))
    if per_lane_taus:
        head = "def period_lanes(B, h, n):\n"
        doc = "n RK4 substeps of every lane of the period block B, the lanes' own torques."
        row = (
            f"        d = {B_D} + {D_ROWS} * m\n"
            f"        for k in range({D_ROWS * LANES}):\n"
            f"            B[{B_T} * LANES + k] = B[d * LANES + k]\n"
        )
        taus = ", ".join(
            "(" + ", ".join(f"B[{B_T + 3 * k + i} * LANES + lane]" for i in range(3)) + ")"
            for k in range(3)
        )
    else:
        head = "def rk4_lanes(B, tau_a, tau_m, tau_b, h, n):\n"
        doc = "n RK4 substeps of every lane of the block B, torques held."
        row = ""
        taus = "tau_a, tau_m, tau_b"
    return (
        f"{head}"
        f'    """{doc}"""\n'
        "    for m in range(n):\n"
        f"{row}"
        "        for lane in range(LANES):\n"
        f"            out = rk4(({p}), 0.0, ({s}), B[{B_U} * LANES + lane],\n"
        f"                      B[{B_U + 1} * LANES + lane], {taus}, h)\n"
        f"{store}"
    )


def make_rk4_lanes(rk4):
    """Compile the lane loop around an ``rk4_step`` of :func:`lane_kernels`.

    Parameters
    ----------
    rk4 : Dispatcher
        The RK4 step run in every lane.

    Returns
    -------
    Dispatcher
        ``rk4_lanes(B, tau_a, tau_m, tau_b, h, n)``: ``n`` RK4 substeps (s) of every
        lane of the block ``B`` (:func:`pack`) with the torques held, the external
        torques (3-tuples, N m) shared by the lanes.
    """
    scope = {"LANES": LANES, "rk4": rk4}
    exec(_lane_source(False), scope)  # generated from BLOCK, no outside input
    return njit(error_model="numpy")(scope["rk4_lanes"])


def make_period_lanes(rk4):
    """Compile the lane loop of a sampling period around an ``rk4_step`` of :func:`lane_kernels`.

    Parameters
    ----------
    rk4 : Dispatcher
        The RK4 step run in every lane.

    Returns
    -------
    Dispatcher
        ``period_lanes(B, h, n)``: ``n`` RK4 substeps of ``h`` (s) of every lane of the
        period block ``B`` (:func:`period_rows` rows), each lane with its torques held
        and its own external torques at the stage times of each substep (rows from
        :data:`B_D`): the simulator's ``advance`` without an actuation delay, in lanes.
    """
    scope = {"LANES": LANES, "rk4": rk4}
    exec(_lane_source(True), scope)  # generated from BLOCK, no outside input
    return njit(error_model="numpy", nogil=True)(scope["period_lanes"])


#: The lane kernel: :func:`make_rk4_lanes` with the polynomial sine and cosine.
rk4_lanes = make_rk4_lanes(lane_kernels(polynomial=True))
#: The period in lanes: :func:`make_period_lanes` with the polynomial sine and cosine.
period_lanes = make_period_lanes(lane_kernels(polynomial=True))


@njit(cache=True, inline="always")
def lane_state(B, lane):
    """Return the 8-state of lane ``lane`` of the block ``B``, a tuple (the ``s`` rows)."""
    return (B[B_S * LANES + lane], B[(B_S + 1) * LANES + lane], B[(B_S + 2) * LANES + lane],
            B[(B_S + 3) * LANES + lane], B[(B_S + 4) * LANES + lane],
            B[(B_S + 5) * LANES + lane], B[(B_S + 6) * LANES + lane],
            B[(B_S + 7) * LANES + lane])  # fmt: skip


def pack(P: np.ndarray, s: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Pack :data:`LANES` robots into a block.

    Parameters
    ----------
    P : ndarray
        Parameters, one row per lane (``RobotParams.to_array()``).
    s : ndarray
        States, one row of 8 per lane.
    u : ndarray
        Held wheel torques (N m), one row of 2 per lane.

    Returns
    -------
    ndarray
        The flat block, rows of :data:`BLOCK` with :data:`LANES` entries each.
    """
    B = np.empty(B_ROWS * LANES)
    B[B_S * LANES : B_U * LANES] = np.asarray(s, dtype=np.float64).T.ravel()
    B[B_U * LANES : B_P * LANES] = np.asarray(u, dtype=np.float64).T.ravel()
    B[B_P * LANES :] = np.asarray(P, dtype=np.float64).T.ravel()
    return B
