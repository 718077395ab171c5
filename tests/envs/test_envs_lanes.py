"""The vector env with the plant in SIMD lanes (``lanes=True``, the default) against its
scalar step (``lanes=False``, simulate's numbers bit for bit): the robots the lanes cannot
take are the scalar step's exactly, the others differ only by the polynomial sine and
cosine (mwip.plant._lanes, within 4.5e-16 of libm: tests/plant/test_lanes.py)."""

import numpy as np
import pytest

pytest.importorskip("gymnasium", reason="needs gymnasium: pip install 'mwip[rl]'")

from mwip.envs import BalanceVectorEnv, DriveVectorEnv  # noqa: E402
from mwip.envs import _kernel as kn  # noqa: E402

# Largest difference, lanes against the scalar step, per step of episodes that end at the
# same step (states, observations, rewards): measured 1.4e-14 over the first 200 steps
# of 64 robots under uniformly random actions (their episodes last a few dozen steps).
STEP_BOUND = 1e-12
# Fraction of episode ends (robot, step, terminated or truncated) that the two agree on
# over a long random-action run: measured 1.0 (4635 of 4635 over 3000 steps of 64 robots).
ENDS_AGREE = 0.99


def _pair(n, **kw):
    lanes = BalanceVectorEnv(n, lanes=True, **kw)
    scalar = BalanceVectorEnv(n, lanes=False, **kw)
    return lanes, scalar


def _step_both(a, b, actions):
    """Step both envs; yield their outputs and true states per step."""
    for act in actions:
        yield a.step(act), b.step(act), a.states, b.states


def test_balance_v0_takes_the_lanes():
    vec = BalanceVectorEnv(3)
    assert vec.lanes
    P0, K0, X0, _ = vec._episodes.rows
    assert kn.lane_ready(K0, X0, K0)


@pytest.mark.parametrize("threads", [1, 2])
def test_lanes_stay_within_a_bound_of_the_scalar_step(threads):
    n = 7  # a short last block (the chunks of 2 threads start inside a block)
    lanes, scalar = _pair(n, threads=threads)
    o1, _ = lanes.reset(seed=5)
    o2, _ = scalar.reset(seed=5)
    assert np.array_equal(o1, o2)  # a reset integrates nothing
    actions = np.random.default_rng(8).uniform(-1.0, 1.0, (300, n, 2))
    worst = 0.0
    ends = 0
    for r1, r2, s1, s2 in _step_both(lanes, scalar, actions):
        assert np.array_equal(r1[2], r2[2]) and np.array_equal(r1[3], r2[3])
        for x, y in ((r1[0], r2[0]), (r1[1], r2[1]), (s1, s2)):
            worst = max(worst, float(np.max(np.abs(x - y))))
        ends += int(np.sum(r1[2] | r1[3]))
    assert worst <= STEP_BOUND
    assert worst > 0.0  # the polynomial trigonometry is not libm's to the last bit
    assert ends >= 20  # falls and next-step autoresets inside the compiled step


def test_episode_ends_agree_over_a_long_random_run():
    n = 32
    lanes, scalar = _pair(n, threads=1)
    lanes.reset(seed=0)
    scalar.reset(seed=0)
    actions = np.random.default_rng(7).uniform(-1.0, 1.0, (1500, n, 2))
    ends1, ends2 = set(), set()
    for t, (r1, r2, _, _) in enumerate(_step_both(lanes, scalar, actions)):
        ends1 |= {(t, int(i), bool(r1[2][i])) for i in np.flatnonzero(r1[2] | r1[3])}
        ends2 |= {(t, int(i), bool(r2[2][i])) for i in np.flatnonzero(r2[2] | r2[3])}
    assert len(ends2) > 1000
    assert len(ends1 & ends2) >= ENDS_AGREE * max(len(ends1), len(ends2))


def test_robots_the_lanes_cannot_take_run_the_scalar_step_exactly():
    # A slope (the lanes are for flat ground) and the DC motors fall back robot by robot.
    for kw in ({"slope": 0.05}, {"motor": "reference-gearmotor"}):
        lanes, scalar = _pair(5, threads=1, **kw)
        P0, K0, X0, _ = lanes._episodes.rows
        assert not kn.lane_ready(K0, X0, K0)
        o1, _ = lanes.reset(seed=2)
        o2, _ = scalar.reset(seed=2)
        actions = np.random.default_rng(3).uniform(-0.5, 0.5, (150, 5, 2))
        for r1, r2, s1, s2 in _step_both(lanes, scalar, actions):
            for x, y in zip(r1[:4], r2[:4], strict=True):
                assert np.array_equal(x, y)
            assert np.array_equal(s1, s2)


def test_a_block_mixing_flat_and_sloped_robots():
    # Robots 1 and 2 start on a slope (the scalar step, exactly); the others in lanes.
    n = 6
    lanes, scalar = _pair(n, threads=1)
    slope = {"slope": 0.05, "reset_mask": np.array([False, True, True, False, False, False])}
    for vec in (lanes, scalar):
        vec.reset(seed=9)
        vec.reset(options=slope)
    r, K0 = lanes._robots, lanes._episodes.rows[1]
    ready = [bool(kn.lane_ready(r.K[i], r.X[i], K0)) for i in range(n)]
    assert ready == [True, False, False, True, True, True]
    actions = np.tile([0.05, -0.05], (20, n, 1))  # gentle: nobody falls and restarts flat
    for r1, r2, s1, s2 in _step_both(lanes, scalar, actions):
        assert not (r1[2].any() or r1[3].any())
        assert np.array_equal(s1[1:3], s2[1:3]) and np.array_equal(r1[0][1:3], r2[0][1:3])
        flat = [0, 3, 4, 5]
        assert np.max(np.abs(s1[flat] - s2[flat])) <= STEP_BOUND


def test_drive_v0_takes_the_lanes_within_the_bound():
    n = 5
    lanes = DriveVectorEnv(n, threads=1)
    scalar = DriveVectorEnv(n, threads=1, lanes=False)
    lanes.reset(seed=1)
    scalar.reset(seed=1)
    actions = np.random.default_rng(2).uniform(-0.3, 0.3, (100, n, 2))
    for r1, r2, s1, s2 in _step_both(lanes, scalar, actions):
        assert np.array_equal(r1[2], r2[2]) and np.array_equal(r1[3], r2[3])
        assert np.max(np.abs(s1 - s2)) <= STEP_BOUND
        assert np.max(np.abs(r1[1] - r2[1])) <= STEP_BOUND


def test_lanes_option_is_checked():
    from mwip.errors import ParameterError

    with pytest.raises(ParameterError, match="lanes = 1: must be True"):
        BalanceVectorEnv(2, lanes=1)
