"""The ONNX export of a learned network, run by onnxruntime, against the numpy network."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import pytest

from tests.random_policy import random_mlp
from uchain_marl.deploy.export import ExportError, export_policy
from uchain_marl.deploy.onboard import record_episode
from uchain_marl.schedule import ActionSchedule
from uchain_marl.sim.core import ChainSim
from uchain_marl.sim.observation import OBS_INDEX, OBS_SIZE
from uchain_marl.sim.radio import RADIO_PRESETS
from uchain_marl.sim.scenario import load_scenario


@pytest.fixture(scope="module")
def observations() -> np.ndarray:
    """Observations of a recorded episode (paper-b, random starts), (N, OBS_SIZE) float32."""
    scenario = load_scenario("paper-b").with_overrides(dynamics="centerline")
    ep = record_episode(ChainSim(scenario), "uchain-k", seed=0, steps=200)
    return ep.observations.reshape(-1, OBS_SIZE)


def _session(path: Path) -> ort.InferenceSession:
    return ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])


@pytest.mark.parametrize("hidden", [(64, 64), (16,)])
def test_onnx_matches_the_network(hidden, observations, tmp_path: Path) -> None:
    mlp = random_mlp(np.random.default_rng(3), hidden=hidden)
    out = export_policy(mlp, "onnx", tmp_path / "onnx")
    model = onnx.load(str(out / "policy.onnx"))
    onnx.checker.check_model(model)
    runtime = _session(out / "policy.onnx")
    got = runtime.run(["action"], {"obs": observations})[0]
    assert got.shape == (len(observations), 1) and got.dtype == np.float32
    want = mlp.act(observations)
    np.testing.assert_allclose(got[:, 0], want, rtol=0, atol=1e-5)
    assert np.ptp(want) > 0.1, "the recorded observations should spread the actions"


@pytest.mark.parametrize("schedule", [{"momentum": 0.5, "anneal_s": 3.0}, {"momentum": 0.0, "anneal_s": 3.0},
                                      {"momentum": 0.6, "anneal_s": None},
                                      {"momentum": 0.5, "anneal_s": 3.0, "reset_db": 1.0}])
def test_onnx_applies_the_action_schedule(schedule, observations, tmp_path: Path) -> None:
    mlp = random_mlp(np.random.default_rng(4), hidden=(16,))
    mlp.schedule = ActionSchedule.from_json(schedule, "test")
    out = export_policy(mlp, "onnx", tmp_path / "onnx", radio="paper")
    got = _session(out / "policy.onnx").run(["action"], {"obs": observations})[0][:, 0]
    want = mlp.bind(RADIO_PRESETS["paper"]).act(observations)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-5)
    # the schedule is in the graph: the network alone would act otherwise
    plain = np.clip(mlp.mean_action(observations), -1, 1) * (observations[:, OBS_INDEX["active"]] > 0)
    assert np.max(np.abs(want - plain)) > 0.05


def test_onnx_applies_normalisation_clip_action_clip_and_active(tmp_path: Path) -> None:
    """Far observations saturate the clip, big outputs are squashed, inactive relays get 0."""
    rng = np.random.default_rng(4)
    mlp = random_mlp(rng, hidden=(8,))
    weight, bias, activation = mlp.layers[-1]
    mlp.layers[-1] = (weight * 50.0, bias, activation)
    obs = rng.normal(0, 20.0, (256, OBS_SIZE)).astype(np.float32)
    obs[:128, OBS_INDEX["active"]] = 1.0
    obs[128:, OBS_INDEX["active"]] = 0.0
    out = export_policy(mlp, "onnx", tmp_path / "onnx")
    got = _session(out / "policy.onnx").run(["action"], {"obs": obs})[0][:, 0]
    # the last layer is scaled 50x, and so is the float32 rounding of its sum
    np.testing.assert_allclose(got, mlp.act(obs), rtol=0, atol=50 * 1e-6)
    assert np.isclose(np.abs(got[:128]), 1.0).any() and not got[128:].any()


def test_saved_policy_file_exports_the_same(observations, tmp_path: Path) -> None:
    """A learned-policy file (uchain_marl.policies.learned format) by path."""
    mlp = random_mlp(np.random.default_rng(5))
    json_path = mlp.save(tmp_path / "net")
    out = export_policy(str(json_path), "onnx", tmp_path / "onnx")
    got = _session(out / "policy.onnx").run(["action"], {"obs": observations})[0][:, 0]
    np.testing.assert_allclose(got, mlp.act(observations), rtol=0, atol=1e-5)


@pytest.mark.parametrize("policy", ["uchain-k", "uchain-t0", "uchain-t5", "uchain-firmware"])
def test_analytic_policies_have_no_onnx(policy: str, tmp_path: Path) -> None:
    with pytest.raises(ExportError, match="analytic policy has no network"):
        export_policy(policy, "onnx", tmp_path / "onnx")
    assert not (tmp_path / "onnx").exists()


def test_onnx_carries_the_drift_integral_as_state(tmp_path: Path) -> None:
    """paper-c in 2-D, step after step: ``drift`` in, ``drift_next`` out, like MLPPolicy.act."""
    ep = record_episode(ChainSim(load_scenario("paper-c")), "uchain-k", seed=1_000_000_000, steps=200)
    steps = ep.observations  # (T, R, OBS_SIZE)
    mlp = random_mlp(np.random.default_rng(8), hidden=(16,))
    mlp.schedule = ActionSchedule.from_json({"momentum": 0.5, "anneal_s": 3.0, "drift_gain": 0.05,
                                   "drift_sway_mps": 0.12}, "test")
    out = export_policy(mlp, "onnx", tmp_path / "onnx", radio="paper")
    runtime = _session(out / "policy.onnx")
    assert [i.name for i in runtime.get_inputs()] == ["obs", "drift"]
    mlp.bind(RADIO_PRESETS["paper"]).reset()
    drift = np.zeros((steps.shape[1], 1), np.float32)
    largest = 0.0
    for obs in steps:
        got, drift = runtime.run(["action", "drift_next"], {"obs": obs, "drift": drift})
        want = mlp.act(obs)
        np.testing.assert_allclose(got[:, 0], want, rtol=0, atol=1e-5)
        np.testing.assert_allclose(drift[:, 0], mlp._state["drift"], rtol=0, atol=1e-6)
        largest = max(largest, float(np.abs(drift).max()))
    assert largest > 1e-3, "some relay should have swayed and integrated"


def _near_the_base(observations: np.ndarray) -> np.ndarray:
    """The recorded observations as if each relay were next to the base, its back link spread
    over 55-62 dB (around s_min 60), packets lost on a third of them."""
    from uchain_marl.sim.observation import RSSI_CENTER_DB, RSSI_SCALE_DB

    obs = observations.copy()
    n = len(obs)
    back_db = np.linspace(55.0, 62.0, n, dtype=np.float32)
    obs[:, OBS_INDEX["back_is_base"]] = 1.0
    obs[:, OBS_INDEX["back_filtered_valid"]] = 1.0
    for field in ("back_filtered", "back_slow", "back_raw"):
        obs[:, OBS_INDEX[field]] = (back_db - RSSI_CENTER_DB) / RSSI_SCALE_DB
    obs[:, OBS_INDEX["back_raw_valid"]] = (np.arange(n) % 3 != 0).astype(np.float32)
    obs[:, OBS_INDEX["back_raw"]] *= obs[:, OBS_INDEX["back_raw_valid"]]
    obs[:, OBS_INDEX["back_margin_takeoff"]] = (60.0 - back_db) / RSSI_SCALE_DB
    obs[:, OBS_INDEX["back_margin_lost"]] = (70.0 - back_db) / RSSI_SCALE_DB
    return obs


def test_onnx_applies_the_base_margin_lean(observations, tmp_path: Path) -> None:
    obs = _near_the_base(observations)
    mlp = random_mlp(np.random.default_rng(9), hidden=(16,))
    lean = {"momentum": 0.5, "anneal_s": 3.0, "reset_db": 4.0, "base_lean_db": 1.5, "base_lean_band_db": 2.5}
    mlp.schedule = ActionSchedule.from_json(lean, "test")
    out = export_policy(mlp, "onnx", tmp_path / "onnx", radio="paper")
    onnx.checker.check_model(onnx.load(str(out / "policy.onnx")))
    got = _session(out / "policy.onnx").run(["action"], {"obs": obs})[0][:, 0]
    want = mlp.bind(RADIO_PRESETS["paper"]).act(obs)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-5)
    # the lean is in the graph: without it the same network acts otherwise near s_min
    mlp.schedule = ActionSchedule.from_json({k: v for k, v in lean.items() if not k.startswith("base_lean")},
                                            "test")
    assert np.max(np.abs(want - mlp.act(obs))) > 0.01
