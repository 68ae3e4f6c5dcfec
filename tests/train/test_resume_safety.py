"""``uchain train --resume`` reads only safe checkpoint files: planted pickles never run."""

from __future__ import annotations

import base64
import json
import pickle
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch

from uchain_marl.cli import main
from uchain_marl.train.config import config_from_dict
from uchain_marl.train.ppo import _load_checkpoint, _save_checkpoint, make_vec_env

#: a chain small enough to build in a moment; nothing here trains
SMALL = {
    "total_timesteps": 4_000,
    "seed": 1,
    "groups": [{"scenario": "paper-b", "n_envs": 2, "overrides": {"duration_s": 10.0}}],
    "ppo": {"n_steps": 16, "batch_size": 32, "n_epochs": 1, "net_arch": [8]},
    "eval": {"episodes": 0},
    "checkpoint_every": 1_000,
}
STEPS = 2_000


class _WritesMarker:
    """Unpickling this creates the file ``path`` (what a planted checkpoint could do)."""

    def __init__(self, path: Path) -> None:
        self.path = str(path)

    def __reduce__(self):
        return open, (self.path, "w")


def _plant_sb3_zip(path: Path, marker: Path) -> None:
    """An SB3-layout zip whose ``data`` holds a serialized (cloudpickled) object."""
    payload = base64.b64encode(pickle.dumps(_WritesMarker(marker))).decode()
    data = {"policy_class": {":type:": "<class 'abc.ABCMeta'>", ":serialized:": payload},
            "num_timesteps": STEPS}
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr("data", json.dumps(data))
        archive.writestr("_stable_baselines3_version", "2.0.0")


def _resume(tmp_path: Path, out: Path, *extra: str) -> int:
    config = tmp_path / "small.json"
    config.write_text(json.dumps(SMALL))
    return main(["train", "--config", str(config), "--out", str(out), "--resume", "--no-progress",
                 *extra])


def _one_line(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    return err


def test_a_bare_sb3_zip_is_refused_without_the_trust_flag(tmp_path: Path, capsys) -> None:
    out, marker = tmp_path / "run", tmp_path / "marker"
    (out / "checkpoints").mkdir(parents=True)
    planted = out / "checkpoints" / f"model_{STEPS}.zip"
    _plant_sb3_zip(planted, marker)
    assert _resume(tmp_path, out) == 2
    err = _one_line(capsys)
    assert str(planted) in err and "--i-trust-this-file" in err
    assert not marker.exists(), "the planted pickle ran"
    # the plant is live: with the flag the zip is unpickled (and then refused as no checkpoint)
    with pytest.warns(UserWarning, match="unpickling"):
        assert _resume(tmp_path, out, "--i-trust-this-file") == 2
    assert marker.exists()
    assert str(planted) in _one_line(capsys)


def test_a_planted_pickle_in_the_safe_form_is_refused(tmp_path: Path, capsys) -> None:
    out, marker = tmp_path / "run", tmp_path / "marker"
    folder = out / "checkpoints"
    folder.mkdir(parents=True)
    description = folder / f"model_{STEPS}.json"
    description.write_text(json.dumps({"format": "uchain-marl-ppo-checkpoint", "version": 1,
                                       "num_timesteps": STEPS, "n_updates": 4}))
    torch.save({"policy": _WritesMarker(marker), "optimizer": {}}, description.with_suffix(".pt"))
    assert not marker.exists()
    for extra in ((), ("--i-trust-this-file",)):  # the safe form needs no trust, and gets none
        assert _resume(tmp_path, out, *extra) == 2
        err = _one_line(capsys)
        assert str(description.with_suffix(".pt")) in err and "not a readable checkpoint" in err
        assert not marker.exists(), "the planted pickle ran"


@pytest.mark.parametrize("description, field", [
    ({"format": "something-else"}, "format"),
    ({"format": "uchain-marl-ppo-checkpoint", "version": 1, "num_timesteps": -1, "n_updates": 0},
     "num_timesteps"),
    ({"format": "uchain-marl-ppo-checkpoint", "version": 1, "num_timesteps": True, "n_updates": 0},
     "num_timesteps"),
    (None, "format"),
])
def test_a_malformed_checkpoint_description_names_its_field(description, field: str, tmp_path: Path,
                                                            capsys) -> None:
    out = tmp_path / "run"
    (out / "checkpoints").mkdir(parents=True)
    path = out / "checkpoints" / f"model_{STEPS}.json"
    path.write_text(json.dumps(description))
    assert _resume(tmp_path, out) == 2
    err = _one_line(capsys)
    assert str(path) in err and field in err


def _model(config):
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize

    venv = VecNormalize(make_vec_env(config), norm_obs=True, norm_reward=False)
    model = PPO("MlpPolicy", venv, n_steps=config.ppo.n_steps, batch_size=config.ppo.batch_size,
                policy_kwargs={"net_arch": list(config.ppo.net_arch)}, seed=config.seed, device="cpu")
    return model, venv


def test_a_checkpoint_restores_the_weights_optimiser_normaliser_and_counters(tmp_path: Path) -> None:
    config = config_from_dict(SMALL)
    saved, saved_env = _model(config)
    saved.learn(total_timesteps=64)  # optimiser moments and statistics that are not the initial ones
    description = _save_checkpoint(saved, saved_env, tmp_path)
    assert description.name == f"model_{saved.num_timesteps}.json"
    restored, restored_env = _model(config_from_dict(dict(SMALL, seed=2)))
    _load_checkpoint(restored, restored_env, description)
    assert restored.num_timesteps == saved.num_timesteps and restored._n_updates == saved._n_updates
    for name, tensor in saved.policy.state_dict().items():
        assert torch.equal(tensor, restored.policy.state_dict()[name]), name
    moments = [s["exp_avg"] for s in saved.policy.optimizer.state_dict()["state"].values()]
    again = [s["exp_avg"] for s in restored.policy.optimizer.state_dict()["state"].values()]
    assert moments and all(torch.equal(a, b) for a, b in zip(moments, again, strict=True))
    np.testing.assert_array_equal(restored_env.obs_rms.mean, saved_env.obs_rms.mean)
    assert restored_env.obs_rms.count == saved_env.obs_rms.count
