"""An SB3 zip from elsewhere loads only behind an explicit flag that warns."""

import numpy as np
import pytest
from stable_baselines3 import PPO

from uchain_marl.cli import main
from uchain_marl.envs.vec_env import UChainVecEnv
from uchain_marl.errors import UChainError
from uchain_marl.policies.learned import load_policy
from uchain_marl.train.sb3_import import UnsafeLoadWarning, import_sb3_zip


@pytest.fixture(scope="module")
def sb3_zip(tmp_path_factory):
    env = UChainVecEnv("paper-a", n_envs=2, seed=0)
    model = PPO("MlpPolicy", env, n_steps=16, batch_size=16, seed=0, device="cpu")
    path = tmp_path_factory.mktemp("sb3") / "model.zip"
    model.save(path)
    obs = env.reset()
    return path, model, obs


def test_refused_without_the_flag(sb3_zip, tmp_path, capsys):
    path, _, _ = sb3_zip
    with pytest.raises(UChainError, match="i-trust-this-file"):
        import_sb3_zip(path, tmp_path / "p")
    assert main(["import-sb3", str(path), "--out", str(tmp_path / "p")]) == 2
    assert "unpickled" in capsys.readouterr().err
    assert not (tmp_path / "p.json").exists()


def test_with_the_flag_it_warns_and_the_safe_file_acts_like_sb3(sb3_zip, tmp_path):
    path, model, obs = sb3_zip
    with pytest.warns(UnsafeLoadWarning):
        out = import_sb3_zip(path, tmp_path / "imported", trust_file=True)
    policy = load_policy(out)
    expected, _ = model.predict(obs, deterministic=True)
    active = obs[:, 0] > 0
    np.testing.assert_allclose(policy.act(obs)[active], expected[active, 0], atol=1e-5)
    assert np.all(policy.act(obs)[~active] == 0)  # inactive relays never move


def test_a_zip_with_another_observation_shape_is_refused(tmp_path):
    import gymnasium as gym

    model = PPO("MlpPolicy", gym.make("Pendulum-v1"), n_steps=16, batch_size=16, device="cpu")
    model.save(tmp_path / "pendulum.zip")
    with pytest.warns(UnsafeLoadWarning), pytest.raises(UChainError, match="observation space"):
        import_sb3_zip(tmp_path / "pendulum.zip", tmp_path / "p", trust_file=True)
