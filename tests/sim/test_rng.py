"""Counter-based per-environment random numbers."""

from __future__ import annotations

import math

import numpy as np

from uchain_marl.sim import rng as crng


def test_draws_of_one_environment_do_not_depend_on_the_batch():
    keys = crng.seed_key(np.arange(10, 16))
    step = np.array([3, 3, 7, 0, 9, 3])
    batch = crng.normal(keys, step, 1, (4, 2))
    alone = crng.normal(keys[2:3], step[2:3], 1, (4, 2))
    np.testing.assert_array_equal(batch[2], alone[0])


def test_uniform_and_normal_statistics():
    keys = crng.seed_key(np.arange(2000))
    u = crng.uniform(keys, np.zeros(2000), 5, (50,))
    z = crng.normal(keys, np.zeros(2000), 5, (50,))
    assert u.min() >= 0.0 and u.max() < 1.0
    assert abs(u.mean() - 0.5) < 0.01
    assert abs(z.mean()) < 0.02
    assert abs(z.var() - 1.0) < 0.03


def test_normal_and_uniform_streams_are_independent_for_any_ids():
    """A normal stream must not share its uniforms with a uniform stream of another id
    (the core draws the measurement noise with normal(id 1) and the packet loss with
    uniform(id 2): received packets must not have a biased noise)."""
    keys = crng.seed_key(np.arange(4000))
    step = np.zeros(4000)
    for normal_id in range(1, 5):
        z = crng.normal(keys, step, normal_id, (25,)).ravel()
        for uniform_id in range(0, 10):
            u = crng.uniform(keys, step, uniform_id, (25,)).ravel()
            kept = z[u >= 0.2]
            assert abs(kept.var() - 1.0) < 0.05, (normal_id, uniform_id)
            assert abs(np.corrcoef(z**2, u)[0, 1]) < 0.03, (normal_id, uniform_id)


def test_cos_2pi_is_within_a_few_ulp_of_the_true_value_over_every_quarter_turn():
    # exact multiples of 2^-53 as the uniforms are, spread over [0, 1) plus the
    # quarter-turn boundaries (where the range reduction switches branch) and 1 - 2^-53
    draws = crng.uniform(crng.seed_key(np.arange(64)), np.zeros(64, dtype=np.uint64), 3, (500,)).ravel()
    edges = np.array([0.0, 0.125, 0.25, 0.375, 0.5, 0.625, 0.75, 0.875, 1.0 - 2.0**-53])
    u = np.concatenate([draws, edges, edges[1:-1] - 2.0**-53, edges[:-1] + 2.0**-53])
    got = crng.cos_2pi(u)
    exact = np.array([_cos_2pi_exact(x) for x in u])
    ulp = np.spacing(np.maximum(np.abs(exact), 2.0**-60))
    # 1.5 ulp measured against 50-digit values; the reference here adds up to 1 ulp of its own
    assert np.max(np.abs(got - exact) / ulp) <= 3.0
    assert np.all(np.abs(got) <= 1.0)


def _cos_2pi_exact(u: float) -> float:
    """cos(2 pi u) to better than 1e-18 absolute: exact rational reduction to the
    nearest quarter turn, then math.cos/sin of an angle at most pi / 4 computed from
    a 2-term pi (the rounding of 2 pi w is then below 1e-32 relative)."""
    from fractions import Fraction

    q = round(Fraction(u) * 4)
    w = Fraction(u) - Fraction(q, 4)
    # 2 pi w as hi + lo, with pi = PI_HI + PI_LO to about 1e-32
    pi_hi, pi_lo = 3.141592653589793, 1.2246467991473532e-16
    angle = 2 * float(w) * pi_hi
    correction = float(2 * w * Fraction(pi_hi) - Fraction(angle)) + 2 * float(w) * pi_lo
    c, s = math.cos(angle), math.sin(angle)
    cos_w, sin_w = c - s * correction, s + c * correction
    return [cos_w, -sin_w, -cos_w, sin_w][q % 4]


def test_cos_2pi_of_the_fast_path_is_bit_identical_to_numpys():
    fastpath = __import__("pytest").importorskip("uchain_marl.sim.fastpath")
    u = crng.uniform(crng.seed_key(np.arange(32)), np.zeros(32, dtype=np.uint64), 4, (256,)).ravel()
    # and the quarter turns' edges, where the kernel picks the other polynomial
    eighths = np.arange(8) / 8.0
    u = np.concatenate([u, eighths, eighths + 2.0**-53, (eighths - 2.0**-53)[1:], [1.0 - 2.0**-53]])
    kernel = np.array([fastpath._cos_2pi(x) for x in u])
    np.testing.assert_array_equal(kernel, crng.cos_2pi(u))
