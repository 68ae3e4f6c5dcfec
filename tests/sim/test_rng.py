"""Counter-based per-environment random numbers."""

from __future__ import annotations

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
