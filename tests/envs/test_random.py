"""The compiled random streams of the environments are NumPy's, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest
from numba import njit

pytest.importorskip(
    "gymnasium", reason="needs gymnasium: pip install 'mwip[rl]' (or pip install gymnasium)"
)

from mwip.envs import _random as rd  # noqa: E402

SEEDS = [0, 1, 2**32 - 1, 2**32, 2**63 - 2] + [
    int(s) for s in np.random.default_rng(5).integers(0, 2**63 - 1, 200)
]


@njit
def normals(st, n):
    out = np.empty(n)
    for i in range(n):
        out[i] = rd.standard_normal(st)
    return out


@njit
def noise_seeds(st, n, high):
    out = np.empty(n, dtype=np.int64)
    for i in range(n):
        out[i] = rd.bounded_int64(st, high)
    return out


@pytest.mark.parametrize("spawn_key", [None, 1, 2])
def test_seeding_is_seed_sequence_and_pcg64(spawn_key):
    st = np.zeros(rd.STREAM_SIZE, dtype=np.uint64)
    ref = np.zeros_like(st)
    for seed in SEEDS:
        seq = (np.random.SeedSequence(seed) if spawn_key is None
               else np.random.SeedSequence(seed, spawn_key=(spawn_key,)))  # fmt: skip
        rng = np.random.Generator(np.random.PCG64(seq))
        rd.seed_stream(seed, -1 if spawn_key is None else spawn_key, st)
        rd.stream_of(rng, ref)
        assert np.array_equal(st, ref), seed
        assert np.array_equal(normals(st, 20), rng.standard_normal(20)), seed


def test_standard_normal_is_numpys_ziggurat_tails_included():
    rng = np.random.default_rng(123)
    st = np.zeros(rd.STREAM_SIZE, dtype=np.uint64)
    rd.stream_of(rng, st)
    n = 1_000_000  # about 3000 draws leave the fast path, a few hundred the tail
    ours, theirs = normals(st, n), rng.standard_normal(n)
    assert np.array_equal(ours, theirs)
    assert np.abs(theirs).max() > 3.6541528853610088  # the tail (idx 0) was drawn
    rd.set_generator(rng, st)  # the streams stayed in step
    assert rng.standard_normal() == normals(st, 1)[0]


def test_bounded_draw_is_generator_integers():
    rng = np.random.default_rng(9)
    st = np.zeros(rd.STREAM_SIZE, dtype=np.uint64)
    rd.stream_of(rng, st)
    for high in (2**63 - 1, 2**40 + 7, 3 * 2**61):
        assert np.array_equal(noise_seeds(st, 5000, high), rng.integers(0, high, 5000))


def test_a_buffered_32_bit_draw_is_refused():
    rng = np.random.default_rng(0)
    rng.integers(0, 10)  # leaves half of a 64-bit draw buffered
    with pytest.raises(ValueError, match="32-bit"):
        rd.stream_of(rng, np.zeros(rd.STREAM_SIZE, dtype=np.uint64))
