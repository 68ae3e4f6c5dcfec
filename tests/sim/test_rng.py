"""Counter-based per-environment random numbers."""

from __future__ import annotations

import math

import numpy as np

from uchain_marl.sim import fastpath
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
    u = crng.uniform(crng.seed_key(np.arange(32)), np.zeros(32, dtype=np.uint64), 4, (256,)).ravel()
    # and the quarter turns' edges, where the kernel picks the other polynomial
    eighths = np.arange(8) / 8.0
    u = np.concatenate([u, eighths, eighths + 2.0**-53, (eighths - 2.0**-53)[1:], [1.0 - 2.0**-53]])
    kernel = np.array([fastpath._cos_2pi(x) for x in u])
    np.testing.assert_array_equal(kernel, crng.cos_2pi(u))


def _log_inputs() -> np.ndarray:
    """Positive normal floats for the logarithms: Box-Muller's 1 - u1 (multiples of 2^-53 in
    (0, 1]), values spread over the whole exponent range, RSSI distance ratios, and the
    reduction's edges (powers of two, sqrt(1/2) and its neighbours, 1 and its neighbours)."""
    rng = np.random.default_rng(3)
    u1 = crng.uniform(crng.seed_key(np.arange(8)), np.zeros(8, dtype=np.uint64), 5, (100,)).ravel()
    one_minus_u1 = 1.0 - u1
    spread = np.exp(rng.uniform(np.log(1e-300), np.log(1e300), 400))
    ratios = rng.uniform(1.0, 5000.0, 300)
    edges = np.array([crng.SQRT_HALF, 2 * crng.SQRT_HALF, 1.0, 2.0**-53, 2.0**-1022, 2.0**1000, 10.0, 100.0,
                      1e-3])
    return np.concatenate([one_minus_u1, spread, ratios, edges, np.nextafter(edges, 0),
                           np.nextafter(edges, 3)])


def _ulp_error(got: np.ndarray, x: np.ndarray, base10: bool) -> np.ndarray:
    """|got - log(x)| in ulp of the result, against 40-digit decimal logarithms."""
    from decimal import Decimal, localcontext

    with localcontext() as ctx:
        ctx.prec = 40
        exact = [Decimal(float(v)).log10() if base10 else Decimal(float(v)).ln() for v in x]
        err = [abs(Decimal(float(g)) - e) for g, e in zip(got, exact, strict=True)]
    ulp = np.spacing(np.maximum(np.abs(got), 2.0**-1000))
    return np.array([float(e) for e in err]) / ulp


def test_ln_and_log10_are_within_an_ulp_or_two_of_the_true_value():
    x = _log_inputs()
    # fdlibm's bounds: log below 1 ulp, log10 from it below 2
    assert np.max(_ulp_error(crng.ln(x), x, base10=False)) < 1.0
    assert np.max(_ulp_error(crng.log10(x), x, base10=True)) < 2.0
    # and they agree with the C library's (or numpy's SIMD) logarithms to an ulp or two
    np.testing.assert_allclose(crng.ln(x), np.log(x), rtol=5e-16, atol=0)
    np.testing.assert_allclose(crng.log10(x), np.log10(x), rtol=5e-16, atol=0)


def test_ln_and_log10_of_special_inputs_are_numpys():
    special = np.array([0.0, -0.0, -1.0, -np.inf, np.inf, np.nan, 5e-324, 1e-310])
    with np.errstate(divide="ignore", invalid="ignore"):
        np.testing.assert_array_equal(crng.ln(special), np.log(special))
        np.testing.assert_array_equal(crng.log10(special), np.log10(special))


def test_log10_of_the_fast_path_is_bit_identical_to_numpys():
    x = np.concatenate([_log_inputs(), [0.0, -0.0, -2.5, -np.inf, np.inf, np.nan, 1e-310, 5e-324]])
    with np.errstate(divide="ignore", invalid="ignore"):
        got = x.copy()
        fastpath.log10_into(got, np.empty_like(got))
        want = crng.log10(x)
        # bits, where the value is a number (a nan's sign and payload are the C library's)
        np.testing.assert_array_equal(np.isnan(got), np.isnan(want))
        number = ~np.isnan(want)
        np.testing.assert_array_equal(got[number].view(np.uint64), want[number].view(np.uint64))


def test_normals_of_the_fast_path_are_bit_identical_to_numpys():
    """normals_into (rng.ln's logarithm and Box-Muller on SIMD lanes) is rng.normal's formula."""
    rng = np.random.default_rng(3)
    # uniforms as rng.uniform makes them: multiples of 2^-53 in [0, 1)
    u1, u2 = (rng.integers(0, 1 << 53, 4099).astype(np.float64) * 2.0**-53 for _ in range(2))
    u1[:2] = 0.0, 1.0 - 2.0**-53  # the ends: ln(1) and ln(2^-53)
    got_ln, got = 1.0 - u1, u2.copy()
    fastpath.normals_into(got_ln, got, np.empty_like(got))
    want = np.sqrt(-2.0 * crng.ln(1.0 - u1)) * crng.cos_2pi(u2)
    np.testing.assert_array_equal(got.view(np.uint64), want.view(np.uint64))
