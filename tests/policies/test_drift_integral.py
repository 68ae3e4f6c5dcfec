"""The schedule's drift integral, the ``sway`` field it reads, and layout-3 policy files."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tests.random_policy import random_mlp
from uchain_marl.policies.learned import load_policy
from uchain_marl.policies.registry import PolicyError, make_policy
from uchain_marl.runner import run_episode
from uchain_marl.schedule import ActionSchedule, DriftIntegral, ScheduleError
from uchain_marl.sim.core import ChainSim
from uchain_marl.sim.observation import OBS_FIELDS, OBS_INDEX, OBS_SIZE
from uchain_marl.sim.radio import RadioParams
from uchain_marl.sim.scenario import load_scenario

DRIFT = {"momentum": 0.5, "anneal_s": 3.0, "drift_gain": 0.05, "drift_sway_mps": 0.1, "drift_leak": 0.9,
         "drift_max_mps": 0.05}


def check(schedule: dict) -> ActionSchedule:
    return ActionSchedule.from_json(schedule, "test: schedule")


def _obs(n: int, sway_mps: float, active: float = 1.0) -> np.ndarray:
    obs = np.zeros((n, OBS_SIZE), np.float32)
    obs[:, OBS_INDEX["active"]] = active
    obs[:, OBS_INDEX["sway"]] = sway_mps**2 / RadioParams().max_speed_mps**2
    obs[:, OBS_INDEX["settled"]] = 1e-6  # settled, and the annealing's divisor still about 1
    return obs


def test_the_integral_grows_while_swaying_decays_otherwise_and_is_clipped():
    params, schedule = RadioParams(), check(DRIFT)
    top = params.max_speed_mps
    drift = np.zeros(2)
    action = np.array([0.2, -0.1])  # settled 0: the annealed speed is the action's
    schedule.action(action, _obs(2, 0.2), params, {"drift": drift})
    np.testing.assert_allclose(drift, 0.05 * action * top, rtol=1e-4)
    before = drift.copy()
    out = schedule.action(action, _obs(2, 0.05), params, {"drift": drift})  # under the threshold
    np.testing.assert_allclose(drift, 0.9 * before)
    np.testing.assert_allclose(out, np.clip((action * top + drift) / top, -1, 1), rtol=1e-4)  # last command 0
    for _ in range(200):  # a long sway: the integral stops at its limit
        schedule.action(action, _obs(2, 0.2), params, {"drift": drift})
    np.testing.assert_allclose(drift, [0.05, -0.05])
    schedule.action(action, _obs(2, 0.2, active=0.0), params, {"drift": drift})
    np.testing.assert_array_equal(drift, 0.0)  # a relay on the ground forgets it
    with pytest.raises(ValueError, match="state 'drift'"):
        schedule.action(action, _obs(2, 0.2), params)


def test_a_learned_policy_keeps_the_integral_and_reset_clears_it():
    mlp = random_mlp(np.random.default_rng(0), hidden=(8,))
    mlp.schedule = check(DRIFT)
    mlp.bind(RadioParams())
    obs = np.repeat(_obs(3, 0.2)[None], 2, axis=0)  # (2 envs, 3 relays)
    first = mlp.act(obs)
    second = mlp.act(obs)
    assert not np.allclose(first, second)  # the integral moved the command
    mlp.reset((2, 3), mask=np.array([[True] * 3, [False] * 3]))
    third = mlp.act(obs)
    np.testing.assert_allclose(third[0], first[0])  # env 0 started afresh
    assert not np.allclose(third[1], second[1])  # env 1 went on integrating
    mlp.reset()
    np.testing.assert_allclose(mlp.act(obs), first)


@pytest.mark.parametrize("schedule, named", [
    ({"momentum": 0.5, "drift_leak": 0.9}, "needs drift_gain"),
    ({"momentum": 0.5, "drift_gain": 0.05, "drift_leak": 1.0}, "schedule.drift_leak"),
    ({"momentum": 0.5, "drift_gain": -1}, "schedule.drift_gain"),
    ({"momentum": 0.5, "drift_gain": 0.05, "drift_max_mps": 0}, "schedule.drift_max_mps"),
    ({"momentum": 0.5, "drift_gian": 0.05}, "unknown: drift_gian"),
])
def test_bad_drift_settings_name_the_key(schedule, named):
    with pytest.raises(ScheduleError, match=named):
        check(schedule)


def test_drift_defaults_fill_in():
    schedule = check({"momentum": 0.5, "drift_gain": 0.05})
    assert schedule.get(DriftIntegral) == DriftIntegral(drift_gain=0.05)


def _layout3_file(tmp_path):
    """A random network saved the way layout 3 saved it: 26 inputs, no ``sway``."""
    mlp = random_mlp(np.random.default_rng(5), hidden=(8,))
    path = mlp.save(tmp_path / "net")
    description = json.loads(path.read_text())
    layout = description["observation_layout"]
    assert layout["fields"][-1] == "sway"
    layout.update(version=3, size=OBS_SIZE - 1, fields=layout["fields"][:-1])
    description["normalisation"]["mean"] = description["normalisation"]["mean"][:-1]
    description["normalisation"]["var"] = description["normalisation"]["var"][:-1]
    w0, b0 = mlp.layers[0][0][:, :-1], mlp.layers[0][1]
    arrays = {"w0": w0, "b0": b0, **{f"{k}{i}": a for i, (w, b, _) in enumerate(mlp.layers) if i > 0
                                     for k, a in (("w", w), ("b", b))}}
    np.savez(tmp_path / "net.npz", **arrays)
    path.write_text(json.dumps(description))
    return path, mlp, w0


def test_a_layout_3_file_loads_and_ignores_sway(tmp_path):
    path, mlp, w0 = _layout3_file(tmp_path)
    loaded = load_policy(path)
    assert loaded.layers[0][0].shape == (w0.shape[0], OBS_SIZE)
    np.testing.assert_array_equal(loaded.layers[0][0][:, -1], 0.0)
    obs = np.random.default_rng(2).uniform(-1, 1, (50, OBS_SIZE)).astype(np.float32)
    swayed = obs.copy()
    swayed[:, OBS_INDEX["sway"]] = 5.0
    np.testing.assert_array_equal(loaded.act(obs), loaded.act(swayed))
    # the same network reading the 26 fields by hand
    x = np.clip((obs[:, :-1] - loaded.obs_mean[:-1]) * loaded._inv_std[:-1], -10, 10)
    x = x @ w0.T + mlp.layers[0][1]
    x = np.tanh(x) @ mlp.layers[1][0].T + mlp.layers[1][1]
    np.testing.assert_allclose(loaded.mean_action(obs), x[:, 0], atol=1e-5)


def test_a_reordered_or_foreign_layout_still_fails(tmp_path):
    path, _, _ = _layout3_file(tmp_path)
    description = json.loads(path.read_text())
    fields = description["observation_layout"]["fields"]
    fields[0], fields[1] = fields[1], fields[0]
    path.write_text(json.dumps(description))
    with pytest.raises(PolicyError, match="observation layout does not match"):
        load_policy(path)


def test_sway_reads_the_lateral_speed_in_2d_and_nothing_in_centerline():
    scenario = load_scenario("paper-b")
    rng = np.random.default_rng(0)
    for dynamics, swaying in (("2d", True), ("centerline", False)):
        sim = ChainSim(scenario, batch_size=2, dynamics=dynamics)
        sim.reset(seed=1)
        top = 0.0
        for _ in range(200):
            sim.step(rng.uniform(-1, 1, (2, scenario.relays)))
            top = max(top, float(sim.observations()[..., OBS_INDEX["sway"]].max()))
        assert (top > 0.01) == swaying, dynamics
    assert OBS_FIELDS[-1][0] == "sway"


def test_the_shipped_ppo_carries_the_integral_and_it_is_idle_in_centerline():
    ppo = make_policy("ppo")
    assert ppo.schedule.get(DriftIntegral).drift_gain > 0
    plain = make_policy("ppo")
    plain.schedule = plain.schedule.without(DriftIntegral)
    with_drift = run_episode("paper-b", ppo, seed=3, dynamics="centerline")
    without = run_episode("paper-b", plain, seed=3, dynamics="centerline")
    np.testing.assert_array_equal(with_drift["relay_command_mps"], without["relay_command_mps"])
    swayed = run_episode("paper-b", make_policy("ppo"), seed=3, dynamics="2d")
    unswayed = run_episode("paper-b", plain, seed=3, dynamics="2d")
    assert not np.array_equal(swayed["relay_command_mps"], unswayed["relay_command_mps"])
