"""The PPO warm start from a teacher policy: DAgger cloning and the critic warm-up."""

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
from uchain_marl.train.config import ConfigError, TeacherConfig, config_from_dict
from uchain_marl.train.ppo import clone_teacher, make_vec_env, train

from .test_train import TINY

TEACHER = "uchain-ma"
#: a short cloning: 2 rounds (teacher, then student) of 100 steps of 16 chains
SHORT = {"policy": TEACHER, "rounds": 2, "steps_per_round": 100, "epochs": 20}


def _labels_and_gap(student, seed: int = 7, steps: int = 80) -> float:
    """Mean |student - teacher| action over the states the teacher flies (raw observations)."""
    vec = make_vec_env(config_from_dict({**TINY, "seed": seed}))
    teacher = make_policy(TEACHER).bind(vec.groups[0].sim.params)
    obs = vec.reset()
    gaps = []
    for _ in range(steps):
        want = teacher.act(obs)
        active = obs[:, 0] > 0
        if active.any():
            gaps.append(np.abs(np.asarray(student(obs)).reshape(-1) - want)[active].mean())
        obs, _, _, _ = vec.step(want.reshape(-1, 1).astype(np.float32))
    return float(np.mean(gaps))


def test_cloning_makes_the_actor_act_like_the_teacher():
    config = config_from_dict({**TINY, "teacher": SHORT})
    base = make_vec_env(config)
    venv = VecNormalize(base, norm_obs=True, norm_reward=True, gamma=config.ppo.gamma)
    model = PPO("MlpPolicy", venv, n_steps=64, batch_size=1024, seed=0, device="cpu",
                policy_kwargs={"net_arch": {"pi": [64, 64], "vf": [64, 64]}, "activation_fn": torch.nn.Tanh})

    def student(obs):
        normed = venv.normalize_obs(obs.astype(np.float32))
        with torch.no_grad():
            action, _ = model.predict(normed, deterministic=True)
        return np.clip(action, -1.0, 1.0)

    before = _labels_and_gap(student)
    summary = clone_teacher(model, venv, base, config.teacher, log=lambda _msg: None)
    after = _labels_and_gap(student)
    assert summary["mse"][-1] < summary["mse"][0]  # the second round fits better
    assert after < before / 3, (before, after)
    assert torch.all(model.policy.log_std == config.teacher.log_std)


@pytest.fixture(scope="module")
def warm_started(tmp_path_factory):
    """A tiny run whose critic warm-up outlasts it (the actor must stay as cloned)."""
    out = tmp_path_factory.mktemp("teacher")
    teacher = {**SHORT, "critic_warmup_timesteps": 10 ** 9}
    summary = train(config_from_dict({**TINY, "total_timesteps": 8_192, "teacher": teacher}), out,
                    progress=False, verbose=False)
    return out, summary


def test_the_actor_stays_frozen_during_the_critic_warm_up(warm_started, tmp_path):
    out, summary = warm_started
    assert summary["teacher"]["policy"] == TEACHER and len(summary["teacher"]["mse"]) == 2
    frozen = PPO.load(out / "final" / "sb3_model.zip", device="cpu")
    assert torch.all(frozen.policy.log_std == TeacherConfig.log_std)
    # without a warm-up the same run moves the actor (its log std first of all)
    free = train(config_from_dict({**TINY, "total_timesteps": 8_192,
                                   "teacher": {**SHORT, "critic_warmup_timesteps": 0}}),
                 tmp_path / "free", progress=False, verbose=False)
    assert free["teacher"]["mse"] == summary["teacher"]["mse"]  # the same cloning
    moved = PPO.load(tmp_path / "free" / "final" / "sb3_model.zip", device="cpu")
    assert not torch.all(moved.policy.log_std == TeacherConfig.log_std)


def test_the_saved_policy_acts_like_the_teacher_and_names_it(warm_started):
    out, _ = warm_started
    policy = load_policy(out / "final" / "policy.json")
    assert policy.training["teacher"] == TEACHER
    cloned = load_policy(out / "cloned" / "policy.json")  # written before PPO
    # centerline training: sway never varies, and the saved network ignores it
    constant = cloned.training.pop("constant_fields")
    assert "sway" in constant
    assert cloned.training == {"timesteps": 0, "seed": TINY["seed"], "teacher": TEACHER}
    # frozen through the warm-up (but for the inputs either run saw constant, which it ignores)
    ignored = [OBS_INDEX[name] for name in {*policy.training.get("constant_fields", []),
                                            *constant}]
    for k, ((w, b, _), (w0, b0, _)) in enumerate(zip(policy.layers, cloned.layers, strict=True)):
        if k == 0:
            w, w0 = np.delete(w, ignored, axis=1), np.delete(w0, ignored, axis=1)
        np.testing.assert_array_equal(w, w0)
        np.testing.assert_array_equal(b, b0)
    untrained = load_policy(out / "final" / "policy.json")
    for w, b, _ in untrained.layers:  # the same shapes, weights of nothing learned
        w[...] = 0.0
        b[...] = 0.0
    assert _labels_and_gap(policy.act) < 0.5 * _labels_and_gap(untrained.act)


@pytest.mark.parametrize("teacher, named", [
    ({"policy": "uchain-mb"}, "teacher.policy"),
    ({"policy": TEACHER, "rounds": 0}, "teacher.rounds"),
    ({"policy": TEACHER, "critic_warmup_timesteps": -1}, "teacher.critic_warmup_timesteps"),
    ({"policy": 3}, "teacher.policy"),
    ({"polcy": TEACHER}, "did you mean 'policy'"),
])
def test_bad_teacher_settings_exit_2_naming_the_key(teacher, named, tmp_path, capsys):
    with pytest.raises(ConfigError, match=named):
        config_from_dict({"teacher": teacher})
    config = tmp_path / "bad.json"
    config.write_text(json.dumps({"teacher": teacher}))
    assert main(["train", "--config", str(config), "--out", str(tmp_path / "out")]) == 2
    assert not (tmp_path / "out").exists()

