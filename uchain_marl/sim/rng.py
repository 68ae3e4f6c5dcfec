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
#: fdlibm's (e_log.c) coefficients of log(1 + f) = 2 s + s R(s^2), s = f / (2 + f), and ln 2 split
#: in a head whose multiples by an exponent are exact and a tail
LN_COEFFS = (6.666666666666735130e-01, 3.999999999940941908e-01, 2.857142874366239149e-01,
             2.222219843214978396e-01, 1.818357216161805012e-01, 1.531383769920937332e-01,
             1.479819860511658591e-01)
LN2_HI, LN2_LO = 6.93147180369123816490e-01, 1.90821492927058770002e-10
#: fdlibm's (e_log10.c) 1 / ln 10 and log10(2) split the same way
INV_LN10 = 4.34294481903251816668e-01
LOG10_2_HI, LOG10_2_LO = 3.01029995663611771306e-01, 3.69423907715893078616e-13
#: the mantissa's reduction bound: m in [sqrt(1/2), sqrt(2))
SQRT_HALF = 0.7071067811865476
#: the smallest and largest positive normal float64
_NORMAL_MIN, _NORMAL_MAX = np.finfo(np.float64).tiny, np.finfo(np.float64).max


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


def _reduced_log(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """x = (1 + f) 2^k with 1 + f in [sqrt(1/2), sqrt(2)): fdlibm's reduction and polynomial,
    the same IEEE operations as the fast path's (fastpath._log_terms). Returns k (as a
    float), f, f^2 / 2 and s (f^2 / 2 + R(s^2)), from which log(1 + f) = f - (f^2 / 2 - that)."""
    m, e = np.frexp(x)  # exact: m in [0.5, 1)
    low = m < SQRT_HALF
    m = np.where(low, 2.0 * m, m)
    k = (e - low).astype(np.float64)
    f = m - 1.0  # exact (Sterbenz)
    s = f / (2.0 + f)
    z = s * s
    w = z * z
    lg1, lg2, lg3, lg4, lg5, lg6, lg7 = LN_COEFFS
    r = z * (lg1 + w * (lg3 + w * (lg5 + w * lg7))) + w * (lg2 + w * (lg4 + w * lg6))
    half_f2 = 0.5 * f * f
    return k, f, half_f2, s * (half_f2 + r)


def _special(x: np.ndarray) -> np.ndarray:
    """Where x is not a positive normal float64 (zero, subnormal, negative, inf, nan)."""
    return ~((x >= _NORMAL_MIN) & (x <= _NORMAL_MAX))


def ln(x: np.ndarray | float) -> np.ndarray:
    """The natural logarithm within 1 ulp, from additions, multiplications and one division.

    fdlibm's algorithm (the C library's log before glibc 2.28). The reason over ``np.log``
    is the one of cos_2pi: numpy's float64 logarithms are the C library's scalar routines
    on some machines and its own SIMD ones (SVML on AVX-512) on others, which round
    differently on some inputs and cost 12-18 ns per element on an AVX2 machine against
    about 3 for this one in the numba fast path, which runs the same IEEE operations in
    the same order (bit-identical on any machine). Zero, subnormal, negative, infinite
    and nan inputs go to ``np.log`` (the fast path's to the C library's ``log``: the same
    special values; a subnormal could differ by an ulp where numpy has its own).
    """
    x = np.asarray(x, dtype=np.float64)
    return _with_specials(x, _ln_of_normal, np.log)


def _ln_of_normal(x: np.ndarray) -> np.ndarray:
    k, f, half_f2, s_r = _reduced_log(x)
    return k * LN2_HI - ((half_f2 - (s_r + k * LN2_LO)) - f)


def _log10_of_normal(x: np.ndarray) -> np.ndarray:
    k, f, half_f2, s_r = _reduced_log(x)
    return (k * LOG10_2_LO + INV_LN10 * (f - (half_f2 - s_r))) + k * LOG10_2_HI


def _with_specials(x: np.ndarray, of_normal, numpy_log) -> np.ndarray:
    """of_normal(x), with numpy_log's value where x is special (computed only if one is:
    the C library's log of every element is what these functions save)."""
    special = _special(x)
    if not special.any():
        return of_normal(x)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        return np.where(special, numpy_log(x), of_normal(x))


def log10(x: np.ndarray | float) -> np.ndarray:
    """log10 within 2 ulp (fdlibm's e_log10.c on ln's reduction), bit-identical to the
    fast path's; the same special inputs go to ``np.log10``."""
    x = np.asarray(x, dtype=np.float64)
    return _with_specials(x, _log10_of_normal, np.log10)


def normal(keys: np.ndarray, step: np.ndarray, stream: int, shape: tuple[int, ...]) -> np.ndarray:
    """Standard normal numbers (Box-Muller on two uniform streams).

    Its uniform streams live apart from those :func:`uniform` is called with
    (offset by ``_NORMAL_STREAM_BASE``), so ``normal(.., s)`` and
    ``uniform(.., t)`` are independent for any ids s and t.
    """
    u1 = uniform(keys, step, _NORMAL_STREAM_BASE + 2 * stream, shape)
    u2 = uniform(keys, step, _NORMAL_STREAM_BASE + 2 * stream + 1, shape)
    return np.sqrt(-2.0 * ln(1.0 - u1)) * cos_2pi(u2)  # 1 - u1: exact (u1 is a multiple of 2^-53)
