"""uchain train: a tiny PPO run, policy files (save, load, act), resume, bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from uchain_marl.cli import main
from uchain_marl.envs.vec_env import ChainGroup, UChainVecEnv
from uchain_marl.errors import UChainError
from uchain_marl.policies.learned import load_policy, shipped_policy_path
from uchain_marl.policies.registry import PolicyError, make_policy
from uchain_marl.sim.observation import OBS_INDEX, OBS_SIZE
from uchain_marl.sim.radio import RadioParams
from uchain_marl.train.config import ConfigError, config_from_dict
from uchain_marl.train.ppo import planned_timesteps, rounding_note, train

#: a static chain (paper-b map, random starts) with short episodes
TINY_SCENARIO = "paper-b"
TINY_DURATION_S = 20.0
TINY = {
    "total_timesteps": 24_000,
    "seed": 3,
    "groups": [{"scenario": TINY_SCENARIO, "n_envs": 16, "overrides": {"duration_s": TINY_DURATION_S}}],
    "ppo": {"n_steps": 64, "batch_size": 1024, "n_epochs": 4, "learning_rate": 3e-4},
    "eval": {"episodes": 0},
    "checkpoint_every": 8_000,
}
#: held-out seed of the comparison
EVAL_SEED = 123_456


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("tiny")
    train(config_from_dict(TINY), out, progress=False, verbose=False)
    return out


def _team_return(act, seed: int) -> float:
    """Mean team return of one episode per chain, actions from act(obs)."""
    vec = UChainVecEnv([ChainGroup(TINY_SCENARIO, 4, overrides={"duration_s": TINY_DURATION_S})],
                       seed=seed)
    obs = vec.reset()
    total = np.zeros(vec.num_envs)
    for _ in range(vec.groups[0].max_cycles):
        obs, rewards, dones, _ = vec.step(np.asarray(act(obs), dtype=np.float32).reshape(-1, 1))
        total += rewards
    return float(total.mean())


def test_tiny_ppo_run_beats_a_random_policy(trained):
    policy = make_policy(str(trained / "final" / "policy.json"))
    rng = np.random.default_rng(0)
    learned = _team_return(policy.act, EVAL_SEED)
    random = _team_return(lambda obs: rng.uniform(-1, 1, len(obs)), EVAL_SEED)
    assert learned > random


def test_training_writes_policies_checkpoints_tensorboard_and_a_summary(trained):
    summary = json.loads((trained / "summary.json").read_text())
    assert summary["timesteps"] >= TINY["total_timesteps"]
    assert summary["wall_time_s"] > 0
    checkpoints = sorted(trained.glob("checkpoints/model_*.json"))
    assert checkpoints and all(p.with_suffix(".pt").is_file() for p in checkpoints)
    assert not list(trained.glob("checkpoints/*.zip")), "checkpoints hold no pickle"
    assert list((trained / "tb").rglob("events.out.tfevents.*"))
    description = json.loads((trained / "final" / "policy.json").read_text())
    assert description["observation_layout"]["size"] == OBS_SIZE


def test_saved_policy_acts_like_the_sb3_model(trained):
    from stable_baselines3 import PPO

    policy = load_policy(trained / "final" / "policy.json")
    model = PPO.load(trained / "final" / "sb3_model.zip", device="cpu")
    vec = UChainVecEnv([ChainGroup(TINY_SCENARIO, 4)], seed=9)
    obs = vec.reset()
    for _ in range(20):
        obs, *_ = vec.step(np.asarray(policy.act(obs), np.float32).reshape(-1, 1))
    normalised = np.clip((obs - policy.obs_mean) / np.sqrt(policy.obs_var + policy.obs_epsilon),
                         -policy.obs_clip, policy.obs_clip)
    sb3_action, _ = model.predict(normalised.astype(np.float32), deterministic=True)
    active = obs[:, 0] > 0
    np.testing.assert_allclose(policy.act(obs)[active], np.clip(sb3_action[active, 0], -1, 1), atol=1e-5)
    # a reloaded file acts the same
    policy.save(trained / "copy" / "again")
    again = load_policy(trained / "copy" / "again.npz")
    np.testing.assert_array_equal(again.act(obs), policy.act(obs))


def test_timesteps_round_up_to_whole_rollouts_and_the_summary_says_so(trained):
    summary = json.loads((trained / "summary.json").read_text())
    from uchain_marl.sim.scenario import load_scenario

    slots = TINY["groups"][0]["n_envs"] * load_scenario(TINY_SCENARIO).relays
    rollout = TINY["ppo"]["n_steps"] * slots
    assert summary["rollout_timesteps"] == rollout
    assert summary["timesteps_requested"] == TINY["total_timesteps"]
    assert summary["timesteps"] == planned_timesteps(TINY["total_timesteps"], 0, rollout)
    assert summary["timesteps"] - rollout < TINY["total_timesteps"] <= summary["timesteps"]


def test_planned_timesteps_and_the_rounding_note():
    assert planned_timesteps(20_000, 0, 54_272) == 54_272
    assert planned_timesteps(108_544, 0, 54_272) == 108_544
    assert planned_timesteps(60_000, 54_272, 54_272) == 108_544
    note = rounding_note(20_000, 54_272, 64, 848)
    assert note == ("uchain train: PPO learns in whole rollouts of 64 steps x 848 relay slots = 54,272 "
                    "timesteps: 20,000 requested, training to 54,272")
    assert rounding_note(54_272, 54_272, 64, 848) is None


def test_resume_continues_from_the_latest_checkpoint(trained, tmp_path):
    import shutil

    out = tmp_path / "resumed"
    shutil.copytree(trained, out)
    more = dict(TINY, total_timesteps=TINY["total_timesteps"] + 4_000)
    summary = train(config_from_dict(more), out, resume=True, progress=False, verbose=False)
    assert summary["resumed_from"] is not None
    assert summary["timesteps"] >= more["total_timesteps"]
    assert 0 < summary["timesteps_this_run"] <= 8_192


def test_a_resumed_run_keeps_the_best_policy_of_the_whole_run(tmp_path):
    """The best policy's score survives a resume: a later evaluation that scores worse
    does not replace it."""
    config = dict(TINY, total_timesteps=8_192, eval={"scenarios": [TINY_SCENARIO], "episodes": 1,
                                                    "every_timesteps": 0})
    train(config_from_dict(config), tmp_path, progress=False, verbose=False)
    record = tmp_path / "best" / "evaluation.json"
    first = json.loads(record.read_text())
    assert first["timesteps"] == 8_192 and np.isfinite(first["score"])
    # a best no evaluation can beat: the resumed run must keep it
    record.write_text(json.dumps({**first, "score": -1e9}))
    saved = (tmp_path / "best" / "policy.npz").read_bytes()
    summary = train(config_from_dict(dict(config, total_timesteps=16_384)), tmp_path, resume=True,
                    progress=False, verbose=False)
    assert summary["best"]["timesteps"] == 8_192 and summary["best"]["score"] == -1e9
    assert (tmp_path / "best" / "policy.npz").read_bytes() == saved
    record.write_text(json.dumps({"score": "high"}))
    with pytest.raises(UChainError, match="evaluation.json: score"):
        train(config_from_dict(dict(config, total_timesteps=24_576)), tmp_path, resume=True,
              progress=False, verbose=False)


def test_unknown_config_key_names_the_closest_valid_key():
    with pytest.raises(ConfigError, match="total_timestep.*did you mean 'total_timesteps'"):
        config_from_dict({"total_timestep": 10})
    with pytest.raises(ConfigError, match=r"ppo\.lerning_rate"):
        config_from_dict({"ppo": {"lerning_rate": 1e-3}})


def test_cli_exits_2_on_a_config_with_unknown_keys(tmp_path, capsys):
    config = tmp_path / "bad.json"
    config.write_text(json.dumps({"groups": [{"scenario": "random", "n_env": 4}]}))
    assert main(["train", "--config", str(config), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "groups[0].n_env" in err and "n_envs" in err


@pytest.mark.parametrize("bad, named", [
    ({"reward": {"settled_motion": -0.3}}, "reward.settled_motion"),
    ({"reward": {"balance": "x"}}, "reward.balance"),
    ({"ppo": {"gamma": 1.5}}, "ppo.gamma"),
    ({"ppo": {"learning_rate": 0}}, "ppo.learning_rate"),
])
def test_cli_exits_2_on_bad_values_before_writing_anything(tmp_path, capsys, bad, named):
    config = tmp_path / "bad.json"
    config.write_text(json.dumps(bad))
    out = tmp_path / "out"
    assert main(["train", "--config", str(config), "--out", str(out)]) == 2
    assert named in capsys.readouterr().err
    assert not out.exists()


def test_corrupt_and_mismatched_policy_files_raise_policy_error_naming_the_problem(trained, tmp_path):
    description = json.loads((trained / "final" / "policy.json").read_text())
    weights = trained / "final" / "policy.npz"
    mismatched = tmp_path / "mismatched.json"
    layout = dict(description["observation_layout"], fields=description["observation_layout"]["fields"][:-1])
    mismatched.write_text(json.dumps(dict(description, observation_layout=layout,
                                          weights=str(weights))))
    missing = description["observation_layout"]["fields"][-1]
    with pytest.raises(PolicyError, match=f"observation layout does not match.*{missing}"):
        load_policy(mismatched)
    corrupt = tmp_path / "corrupt.json"
    corrupt.write_text('{"format": "uchain-mlp", ')
    with pytest.raises(PolicyError, match="corrupt policy description"):
        load_policy(corrupt)
    bad_weights = tmp_path / "bad_weights.json"
    (tmp_path / "garbage.npz").write_bytes(b"not a zip file")
    bad_weights.write_text(json.dumps(dict(description, weights="garbage.npz")))
    with pytest.raises(PolicyError, match="corrupt weights file"):
        load_policy(bad_weights)


def test_cli_exits_2_on_a_corrupt_policy_file(tmp_path, capsys):
    corrupt = tmp_path / "policy.json"
    corrupt.write_text("{ not json")
    assert main(["simulate", "--scenario", "paper-a", "--policy", str(corrupt),
                 "--out", str(tmp_path / "sim")]) == 2
    assert "corrupt policy description" in capsys.readouterr().err


def test_shipped_policy_loads_acts_and_is_small():
    path = shipped_policy_path()
    size = path.stat().st_size + path.with_suffix(".npz").stat().st_size
    assert size <= 1_000_000
    policy = make_policy("ppo").bind(RadioParams())  # its action schedule reads the preset
    obs = np.zeros((5, OBS_SIZE), np.float32)
    obs[:3, 0] = 1.0  # three active relays, two on the ground
    action = policy.act(obs)
    assert action.shape == (5,)
    assert np.all(np.abs(action) <= 1.0) and np.all(action[3:] == 0.0)


def test_a_field_constant_in_training_is_ignored_by_the_saved_network(trained):
    """Centerline training never sways: the saved network must not read sway in 2-D flight."""
    description = json.loads((trained / "final" / "policy.json").read_text())
    assert "sway" in description["training"]["constant_fields"]
    policy = load_policy(trained / "final" / "policy.json")
    k = OBS_INDEX["sway"]
    np.testing.assert_array_equal(policy.layers[0][0][:, k], 0.0)
    assert policy.obs_var[k] == 1.0
    obs = np.random.default_rng(4).uniform(-1, 1, (40, OBS_SIZE)).astype(np.float32)
    swayed = obs.copy()
    swayed[:, k] = 3.0
    np.testing.assert_array_equal(policy.mean_action(obs), policy.mean_action(swayed))
