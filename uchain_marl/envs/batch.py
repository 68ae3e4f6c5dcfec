"""B chains of one scenario stepped together: the episode and reward rules of every adapter.

:class:`ChainBatch` owns one :class:`~uchain_marl.sim.core.ChainSim` of B
environments and applies, in one place, what an environment step means:
the team reward and its optional per-relay terms (reward.py), the previous
actions the oscillation term compares against, truncation after
``max_cycles`` steps (no termination), the per-episode seeds and the running
episode statistics. The PettingZoo environment (B = 1), the SB3 VecEnv and
the TorchRL environment all step through it, so the same seed and actions
give the same numbers through each of them.
"""

from __future__ import annotations

import difflib
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import UChainError
from ..sim.common import FLYING, StepResult
from ..sim.core import ChainSim
from ..sim.scenario import SCENARIO_KEYS, Scenario, load_scenario
from .reward import RewardWeights, link_imbalance_db, relay_rewards, relay_settled, team_reward


def scenario_with_overrides(scenario: str | dict | Scenario, overrides: dict[str, Any],
                            owner: str) -> Scenario:
    """The scenario with scenario-key ``overrides``; an unknown key is an error naming ``owner``."""
    unknown = set(overrides) - SCENARIO_KEYS
    if unknown:
        key = sorted(unknown)[0]
        close = difflib.get_close_matches(key, sorted(SCENARIO_KEYS), n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise UChainError(f"{owner}: unknown argument {key!r}{hint}")
    scn = load_scenario(scenario)
    return scn.with_overrides(**overrides) if overrides else scn


@dataclass
class BatchStep:
    """What one step of a ChainBatch produced (arrays over the B chains)."""

    #: the core's step result (true links, bottleneck, connectivity)
    result: StepResult
    #: team reward, (B,)
    team: np.ndarray
    #: per-relay rewards, (B, R) with the per-relay terms on, else (B, 1) (the team reward)
    rewards: np.ndarray
    #: the episode reached max_cycles this step, (B,)
    truncated: np.ndarray


class ChainBatch:
    """B chains of ``scenario`` with the environments' episode and reward rules.

    ``max_cycles``: steps per episode (default: the scenario's duration).
    ``dynamics``, ``base_signal``, ``backend``: the core's (ChainSim).
    """

    def __init__(
        self,
        scenario: Scenario,
        n_envs: int,
        weights: RewardWeights,
        dynamics: str | None = None,
        base_signal: str = "filtered",
        backend: str = "auto",
        max_cycles: int | None = None,
    ):
        if n_envs < 1:
            raise UChainError(f"n_envs: must be >= 1, got {n_envs}")
        self.scenario = scenario
        self.weights = weights
        self.sim = ChainSim(scenario, n_envs, dynamics=dynamics, base_signal=base_signal, backend=backend)
        self.n_envs = n_envs
        self.n_relays = scenario.relays
        self.max_cycles = int(max_cycles) if max_cycles is not None else scenario.n_steps
        if self.max_cycles < 1:
            raise UChainError(f"max_cycles: must be >= 1, got {max_cycles}")
        b, r = n_envs, self.n_relays
        self.steps = np.zeros(b, dtype=np.int64)
        #: the index of each chain's current episode since the base seed was set (episode_seeds)
        self.episode = np.zeros(b, dtype=np.int64)
        self.seeds = np.zeros(b, dtype=np.int64)
        self.prev_action = np.zeros((b, r))
        self.ret = np.zeros(b)
        self.bottleneck_sum = np.zeros(b)
        self.connected_sum = np.zeros(b)

    def episode_seeds(self, base_seed: int, offset: int = 0, n_chains: int | None = None) -> np.ndarray:
        """Seeds (B,) of the chains' current episodes: chain ``j`` (``offset + k`` counted
        over ``n_chains`` chains in all) gets ``base_seed + j + episode * n_chains``."""
        n_chains = self.n_envs if n_chains is None else n_chains
        return base_seed + offset + np.arange(self.n_envs) + self.episode * n_chains

    def reset(self, seeds: np.ndarray, mask: np.ndarray | None = None) -> None:
        """Start a new episode with ``seeds`` (B,) in every chain, or in those of ``mask``."""
        mask = np.ones(self.n_envs, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
        self.seeds = np.where(mask, seeds, self.seeds)
        self.sim.reset(seeds, mask)
        self.steps[mask] = 0
        self.prev_action[mask] = 0.0
        self.ret[mask] = 0.0
        self.bottleneck_sum[mask] = 0.0
        self.connected_sum[mask] = 0.0

    def step(self, action: np.ndarray) -> BatchStep:
        """Advance every chain one step with the relays' actions (B, R)."""
        sim = self.sim
        result = sim.step(action)
        self.steps += 1
        flying = sim.status == FLYING
        team, self.prev_action = team_reward(self.weights, sim.params, flying, action, self.prev_action,
                                             result.bottleneck_db, result.connected)
        imbalance = (link_imbalance_db(result.link_true_db, sim.neighbours, flying)
                     if self.weights.per_relay else None)
        settled = relay_settled(sim.settled_s, sim.params) if self.weights.settled_motion > 0 else None
        rewards = relay_rewards(self.weights, team, imbalance, action, flying, settled)
        self.ret += team
        self.bottleneck_sum += result.bottleneck_db
        self.connected_sum += result.connected
        return BatchStep(result, team, rewards, self.steps >= self.max_cycles)
