"""The run's metrics: over every sample whatever is recorded, one definition for every
runner, the batch kernel and a result summed from its record."""

import dataclasses
import math

import numpy as np
import pytest

import mwip
from _loop_helpers import PyWrap
from mwip.control import DSCNDO, LQR
from mwip.sim import batch
from mwip.sim.inputs import batch_runs
from mwip.sim.metrics import metric_totals, run_metrics
from mwip.sim.slots import METRIC_COLUMNS

CASE = mwip.CASES["case1"]
SCENARIO = mwip.paper_protocol().scenario(CASE, seed=2).replace(duration=4.0)
NUMBERS = ("rms_tilt", "rms_yaw", "peak_tilt", "rms_torque", "final_speed", "distance",
           "saturation", "duration")  # fmt: skip


@pytest.mark.parametrize("make", [lambda: DSCNDO(CASE.nominal), lambda: PyWrap(LQR.paper())],
                         ids=["compiled", "python"])  # fmt: skip
def test_metrics_do_not_depend_on_record_every(make):
    every = mwip.simulate(make(), SCENARIO)
    sparse = mwip.simulate(make(), SCENARIO, record_every=100)
    assert sparse.torque.shape[0] * 50 < every.torque.shape[0]  # really decimated
    a, b = run_metrics(every), run_metrics(sparse)
    # The same sums of the same samples: equal to the last bit, not to a tolerance.
    assert a == b
    # ... and not what the kept samples alone would give (the old, K-dependent numbers).
    kept_rms = math.sqrt(np.mean(np.square(sparse.state[:, 1])))
    assert abs(kept_rms - a.rms_tilt) > 1e-3 * a.rms_tilt


def test_metrics_are_the_record_reduced():
    r = mwip.simulate(LQR.paper(), SCENARIO)
    m = run_metrics(r)
    theta, alpha = r.state[:, 1], r.state[:, 2]
    # The definitions, written with numpy (pairwise sums): equal to round-off.
    assert m.rms_tilt == pytest.approx(math.sqrt(np.mean(theta**2)), rel=1e-12)
    assert m.rms_yaw == pytest.approx(math.sqrt(np.mean(alpha**2)), rel=1e-12)
    assert m.peak_tilt == np.max(np.abs(theta))
    assert m.rms_torque == pytest.approx(math.sqrt(np.mean(r.torque**2)), rel=1e-12)
    assert m.saturation == np.mean(r.at_limit)
    assert m.saturation > 0  # the paper's LQR saturates: the count is exercised
    # A result without the loop's sums (another engine's) is summed from its record, in
    # the loop's order: the same bits.
    bare = dataclasses.replace(r, totals=None)
    np.testing.assert_array_equal(metric_totals(bare), r.totals)
    assert run_metrics(bare) == m


def test_batch_reports_run_metrics_exactly():
    controller = DSCNDO(CASE.nominal)
    r = mwip.simulate(controller, SCENARIO)
    shared, runs = batch_runs([SCENARIO])
    out = np.empty((1, len(METRIC_COLUMNS)))
    batch.run_batch(runs, shared, controller.config, out)
    row = dict(zip(METRIC_COLUMNS, out[0], strict=True))
    m = run_metrics(r)
    for name in NUMBERS:
        assert row[name] == getattr(m, name), name


def test_a_fallen_run_is_summarised_up_to_the_fall():
    sc = SCENARIO.replace(initial_state=(0.0, 0.5, 0.0, 0.0, 0.0, 0.0), torque_limit=0.05)
    every = mwip.simulate(LQR.paper(), sc)
    sparse = mwip.simulate(LQR.paper(), sc, record_every=7)
    assert every.fell and sparse.fell
    assert run_metrics(every) == run_metrics(sparse)
    assert run_metrics(every).peak_tilt == np.max(np.abs(every.state[:, 1]))
