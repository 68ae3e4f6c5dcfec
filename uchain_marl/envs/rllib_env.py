"""RLlib on uchain_v0: PPO on RLlib's new API stack, one policy shared by every relay.

Usage::

    from uchain_marl.envs.rllib_env import shared_policy_ppo
    algo = shared_policy_ppo({"scenario": "paper-explore"}).build_algo()
    for _ in range(100):
        result = algo.train()

The environment is ``uchain_v0.parallel_env(**env_config)`` behind RLlib's
``ParallelPettingZooEnv``, registered under ``ENV_NAME``; every relay maps to
the one module ``POLICY_ID`` (parameter sharing: relays on the ground act
too, their actions are ignored and they observe ``active = 0``). The config
is RLlib's ``PPOConfig`` with the new API stack (RLModule + Learner, its
default), so everything else (``.env_runners(...)``, ``.training(...)``,
``.learners(...)``) is set on it the usual way. Needs ``pip install -e '.[ray]'``.
"""

from __future__ import annotations

from typing import Any

#: the name the environment is registered under in RLlib (Tune's registry)
ENV_NAME = "uchain_v0"
#: the module every relay shares
POLICY_ID = "relay"


def make_rllib_env(env_config: dict[str, Any]):
    """uchain_v0 with ``env_config`` as its arguments, as an RLlib MultiAgentEnv."""
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv

    from . import uchain_v0

    return ParallelPettingZooEnv(uchain_v0.parallel_env(**dict(env_config)))


def shared_policy_ppo(env_config: dict[str, Any] | None = None):
    """A PPOConfig on uchain_v0 (arguments ``env_config``) with one module for all relays."""
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec
    from ray.tune.registry import register_env

    register_env(ENV_NAME, make_rllib_env)
    return (
        PPOConfig()
        .environment(ENV_NAME, env_config=dict(env_config or {}))
        .multi_agent(policies={POLICY_ID}, policy_mapping_fn=lambda agent_id, *args, **kwargs: POLICY_ID)
        .rl_module(rl_module_spec=MultiRLModuleSpec(rl_module_specs={POLICY_ID: RLModuleSpec()}))
    )
