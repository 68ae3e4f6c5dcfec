"""One batched Policy interface for every positioning policy.

A policy maps relay observations (..., OBS_SIZE) to forward-speed actions
(...,) in [-1, 1] (fraction of the top speed; positive = toward the head). It
sees only what a relay knows (see ``uchain_marl.sim.observation``). Stateful
policies keep per-relay state in arrays shaped like the batch and clear it in
``reset``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np

from ..errors import UChainError
from ..sim.radio import RadioParams


class PolicyError(UChainError):
    """Unknown policy name or unusable policy file."""


class Policy(ABC):
    """Batched relay policy."""

    #: registry name
    name: str = "policy"
    #: what the base uses for the take-off rule: "filtered" (Kalman) or "raw"
    base_signal: str = "filtered"

    def bind(self, params: RadioParams) -> Policy:
        """Give the policy the preset it flies under (thresholds, speeds, rates)."""
        self.params = params
        return self

    def reset(  # noqa: B027 - stateless policies have nothing to forget
        self, batch_shape: tuple[int, ...] | None = None, mask: np.ndarray | None = None
    ) -> None:
        """Forget internal state (all relays, or those where ``mask`` is true)."""

    @abstractmethod
    def act(self, obs: np.ndarray) -> np.ndarray:
        """Actions (...,) in [-1, 1] for observations (..., OBS_SIZE)."""

    def describe(self) -> dict:
        """JSON-able description (name and settings)."""
        return {"name": self.name}
