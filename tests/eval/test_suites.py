"""Benchmark suites: seed splits that never overlap, suite files and family references,
``uchain eval --suite`` and its per-family table, the training config's split guard,
and the procedural turn patterns the families draw."""

from __future__ import annotations

import csv
import itertools
import json

import numpy as np
import pytest

from uchain_marl.cli import main
from uchain_marl.errors import ScenarioError
from uchain_marl.eval.suites import NO, OPEN, YES, family_rows, verdict
from uchain_marl.sim.scenario import load_scenario, parse_scenario
from uchain_marl.sim.suite import SPLITS, SuiteError, load_suite, split_seeds, suite_names
from uchain_marl.sim.tunnel import random_tunnel
from uchain_marl.train.config import ConfigError, config_from_dict

TINY_FAMILY = {"tunnel": {"procedural": {"turns": "L", "segment_m": [6.0, 7.0], "width_m": [1.2, 1.4],
                                         "room_probability": 0.0}},
               "head": {"mode": "explore", "speed_mps": 0.3, "travel_s": 10.0},
               "relays": 2, "start": "base", "duration_s": 8, "dynamics": "centerline",
               "radio": {"preset": "paper", "rssi_takeoff_db": 52.0}}


@pytest.fixture
def tiny_suite(tmp_path):
    path = tmp_path / "tiny.json"
    path.write_text(json.dumps({"name": "tiny", "test_seeds": 2,
                                "families": {"bend": TINY_FAMILY, "straight": "straight"}}))
    return path


# ------------------------------------------------------------------- splits
def test_the_splits_never_overlap_and_training_is_not_an_evaluation_split():
    for (a, (a_low, a_high)), (b, (b_low, b_high)) in itertools.combinations(SPLITS.items(), 2):
        assert a_high <= b_low or b_high <= a_low, (a, b)
    assert all(low < high for low, high in SPLITS.values())
    seeds = split_seeds("test", 3)
    assert seeds == [SPLITS["test"][0] + k for k in range(3)]
    assert split_seeds("validation", 1) == [SPLITS["validation"][0]]


@pytest.mark.parametrize("split, count, message", [
    ("test", SPLITS["test"][1] - SPLITS["test"][0] + 1, "leave the test split"),
    ("holdout", 1, "split: must be one of"),
])
def test_seeds_that_would_leave_a_split_are_refused(split, count, message):
    with pytest.raises(SuiteError, match=message):
        split_seeds(split, count)


def test_every_shipped_family_is_a_scenario_whose_tunnel_changes_with_the_seed():
    for name in suite_names():
        suite = load_suite(name)
        for reference in suite.references():
            scenario = load_scenario(reference)
            assert scenario.name == reference.rpartition("/")[2]
            first, second = split_seeds("test", 2)
            if scenario.tunnel is None:
                assert not np.array_equal(scenario.tunnel_for_seed(first).points_m,
                                          scenario.tunnel_for_seed(second).points_m), reference


def test_the_training_config_keeps_its_seeds_in_the_train_split_and_eval_in_validation():
    family = {"groups": [{"scenario": "suite:heldout/long-l", "n_envs": 4}], "total_timesteps": 10_000}
    assert config_from_dict(family).groups[0].scenario == "suite:heldout/long-l"
    # 4 chains of 6 relays: 7 rollouts of 64 steps, under one 950-step episode, so each chain
    # begins at most 2 episodes: seeds seed .. seed + 7
    end = SPLITS["train"][1]
    assert config_from_dict({**family, "seed": end - 8}).seed == end - 8
    with pytest.raises(ConfigError, match=r"^seed: .* leave the train split"):
        config_from_dict({**family, "seed": end - 7})
    with pytest.raises(ConfigError, match=r"^eval.seed_offset: .* leave the validation split"):
        config_from_dict({**family, "eval": {"seed_offset": SPLITS["test"][0]}})
    with pytest.raises(ConfigError, match="no such family"):
        config_from_dict({"groups": [{"scenario": "suite:heldout/long-q", "n_envs": 4}]})


# ------------------------------------------------------------ turn patterns
def _headings_deg(tunnel) -> np.ndarray:
    seg = np.diff(tunnel.points_m, axis=0)
    return np.round(np.degrees(np.arctan2(seg[:, 1], seg[:, 0])))


@pytest.mark.parametrize("turns, headings", [
    ("L", [0, 90]), ("LL", [0, 90, 180]), ("LLRR", [0, 90, 180, 90, 0]), ("LR", [0, 90, 0])])
def test_a_turn_pattern_draws_its_shape(turns, headings):
    for seed in range(3):
        tunnel = random_tunnel(np.random.default_rng(seed), segment_m=(6.0, 8.0), width_m=(1.2, 1.4),
                               room_probability=0.0, turns=turns)
        assert _headings_deg(tunnel).tolist() == headings


def test_a_zigzag_draws_its_number_of_turns_alternating():
    counts = set()
    for seed in range(12):
        tunnel = random_tunnel(np.random.default_rng(seed), segment_m=(5.0, 6.0), width_m=(1.2, 1.4),
                               room_probability=0.0, turns="LR", n_turns=(3, 5), turn_deg=(45.0, 90.0))
        turn = np.diff(_headings_deg(tunnel))
        counts.add(len(turn))
        assert np.all(turn[::2] > 0) and np.all(turn[1::2] < 0)
        assert np.all((np.abs(turn) >= 45) & (np.abs(turn) <= 90))
    assert counts == {3, 4, 5}


@pytest.mark.parametrize("recipe, field", [
    ({"turns": "LX"}, "tunnel.procedural.turns"),
    ({"turns": 3}, "tunnel.procedural.turns"),
    ({"n_turns": [2, 3]}, "tunnel.procedural.n_turns"),
    ({"turn_deg": [30, 60]}, "tunnel.procedural.turn_deg"),
    ({"turns": "LR", "n_segments": [3, 4]}, "tunnel.procedural.n_segments"),
    ({"turns": "LR", "max_turn_deg": 45}, "tunnel.procedural.max_turn_deg"),
    ({"turns": "LR", "turn_deg": [30, 190]}, "tunnel.procedural.turn_deg"),
    ({"turns": "LR", "n_turns": [0, 2]}, "tunnel.procedural.n_turns"),
    ({"width_sd_m": -0.1}, "tunnel.procedural.width_sd_m"),
    ({"layout": "serpentine", "turns": "L"}, "tunnel.procedural.turns"),
])
def test_bad_turn_pattern_keys_name_the_file_and_field(recipe, field):
    lengths = {} if "layout" in recipe else {"segment_m": [9.0, 10.0]}
    with pytest.raises(ScenarioError, match=rf"^bad\.json: {field}: "):
        parse_scenario({"tunnel": {"procedural": {**lengths, **recipe}},
                        "head": {"mode": "static", "position_m": 5.0}, "relays": 1}, "bad.json")


# -------------------------------------------------------------------- table
def _record(family: str, policy: str, seed: int, **metrics) -> dict:
    return {"metrics": {"scenario": family, "policy": policy, "seed": seed, **metrics}}


def test_the_table_judges_each_target_on_the_paired_interval():
    records = []
    for seed in range(6):
        jitter = 0.01 * seed
        records += [
            _record("map", "uchain-k", seed, bottleneck_gap_db=2.0 + jitter, connected_fraction=1.0,
                    position_std_m=0.10 + jitter, excess_relays=0),
            # better gap, same link, std well under 0.7x, no excess: every target holds
            _record("map", "good", seed, bottleneck_gap_db=1.0 + jitter, connected_fraction=1.0,
                    position_std_m=0.03 + jitter / 2, excess_relays=0),
            # worse gap, lost link, std above 0.7x, one excess relay in one run
            _record("map", "bad", seed, bottleneck_gap_db=3.0 + jitter, connected_fraction=0.9 - jitter,
                    position_std_m=0.10 + jitter, excess_relays=int(seed == 0)),
        ]
    rows = {row["policy"]: row for row in family_rows(records, "uchain-k")}
    assert set(rows) == {"good", "bad"}
    good, bad = rows["good"]["targets"], rows["bad"]["targets"]
    assert [good[k]["holds"] for k in good] == [YES] * 4 and rows["good"]["all_hold"]
    assert [bad[k]["holds"] for k in bad] == [NO] * 4 and not rows["bad"]["all_hold"]
    assert good["position_std_m"]["paired"]["mean"] == pytest.approx(
        np.mean([0.03 + 0.005 * s - 0.7 * (0.10 + 0.01 * s) for s in range(6)]))
    assert bad["excess_relays"]["runs_with_excess"] == 1


@pytest.mark.parametrize("mean, half, lower, expected", [
    (-0.5, 0.2, True, YES), (0.5, 0.2, True, NO), (0.1, 0.2, True, OPEN),
    (0.5, 0.2, False, YES), (-0.5, 0.2, False, NO), (0.0, None, False, OPEN)])
def test_a_verdict_needs_the_whole_interval_on_one_side(mean, half, lower, expected):
    assert verdict({"mean": mean, "ci95": half}, lower) == expected


# ---------------------------------------------------------------------- CLI
def test_eval_suite_runs_the_split_and_writes_the_table(tiny_suite, tmp_path, capsys):
    out = tmp_path / "out"
    args = ["eval", "--suite", str(tiny_suite), "--policies", "uchain-k,uchain-t0", "--dynamics",
            "centerline", "--out", str(out), "--no-progress", "--no-figures", "--workers", "1"]
    assert main(args) == 0
    with open(out / "runs.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert {r["scenario"] for r in rows} == {"bend", "straight"}
    assert sorted({int(r["seed"]) for r in rows}) == split_seeds("test", 2)
    table = (out / "suite.md").read_text()
    assert "| bend | uchain-t0 |" in table and "| straight | uchain-t0 |" in table
    saved = json.loads((out / "suite.json").read_text())
    assert saved["split"] == "test" and len(saved["rows"]) == 2
    runs_before = sorted(p.stat().st_mtime_ns for p in (out / "runs").iterdir())
    assert main(args) == 0  # resumes: nothing is flown again
    assert sorted(p.stat().st_mtime_ns for p in (out / "runs").iterdir()) == runs_before
    validation = tmp_path / "validation"
    assert main(["eval", "--suite", str(tiny_suite), "--split", "validation", "--replicates", "1",
                 "--policies", "uchain-k", "--dynamics", "centerline", "--out", str(validation),
                 "--no-progress", "--no-figures", "--workers", "1"]) == 0
    with open(validation / "runs.csv") as fh:
        assert {int(r["seed"]) for r in csv.DictReader(fh)} == {SPLITS["validation"][0]}


@pytest.mark.parametrize("args, message", [
    (["--suite", "heldot"], "heldot: no such suite or file (did you mean 'heldout'?)"),
    (["--suite", "heldout", "--split", "train"], "argument --split: invalid choice"),
    (["--suite", "heldout", "--first-seed", "5"], "--first-seed: not used with --suite"),
    (["--scenarios", "paper-a"], "--policies: required with --scenarios"),
    (["--scenarios", "paper-a", "--policies", "uchain-k", "--split", "test"], "--split: only with --suite"),
    (["--scenarios", "suite:heldout/zigzag-9", "--policies", "uchain-k"],
     "heldout: families.zigzag-9: no such family"),
])
def test_bad_suite_input_exits_2_with_one_line(args, message, tmp_path, capsys):
    assert _exit_code(["eval", *args, "--out", str(tmp_path / "out"), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("suite, field", [
    ({"name": "x", "test_seeds": 0, "families": {"a": "straight"}}, "test_seeds"),
    ({"name": "x", "test_seeds": 2, "families": {}}, "families"),
    ({"name": "x", "test_seeds": 2, "families": {"a": 3}}, "families.a"),
    ({"name": "x", "test_seeds": 2, "families": {"a": "suite:heldout/long-l"}}, "families.a"),
    ({"name": "x", "test_seeds": 2, "famlies": {}}, "famlies"),
    ({"name": "x", "test_seeds": 2, "families": {"a": {**TINY_FAMILY, "relays": -1}}}, "families.a: relays"),
])
def test_a_bad_suite_file_names_the_file_and_field(suite, field, tmp_path, capsys):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(suite))
    assert main(["eval", "--suite", str(path), "--out", str(tmp_path / "out"), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert f"{path}: {field}" in err and err.count("\n") == 1


def _exit_code(argv: list[str]) -> int:
    """The exit status of ``uchain ARGV``, whether main returns it or argparse exits."""
    try:
        return main(argv)
    except SystemExit as exc:
        return int(exc.code)
