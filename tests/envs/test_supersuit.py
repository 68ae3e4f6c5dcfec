"""The PettingZoo environment trains through SuperSuit into SB3 (with the seed workaround)."""

from __future__ import annotations

import numpy as np

from uchain_marl.envs import uchain_v0
from uchain_marl.envs.vec_env import supersuit_vec_env

#: short episodes: the test crosses episode boundaries quickly
DURATION_S = 4.0


def _venv(copies: int = 2):
    env = uchain_v0.parallel_env(scenario="paper-b", dynamics="centerline", record_trace=False,
                                 duration_s=DURATION_S)
    return supersuit_vec_env(env, copies)


def test_ppo_trains_through_supersuit_with_a_seed():
    import torch
    from stable_baselines3 import PPO

    torch.set_num_threads(1)  # as uchain train does: small networks, a busy CPU
    venv = _venv()
    assert venv.num_envs == 2 * 4  # copies x relays
    model = PPO("MlpPolicy", venv, n_steps=32, batch_size=64, n_epochs=1, seed=1, device="cpu")
    model.learn(2 * 32 * venv.num_envs)
    assert model.num_timesteps >= 2 * 32 * venv.num_envs
    action, _ = model.predict(venv.reset(), deterministic=True)
    assert action.shape == (venv.num_envs, 1) and np.all(np.isfinite(action))


def test_seed_makes_the_supersuit_route_reproducible():
    first, second = _venv(), _venv()
    first.seed(7)
    second.seed(7)
    np.testing.assert_array_equal(first.reset(), second.reset())
    actions = np.full((first.num_envs, 1), 0.5, np.float32)
    for _ in range(int(DURATION_S / 0.2) + 2):  # across an episode boundary
        obs_a, rew_a, done_a, _ = first.step(actions)
        obs_b, rew_b, done_b, _ = second.step(actions)
        np.testing.assert_array_equal(obs_a, obs_b)
        np.testing.assert_array_equal(rew_a, rew_b)
    other = _venv()
    other.seed(8)
    assert not np.array_equal(other.reset(), _seeded_reset(7))


def _seeded_reset(seed: int) -> np.ndarray:
    venv = _venv()
    venv.seed(seed)
    return venv.reset()
