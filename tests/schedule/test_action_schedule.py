"""ActionSchedule: its typed stages, their JSON form, their order, and what a schedule refuses."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tests.random_policy import random_mlp
from uchain_marl.policies.learned import ACTION_RULE, load_policy, shipped_policy_path
from uchain_marl.schedule import ActionSchedule, Anneal, BaseLean, DriftIntegral, Momentum, ScheduleError
from uchain_marl.schedule.emit import OnnxGraph
from uchain_marl.sim.observation import OBS_SIZE
from uchain_marl.sim.radio import RadioParams
from uchain_marl.train.config import config_from_dict, load_config


def test_the_shipped_files_schedule_reads_and_writes_back_the_same_json() -> None:
    saved = json.loads(shipped_policy_path().read_text())["schedule"]
    schedule = ActionSchedule.from_json(saved, "ppo.json: schedule")
    assert [type(stage) for stage in schedule] == [BaseLean, Anneal, Momentum, DriftIntegral]
    assert list(schedule.to_json().items()) == list(saved.items())  # same keys, same order
    assert ActionSchedule.from_json(schedule.to_json(), "again") == schedule


def test_stages_run_in_their_roles_order_whatever_order_they_are_given_in() -> None:
    given = (DriftIntegral(drift_gain=0.1), Momentum(momentum=0.5), BaseLean(base_lean_db=1.0),
             Anneal(anneal_s=2.0))
    assert [type(s) for s in ActionSchedule(given)] == [BaseLean, Anneal, Momentum, DriftIntegral]
    with pytest.raises(ScheduleError, match="at most one momentum"):
        ActionSchedule((Momentum(momentum=0.5), Momentum(momentum=0.2)))


@pytest.mark.parametrize("build, named", [
    (lambda: Anneal(anneal_s=-1.0), "anneal_s: must be a number > 0, got -1.0"),
    (lambda: Anneal(anneal_s=2.0, reset_db=float("inf")), "reset_db: must be a number > 0 or null"),
    (lambda: Momentum(momentum=1.0), r"momentum: must be a number in \[0, 1\)"),
    (lambda: Momentum(momentum=0.0), "switches the momentum off"),
    (lambda: DriftIntegral(drift_gain=0.1, drift_leak=True), "drift_leak: must be a number"),
    (lambda: BaseLean(base_lean_db="1"), "base_lean_db: must be a number > 0"),
])
def test_a_stage_built_in_code_is_checked_like_one_read_from_json(build, named: str) -> None:
    with pytest.raises(ScheduleError, match=named):
        build()


def test_a_schedule_without_stages_is_no_schedule(tmp_path) -> None:
    for data in (None, {}, {"momentum": 0.0, "anneal_s": None}, {"momentum": None}):
        assert not ActionSchedule.from_json(data, "test")
    mlp = random_mlp(np.random.default_rng(0), hidden=(4,))
    mlp.schedule = ActionSchedule()
    description = json.loads(mlp.save(tmp_path / "net").read_text())
    assert "schedule" not in description and description["action"] == ACTION_RULE
    obs = np.random.default_rng(1).uniform(-1, 1, (8, OBS_SIZE)).astype(np.float32)
    # neither is bound to a preset: without a schedule none is needed
    np.testing.assert_array_equal(load_policy(tmp_path / "net.json").act(obs), mlp.act(obs))


def test_a_stateful_schedule_needs_its_state_shaped_like_the_speeds() -> None:
    schedule = ActionSchedule((DriftIntegral(drift_gain=0.1),))
    obs = np.zeros((3, OBS_SIZE), np.float32)
    assert schedule.state_names == ("drift",)
    with pytest.raises(ValueError, match=r"state 'drift'.*\(3,\), got \(2,\)"):
        schedule.action(np.zeros(3), obs, RadioParams(), {"drift": np.zeros(2)})
    state = schedule.initial_state((3,))
    schedule.action(np.zeros(3), obs, RadioParams(), state)
    np.testing.assert_array_equal(state["drift"], 0.0)


def test_the_training_config_holds_the_typed_schedule_and_writes_its_json(tmp_path) -> None:
    data = {"momentum": 0.5, "anneal_s": 3.0, "drift_gain": 0.05}
    config = config_from_dict({"action_schedule": data})
    assert config.action_schedule == ActionSchedule((Anneal(anneal_s=3.0), Momentum(momentum=0.5),
                                                     DriftIntegral(drift_gain=0.05)))
    written = config.to_json()["action_schedule"]
    assert written == config.action_schedule.to_json()
    path = tmp_path / "config.json"
    path.write_text(json.dumps(config.to_json()))
    assert load_config(path).action_schedule == config.action_schedule
    assert config_from_dict({}).to_json()["action_schedule"] is None


def test_onnx_names_are_assigned_once() -> None:
    graph = OnnxGraph()
    graph.scalar("one", 1.0)
    assert graph.scalar("one", 1.0) == "one"  # the same constant again is shared
    with pytest.raises(ValueError, match="two different values"):
        graph.scalar("one", 2.0)
    with pytest.raises(ValueError, match="named twice"):
        graph.node("Abs", ["x"], "one")
