"""The ONNX export of a learned network, run by onnxruntime, against the numpy network."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import pytest

from uchain_marl.deploy.export import ExportError, MLPPolicy, MLPSpec, export_policy
from uchain_marl.deploy.onboard import record_episode
from uchain_marl.sim.core import ChainSim
from uchain_marl.sim.observation import OBS_SIZE
from uchain_marl.sim.scenario import load_scenario


@pytest.fixture(scope="module")
def observations() -> np.ndarray:
    """Observations of a recorded episode (paper-b, random starts), (N, OBS_SIZE) float32."""
    scenario = load_scenario("paper-b").with_overrides(dynamics="centerline")
    ep = record_episode(ChainSim(scenario), "uchain-k", seed=0, steps=200)
    return ep.observations.reshape(-1, OBS_SIZE)


def _session(path: Path) -> ort.InferenceSession:
    return ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])


@pytest.mark.parametrize("normalised", [True, False])
def test_onnx_matches_the_network(normalised: bool, observations, tmp_path: Path) -> None:
    spec = MLPSpec.random(np.random.default_rng(3), normalised=normalised)
    out = export_policy(spec, "onnx", tmp_path / "onnx")
    model = onnx.load(str(out / "policy.onnx"))
    onnx.checker.check_model(model)
    session = _session(out / "policy.onnx")
    got = session.run(["action"], {"obs": observations})[0]
    assert got.shape == (len(observations), 1) and got.dtype == np.float32
    want = MLPPolicy(spec).act(observations)
    np.testing.assert_allclose(got[:, 0], want, rtol=0, atol=1e-5)
    assert np.ptp(want) > 0.1, "the recorded observations should spread the actions"


def test_onnx_applies_normalisation_clip_and_action_clip(tmp_path: Path) -> None:
    """Observations far from the mean saturate the clip; big outputs are squashed to [-1, 1]."""
    rng = np.random.default_rng(4)
    spec = MLPSpec.random(rng, hidden=(8,))
    spec.layers[-1] = (spec.layers[-1][0] * 50.0, spec.layers[-1][1])
    obs = rng.normal(0, 20.0, (256, OBS_SIZE)).astype(np.float32)
    out = export_policy(spec, "onnx", tmp_path / "onnx")
    got = _session(out / "policy.onnx").run(["action"], {"obs": obs})[0][:, 0]
    np.testing.assert_allclose(got, spec.forward(obs), rtol=0, atol=1e-5)
    assert np.isclose(np.abs(got), 1.0).any()


def test_saved_network_file_exports_the_same(observations, tmp_path: Path) -> None:
    spec = MLPSpec.random(np.random.default_rng(5))
    spec.save(tmp_path / "net.npz")
    out = export_policy(str(tmp_path / "net.npz"), "onnx", tmp_path / "onnx")
    got = _session(out / "policy.onnx").run(["action"], {"obs": observations})[0][:, 0]
    np.testing.assert_allclose(got, spec.forward(observations), rtol=0, atol=1e-5)


@pytest.mark.parametrize("policy", ["uchain-k", "uchain-t0", "uchain-t5", "uchain-firmware"])
def test_analytic_policies_have_no_onnx(policy: str, tmp_path: Path) -> None:
    with pytest.raises(ExportError, match="analytic policy has no network"):
        export_policy(policy, "onnx", tmp_path / "onnx")
    assert not (tmp_path / "onnx").exists()
