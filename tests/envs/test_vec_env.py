"""The batched SB3 VecEnv: the same numbers as the PettingZoo environment, SB3 plumbing."""

from __future__ import annotations

import numpy as np
import pytest
from stable_baselines3.common.vec_env import VecNormalize

from uchain_marl.envs import uchain_v0
from uchain_marl.envs.vec_env import ChainGroup, UChainVecEnv
from uchain_marl.errors import UChainError
from uchain_marl.sim.common import FLYING
from uchain_marl.sim.observation import OBS_INDEX

#: short episodes so that the comparison crosses an episode boundary (paper-explore
#: long enough for the base to launch a relay)
SHORT_S = {"paper-explore": 60.0, "random": 6.0, "paper-b": 5.0}


def _pz_obs(obs: dict, relays: int) -> np.ndarray:
    return np.stack([obs[f"relay_{i + 1}"] for i in range(relays)])


@pytest.mark.parametrize("scenario", ["paper-explore", "random", "paper-b"])
def test_vec_env_equals_the_pettingzoo_env_for_the_same_seed_and_actions(scenario):
    n_chains, seed = 2, 11
    duration = SHORT_S[scenario]
    vec = UChainVecEnv([ChainGroup(scenario, n_chains, overrides={"duration_s": duration})], seed=seed)
    relays = vec.groups[0].n_relays
    steps = vec.groups[0].max_cycles
    obs = vec.reset()
    envs = [uchain_v0.parallel_env(scenario=scenario, dynamics="centerline", record_trace=False,
                                   duration_s=duration) for _ in range(n_chains)]
    pz_obs = [env.reset(seed=seed + k)[0] for k, env in enumerate(envs)]
    rng = np.random.default_rng(0)
    boundaries = 0
    launched = []
    for _ in range(steps + 3):
        action = rng.uniform(-1.3, 1.3, (n_chains, relays)).astype(np.float32)
        for k in range(n_chains):
            np.testing.assert_array_equal(obs[k * relays:(k + 1) * relays], _pz_obs(pz_obs[k], relays))
        obs, rewards, dones, infos = vec.step(action.reshape(-1, 1))
        for k, env in enumerate(envs):
            o, r, term, trunc, _ = env.step({f"relay_{i + 1}": action[k, i:i + 1] for i in range(relays)})
            sl = slice(k * relays, (k + 1) * relays)
            pz_rewards = np.float32([r[f"relay_{i + 1}"] for i in range(relays)])
            np.testing.assert_array_equal(rewards[sl], pz_rewards)
            np.testing.assert_array_equal(dones[sl], [trunc[f"relay_{i + 1}"] for i in range(relays)])
            assert not any(term.values())
            if trunc["relay_1"]:
                boundaries += 1
                terminal = np.stack([infos[k * relays + i]["terminal_observation"] for i in range(relays)])
                np.testing.assert_array_equal(terminal, _pz_obs(o, relays))
                assert all(infos[k * relays + i]["TimeLimit.truncated"] for i in range(relays))
                assert infos[k * relays]["episode"]["l"] == steps
                launched.append(infos[k * relays]["chain"]["relays_launched"])
                # the next episode of chain k has seed base + k + episode * chains
                pz_obs[k] = env.reset(seed=seed + k + n_chains)[0]
            else:
                pz_obs[k] = o
    assert boundaries == n_chains
    if scenario == "paper-explore":
        assert max(launched) >= 1  # the comparison covered take-offs


def test_groups_are_laid_out_group_by_group_chain_by_chain():
    vec = UChainVecEnv([ChainGroup("paper-b", 2), ChainGroup("paper-a", 3)], seed=4)
    assert vec.num_envs == 2 * 4 + 3 * 3
    obs = vec.reset()
    env = uchain_v0.parallel_env(scenario="paper-a", dynamics="centerline", record_trace=False)
    # chain 1 of the second group is chain 3 overall: seed 4 + 3
    expected = _pz_obs(env.reset(seed=4 + 3)[0], 3)
    np.testing.assert_array_equal(obs[8 + 3:8 + 6], expected)


def test_sb3_seed_makes_resets_reproducible_and_distinct():
    vec = UChainVecEnv("paper-b", n_envs=2)
    vec.seed(5)
    first = vec.reset()
    vec.seed(5)
    np.testing.assert_array_equal(vec.reset(), first)
    vec.seed(6)
    assert not np.array_equal(vec.reset(), first)


def test_domain_randomisation_draws_per_chain_values_in_range_and_is_seeded():
    group = ChainGroup("paper-explore", 8, noise_var_db2=(1.0, 6.0), packet_loss=(0.1, 0.3))
    vec = UChainVecEnv([group], seed=2)
    vec.reset()
    sim = vec.groups[0].sim
    assert np.all((sim.noise_var_db2 >= 1.0) & (sim.noise_var_db2 <= 6.0))
    assert np.all((sim.packet_loss >= 0.1) & (sim.packet_loss <= 0.3))
    assert len(np.unique(sim.noise_var_db2)) == 8
    again = UChainVecEnv([group], seed=2)
    again.reset()
    np.testing.assert_array_equal(again.groups[0].sim.noise_var_db2, sim.noise_var_db2)


def test_vec_normalize_wraps_and_steps():
    venv = VecNormalize(UChainVecEnv("paper-explore", n_envs=4), gamma=0.98)
    obs = venv.reset()
    assert obs.shape == (12, venv.observation_space.shape[0])
    obs, rewards, dones, infos = venv.step(np.zeros((12, 1), np.float32))
    assert obs.dtype == np.float32 and rewards.shape == (12,) and dones.shape == (12,)
    assert np.all(np.isfinite(obs))


@pytest.mark.parametrize("bad", [
    {"reward": {"qualty": 1.0}},
    {"groups": [ChainGroup("paper-b", 0)]},
    {"groups": [ChainGroup("paper-b", 2, noise_var_db2=(3.0, 1.0))]},
    {"groups": [ChainGroup("paper-b", 2, packet_loss=(0.1, 1.5))]},
])
def test_bad_arguments_raise_a_clear_error(bad):
    with pytest.raises(UChainError):
        UChainVecEnv(**bad)


def test_per_relay_balance_and_motion_terms_match_the_pettingzoo_env():
    weights = {"balance": 1.0, "motion": 0.05}
    vec = UChainVecEnv([ChainGroup("paper-b", 1)], reward=weights, seed=3)
    vec.reset()
    env = uchain_v0.parallel_env(scenario="paper-b", dynamics="centerline", record_trace=False,
                                 reward=weights)
    env.reset(seed=3)
    rng = np.random.default_rng(1)
    differ = False
    for _ in range(30):
        action = rng.uniform(-1, 1, 4).astype(np.float32)
        _, rewards, _, _ = vec.step(action.reshape(-1, 1))
        _, pz_rewards, *_ = env.step({f"relay_{i + 1}": action[i:i + 1] for i in range(4)})
        np.testing.assert_array_equal(rewards, np.float32([pz_rewards[f"relay_{i + 1}"] for i in range(4)]))
        differ |= len(set(rewards.tolist())) > 1
    assert differ  # the balance term makes the relays' rewards their own


def _paper_b_with_and_without(weights: dict):
    """One paper-b chain, seed 3: a VecEnv with ``weights``, one with the default reward, and
    the PettingZoo env with ``weights``, all reset."""
    vec = UChainVecEnv([ChainGroup("paper-b", 1)], reward=weights, seed=3)
    vec.reset()
    base = UChainVecEnv([ChainGroup("paper-b", 1)], seed=3)
    base.reset()
    env = uchain_v0.parallel_env(scenario="paper-b", dynamics="centerline", record_trace=False,
                                 reward=weights)
    env.reset(seed=3)
    return vec, base, env


def test_hold_term_matches_the_pettingzoo_env_and_only_charges_relays_at_equality():
    weights = {"hold": 1.0, "hold_band_db": 2.0}
    vec, base, env = _paper_b_with_and_without(weights)
    rng = np.random.default_rng(1)
    charged = free = 0
    for _ in range(40):
        action = rng.uniform(-1, 1, 4).astype(np.float32)
        sim = vec.groups[0].sim
        _, rewards, _, _ = vec.step(action.reshape(-1, 1))
        _, plain, _, _ = base.step(action.reshape(-1, 1))
        _, pz_rewards, *_ = env.step({f"relay_{i + 1}": action[i:i + 1] for i in range(4)})
        np.testing.assert_array_equal(rewards, np.float32([pz_rewards[f"relay_{i + 1}"] for i in range(4)]))
        links = sim.link_true_db()[0]
        front = links[sim.neighbours[0, 1:5, 0]]
        imbalance = np.abs(front - links[1:5])
        at_equality = (sim.status[0] == FLYING) & (imbalance < 2.0)
        want = np.where(at_equality, np.abs(action), 0.0)
        np.testing.assert_allclose(plain - rewards, want, atol=1e-5)
        charged += int(at_equality.sum())
        free += int((~at_equality).sum())
    assert charged > 0 and free > 0  # both cases were exercised


def test_settled_motion_term_matches_the_pettingzoo_env_and_grows_with_the_settled_field():
    weights = {"settled_motion": 1.0}
    vec, base, env = _paper_b_with_and_without(weights)
    settled_index = OBS_INDEX["settled"]
    rng = np.random.default_rng(1)
    charged, longest = 0, 0.0
    for _ in range(300):
        # small actions so that the chain balances and the timers run
        action = (0.05 * rng.uniform(-1, 1, 4)).astype(np.float32)
        obs, rewards, _, _ = vec.step(action.reshape(-1, 1))
        _, plain, _, _ = base.step(action.reshape(-1, 1))
        _, pz_rewards, *_ = env.step({f"relay_{i + 1}": action[i:i + 1] for i in range(4)})
        np.testing.assert_array_equal(rewards, np.float32([pz_rewards[f"relay_{i + 1}"] for i in range(4)]))
        sim = vec.groups[0].sim
        settled = sim.settled_s[0, 1:5] / (sim.settled_s[0, 1:5] + sim.params.settle_time_scale_s)
        # the cost reads the relay's own (unnormalised) observation field
        np.testing.assert_allclose(obs[:, settled_index], np.where(sim.status[0] == FLYING, settled, 0.0),
                                   atol=1e-6)
        want = np.where(sim.status[0] == FLYING, settled * np.abs(action), 0.0)
        np.testing.assert_allclose(plain - rewards, want, atol=1e-5)
        charged += int((want > 0).sum())
        longest = max(longest, float(settled.max()))
    assert charged > 0 and longest > 0.3  # relays stayed balanced for seconds and paid
