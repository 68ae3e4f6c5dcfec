"""A randomly initialised learned policy, for tests that need an MLP of a given shape."""

from __future__ import annotations

import numpy as np

from uchain_marl.policies.learned import MLPPolicy
from uchain_marl.sim.observation import OBS_SIZE


def random_mlp(rng: np.random.Generator, hidden: tuple[int, ...] = (64, 64),
               name: str = "random-mlp") -> MLPPolicy:
    """Tanh hidden layers of widths ``hidden``, a linear output, random normalisation."""
    widths = (OBS_SIZE, *hidden, 1)
    layers = [
        (rng.normal(0.0, 1.0 / np.sqrt(n_in), (n_out, n_in)), rng.normal(0.0, 0.1, n_out),
         "tanh" if k < len(hidden) else "linear")
        for k, (n_in, n_out) in enumerate(zip(widths[:-1], widths[1:], strict=True))
    ]
    return MLPPolicy(layers, rng.normal(0.0, 0.5, OBS_SIZE), rng.uniform(0.2, 2.0, OBS_SIZE), name=name)
