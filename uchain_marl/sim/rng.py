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


def normal(keys: np.ndarray, step: np.ndarray, stream: int, shape: tuple[int, ...]) -> np.ndarray:
    """Standard normal numbers (Box-Muller on two uniform streams).

    Its uniform streams live apart from those :func:`uniform` is called with
    (offset by ``_NORMAL_STREAM_BASE``), so ``normal(.., s)`` and
    ``uniform(.., t)`` are independent for any ids s and t.
    """
    u1 = uniform(keys, step, _NORMAL_STREAM_BASE + 2 * stream, shape)
    u2 = uniform(keys, step, _NORMAL_STREAM_BASE + 2 * stream + 1, shape)
    return np.sqrt(-2.0 * np.log1p(-u1)) * np.cos(2.0 * np.pi * u2)
