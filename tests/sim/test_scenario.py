"""Scenario files: presets load and run; bad files raise ScenarioError naming file and field."""

from __future__ import annotations

import copy
import json
import re

import numpy as np
import pytest

from uchain_marl.sim.core import ChainSim
from uchain_marl.sim.scenario import Scenario, ScenarioError, load_scenario, preset_names

VALID = {
    "name": "l-turn",
    "tunnel": {"centerline": [[0, 0], [12, 0], [12, 10]], "width_m": 1.2},
    "head": {"mode": "static", "position_m": 20.0},
    "relays": 4,
    "start": "random",
    "duration_s": 120,
    "radio": "paper",
    "seed": 0,
}


def test_the_documented_presets_exist():
    assert {"paper-a", "paper-b", "paper-c", "paper-explore", "straight", "random"} <= set(preset_names())


@pytest.mark.parametrize("name", preset_names())
def test_every_preset_loads_and_steps(name):
    scenario = load_scenario(name)
    assert isinstance(scenario, Scenario)
    assert scenario.n_steps > 0
    sim = ChainSim(scenario, batch_size=2)
    sim.reset(seed=0)
    for _ in range(3):
        result = sim.step(np.zeros((2, scenario.relays)))
    assert np.all(np.isfinite(result.bottleneck_db))
    assert sim.observations().shape[:2] == (2, scenario.relays)


def test_the_design_example_loads_from_a_file(tmp_path):
    path = tmp_path / "l-turn.json"
    path.write_text(json.dumps(VALID))
    scenario = load_scenario(path)
    assert scenario.name == "l-turn"
    assert scenario.relays == 4
    assert scenario.tunnel.length_m == pytest.approx(22.0)
    assert load_scenario(str(path)).head.position_m == 20.0


def _broken(tmp_path, edit) -> str:
    data = copy.deepcopy(VALID)
    edit(data)
    path = tmp_path / "broken.json"
    path.write_text(json.dumps(data))
    return str(path)


def _remove(*keys):
    def edit(data):
        target = data
        for key in keys[:-1]:
            target = target[key]
        del target[keys[-1]]
    return edit


def _set(value, *keys):
    def edit(data):
        target = data
        for key in keys[:-1]:
            target = target[key]
        target[keys[-1]] = value
    return edit


@pytest.mark.parametrize(
    ("edit", "field", "detail"),
    [
        (_remove("tunnel"), "tunnel", "missing"),
        (_remove("relays"), "relays", "missing"),
        (_remove("tunnel", "width_m"), "tunnel.width_m", "missing"),
        (_remove("head", "position_m"), "head.position_m", "missing"),
        (_set("four", "relays"), "relays", "integer"),
        (_set(2.5, "relays"), "relays", "integer"),
        (_set("long", "duration_s"), "duration_s", "number"),
        (_set(True, "head", "position_m"), "head.position_m", "number"),
        (_set(-1, "seed"), "seed", "must be an integer in [0, "),
        (_set([1, 2], "tunnel"), "tunnel", "object"),
        (_set("fly", "head", "mode"), "head.mode", "one of"),
        (_set("ground", "start"), "start", "one of"),
        (_set("3d", "dynamics"), "dynamics", "one of"),
        (_set(0.0, "tunnel", "width_m"), "tunnel.width_m", "must be in (0, "),
        (_set([[0, 0]], "tunnel", "centerline"), "tunnel.centerline", "list of 2 to"),
        (_set({"noise_var_db2": -1}, "radio"), "radio.noise_var_db2", ">= 0"),
        (_set("papr", "radio"), "radio", "did you mean 'paper'"),
        (_set(30.0, "head", "position_m"), "head", "past the tunnel's end"),
    ],
)
def test_bad_files_raise_scenario_error_naming_file_and_field(tmp_path, edit, field, detail):
    path = _broken(tmp_path, edit)
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    message = str(info.value)
    assert message.startswith(f"{path}: {field}"), message
    assert detail in message


@pytest.mark.parametrize(
    ("edit", "key", "suggestion"),
    [
        (_set(3, "relay"), "relay", "relays"),
        (_set(1.0, "duration"), "duration", "duration_s"),
        (_set(2.0, "head", "positon_m"), "head.positon_m", "position_m"),
        (_set(1.2, "tunnel", "width"), "tunnel.width", "width_m"),
    ],
)
def test_unknown_keys_suggest_the_closest(tmp_path, edit, key, suggestion):
    path = _broken(tmp_path, edit)
    with pytest.raises(ScenarioError, match=re.escape(f"{path}: {key}: unknown key (did you mean "
                                                      f"'{suggestion}'?)")):
        load_scenario(path)


def test_explore_head_past_the_end_is_rejected(tmp_path):
    # 0.5 m start + 0.3 m/s x 80 s = 24.5 m > 22 m of tunnel
    path = _broken(tmp_path, _set({"mode": "explore", "speed_mps": 0.3, "travel_s": 80.0}, "head"))
    with pytest.raises(ScenarioError, match=re.escape(f"{path}: head: the head would reach 24.50 m")):
        load_scenario(path)


def test_invalid_json_names_the_file_and_the_position(tmp_path):
    path = tmp_path / "bad.json"
    path.write_text('{"name": "x",\n "relays": 3,,}')
    with pytest.raises(ScenarioError, match=re.escape(f"{path}: not valid JSON") + ".*line 2"):
        load_scenario(path)


def test_not_an_object_and_missing_files(tmp_path):
    path = tmp_path / "list.json"
    path.write_text("[1, 2]")
    with pytest.raises(ScenarioError, match=re.escape(f"{path}: a scenario must be a JSON object")):
        load_scenario(path)
    with pytest.raises(ScenarioError, match="did you mean 'paper-a'"):
        load_scenario("paper-aa")


def test_scenario_error_is_a_value_error():
    assert issubclass(ScenarioError, ValueError)


def test_radio_overrides_and_with_overrides_revalidate():
    scenario = load_scenario({**VALID, "radio": {"preset": "firmware", "packet_loss": 0.0}})
    assert scenario.radio.packet_loss == 0.0
    assert scenario.radio.control_dt_s == 0.1
    quiet = load_scenario("paper-a").with_overrides(radio={"noise_var_db2": 0.0})
    assert quiet.radio.noise_var_db2 == 0.0
    assert quiet.radio.packet_loss == load_scenario("paper-a").radio.packet_loss
    with pytest.raises(ScenarioError, match="relays"):
        load_scenario("paper-a").with_overrides(relays=-1)
