"""A batched stable-baselines3 VecEnv over the simulation core, for training.

Parameter sharing: every relay of every chain is one VecEnv slot, so one
policy network acts for all relays. B chains of a scenario step together in
one :class:`~uchain_marl.sim.core.ChainSim` (no per-relay or per-chain Python
loop on the step path); several scenario groups (different relay pools,
radio presets or head scripts) can share one VecEnv for domain randomisation.

Slots are ordered group by group, chain by chain, relay by relay: slot
``offset_g + k * R_g + i`` is relay ``i + 1`` of chain ``k`` of group ``g``.

Numbers are those of the PettingZoo environment: chain ``k`` of group ``g``
with seed ``s`` reads the observations, rewards and dones of
``uchain_v0.parallel_env(scenario, ...)`` reset with ``seed = s`` (same
dynamics and reward weights), step for step. Seeds: ``reset()`` after
``seed(base)`` gives chain ``j`` (counted over all groups) the seed
``base + j``; its later episodes (automatic resets) get ``base + j + e * J``
for episode ``e`` and ``J`` chains in all, so every episode has its own seed.

Episodes end by truncation only (the scenario's duration): ``dones`` is true
for all relays of the chain, ``infos[slot]["terminal_observation"]`` holds the
last observation, ``infos[slot]["TimeLimit.truncated"]`` is true (SB3
bootstraps the value), and the returned observation is the new episode's
first. The first relay's info of a finished chain carries ``episode``
(team return ``r``, length ``l``, wall time ``t``) for SB3's logger, and
``chain`` with the episode's mean bottleneck, relays launched and connected
fraction.

Domain randomisation per chain at each reset: the measurement noise variance
and the packet-loss probability drawn uniformly from ``noise_var_db2`` and
``packet_loss`` ranges of the group (seeded by the chain's episode seed).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices, VecEnvStepReturn

from ..errors import UChainError
from ..sim.observation import OBS_HIGH, OBS_LOW, OBS_SIZE
from ..sim.scenario import Scenario, load_scenario
from .batch import ChainBatch
from .reward import RewardWeights, reward_weights

#: random stream (with the episode seed) of the domain randomisation draws
_DOMAIN_STREAM = 13


@dataclass
class ChainGroup:
    """B chains of one scenario inside the VecEnv.

    ``noise_var_db2`` / ``packet_loss``: None keeps the preset's value, a
    (low, high) pair draws one value per chain and episode.
    """

    scenario: str | dict | Scenario
    n_envs: int = 64
    noise_var_db2: tuple[float, float] | None = None
    packet_loss: tuple[float, float] | None = None
    overrides: dict = field(default_factory=dict)


class _Group(ChainBatch):
    """Runtime state of one ChainGroup: its chains, plus the domain randomisation."""

    def __init__(self, spec: ChainGroup, dynamics: str | None, weights: RewardWeights, offset_env: int):
        scn = load_scenario(spec.scenario)
        if spec.overrides:
            scn = scn.with_overrides(**spec.overrides)
        if scn.relays < 1:
            raise UChainError(f"{scn.name}: a training scenario needs at least one relay")
        for name, rng in (("noise_var_db2", spec.noise_var_db2), ("packet_loss", spec.packet_loss)):
            if rng is not None and (len(rng) != 2 or not 0 <= rng[0] <= rng[1]):
                raise UChainError(f"{name}: expected a range [low, high] with 0 <= low <= high, "
                                  f"got {rng!r}")
        if spec.packet_loss is not None and spec.packet_loss[1] > 1:
            raise UChainError(f"packet_loss: probabilities must be <= 1, got {spec.packet_loss!r}")
        super().__init__(scn, spec.n_envs, weights, dynamics=dynamics)
        self.spec = spec
        self.offset_env = offset_env
        self.t_start = np.zeros(self.n_envs)

    def reset(self, seeds: np.ndarray, mask: np.ndarray | None = None) -> None:
        mask = np.ones(self.n_envs, dtype=bool) if mask is None else mask
        sim = self.sim
        for name, value_range in (("noise_var_db2", self.spec.noise_var_db2),
                                  ("packet_loss", self.spec.packet_loss)):
            default = getattr(sim.params, name)
            draws = np.full(self.n_envs, default)
            if value_range is not None:
                for k in np.flatnonzero(mask):
                    draws[k] = np.random.default_rng([int(seeds[k]), _DOMAIN_STREAM]).uniform(*value_range)
            setattr(sim, name, np.where(mask, draws, getattr(sim, name)))
        super().reset(seeds, mask)
        self.t_start[mask] = time.time()


class UChainVecEnv(VecEnv):
    """SB3 VecEnv: every relay of ``groups`` chains is one slot (see module docstring).

    Arguments: ``groups`` (ChainGroup list, or one scenario name/dict/Scenario
    with ``n_envs``), ``dynamics`` (default ``centerline``, the training mode),
    ``reward`` (RewardWeights or dict), ``seed`` (the base seed of the first
    reset when ``seed()`` was not called).
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        groups: Sequence[ChainGroup] | str | dict | Scenario = "paper-explore",
        n_envs: int = 64,
        dynamics: str | None = "centerline",
        reward: RewardWeights | dict | None = None,
        seed: int = 0,
    ):
        if not isinstance(groups, Sequence) or isinstance(groups, str):
            groups = [ChainGroup(groups, n_envs)]
        if not groups:
            raise UChainError("UChainVecEnv: needs at least one group")
        self.reward_weights = reward_weights(reward)
        self.groups: list[_Group] = []
        offset_env = 0
        for spec in groups:
            group = _Group(spec, dynamics, self.reward_weights, offset_env)
            self.groups.append(group)
            offset_env += group.n_envs
        self.n_chains = offset_env
        #: slots of group g: slot_offsets[g] .. slot_offsets[g + 1] - 1
        self.slot_offsets = np.cumsum([0] + [g.n_envs * g.n_relays for g in self.groups])
        self.base_seed = int(seed)
        self.render_mode = None
        obs_space = spaces.Box(OBS_LOW, OBS_HIGH, (OBS_SIZE,), np.float32)
        act_space = spaces.Box(-1.0, 1.0, (1,), np.float32)
        super().__init__(int(self.slot_offsets[-1]), obs_space, act_space)
        self._actions: np.ndarray | None = None

    # ---------------------------------------------------------------- seeds
    def _episode_seeds(self, group: _Group) -> np.ndarray:
        return group.episode_seeds(self.base_seed, group.offset_env, self.n_chains)

    def reset(self) -> np.ndarray:
        if self._seeds[0] is not None:
            self.base_seed = int(self._seeds[0])
        self._reset_seeds()
        self._reset_options()
        for group in self.groups:
            group.episode[:] = 0
            group.reset(self._episode_seeds(group))
        return self._observations()

    def _observations(self) -> np.ndarray:
        return np.concatenate([g.sim.observations().reshape(-1, OBS_SIZE) for g in self.groups])

    # ----------------------------------------------------------------- step
    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self) -> VecEnvStepReturn:
        if self._actions is None:
            raise UChainError("step_wait() without step_async()")
        actions = self._actions.reshape(self.num_envs).astype(float)
        self._actions = None
        obs_parts, rewards, dones, infos = [], [], [], [{} for _ in range(self.num_envs)]
        for g, group in enumerate(self.groups):
            lo, hi = self.slot_offsets[g], self.slot_offsets[g + 1]
            obs, reward, done = self._step_group(group, actions[lo:hi], infos, lo)
            obs_parts.append(obs)
            rewards.append(reward)
            dones.append(done)
        return (np.concatenate(obs_parts), np.concatenate(rewards).astype(np.float32),
                np.concatenate(dones), infos)

    def _step_group(self, group: _Group, flat_action: np.ndarray, infos: list[dict], lo: int):
        sim = group.sim
        b, r = group.n_envs, group.n_relays
        out = group.step(flat_action.reshape(b, r))
        obs = sim.observations().reshape(b * r, OBS_SIZE)
        done_env = out.truncated
        if done_env.any():
            now = time.time()
            for k in np.flatnonzero(done_env):
                for i in range(r):
                    slot = lo + k * r + i
                    infos[slot]["terminal_observation"] = obs[k * r + i].copy()
                    infos[slot]["TimeLimit.truncated"] = True
                steps = int(group.steps[k])
                infos[lo + k * r]["episode"] = {
                    "r": float(group.ret[k]), "l": steps, "t": float(now - group.t_start[k])}
                infos[lo + k * r]["chain"] = {
                    "scenario": group.scenario.name,
                    "seed": int(group.seeds[k]),
                    "bottleneck_db": float(group.bottleneck_sum[k] / steps),
                    "relays_launched": int(sim.launches[k]),
                    "connected_fraction": float(group.connected_sum[k] / steps),
                }
            group.episode += done_env
            group.reset(self._episode_seeds(group), done_env)
            obs = sim.observations().reshape(b * r, OBS_SIZE)
        return obs, np.broadcast_to(out.rewards, (b, r)).reshape(-1), np.repeat(done_env, r)

    # ------------------------------------------------------- SB3 plumbing
    def close(self) -> None:
        """Nothing to release: the chains live in this process."""

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        return [getattr(self, attr_name) for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        setattr(self, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices: VecEnvIndices = None,
                   **method_kwargs) -> list[Any]:
        method = getattr(self, method_name)
        return [method(*method_args, **method_kwargs) for _ in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]

    def get_images(self) -> Sequence[np.ndarray | None]:
        return [None for _ in range(self.num_envs)]


def supersuit_vec_env(parallel_env: Any, n_copies: int = 1) -> VecEnv:
    """The PettingZoo route into SB3: ``n_copies`` of ``parallel_env`` through SuperSuit.

    ``pettingzoo_env_to_vec_env_v1`` + ``concat_vec_envs_v1(...,
    base_class="stable_baselines3")``, with SuperSuit 3.11's broken ``seed``
    fixed: its SB3 wrapper forwards ``seed`` to a ConcatVecEnv that has none,
    so SB3's ``PPO(..., seed=s)`` raises AttributeError; here ``seed(s)``
    resets copy ``c`` with seed ``s + c`` (ConcatVecEnv's own convention) and
    the environments continue their seed sequence from there. No
    ``black_death`` wrapper is needed (it miscounts joining agents in 3.11):
    every relay is an agent for the whole episode, those on the ground read
    ``active = 0``, so agents never join or leave mid-episode.
    """
    import supersuit as ss
    from supersuit.vector.sb3_vector_wrapper import SB3VecEnvWrapper

    class SeedableSB3VecEnvWrapper(SB3VecEnvWrapper):
        def seed(self, seed: int | None = None) -> list[int | None]:
            if seed is None:
                return [None] * self.num_envs
            self.venv.reset(seed=int(seed))
            return [int(seed) + k for k in range(self.num_envs)]

    markov = ss.pettingzoo_env_to_vec_env_v1(parallel_env)
    concat = ss.concat_vec_envs_v1(markov, n_copies, num_cpus=0, base_class="gymnasium")
    return SeedableSB3VecEnvWrapper(concat)
