"""Counter-based random numbers, one independent stream per environment.

Each draw is a hash of (environment key, step counter, stream id, element
index), so environment ``k`` of a batch produces exactly the numbers that a
single environment with the same seed produces, whatever the batch size, the
worker count or the order of calls. The hash is splitmix64's finaliser, which
maps consecutive counters to well-mixed 64-bit words; vectorised over numpy
uint64 arrays, so no per-environment Python loop is needed.
"""

from __future__ import annotations

import numpy as np

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_MIX1 = np.uint64(0xBF58476D1CE4E5B9)
_MIX2 = np.uint64(0x94D049BB133111EB)
_STEP_MUL = np.uint64(0xD6E8FEB86659FD93)
_STREAM_MUL = np.uint64(0xA0761D6478BD642F)
_INV_2_53 = 1.0 / (1 << 53)
#: first uniform stream id used by :func:`normal` (uniform callers use ids below it)
_NORMAL_STREAM_BASE = 1 << 32
#: Taylor coefficients of cos(2 pi w) and sin(2 pi w) / w in w^2, (-1)^k (2 pi)^(2k) / (2k)! and
#: (-1)^k (2 pi)^(2k+1) / (2k+1)!, correctly rounded (|w| <= 1/8: the next terms are below 1e-18)
COS_2PI_COEFFS = (1.0, -19.739208802178716, 64.9393940226683, -85.45681720669373, 60.24464137187666,
                  -26.4262567833744, 7.903536371318469, -1.714390711088672, 0.28200596845579123)
SIN_2PI_COEFFS = (6.283185307179586, -41.34170224039976, 81.60524927607506, -76.70585975306139,
                  42.058693944897655, -15.09464257682299, 3.819952584848282, -0.7181223017785006,
                  0.10422916220813984)


def _mix(z: np.ndarray) -> np.ndarray:
    z = (z ^ (z >> np.uint64(30))) * _MIX1
    z = (z ^ (z >> np.uint64(27))) * _MIX2
    return z ^ (z >> np.uint64(31))


def seed_key(seed: int | np.ndarray) -> np.ndarray:
    """Environment key(s) from integer seed(s)."""
    with np.errstate(over="ignore"):
        return _mix(np.asarray(seed, dtype=np.uint64) * _GOLDEN + _GOLDEN)


def uniform(keys: np.ndarray, step: np.ndarray, stream: int, shape: tuple[int, ...]) -> np.ndarray:
    """Uniform [0, 1) numbers of shape (B, *shape) for envs with ``keys`` (B,) at ``step`` (B,)."""
    n = int(np.prod(shape)) if shape else 1
    with np.errstate(over="ignore"):
        base = keys ^ (np.asarray(step, dtype=np.uint64) * _STEP_MUL)
        base = _mix(base ^ (np.uint64(stream) * _STREAM_MUL))
        idx = np.arange(1, n + 1, dtype=np.uint64) * _GOLDEN
        words = _mix(base[:, None] + idx[None, :])
    return ((words >> np.uint64(11)).astype(np.float64) * _INV_2_53).reshape((len(keys),) + shape)


def _horner(coeffs: tuple[float, ...], z: np.ndarray) -> np.ndarray:
    value = coeffs[-1] * z + coeffs[-2]
    for c in coeffs[-3::-1]:
        value = value * z + c
    return value


def cos_2pi(u: np.ndarray) -> np.ndarray:
    """cos(2 pi u) for u in [0, 1), within 1.5 ulp, from additions and multiplications only.

    The quarter turn q = round(4 u) is split off exactly (u is a multiple of 2^-53,
    so w = u - q / 4 in [-1/8, 1/8] is exact) and cos or sin of 2 pi w comes from
    its Taylor polynomial. Two reasons over ``np.cos(2 * np.pi * u)``: numpy's float64
    cos is the C library's scalar routine (about 11 ns per element against 1 ns for
    its SIMD log), and the numba fast path runs these same IEEE operations in the same
    order, so both are bit-identical on any machine whatever its libm. It is also
    closer to cos(2 pi u): rounding 2 pi u first costs up to ~2000 ulp near the zeros.
    """
    q = np.floor(4.0 * u + 0.5)
    w = u - 0.25 * q
    z = w * w
    c = _horner(COS_2PI_COEFFS, z)
    s = _horner(SIN_2PI_COEFFS, z) * w
    value = np.where((q == 1.0) | (q == 3.0), s, c)
    return np.where((q == 1.0) | (q == 2.0), -value, value)


def normal(keys: np.ndarray, step: np.ndarray, stream: int, shape: tuple[int, ...]) -> np.ndarray:
    """Standard normal numbers (Box-Muller on two uniform streams).

    Its uniform streams live apart from those :func:`uniform` is called with
    (offset by ``_NORMAL_STREAM_BASE``), so ``normal(.., s)`` and
    ``uniform(.., t)`` are independent for any ids s and t.
    """
    u1 = uniform(keys, step, _NORMAL_STREAM_BASE + 2 * stream, shape)
    u2 = uniform(keys, step, _NORMAL_STREAM_BASE + 2 * stream + 1, shape)
    return np.sqrt(-2.0 * np.log1p(-u1)) * cos_2pi(u2)
