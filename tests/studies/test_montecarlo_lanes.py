"""A Monte Carlo study with the plant in SIMD lanes (``MonteCarloSpec(lanes=True)``).

The study with lanes must print the scalar kernel's summary and give its table to the
rounding of the lanes' sine and cosine. The 1000-run comparison of the default study is
in ``benchmarks/bench_simd.py`` (a minute of runs, too slow for the suite).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from mwip.errors import ParameterError
from mwip.studies import montecarlo as mc
from mwip.studies.montecarlo.table import METRIC_TO_COLUMN, SCHEMA

#: As tests/sim/test_batch_lanes.py's bound: of each column's largest magnitude.
BOUND = 1e-12


@pytest.fixture(scope="module")
def tables():
    # Twelve runs of the paper's protocol in three chunks of four (a chunk is one batch):
    # three lane blocks of a chunk each; two workers of threads, as a study runs.
    spec = mc.MonteCarloSpec(n=12, controllers=("dsc", "dscndo"), perturb=0.3, seed=5)
    scalar = mc.run(spec, execution=mc.Execution(workers=1, chunk_size=4))
    lanes = mc.run(replace(spec, lanes=True), execution=mc.Execution(workers=2, chunk_size=4))
    return scalar, lanes


def test_a_study_with_lanes_prints_the_scalar_summary(tables):
    scalar, lanes = tables
    assert mc.summary_markdown(lanes) == mc.summary_markdown(scalar)


def test_a_study_with_lanes_is_the_scalar_table_to_rounding(tables):
    scalar, lanes = tables
    for name, _ in SCHEMA:
        a, b = scalar[name], lanes[name]
        if name not in METRIC_TO_COLUMN.values() or name == "duration_s":
            np.testing.assert_array_equal(b, a, err_msg=name)  # the draws, statuses, ends
        else:
            err = np.max(np.abs(b - a))
            assert err <= BOUND * np.max(np.abs(a)), (name, err)
    assert len(set(scalar["rms_tilt_rad"])) == len(scalar)  # every row its own run


def test_lanes_must_be_a_bool():
    with pytest.raises(ParameterError, match="lanes = 1: must be True"):
        mc.MonteCarloSpec(n=1, lanes=1)


def test_a_study_resumes_only_with_the_kernel_it_began_with(tmp_path):
    # The kernel can change a number, so it is part of the study: chunks of the two
    # kernels are never mixed in one table.
    spec = mc.MonteCarloSpec(n=4, controllers=("dscndo",), seed=5)
    out = tmp_path / "mc"
    first = mc.run(spec, execution=mc.Execution(workers=1), out=out, figure=False)
    with pytest.raises(ParameterError, match="lanes"):
        mc.run(replace(spec, lanes=True), execution=mc.Execution(workers=1), out=out,
               resume=True, figure=False)  # fmt: skip
    again = mc.run(spec, execution=mc.Execution(workers=1), out=out, resume=True, figure=False)
    assert again.equals(first)
    assert mc.stored_arguments(out)["lanes"] is False
