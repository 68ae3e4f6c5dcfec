"""Import a stable-baselines3 PPO zip from elsewhere into the safe policy format.

An SB3 zip (and a saved VecNormalize) is unpickled when SB3 loads it, which runs
whatever code the file's author put in it. The project never does that on its
own: evaluation, the environment and deploy read only the JSON + npz format of
``uchain_marl.policies.learned``. This one explicit step, behind
``trust_file=True`` (CLI: ``uchain import-sb3 ... --i-trust-this-file``), loads a
zip with SB3, warns, and writes the weights out as a safe policy file.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from .. import limits
from ..errors import UChainError, UnsafeLoadWarning
from ..sim.observation import OBS_SIZE

#: VecNormalize's defaults, used when no statistics file comes with the zip
DEFAULT_CLIP_OBS = 10.0
DEFAULT_EPSILON = 1e-8


def import_sb3_zip(zip_path: str | Path, out: str | Path, vecnormalize_path: str | Path | None = None,
                   trust_file: bool = False, name: str | None = None) -> Path:
    """Convert an SB3 PPO zip (+ optional VecNormalize pickle) to ``out``.json/.npz."""
    zip_path = Path(zip_path)
    if not trust_file:
        raise UChainError(
            f"{zip_path}: an SB3 zip is unpickled when loaded, which can run code from the file; "
            "import it only if you trust its source, with --i-trust-this-file (trust_file=True)")
    if not zip_path.is_file():
        raise UChainError(f"{zip_path}: no such file")
    from stable_baselines3 import PPO

    from .ppo import policy_from_model

    warnings.warn(f"unpickling {zip_path} (and its VecNormalize statistics) on explicit request",
                  UnsafeLoadWarning, stacklevel=2)
    try:
        model = PPO.load(zip_path, device="cpu")
    except Exception as exc:  # SB3 raises many kinds for a bad zip
        raise UChainError(f"{zip_path}: not a loadable SB3 PPO zip ({type(exc).__name__}: {exc})") from None
    shape = getattr(model.observation_space, "shape", None)
    if shape != (OBS_SIZE,):
        raise UChainError(f"{zip_path}: observation space has shape {shape}, this build's relay "
                          f"observation has ({OBS_SIZE},)")
    if getattr(model.action_space, "shape", None) != (1,):
        raise UChainError(f"{zip_path}: action space has shape {model.action_space.shape}, expected (1,)")
    if vecnormalize_path is not None:
        import pickle

        try:
            with open(vecnormalize_path, "rb") as fh:
                vecnorm = pickle.load(fh)  # noqa: S301 - the user vouched for the file above
            obs_rms, clip_obs, epsilon = vecnorm.obs_rms, float(vecnorm.clip_obs), float(vecnorm.epsilon)
        except Exception as exc:
            raise UChainError(f"{vecnormalize_path}: not a VecNormalize file ({exc})") from None
    else:
        obs_rms = _IdentityStats()
        clip_obs, epsilon = DEFAULT_CLIP_OBS, DEFAULT_EPSILON
    policy = policy_from_model(model, obs_rms, clip_obs, epsilon,
                               name or limits.safe_name(zip_path.stem, "policy"),
                               training={"imported_from": str(zip_path)})
    return policy.save(out)


class _IdentityStats:
    """Observation statistics that leave observations as they are (no VecNormalize)."""

    mean = np.zeros(OBS_SIZE, dtype=np.float64)
    var = np.ones(OBS_SIZE, dtype=np.float64)
