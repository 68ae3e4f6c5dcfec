"""PPO started from a saved policy's network (the config's ``init``)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecNormalize

from uchain_marl.cli import main
from uchain_marl.policies.learned import load_policy
from uchain_marl.policies.registry import make_policy
from uchain_marl.sim.observation import OBS_INDEX
from uchain_marl.train.config import ConfigError, config_from_dict
from uchain_marl.train.ppo import make_vec_env, start_from_policy, train

from .test_train import TINY

#: the shipped learned policy: a network of the default net_arch
START = "ppo"


def _flown_observations(seed: int = 5, steps: int = 60) -> np.ndarray:
    """Raw observations of a chain flown by uchain-k (every slot, every step)."""
    vec = make_vec_env(config_from_dict({**TINY, "seed": seed}))
    pilot = make_policy("uchain-k").bind(vec.groups[0].sim.params)
    obs = vec.reset()
    seen = []
    for _ in range(steps):
        seen.append(obs)
        obs, _, _, _ = vec.step(pilot.act(obs).reshape(-1, 1).astype(np.float32))
    return np.concatenate(seen)


def test_the_actor_starts_as_the_saved_network():
    config = config_from_dict({**TINY, "init": {"policy": START}})
    venv = VecNormalize(make_vec_env(config), norm_obs=True, norm_reward=True, gamma=config.ppo.gamma)
    model = PPO("MlpPolicy", venv, n_steps=64, batch_size=1024, seed=0, device="cpu",
                policy_kwargs={"net_arch": {"pi": [64, 64], "vf": [64, 64]}, "activation_fn": torch.nn.Tanh})
    saved = make_policy(START)
    obs = _flown_observations()

    def actor(raw: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            action, _ = model.predict(venv.normalize_obs(raw), deterministic=True)
        return np.asarray(action).reshape(-1)

    want = np.clip(saved.mean_action(obs), -1.0, 1.0)  # predict clips to the action space
    assert np.abs(actor(obs) - want).max() > 0.1  # a fresh network acts otherwise
    start_from_policy(model, venv, saved)
    np.testing.assert_allclose(actor(obs), want, atol=1e-5)


@pytest.fixture(scope="module")
def started(tmp_path_factory):
    """A tiny run from the shipped network whose critic warm-up outlasts it."""
    out = tmp_path_factory.mktemp("init")
    init = {"policy": START, "critic_warmup_timesteps": 10 ** 9}
    summary = train(config_from_dict({**TINY, "total_timesteps": 8_192, "init": init}), out,
                    progress=False, verbose=False)
    return out, summary


def test_the_started_actor_stays_frozen_during_the_critic_warm_up(started):
    out, _ = started
    final = load_policy(out / "final" / "policy.json")
    assert final.training["init"] == START
    saved = make_policy(START)
    # the fields this centerline run saw constant are cut off in the saved network
    ignored = [OBS_INDEX[name] for name in final.training.get("constant_fields", [])]
    for k, ((w, b, _), (w0, b0, _)) in enumerate(zip(final.layers, saved.layers, strict=True)):
        if k == 0:
            w, w0 = np.delete(w, ignored, axis=1), np.delete(w0, ignored, axis=1)
        np.testing.assert_array_equal(w, w0)
        np.testing.assert_array_equal(b, b0)


def test_without_a_warm_up_ppo_moves_the_started_actor(tmp_path):
    train(config_from_dict({**TINY, "total_timesteps": 8_192,
                            "init": {"policy": START, "critic_warmup_timesteps": 0}}),
          tmp_path, progress=False, verbose=False)
    moved = load_policy(tmp_path / "final" / "policy.json")
    saved = make_policy(START)
    assert not np.array_equal(moved.layers[-1][0], saved.layers[-1][0])


@pytest.mark.parametrize("init, extra, named", [
    ({"policy": "ppp"}, {}, "init.policy"),
    ({"policy": "uchain-k"}, {}, "init.policy: uchain-k is not a learned"),
    ({"policy": START}, {"ppo": {"net_arch": [32, 32]}}, r"init.policy: .*not ppo.net_arch \[32, 32\]"),
    ({"policy": START}, {"teacher": {"policy": "uchain-ma"}}, "init.policy and teacher.policy"),
    ({"policy": START, "critic_warmup_timesteps": -1}, {}, "init.critic_warmup_timesteps"),
    ({"policy": 3}, {}, "init.policy"),
    ({"polcy": START}, {}, "did you mean 'policy'"),
])
def test_bad_init_settings_exit_2_naming_the_key(init, extra, named, tmp_path):
    with pytest.raises(ConfigError, match=named):
        config_from_dict({"init": init, **extra})
    config = tmp_path / "bad.json"
    config.write_text(json.dumps({"init": init, **extra}))
    assert main(["train", "--config", str(config), "--out", str(tmp_path / "out")]) == 2
    assert not (tmp_path / "out").exists()


def test_the_2d_fine_tuning_config_loads_and_starts_from_the_shipped_policy():
    from pathlib import Path

    from uchain_marl.train.config import load_config

    config = load_config(Path(__file__).resolve().parents[2] / "configs" / "ppo-train-2d.json")
    assert config.init.policy == START and config.dynamics == "2d" and config.eval.dynamics == "2d"
    assert config.eval.seed_offset >= 10 ** 9  # model selection on the validation seeds
