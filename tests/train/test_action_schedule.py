"""TrainConfig.action_schedule: uchain-ma's schedule after the network, in training and in the policy file."""

from __future__ import annotations

import json

import numpy as np
import pytest

from uchain_marl.cli import main
from uchain_marl.policies.learned import SCHEDULED_ACTION_RULE, load_policy
from uchain_marl.policies.registry import PolicyError
from uchain_marl.schedule import ActionSchedule, Anneal, Momentum
from uchain_marl.sim.observation import OBS_INDEX, OBS_SIZE
from uchain_marl.sim.radio import RadioParams
from uchain_marl.train.config import ConfigError, config_from_dict
from uchain_marl.train.ppo import make_vec_env, schedule_wrapper, train

from .test_train import TINY

SCHEDULE = {"momentum": 0.5, "anneal_s": 3.0}
#: its annealing and momentum stages, to compute what the chains should fly
STAGES = ActionSchedule((Anneal(anneal_s=3.0), Momentum(momentum=0.5)))


@pytest.fixture(scope="module")
def scheduled(tmp_path_factory):
    out = tmp_path_factory.mktemp("scheduled")
    train(config_from_dict({**TINY, "action_schedule": SCHEDULE}), out, progress=False, verbose=False)
    return out


def test_the_saved_policy_carries_the_schedule_and_applies_it(scheduled):
    description = json.loads((scheduled / "final" / "policy.json").read_text())
    assert description["schedule"] == SCHEDULE
    assert description["action"] == SCHEDULED_ACTION_RULE
    policy = load_policy(scheduled / "final")
    params = RadioParams()
    rng = np.random.default_rng(0)
    obs = rng.uniform(-1, 1, (200, OBS_SIZE)).astype(np.float32)
    obs[:, OBS_INDEX["active"]] = 1.0
    obs[:, OBS_INDEX["settled"]] = rng.uniform(0.0, 0.95, 200)
    with pytest.raises(PolicyError, match="bind"):
        policy.act(obs)
    policy.bind(params)
    plain = np.clip(policy.mean_action(obs), -1, 1).astype(float)
    expected = np.clip(STAGES.speed_mps(plain * params.max_speed_mps, obs, params)
                       / params.max_speed_mps, -1, 1)
    np.testing.assert_allclose(policy.act(obs), expected)
    assert not np.allclose(policy.act(obs), plain)  # the schedule changes the actions


def test_the_chains_fly_the_scheduled_actions():
    config = config_from_dict({**TINY, "action_schedule": SCHEDULE})
    base = make_vec_env(config)
    env = schedule_wrapper(base, config.action_schedule)
    handed: list[np.ndarray] = []
    step_async = base.step_async
    base.step_async = lambda actions: (handed.append(np.array(actions)), step_async(actions))[1]
    obs = env.reset()
    rng = np.random.default_rng(1)
    params = base.groups[0].sim.params
    top = params.max_speed_mps
    settled_seen = 0.0
    for _ in range(60):  # relays take off, settle, and command
        actions = rng.uniform(-1, 1, (env.num_envs, 1)).astype(np.float32)
        expected = np.clip(STAGES.speed_mps(actions[:, 0] * top, obs, params) / top, -1, 1)
        settled_seen = max(settled_seen, float(obs[:, OBS_INDEX["settled"]].max()))
        obs, *_ = env.step(actions)
        np.testing.assert_allclose(handed[-1].reshape(-1), np.float32(expected), atol=1e-7)
    # the schedule's inputs were live: some relay had settled and last commands were read
    assert settled_seen > 0.0


@pytest.mark.parametrize("schedule, named", [
    ({"momentum": 1.0, "anneal_s": 3.0}, "action_schedule.momentum"),
    ({"momentum": 0.5, "anneal_s": 0}, "action_schedule.anneal_s"),
    ({"momentum": "0.5"}, "action_schedule.momentum"),
    ({"mometum": 0.5}, "action_schedule"),
    ({"momentum": 0.5, "anneal_s": 3.0, "reset_db": -1}, "action_schedule.reset_db"),
    ({"momentum": 0.5, "reset_db": 2.0}, "action_schedule.reset_db"),
    ({"momentum": 0.5, "base_lean_db": -1}, "action_schedule.base_lean_db"),
    ({"momentum": 0.5, "base_lean_band_db": 2.0}, "base_lean_band_db set the base-margin lean"),
    ([0.5, 3.0], "action_schedule"),
])
def test_bad_schedules_exit_2_naming_the_key(schedule, named, tmp_path):
    with pytest.raises(ConfigError, match=named):
        config_from_dict({"action_schedule": schedule})
    config = tmp_path / "bad.json"
    config.write_text(json.dumps({"action_schedule": schedule}))
    assert main(["train", "--config", str(config), "--out", str(tmp_path / "out")]) == 2
    assert not (tmp_path / "out").exists()


def test_a_schedule_with_a_teacher_is_refused():
    with pytest.raises(ConfigError, match="action_schedule and teacher.policy"):
        config_from_dict({"action_schedule": SCHEDULE, "teacher": {"policy": "uchain-ma"}})


def test_a_policy_file_with_a_bad_schedule_names_it(scheduled, tmp_path):
    description = json.loads((scheduled / "final" / "policy.json").read_text())
    description["schedule"] = {"momentum": -0.1, "anneal_s": 3.0}
    description["weights"] = str(scheduled / "final" / "policy.npz")
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(description))
    with pytest.raises(PolicyError, match="schedule.momentum"):
        load_policy(bad)


def test_the_training_wrapper_keeps_each_slots_drift_integral():
    drift_schedule = {**SCHEDULE, "drift_gain": 0.05}
    config = config_from_dict({**TINY, "dynamics": "2d", "action_schedule": drift_schedule})
    base = make_vec_env(config)
    env = schedule_wrapper(base, config.action_schedule)
    handed: list[np.ndarray] = []
    step_async = base.step_async
    base.step_async = lambda actions: (handed.append(np.array(actions)), step_async(actions))[1]
    obs = env.reset()
    params = base.groups[0].sim.params
    mirror = np.zeros(env.num_envs)
    rng = np.random.default_rng(2)
    ended = 0
    for _ in range(150):  # paper-b in 2-D: the relay past the first turn sways
        actions = rng.uniform(-1, 1, (env.num_envs, 1)).astype(np.float32)
        expected = config.action_schedule.action(actions[:, 0], obs, params, {"drift": mirror})
        obs, _, dones, _ = env.step(actions)
        np.testing.assert_allclose(handed[-1].reshape(-1), np.float32(expected), atol=1e-7)
        np.testing.assert_allclose(env.state["drift"], np.where(dones, 0.0, mirror))
        mirror[dones] = 0.0
        ended += int(dones.sum())
    assert np.abs(mirror).max() > 1e-3, "some slot should have integrated"
    assert ended > 0, "episodes should end (and their integrals clear) within the run"


def test_the_training_wrapper_hands_up_leaned_observations():
    """A lean in the schedule: PPO (through VecNormalize) reads what the saved policy's network
    reads, terminal observations included, and the schedule after it reads them too."""
    lean = {**SCHEDULE, "base_lean_db": 1.5, "base_lean_band_db": 30.0}  # a band that every link is in
    config = config_from_dict({**TINY, "action_schedule": lean})
    base = make_vec_env(config)
    env = schedule_wrapper(base, config.action_schedule)
    seen: list[tuple] = []
    step_wait = base.step_wait

    def recorded_step_wait():
        out = step_wait()  # the wrapper leans the infos' terminal observations in place: keep copies
        terminals = [info.get("terminal_observation", np.zeros(0)).copy() for info in out[3]]
        seen.append((out[0].copy(), terminals))
        return out

    base.step_wait = recorded_step_wait
    params = base.groups[0].sim.params
    obs = env.reset()
    rng = np.random.default_rng(3)
    leaned = terminal = 0
    for _ in range(150):
        actions = rng.uniform(-1, 1, (env.num_envs, 1)).astype(np.float32)
        obs, _, dones, infos = env.step(actions)
        raw_obs, raw_terminals = seen[-1]
        np.testing.assert_array_equal(obs, config.action_schedule.observe(raw_obs, params))
        leaned += int((obs != raw_obs).any(axis=1).sum())
        for slot in np.flatnonzero(dones):
            want = config.action_schedule.observe(raw_terminals[slot], params)
            np.testing.assert_array_equal(infos[slot]["terminal_observation"], want)
            terminal += 1
    assert leaned > 0, "relays next to the base should have leaned"
    assert terminal > 0, "episodes should end within the run"
