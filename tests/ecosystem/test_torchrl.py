"""The batched TorchRL environment: TorchRL's spec check, and uchain_v0's numbers chain by chain."""

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("torchrl", reason="torchrl is not installed (pip install -e '.[test]')")

from torchrl.envs.utils import check_env_specs  # noqa: E402

from uchain_marl.envs import uchain_v0  # noqa: E402
from uchain_marl.envs.state import INFO_KEYS  # noqa: E402
from uchain_marl.envs.torchrl_env import UChainTorchRLEnv  # noqa: E402

STEPS = 12
N_ENVS = 3


def test_native_env_passes_check_env_specs_on_the_default_scenario():
    check_env_specs(UChainTorchRLEnv(num_envs=N_ENVS, max_cycles=STEPS), seed=0)


def test_pettingzoo_wrapper_passes_check_env_specs_on_the_default_scenario():
    from torchrl.envs.libs.pettingzoo import PettingZooWrapper

    env = PettingZooWrapper(uchain_v0.parallel_env(max_cycles=STEPS), return_state=True, use_mask=False)
    check_env_specs(env, seed=0)


def _chain_episode(seed: int, actions: np.ndarray, scenario: str, max_cycles: int,
                   reward: dict | None = None) -> list[dict]:
    """uchain_v0's outputs for one chain: per step the observations, rewards, infos and state."""
    env = uchain_v0.parallel_env(scenario=scenario, max_cycles=max_cycles, record_trace=False, reward=reward)
    obs, info = env.reset(seed=seed)
    out = [{"obs": obs, "info": info, "state": env.state()}]
    for step_actions in actions:
        obs, rew, _, trunc, info = env.step({a: step_actions[i:i + 1] for i, a in enumerate(env.agents)})
        out.append({"obs": obs, "info": info, "state": env.state(), "reward": rew,
                    "truncated": all(trunc.values())})
    return out


def _assert_same(td, k: int, ref: dict, agents: list[str]) -> None:
    group = td["agents"]
    np.testing.assert_array_equal(group["observation"][k].numpy(), np.stack([ref["obs"][a] for a in agents]))
    np.testing.assert_allclose(td["state"][k].numpy(), ref["state"], rtol=1e-6, atol=1e-6)
    for key in INFO_KEYS:
        expected = np.array([ref["info"][a][key] for a in agents], dtype=np.float32)
        np.testing.assert_array_equal(group["info", key][k].numpy(), expected, err_msg=key)
    if "reward" in ref:
        expected = np.array([ref["reward"][a] for a in agents], dtype=np.float32)
        np.testing.assert_array_equal(group["reward"][k, :, 0].numpy(), expected)
        assert bool(td["truncated"][k]) == ref["truncated"]
        assert bool(group["done"][k].all()) == ref["truncated"] and not td["terminated"][k]


@pytest.mark.parametrize("scenario", ["paper-explore", "paper-a"])
def test_each_chain_gives_uchain_v0s_numbers_for_its_seed(scenario):
    weights = {"balance": 0.5}  # a per-relay term: rewards differ by relay
    env = UChainTorchRLEnv(scenario=scenario, num_envs=N_ENVS, max_cycles=STEPS, reward=weights)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (STEPS, N_ENVS, env.n_relays)).astype(np.float32)
    env.set_seed(40)
    td = env.reset()
    refs = [_chain_episode(40 + k, actions[:, k], scenario, STEPS, weights) for k in range(N_ENVS)]
    for k in range(N_ENVS):
        _assert_same(td, k, refs[k][0], env.agent_names)
    for t in range(STEPS):
        td["agents", "action"] = torch.from_numpy(actions[t][..., None])
        td = env.step(td)["next"]
        for k in range(N_ENVS):
            _assert_same(td, k, refs[k][t + 1], env.agent_names)
    assert td["done"].all()


def test_reset_mask_restarts_only_the_marked_chains_with_their_next_seed():
    env = UChainTorchRLEnv(scenario="paper-a", num_envs=N_ENVS, max_cycles=STEPS)
    env.set_seed(7)
    td = env.reset()
    for _ in range(3):
        td = env.rand_step(td)["next"]
    before = td["agents", "observation"].clone()
    mask = torch.tensor([[False], [True], [False]])
    td = env.reset(td.set("_reset", mask))
    after = td["agents", "observation"]
    torch.testing.assert_close(after[[0, 2]], before[[0, 2]])
    # chain 1's second episode: seed base + k + e * N
    ref = _chain_episode(7 + 1 + N_ENVS, np.zeros((0, env.n_relays)), "paper-a", STEPS)[0]
    np.testing.assert_array_equal(after[1].numpy(), np.stack([ref["obs"][a] for a in env.agent_names]))


def test_rollout_auto_resets_finished_chains():
    env = UChainTorchRLEnv(num_envs=2, max_cycles=5)
    rollout = env.rollout(12, break_when_any_done=False)
    done = rollout["next", "done"][0, :, 0].tolist()
    assert done == [False] * 4 + [True] + [False] * 4 + [True] + [False] * 2
    assert rollout["agents", "observation"].shape[:3] == (2, 12, env.n_relays)
