"""Maps where a link through a wall beats the corridor: the serpentine and rooms presets,
the procedural serpentine family, and their validation."""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest

from uchain_marl.cli import main
from uchain_marl.eval.oracle import MapOracle
from uchain_marl.policies.registry import make_policy
from uchain_marl.sim.core import FLYING, ChainSim
from uchain_marl.sim.radio import RadioModel
from uchain_marl.sim.scenario import ScenarioError, load_scenario, parse_scenario
from uchain_marl.sim.tunnel import TunnelBatch, serpentine_tunnel

NON_MONOTONE = ("serpentine", "rooms", "serpentine-random")
#: control steps of the short flights (60 s at 5 Hz)
SHORT_FLIGHT_STEPS = 300


@pytest.mark.parametrize("name", NON_MONOTONE)
def test_the_presets_fly_a_short_episode(name):
    scenario = load_scenario(name)
    assert scenario.radio.shadowing == "multiwall"
    sim = ChainSim(scenario, batch_size=2, backend="numpy")
    sim.reset(seed=5)
    policy = make_policy("uchain-k").bind(scenario.radio)
    for _ in range(SHORT_FLIGHT_STEPS):
        result = sim.step(policy.act(sim.observations()))
        assert np.all(np.isfinite(result.bottleneck_db))
    # the head has explored 60 s at 0.2 m/s, and the chain holds the link
    explored_m = scenario.head.speed_mps * SHORT_FLIGHT_STEPS * scenario.radio.control_dt_s
    assert np.all(sim.s[:, 0] > 0.8 * explored_m)
    assert np.all(result.connected)
    assert np.all((sim.status == FLYING).sum(axis=1) >= 1)


@pytest.mark.parametrize("name", ["serpentine", "rooms"])
def test_a_link_through_the_wall_beats_the_way_round(name):
    """From the base, a point farther along the map reads better, by more than a wall's loss,
    than one before it: RSSI is not monotone along the path."""
    scenario = load_scenario(name)
    oracle = MapOracle(scenario.tunnel, scenario.radio)
    s = np.linspace(0.5, scenario.tunnel.length_m, 400)
    profile = oracle.link_db(np.zeros_like(s), s)
    assert np.max(np.maximum.accumulate(profile) - profile) > scenario.radio.wall_loss_db
    assert np.isfinite(oracle.exact_below_level_db())


def test_procedural_serpentines_are_seeded_and_keep_thin_rock_between_legs():
    for seed in range(20):
        draw = {"legs": (3, 3), "rock_m": (0.4, 0.4), "room_probability": 0.5}
        tunnel = serpentine_tunnel(np.random.default_rng(seed), **draw)
        again = serpentine_tunnel(np.random.default_rng(seed), **draw)
        assert np.array_equal(tunnel.points_m, again.points_m)
        # the legs (the segments along x) sit on three rows
        seg = np.diff(tunnel.points_m, axis=0)
        assert len(np.unique(np.round(tunnel.points_m[:-1][seg[:, 1] == 0, 1], 9))) == 3
        # corridor legs: straight across from the middle of leg 0 to leg 1, one wall of 0.4 m
        corridors = serpentine_tunnel(np.random.default_rng(seed), legs=(3, 3), rock_m=(0.4, 0.4))
        (_, _), (end0, _), (_, row1), (end1, _) = corridors.points_m[:4]
        x = end0 - 0.5 * min(end0, end0 - end1)
        _, rock, runs = TunnelBatch([corridors]).obstruction_runs(np.array([[[x, 0.0]]]),
                                                                  np.array([[[x, row1]]]))
        assert runs[0, 0] == 1 and rock[0, 0] == pytest.approx(0.4)


def test_the_procedural_preset_draws_a_new_serpentine_per_seed():
    scenario = load_scenario("serpentine-random")
    first, second = (scenario.tunnel_for_seed(s) for s in (1, 2))
    assert not np.array_equal(first.points_m, second.points_m)
    for tunnel in (first, second):
        assert tunnel.length_m >= scenario.head.reach_m
        radio = RadioModel(scenario.radio, TunnelBatch([tunnel]))
        assert np.isfinite(radio.true_rssi(tunnel.points_m[None, :-1], tunnel.points_m[None, 1:])).all()


@pytest.mark.parametrize(("procedural", "field", "detail"), [
    ({"layout": "spiral"}, "tunnel.procedural.layout", "one of"),
    ({"layout": "serpentine", "n_segments": [2, 3]}, "tunnel.procedural.n_segments", "not a key"),
    ({"layout": "serpentine", "rock_m": [0.5, 0.1]}, "tunnel.procedural.rock_m", "above high"),
    ({"layout": "serpentine", "legs": [2, 100]}, "tunnel.procedural.legs", "at most"),
    ({"layout": "serpentine", "legs": [2.5, 3]}, "tunnel.procedural.legs", "integers"),
    ({"layout": "corridor", "leg_m": [2, 3]}, "tunnel.procedural.leg_m", "not a key"),
])
def test_bad_procedural_layouts_name_the_field(procedural, field, detail):
    raw = copy.deepcopy(load_scenario("serpentine-random").raw)
    raw["tunnel"] = {"procedural": procedural}
    with pytest.raises(ScenarioError, match=rf"^maps\.json: {field}: .*{detail}"):
        parse_scenario(raw, "maps.json")


@pytest.mark.parametrize(("radio", "detail"), [
    ({"shadowing": "multiwall", "wall_loss_db": float("nan")}, "must be finite"),
    ({"shadowing": "multiwall", "wall_loss_db": -5}, "must be >= 0"),
    ({"shadowing": "multiwall", "wall_loss_db": 90}, "must be <= rssi_lost_db"),
    ({"shadowing": "multiwall", "wall_loss_db": "5 dB"}, "must be a number"),
])
def test_bad_wall_loss_exits_2_naming_the_file_and_field(capsys, tmp_path, radio, detail):
    raw = copy.deepcopy(load_scenario("serpentine").raw)
    raw["radio"] = {"preset": "paper", **radio}
    path = tmp_path / "walls.json"
    path.write_text(json.dumps(raw))  # NaN as the JSON literal Python writes
    code = main(["simulate", "--tunnel", str(path), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1 and f"{path}: radio.wall_loss_db: {detail}" in err[0]
    assert not (tmp_path / "out").exists()
