"""A batched TorchRL environment over the simulation core: B chains in one ChainSim.

Usage::

    from uchain_marl.envs.torchrl_env import UChainTorchRLEnv
    env = UChainTorchRLEnv(scenario="paper-explore", num_envs=1024)
    rollout = env.rollout(100)  # random actions

``batch_size`` is ``[num_envs]``; the relays are one agent group, ``agents``,
with TorchRL's multi-agent layout (the one of its VMAS environment):

* ``("agents", "observation")``: (N, R, OBS_SIZE) float32, the observation
  of uchain_v0's relays (``uchain_marl.sim.observation.OBS_FIELDS``);
* ``("agents", "action")``: (N, R, 1) float32 in [-1, 1], the forward-speed
  command as a fraction of the top speed;
* ``("agents", "reward")``: (N, R, 1), the team reward (or the per-relay
  reward when a per-relay term of the reward weights is on);
* ``("agents", "info", key)``: (N, R) float32 for every key of
  ``uchain_marl.envs.state.INFO_KEYS`` (links a relay does not hold read +inf);
* ``"state"``: (N, S) float32, the global state for centralised critics
  (``uchain_marl.envs.state.state_fields``);
* ``done``, ``terminated``, ``truncated``: (N, 1) bool, and the same per agent
  under ``agents`` (N, R, 1); episodes end by truncation after
  ``max_cycles`` steps only, so ``terminated`` is always false.

Resets: ``reset()`` restarts every chain, a ``_reset`` mask (root or per
agent) only the chains it marks, which is what TorchRL's auto-reset and its
collectors send. Seeds follow the SB3 VecEnv's rule: after
``set_seed(base)``, chain ``k`` runs its episode ``e`` with seed
``base + k + e * N``, so chain ``k``'s first episode is uchain_v0's
``reset(seed=base + k)`` step for step (same observations, rewards, infos).

The episode and reward rules are those of every adapter (``envs.batch.
ChainBatch``). On ``device="cpu"`` the observations, dones and state are
views of the arrays the core computes each step (``torch.from_numpy``); the
rewards and the infos, float64 in the core, are cast to float32 once (the
infos into one array, each key a view of it). Another device gets one
transfer per array and step.

Arguments: those of ``uchain_v0.parallel_env`` but rendering and traces
(``scenario``, ``dynamics``, ``base_signal``, ``reward``, ``max_cycles``,
``backend``, scenario keys as overrides), plus ``num_envs`` and ``device``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from ..sim.observation import OBS_HIGH, OBS_LOW, OBS_SIZE
from ..sim.scenario import Scenario
from .batch import ChainBatch, scenario_with_overrides
from .reward import RewardWeights, reward_weights
from .state import INFO_KEYS, global_state, relay_info_array, state_fields

#: the agent group of the relays
GROUP = "agents"
#: the done entries (all false but at the time limit: truncation only)
DONE_KEYS = ("done", "terminated", "truncated")


class UChainTorchRLEnv(EnvBase):
    """``num_envs`` relay chains of ``scenario`` as one batched TorchRL environment (module docstring)."""

    batch_locked = True

    def __init__(
        self,
        scenario: str | dict | Scenario = "paper-explore",
        num_envs: int = 1,
        device: str | torch.device = "cpu",
        dynamics: str | None = None,
        base_signal: str = "filtered",
        reward: RewardWeights | dict | None = None,
        max_cycles: int | None = None,
        backend: str = "auto",
        **overrides: Any,
    ):
        scn = scenario_with_overrides(scenario, overrides, "UChainTorchRLEnv")
        self.chains = ChainBatch(scn, int(num_envs), reward_weights(reward), dynamics=dynamics,
                                 base_signal=base_signal, backend=backend, max_cycles=max_cycles)
        super().__init__(device=device, batch_size=torch.Size([self.chains.n_envs]))
        self.scenario = scn
        self.n_relays = scn.relays
        self.agent_names = [f"relay_{i + 1}" for i in range(scn.relays)]
        self.group_map = {GROUP: self.agent_names}
        self._set_seed(None)
        self._make_specs()

    # ---------------------------------------------------------------- specs
    def _make_specs(self) -> None:
        n, r = self.chains.n_envs, self.n_relays
        dev = self.device
        per_agent = (n, r)
        action = Bounded(-1.0, 1.0, (*per_agent, 1), dtype=torch.float32, device=dev)
        self.full_action_spec = Composite({GROUP: Composite({"action": action}, shape=per_agent)}, shape=(n,))
        info = Composite({key: Unbounded(per_agent, dtype=torch.float32, device=dev) for key in INFO_KEYS},
                         shape=per_agent)
        observation = Bounded(OBS_LOW, OBS_HIGH, (*per_agent, OBS_SIZE), dtype=torch.float32, device=dev)
        self.full_observation_spec = Composite(
            {GROUP: Composite({"observation": observation, "info": info}, shape=per_agent),
             "state": Bounded(OBS_LOW, OBS_HIGH, (n, len(state_fields(r))), dtype=torch.float32, device=dev)},
            shape=(n,))
        self.full_reward_spec = Composite(
            {GROUP: Composite({"reward": Unbounded((*per_agent, 1), dtype=torch.float32, device=dev)},
                              shape=per_agent)},
            shape=(n,))

        def done_entries(shape: tuple[int, ...]) -> dict[str, Categorical]:
            return {key: Categorical(2, (*shape, 1), dtype=torch.bool, device=dev) for key in DONE_KEYS}

        self.full_done_spec = Composite(
            {**done_entries((n,)), GROUP: Composite(done_entries(per_agent), shape=per_agent)}, shape=(n,))

    # ---------------------------------------------------------------- seeds
    def _set_seed(self, seed: int | None) -> None:
        """The base seed of the next episodes (chain k's episode e: base + k + e * N)."""
        self.base_seed = self.scenario.seed if seed is None else int(seed)
        self.chains.episode[:] = -1  # the next reset starts episode 0 of every chain

    # ---------------------------------------------------------------- reset / step
    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs: Any) -> TensorDictBase:
        mask = self._reset_mask(tensordict)
        chains = self.chains
        chains.episode[mask] += 1
        chains.reset(chains.episode_seeds(self.base_seed), mask)
        links = chains.sim.link_true_db()
        return self._output(links, np.nanmax(links, axis=1), np.zeros(chains.n_envs, dtype=bool), None)

    def _reset_mask(self, tensordict: TensorDictBase | None) -> np.ndarray:
        """The chains to reset (N,) from the root or per-agent ``_reset`` entries (all without)."""
        n = self.chains.n_envs
        if tensordict is None:
            return np.ones(n, dtype=bool)
        mask, found = np.zeros(n, dtype=bool), False
        for key in ("_reset", (GROUP, "_reset")):
            value = tensordict.get(key, None)
            if value is not None:
                found = True
                mask |= value.reshape(n, -1).any(dim=1).cpu().numpy()
        return mask if found else np.ones(n, dtype=bool)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get((GROUP, "action")).detach().cpu().numpy().reshape(self.chains.n_envs, -1)
        out = self.chains.step(action)
        return self._output(out.result.link_true_db, out.result.bottleneck_db, out.truncated, out.rewards)

    def _output(self, links: np.ndarray, bottleneck_db: np.ndarray, truncated: np.ndarray,
                rewards: np.ndarray | None) -> TensorDictBase:
        """The step's (or reset's, ``rewards`` None) tensordict from the core's arrays."""
        chains = self.chains
        n, r = chains.n_envs, self.n_relays
        sim = chains.sim
        dev = self.device

        def tensor(array: np.ndarray) -> torch.Tensor:
            return torch.from_numpy(np.ascontiguousarray(array)).to(dev)

        done = tensor(truncated.reshape(n, 1))
        not_done = torch.zeros_like(done)
        done_per_agent = done.unsqueeze(1).expand(n, r, 1)
        # one float32 array for all keys, each key a view of it
        stacked = tensor(relay_info_array(sim, links, bottleneck_db, np.float32))
        info = TensorDict(dict(zip(INFO_KEYS, stacked.unbind(-1), strict=True)), batch_size=(n, r),
                          device=dev)
        group = {"observation": tensor(sim.observations()), "info": info,
                 "done": done_per_agent, "terminated": torch.zeros_like(done_per_agent),
                 "truncated": done_per_agent}
        if rewards is not None:
            group["reward"] = tensor(np.broadcast_to(rewards, (n, r)).astype(np.float32)[..., None])
        return TensorDict(
            {GROUP: TensorDict(group, batch_size=(n, r), device=dev),
             "state": tensor(global_state(sim, links)),
             "done": done, "terminated": not_done, "truncated": done},
            batch_size=(n,), device=dev)
