"""The batch kernel with the plant in SIMD lanes against the scalar batch kernel.

``run_batch_lanes`` runs each sample's sensors, controller and clip run by run and the
period of four runs in lanes (the polynomial sine and cosine of mwip.plant._lanes); it
must give the scalar kernel's statuses exactly and the metrics of its completed runs to
the rounding of the polynomials, be the scalar kernel bit for bit with libm's sine and
cosine in the lanes, and run the runs the lanes cannot take (here: on a slope) exactly as
the scalar kernel does.
"""

import types

import numpy as np
import pytest
from numba import njit

import mwip
from mwip.plant import _lanes
from mwip.plant._lanes import LANES
from mwip.sim import batch
from mwip.sim.inputs import act_config, batch_runs
from mwip.sim.loop import unwrap_drive
from mwip.sim.protocol import asbuilt_protocol
from mwip.sim.slots import (
    A_MODE,
    CODE_FELL,
    METRIC_COLUMNS,
    O_DURATION,
    O_STATUS,
)
from mwip.studies import montecarlo as mc

#: Bound on |lanes - scalar| of each metric, relative to that metric's largest magnitude
#: over the runs. Measured: 0 on these runs (the polynomials give libm's bits for most
#: of the small angles met here); over the 1000 runs of the default study of the paper's
#: protocol (``benchmarks/bench_simd.py``) at most 1.2e-13 under DSCNDO (rms_yaw, 5 runs
#: not bit for bit) and 2.7e-15 under DSC (31 runs).
BOUND = 1e-12

N_RUNS = 11  # not a multiple of LANES: the last block runs with an idle lane


def _batch(controller_name: str, slope_every: int = 0, torque_limit: float = 1.5):
    """The shared inputs, runs and configuration of a study's runs with one controller.

    The paper's protocol for 3 s (its torque limit of 1.5 N m, or ``torque_limit``), the
    parameters perturbed by up to 30%. With ``slope_every`` > 0 every
    ``slope_every``-th run is put on a 3-degree slope (the lanes do not take it).
    """
    protocol = mwip.paper_protocol().replace(duration=3.0, torque_limit=torque_limit)
    spec = mc.MonteCarloSpec(n=N_RUNS, controllers=(controller_name,), perturb=0.3, seed=3,
                             protocol=protocol)  # fmt: skip
    draws = [spec.draw(i) for i in range(N_RUNS)]
    scenarios = [d.scenario(protocol) for d in draws]
    shared, runs = batch_runs(scenarios)
    inner, motor_nominal = unwrap_drive(spec.entries[0].build(draws[0].case(), protocol),
                                        scenarios[0])  # fmt: skip
    shared = shared._replace(act=act_config(scenarios[0], motor_nominal))
    if slope_every:
        runs.slope[::slope_every] = np.radians(3.0)
    return shared, runs, inner.config


def _both(shared, runs, config):
    scalar = np.empty((N_RUNS, len(METRIC_COLUMNS)))
    lanes = np.full_like(scalar, np.nan)
    batch.run_batch(runs, shared, config, scalar)
    batch.run_batch_lanes(runs, shared, config, lanes)
    return scalar, lanes


def _assert_within_rounding(scalar, lanes):
    """The same statuses and durations; every metric within :data:`BOUND` of its scale."""
    np.testing.assert_array_equal(lanes[:, O_STATUS], scalar[:, O_STATUS])
    np.testing.assert_array_equal(lanes[:, O_DURATION], scalar[:, O_DURATION])
    for k, name in enumerate(METRIC_COLUMNS):
        scale = np.max(np.abs(scalar[:, k]))
        err = np.max(np.abs(lanes[:, k] - scalar[:, k]))
        assert err <= BOUND * scale, (name, err, scale)


def _recompiled(kernel, **names):
    """Compile ``kernel``'s source again with the globals ``names`` replaced."""
    py = kernel.py_func
    scope = dict(py.__globals__, **names)
    return njit(nogil=True)(types.FunctionType(py.__code__, scope, py.__name__))


@pytest.fixture(scope="module")
def exact():
    """The lane batch kernel with the lanes' RK4 generated with libm's sine and cosine."""
    libm = _lanes.make_period_lanes(_lanes.lane_kernels(polynomial=False))
    loop = _recompiled(batch._lanes_loop, period_lanes=libm)
    return _recompiled(batch.run_batch_lanes, _lanes_loop=loop)


def test_with_libm_in_the_lanes_the_lane_batch_is_the_scalar_batch_bit_for_bit(exact):
    # The same kernel with the lanes' RK4 generated with libm's sine and cosine (which
    # gives the scalar RK4 bit for bit, tests/plant): every other part of a sample, the
    # runs entering and leaving their lanes included, is then exactly the scalar loop's.
    # The torque limit lowered to 0.6 N m: some robots fall (and the next run takes the
    # lane mid-batch), the others are at the limit most of the time. Such runs are
    # chaotic: with the polynomial sine and cosine a last-bit difference grows until a
    # quantised encoder reads another count, and the metrics of some runs then differ by
    # percents (or a fall comes samples earlier); bit for bit is the test here.
    shared, runs, config = _batch("lqr-paper", torque_limit=0.6)
    scalar = np.empty((N_RUNS, len(METRIC_COLUMNS)))
    out = np.full_like(scalar, np.nan)
    batch.run_batch(runs, shared, config, scalar)
    exact(runs, shared, config, out)
    np.testing.assert_array_equal(out, scalar)
    fell = np.flatnonzero(scalar[:, O_STATUS] == CODE_FELL)
    assert 0 < fell.size < N_RUNS and fell[0] < N_RUNS - LANES, fell  # lanes refilled


def test_the_lanes_take_the_imu_and_its_estimators_bit_for_bit(exact):
    # The IMU (its own noise per run) and the firmware's Kalman tilt and wheel-speed
    # estimators, with a torque source: the sensors run per run in sample_start.
    protocol = asbuilt_protocol().replace(duration=2.0, motor=None)
    spec = mc.MonteCarloSpec(n=6, controllers=("dscndo",), seed=2, protocol=protocol)
    draws = [spec.draw(i) for i in range(spec.n)]
    scenarios = [d.scenario(protocol) for d in draws]
    shared, runs = batch_runs(scenarios)
    assert runs.imu_noise.shape[1] > 0
    config = spec.entries[0].build(draws[0].case(), protocol).config
    assert all(batch.lane_ready(runs, shared, i) for i in range(spec.n))
    scalar = np.empty((spec.n, len(METRIC_COLUMNS)))
    out = np.full_like(scalar, np.nan)
    batch.run_batch(runs, shared, config, scalar)
    exact(runs, shared, config, out)
    np.testing.assert_array_equal(out, scalar)
    lanes = np.full_like(scalar, np.nan)
    batch.run_batch_lanes(runs, shared, config, lanes)
    np.testing.assert_array_equal(lanes[:, O_STATUS], scalar[:, O_STATUS])
    assert np.max(np.abs(lanes - scalar)) <= BOUND * np.max(np.abs(scalar))


# Not the paper's LQR: under it the perturbed robots are at the torque limit most of the
# time, which is chaotic (the exact test below says more).
@pytest.mark.parametrize("controller", ["lqr", "dsc", "dscndo"])
def test_lane_batch_is_the_scalar_batch_to_rounding(controller):
    shared, runs, config = _batch(controller)
    assert all(batch.lane_ready(runs, shared, i) for i in range(N_RUNS))
    scalar, lanes = _both(shared, runs, config)
    _assert_within_rounding(scalar, lanes)
    # Not the same numbers by accident: the runs differ from one another.
    assert len(set(np.round(scalar[:, METRIC_COLUMNS.index("rms_tilt")], 9))) == N_RUNS


def test_runs_the_lanes_cannot_take_run_in_the_scalar_loop_exactly():
    shared, runs, config = _batch("dscndo", slope_every=3)
    ready = np.array([batch.lane_ready(runs, shared, i) for i in range(N_RUNS)])
    np.testing.assert_array_equal(ready, np.arange(N_RUNS) % 3 != 0)
    scalar, lanes = _both(shared, runs, config)
    # The sloped runs went through the scalar loop: the same bits.
    np.testing.assert_array_equal(lanes[~ready], scalar[~ready])
    _assert_within_rounding(scalar, lanes)


def test_lane_ready_refuses_what_the_lanes_do_not_integrate():
    shared, runs, _ = _batch("dscndo")
    assert batch.lane_ready(runs, shared, 0)
    assert not batch.lane_ready(runs, shared._replace(n_delay=1), 0)  # actuation delay
    act = shared.act.copy()
    act[A_MODE] = 1.0  # DC motors driven by voltage
    assert not batch.lane_ready(runs, shared._replace(act=act), 0)
    jittered = runs._replace(jitter=np.zeros((N_RUNS, shared.n_steps + 1)))
    assert not batch.lane_ready(jittered, shared, 0)  # sampling jitter
