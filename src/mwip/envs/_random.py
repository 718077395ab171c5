"""NumPy's random streams inside the compiled step, bit for bit.

An episode's sensor noise is NumPy's: ``default_rng(seed).standard_normal`` (the
simulator's :class:`mwip.sim.inputs.NoiseStream`, and :class:`~mwip.sim.inputs.IMUNoiseStream`
from ``SeedSequence(seed, spawn_key=(1,))``), and the next episode's seed is
``np_random.integers(0, 2**63 - 1)`` of the env's generator. So that a reset needs no
Python and an episode draws only the noise of the steps it lives, the compiled step
seeds and draws these streams itself:

- :func:`seed_stream`: ``SeedSequence(entropy, spawn_key)`` and ``PCG64`` seeded from it
  (NumPy's ``bit_generator.pyx`` and ``pcg64.c``: the SeedSequence hash of M.E. O'Neill's
  ``seed_seq_fe`` and PCG64's ``srandom``);
- :func:`next_uint64`: PCG64 (XSL-RR 128/64), the 128-bit state in two 64-bit halves;
- :func:`standard_normal`: NumPy's ziggurat for doubles (``distributions.c``,
  ``random_standard_normal``; its tables are the ones numba copied from NumPy);
- :func:`bounded_int64`: ``Generator.integers(0, high)`` for ``high > 2**32``
  (Lemire's method, as NumPy's ``random_bounded_uint64``).

A stream is a ``uint64`` array of :data:`STREAM_SIZE`: the state's high and low halves,
then the increment's (``STREAM_*`` slots), what ``PCG64().state["state"]`` holds as two
Python integers (:func:`stream_of` and :func:`set_generator` convert). Each function is
tested equal to NumPy's (tests/envs/test_random.py).
"""

from __future__ import annotations

import numpy as np
from numba import njit, uint64
from numba.np.random._constants import (
    fi_double,
    ki_double,
    wi_double,
    ziggurat_nor_inv_r,
    ziggurat_nor_r,
)

STREAM_STATE_HI = 0
STREAM_STATE_LO = 1
STREAM_INC_HI = 2
STREAM_INC_LO = 3
STREAM_SIZE = 4

_M32 = np.uint64(0xFFFFFFFF)
_M64 = (1 << 64) - 1
# PCG's default 128-bit multiplier (pcg64.h, PCG_DEFAULT_MULTIPLIER_128).
_MULT_HI = np.uint64(0x2360ED051FC65DA4)
_MULT_LO = np.uint64(0x4385DF649FCCF645)
# SeedSequence's hash constants (numpy/random/bit_generator.pyx).
_INIT_A = np.uint64(0x43B0D7E5)
_MULT_A = np.uint64(0x931E8875)
_INIT_B = np.uint64(0x8B51F9DD)
_MULT_B = np.uint64(0x58F38DED)
_MIX_MULT_L = np.uint64(0xCA01F9DD)
_MIX_MULT_R = np.uint64(0x4973F715)
_XSHIFT = np.uint64(16)
_POOL_SIZE = 4

_KI = np.ascontiguousarray(ki_double, dtype=np.uint64)
_WI = np.ascontiguousarray(wi_double, dtype=np.float64)
_FI = np.ascontiguousarray(fi_double, dtype=np.float64)
_NOR_R = float(ziggurat_nor_r)
_NOR_INV_R = float(ziggurat_nor_inv_r)


@njit(cache=True, nogil=True)
def _mul_64x64(a, b):
    """Return the high and low 64 bits of the 128-bit product of two uint64."""
    a_lo = a & _M32
    a_hi = a >> uint64(32)
    b_lo = b & _M32
    b_hi = b >> uint64(32)
    p0 = a_lo * b_lo
    p1 = a_lo * b_hi
    p2 = a_hi * b_lo
    p3 = a_hi * b_hi
    carry = ((p0 >> uint64(32)) + (p1 & _M32) + (p2 & _M32)) >> uint64(32)
    return p3 + (p1 >> uint64(32)) + (p2 >> uint64(32)) + carry, a * b


@njit(cache=True, nogil=True)
def _step(st):
    """PCG's LCG step: state = state * multiplier + increment (mod 2**128)."""
    hi, lo = _mul_64x64(st[STREAM_STATE_LO], _MULT_LO)
    hi += st[STREAM_STATE_HI] * _MULT_LO + st[STREAM_STATE_LO] * _MULT_HI
    inc_lo = st[STREAM_INC_LO]
    new_lo = lo + inc_lo
    carry = uint64(1) if new_lo < lo else uint64(0)
    st[STREAM_STATE_HI] = hi + st[STREAM_INC_HI] + carry
    st[STREAM_STATE_LO] = new_lo


@njit(cache=True, nogil=True)
def next_uint64(st):
    """Draw the next 64 random bits of the stream ``st`` (PCG64: step, then XSL-RR)."""
    _step(st)
    hi = st[STREAM_STATE_HI]
    v = hi ^ st[STREAM_STATE_LO]
    rot = hi >> uint64(58)
    return (v >> rot) | (v << ((uint64(64) - rot) & uint64(63)))


@njit(cache=True, nogil=True)
def next_double(st):
    """Draw a double uniform in [0, 1) (53 random bits, as NumPy's ``next_double``)."""
    return float(next_uint64(st) >> uint64(11)) * (1.0 / 9007199254740992.0)


@njit(cache=True, nogil=True)
def standard_normal(st):
    """Draw a standard normal from ``st``: NumPy's ziggurat (``random_standard_normal``)."""
    while True:
        r = next_uint64(st)
        idx = np.intp(r & uint64(0xFF))
        r >>= uint64(8)
        sign = r & uint64(1)
        rabs = (r >> uint64(1)) & uint64(0x000FFFFFFFFFFFFF)
        x = float(rabs) * _WI[idx]
        if sign:
            x = -x
        if rabs < _KI[idx]:
            return x  # 99.3 % of the draws
        if idx == 0:
            while True:
                xx = -_NOR_INV_R * np.log1p(-next_double(st))
                yy = -np.log1p(-next_double(st))
                if yy + yy > xx * xx:
                    if (rabs >> uint64(8)) & uint64(1):
                        return -(_NOR_R + xx)
                    return _NOR_R + xx
        elif (_FI[idx - 1] - _FI[idx]) * next_double(st) + _FI[idx] < np.exp(-0.5 * x * x):
            return x


@njit(cache=True, nogil=True)
def bounded_int64(st, high):
    """Draw ``Generator.integers(0, high)`` for ``2**32 + 1 < high < 2**64``.

    NumPy's 64-bit path (``random_bounded_uint64`` with Lemire's method); smaller ranges
    take its 32-bit path, which this does not cover.
    """
    rng_excl = uint64(high)  # the range's size: rng + 1 with rng = high - 1
    hi, lo = _mul_64x64(next_uint64(st), rng_excl)
    if lo < rng_excl:
        threshold = (uint64(0xFFFFFFFFFFFFFFFF) - (rng_excl - uint64(1))) % rng_excl
        while lo < threshold:
            hi, lo = _mul_64x64(next_uint64(st), rng_excl)
    return np.int64(hi)


# SeedSequence works in uint32; numba widens unsigned arithmetic to 64 bits, so every
# product is masked back to 32 bits (the values are held in uint64).


@njit(cache=True, nogil=True)
def _hashmix(value, hash_const):
    value ^= hash_const[0]
    hash_const[0] = (hash_const[0] * _MULT_A) & _M32
    value = (value * hash_const[0]) & _M32
    return value ^ (value >> _XSHIFT)


@njit(cache=True, nogil=True)
def _mix(x, y):
    result = (_MIX_MULT_L * x - _MIX_MULT_R * y) & _M32
    return result ^ (result >> _XSHIFT)


@njit(cache=True, nogil=True)
def seed_stream(entropy, spawn_key, st):
    """Seed ``st`` as ``PCG64(SeedSequence(entropy, spawn_key=(spawn_key,)))``.

    ``entropy`` is a whole number in [0, 2**63); ``spawn_key`` < 0 means no spawn key.
    """
    words = np.zeros(2 * _POOL_SIZE, dtype=np.uint64)  # uint32 values
    e = uint64(entropy)
    n = 0
    while True:  # the entropy as little-endian 32-bit words (0 is one word)
        words[n] = e & _M32
        n += 1
        e >>= uint64(32)
        if e == 0:
            break
    if spawn_key >= 0:  # the run entropy padded to the pool, then the spawn key
        n = max(n, _POOL_SIZE)
        words[n] = uint64(spawn_key)
        n += 1
    hash_const = np.empty(1, dtype=np.uint64)
    hash_const[0] = _INIT_A
    pool = np.empty(_POOL_SIZE, dtype=np.uint64)
    for i in range(_POOL_SIZE):
        pool[i] = _hashmix(words[i] if i < n else uint64(0), hash_const)
    for i_src in range(_POOL_SIZE):
        for i_dst in range(_POOL_SIZE):
            if i_src != i_dst:
                pool[i_dst] = _mix(pool[i_dst], _hashmix(pool[i_src], hash_const))
    for i_src in range(_POOL_SIZE, n):
        for i_dst in range(_POOL_SIZE):
            pool[i_dst] = _mix(pool[i_dst], _hashmix(words[i_src], hash_const))
    # generate_state(4, uint64): 8 words, viewed as 4 little-endian uint64.
    out = np.empty(2 * _POOL_SIZE, dtype=np.uint64)
    h = _INIT_B
    for i in range(2 * _POOL_SIZE):
        v = pool[i % _POOL_SIZE] ^ h
        h = (h * _MULT_B) & _M32
        v = (v * h) & _M32
        out[i] = v ^ (v >> _XSHIFT)
    val = np.empty(4, dtype=np.uint64)
    for i in range(4):
        val[i] = out[2 * i] | (out[2 * i + 1] << uint64(32))
    # pcg64_set_seed(seed = val[0:2], inc = val[2:4]), then srandom.
    st[STREAM_STATE_HI] = 0
    st[STREAM_STATE_LO] = 0
    st[STREAM_INC_HI] = (val[2] << uint64(1)) | (val[3] >> uint64(63))
    st[STREAM_INC_LO] = (val[3] << uint64(1)) | uint64(1)
    _step(st)
    lo = st[STREAM_STATE_LO] + val[1]
    carry = uint64(1) if lo < val[1] else uint64(0)
    st[STREAM_STATE_HI] = st[STREAM_STATE_HI] + val[0] + carry
    st[STREAM_STATE_LO] = lo
    _step(st)


def stream_of(generator: np.random.Generator, out: np.ndarray) -> None:
    """Copy a PCG64 generator's state into the stream ``out``."""
    state = generator.bit_generator.state
    if state["bit_generator"] != "PCG64" or state["has_uint32"]:
        raise ValueError("stream_of needs a PCG64 generator without a buffered 32-bit draw")
    s, inc = state["state"]["state"], state["state"]["inc"]
    out[STREAM_STATE_HI] = s >> 64
    out[STREAM_STATE_LO] = s & _M64
    out[STREAM_INC_HI] = inc >> 64
    out[STREAM_INC_LO] = inc & _M64


def set_generator(generator: np.random.Generator, st: np.ndarray) -> None:
    """Set a PCG64 generator's state to the stream ``st``."""
    state = dict(generator.bit_generator.state)
    state["state"] = {
        "state": (int(st[STREAM_STATE_HI]) << 64) | int(st[STREAM_STATE_LO]),
        "inc": (int(st[STREAM_INC_HI]) << 64) | int(st[STREAM_INC_LO]),
    }
    generator.bit_generator.state = state
