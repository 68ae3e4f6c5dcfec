"""Hostile input, one test per class: every one gets exit code 2 and one line naming the file
and the field (or a ValueError subclass naming them through the API), never a traceback, a
hang or a file written outside the output folder."""

import json
import math
import os
import re
import zipfile

import numpy as np
import pytest

from uchain_marl import limits
from uchain_marl.cli import main
from uchain_marl.policies.learned import load_policy, shipped_policy_path
from uchain_marl.policies.registry import PolicyError
from uchain_marl.robust.fuzz import TINY_SCENARIO
from uchain_marl.sim import tunnel as tunnel_module
from uchain_marl.sim.scenario import ScenarioError, load_scenario, parse_scenario
from uchain_marl.train.config import ConfigError, config_from_dict, load_config

TINY = TINY_SCENARIO


def cli(capsys, argv):
    """Run the CLI in-process: (exit code, stderr lines)."""
    try:
        code = main([str(a) for a in argv])
    except SystemExit as exc:
        code = exc.code
    return code, capsys.readouterr().err.strip().splitlines()


def assert_one_line_exit_2(capsys, argv, *needles):
    code, err = cli(capsys, argv)
    assert code == 2, err
    assert len(err) == 1 and "error:" in err[0] and "Traceback" not in err[0], err
    for needle in needles:
        assert needle in err[0], err[0]
    return err[0]


def write(path, data):
    path.write_text(data if isinstance(data, str) else json.dumps(data))
    return path


def with_(data, **changes):
    return json.loads(json.dumps(data)) | changes


# --------------------------------------------------------------- JSON itself
@pytest.mark.parametrize("text, needle", [
    ("[" * 100_000 + "]" * 100_000, "nest deeper"),
    ('{"a": ' * 40 + "1" + "}" * 40, "nest deeper"),
    ('{"relays": ' + "9" * 5000 + "}", "not usable JSON"),
    ("\ufeff{}", "not valid JSON"),
])
@pytest.mark.parametrize("kind", ["scenario", "policy", "config"])
def test_json_that_python_cannot_hold_is_one_line(tmp_path, capsys, text, needle, kind):
    path = write(tmp_path / "hostile.json", text)
    argv = {"scenario": ["simulate", "--scenario", path, "--out", tmp_path / "o"],
            "policy": ["simulate", "--scenario", "paper-a", "--policy", path, "--out", tmp_path / "o"],
            "config": ["train", "--config", path, "--out", tmp_path / "o"]}[kind]
    assert_one_line_exit_2(capsys, argv, str(path), needle)


def test_a_json_file_larger_than_the_limit_is_refused_unparsed(tmp_path):
    path = write(tmp_path / "big.json", " " * (limits.MAX_JSON_FILE_BYTES + 1) + "{}")
    with pytest.raises(ScenarioError, match="big.json: larger than"):
        load_scenario(path)


def test_a_fifo_is_refused_without_waiting_for_a_writer(tmp_path):
    fifo = tmp_path / "scenario.json"
    os.mkfifo(fifo)
    with pytest.raises(ScenarioError, match="not a regular file"):
        load_scenario(fifo)


# ------------------------------------------------------------ strict numbers
@pytest.mark.parametrize("change, field", [
    ({"tunnel": {"centerline": [[0, 0], [12, 0]], "width_m": "1.5"}}, "tunnel.width_m"),
    ({"tunnel": {"centerline": [[0, 0], [12, 0]], "width_m": True}}, "tunnel.width_m"),
    ({"tunnel": {"centerline": [[0, 0], [12, False]], "width_m": 1.2}}, "tunnel.centerline[1].y"),
    ({"tunnel": {"centerline": [[True, 0], [12, 0]], "width_m": 1.2}}, "tunnel.centerline[0].x"),
    ({"tunnel": {"centerline": [[0, 0], ["12", 0]], "width_m": 1.2}}, "tunnel.centerline[1].x"),
    ({"tunnel": {"centerline": [[0, 0], [12, 0]], "width_m": [True]}}, "tunnel.width_m[0]"),
    ({"head": {"mode": "static", "position_m": True}}, "head.position_m"),
    ({"duration_s": "2"}, "duration_s"),
    ({"relays": 2.0}, "relays"),
    ({"seed": False}, "seed"),
    ({"radio": {"noise_var_db2": True}}, "radio.noise_var_db2"),
    ({"radio": {"physics_substeps": 4.0}}, "radio.physics_substeps"),
])
def test_bools_and_strings_are_not_numbers(change, field):
    with pytest.raises(ScenarioError, match=re.escape(f"<dict>: {field}: must be")):
        parse_scenario(with_(TINY, **change))


@pytest.mark.parametrize("change, field", [
    ({"duration_s": 10**400}, "duration_s"),
    ({"duration_s": -(10**400)}, "duration_s"),
    ({"head": {"mode": "explore", "speed_mps": 10**400, "travel_s": 1}}, "head.speed_mps"),
    ({"head": {"mode": "explore", "speed_mps": 0.2, "travel_s": 10**400}}, "head.travel_s"),
    ({"faults": [{"kind": "pool_exhausted", "at_s": 10**400}]}, "faults[0].at_s"),
    ({"faults": [{"kind": "head_too_fast", "at_s": 0, "duration_s": 1, "speed_mps": 10**400}]},
     "faults[0].speed_mps"),
    ({"faults": [{"kind": "relay_loss", "at_s": 0, "relay": 10**400}]}, "faults[0].relay"),
    ({"seed": 2**63}, "seed"),
    ({"seed": 10**400}, "seed"),
    ({"relays": 10**400}, "relays"),
    ({"radio": {"packet_loss": 10**400}}, "radio.packet_loss"),
    ({"radio": {"physics_substeps": 10**400}}, "radio.physics_substeps"),
    ({"tunnel": {"centerline": [[0, 0], [10**400, 0]], "width_m": 1.2}}, "tunnel.centerline[1].x"),
])
def test_huge_integers_are_refused_with_a_short_message(change, field):
    with pytest.raises(ScenarioError) as info:
        parse_scenario(with_(TINY, **change))
    message = str(info.value)
    assert field in message and len(message) < 300


@pytest.mark.parametrize("change, field", [
    ({"duration_s": math.nan}, "duration_s"),
    ({"duration_s": math.inf}, "duration_s"),
    ({"faults": [{"kind": "pool_exhausted", "at_s": math.inf}]}, "faults[0].at_s"),
    ({"tunnel": {"centerline": [[0, 0], [12, math.inf]], "width_m": 1.2}}, "tunnel.centerline[1].y"),
    ({"radio": {"control_dt_s": math.nan}}, "radio.control_dt_s"),
])
def test_nan_and_infinity_are_refused(change, field):
    with pytest.raises(ScenarioError, match="must be finite"):
        parse_scenario(with_(TINY, **change))


# ------------------------------------------------------------------- limits
@pytest.mark.parametrize("change, field", [
    ({"duration_s": 1e9}, "duration_s"),
    ({"duration_s": limits.MAX_DURATION_S + 1}, "duration_s"),
    ({"radio": {"control_dt_s": 1e-9}}, "radio.control_dt_s"),
    ({"radio": {"control_dt_s": limits.MAX_CONTROL_DT_S * 2}}, "radio.control_dt_s"),
    ({"duration_s": limits.MAX_DURATION_S, "radio": {"control_dt_s": limits.MIN_CONTROL_DT_S}},
     "duration_s"),
    ({"radio": {"physics_substeps": 10**9}}, "radio.physics_substeps"),
    ({"radio": {"physics_substeps": limits.MAX_PHYSICS_SUBSTEPS + 1}}, "radio.physics_substeps"),
    ({"radio": {"max_speed_mps": 1e6}}, "radio.max_speed_mps"),
    ({"radio": {"takeoff_delay_s": 1e12}}, "radio.takeoff_delay_s"),
    ({"relays": limits.MAX_RELAYS + 1}, "relays"),
    ({"seed": -1}, "seed"),
    ({"head": {"mode": "explore", "speed_mps": limits.MAX_SPEED_MPS * 2, "travel_s": 0.1}},
     "head.speed_mps"),
    ({"faults": [{"kind": "head_too_fast", "at_s": 0, "duration_s": 1, "speed_mps": 1e3}]},
     "faults[0].speed_mps"),
    ({"faults": [{"kind": "pool_exhausted", "at_s": 0}] * (limits.MAX_FAULTS + 1)}, "faults"),
    ({"tunnel": {"centerline": [[0, 0], [12, 0]], "width_m": limits.MAX_WIDTH_M * 2}}, "tunnel.width_m"),
    ({"tunnel": {"centerline": [[0, 0], [2 * limits.MAX_COORDINATE_M, 0]], "width_m": 1.2}},
     "tunnel.centerline[1].x"),
    ({"tunnel": {"centerline": [[0.01 * k, 0] for k in range(limits.MAX_CENTERLINE_POINTS + 1)],
                 "width_m": 1.2}}, "tunnel.centerline"),
    ({"tunnel": {"procedural": {"segment_m": [1, 1e9]}}}, "tunnel.procedural.segment_m"),
    ({"tunnel": {"procedural": {"n_segments": [1, 10**6]}}}, "tunnel.procedural.n_segments"),
    ({"tunnel": {"procedural": {"min_length_m": 1e5}}}, "tunnel.procedural.min_length_m"),
    ({"description": "x" * (limits.MAX_TEXT_CHARS + 1)}, "description"),
])
def test_documented_limits_are_enforced_at_load_time(change, field):
    with pytest.raises(ScenarioError, match=re.escape(f"<dict>: {field}")):
        parse_scenario(with_(TINY, **change))


def test_the_largest_allowed_values_load():
    longest = with_(TINY, duration_s=limits.MAX_DURATION_S, seed=limits.MAX_SEED,
                    radio={"physics_substeps": limits.MAX_PHYSICS_SUBSTEPS})
    assert parse_scenario(longest).seed == limits.MAX_SEED


def test_a_procedural_head_past_the_longest_recipe_is_refused_at_load_time():
    data = with_(TINY, tunnel={"procedural": {"n_segments": [2, 3], "segment_m": [4, 5]}},
                 head={"mode": "static", "position_m": 20})
    with pytest.raises(ScenarioError, match="past the longest tunnel the recipe draws at 15.00 m"):
        parse_scenario(data)


# ----------------------------------------------------------- parsing scales
def test_the_sweep_finds_the_same_first_crossing_as_every_pair():
    rng = np.random.default_rng(0)
    brute = 0
    for trial in range(300):
        n = int(rng.integers(3, 12))
        points = rng.integers(0, 5, size=(n, 2)).astype(float) if trial % 2 else rng.normal(size=(n, 2))
        segments = np.stack([points[:-1], points[1:]], axis=1)
        for closed in (False, True):
            pairs = [(i, j) for i in range(len(segments)) for j in range(i + 2, len(segments))
                     if not (closed and i == 0 and j == len(segments) - 1)
                     and tunnel_module._segments_intersect(*segments[i], *segments[j])]
            expected = pairs[0] if pairs else None
            brute += expected is not None
            assert tunnel_module._first_crossing(segments, closed) == expected
    assert brute > 100  # the random polylines do cross


def test_the_swept_enclosure_check_agrees_with_the_parity_ray():
    rng = np.random.default_rng(1)
    for _ in range(40):
        tunnel = tunnel_module.random_tunnel(rng)
        points = np.concatenate([tunnel.points_m, tunnel.polygon(), rng.uniform(-5, 60, size=(200, 2))])
        expected = tunnel_module.TunnelBatch([tunnel]).inside(points[None])[0]
        assert expected.any() and not expected.all()
        np.testing.assert_array_equal(tunnel_module._enclosed(points, tunnel.polygon_edges()), expected)


def test_a_tunnel_of_the_most_centerline_points_loads():
    k = np.arange(limits.MAX_CENTERLINE_POINTS)
    centerline = np.stack([0.5 * k, 0.3 * np.sin(0.2 * k)], axis=1).tolist()
    scenario = parse_scenario(with_(TINY, tunnel={"centerline": centerline, "width_m": 1.0}))
    assert len(scenario.tunnel.points_m) == limits.MAX_CENTERLINE_POINTS


# -------------------------------------------------------------------- names
@pytest.mark.parametrize("name", ["../escape", "/etc/x", "a/b", "..", ".hidden", "-rf", "a\nb", "a\0b",
                                  "x" * (limits.MAX_NAME_CHARS + 1), "", "caf\u00e9", "a b", 7, None])
def test_hostile_scenario_names_are_refused(name):
    with pytest.raises(ScenarioError, match="<dict>: name: must be a name"):
        parse_scenario(with_(TINY, name=name))


def test_a_long_or_odd_file_name_gives_a_safe_scenario_name(tmp_path):
    data = {k: v for k, v in TINY.items() if k != "name"}
    path = write(tmp_path / ("t\u00e9st " + "y" * 200 + ".json"), data)
    name = load_scenario(path).name
    assert limits.NAME_PATTERN.fullmatch(name)


def test_a_scenario_path_too_long_for_the_file_system_is_one_line(capsys, tmp_path):
    assert_one_line_exit_2(capsys, ["simulate", "--scenario", "s" * 5000, "--out", tmp_path / "o"],
                           "not a usable path")


def test_the_default_output_folder_stays_under_out(tmp_path, capsys, monkeypatch):
    from tests.random_policy import random_mlp

    monkeypatch.chdir(tmp_path)
    nested = tmp_path / "deep" / ("p" * 60)
    policy = random_mlp(np.random.default_rng(0), hidden=(4,)).save(nested / "policy")
    write(tmp_path / "tiny.json", TINY)
    code, _ = cli(capsys, ["simulate", "--scenario", "tiny.json", "--policy", policy])
    assert code == 0
    (made,) = (tmp_path / "out").iterdir()
    assert limits.NAME_PATTERN.fullmatch(made.name[:limits.MAX_NAME_CHARS])
    assert (made / "metrics.json").is_file() and made.parent == tmp_path / "out"


@pytest.mark.parametrize("label", ["../../x", "/abs/olute", "a\nb\0c", "." * 300, "\u00e9" * 300, ""])
def test_path_component_makes_one_safe_folder_name(label):
    part = limits.path_component(label)
    assert "/" not in part and len(part) <= limits.MAX_PATH_COMPONENT_CHARS
    assert part not in ("", ".", "..") and part[0] not in ".-"
    assert limits.path_component(label + "!") != part


# ---------------------------------------------------------------- --out
def test_out_naming_an_existing_file_or_under_one_is_one_line(tmp_path, capsys):
    existing = write(tmp_path / "file.txt", "x")
    for out in (existing, existing / "sub"):
        for argv in (["simulate", "--scenario", "paper-a"], ["eval", "--scenarios", "paper-a"],
                     ["faults", "--policies", "uchain-k"], ["train"]):
            assert_one_line_exit_2(capsys, [*argv, "--out", out], "exists and is not a folder")


def test_out_with_a_part_too_long_for_the_file_system_is_one_line(tmp_path, capsys):
    assert_one_line_exit_2(capsys, ["simulate", "--scenario", "paper-a", "--out", tmp_path / ("o" * 300)],
                           "longer than")


# ---------------------------------------------------------------- CLI seeds
@pytest.mark.parametrize("argv", [
    ["simulate", "--scenario", "paper-a", "--seed", str(2**63)],
    ["simulate", "--scenario", "paper-a", "--seed", "9" * 5000],
    ["eval", "--scenarios", "paper-a", "--first-seed", str(2**63)],
    ["sim-crazyflie", "--scenario", "paper-a", "--seed", str(2**64)],
    ["fly", "--uris", "udp://127.0.0.1:1", "--policy", "uchain-k", "--seed", str(2**63)],
    ["train", "--seed", str(2**63)],
    ["train", "--timesteps", "1e300"],
    ["eval", "--scenarios", "paper-a", "--policies", "uchain-k", "--replicates", str(10**18)],
    ["eval", "--scenarios", "paper-a", "--policies", "uchain-k", "--workers", str(10**6)],
    ["faults", "--out", "x", "--seeds", str(10**9)],
    ["fly", "--uris", "udp://127.0.0.1:1", "--policy", "uchain-k", "--duration", "1e300"],
    ["fly", "--uris", "udp://127.0.0.1:1", "--policy", "uchain-k", "--connect-timeout", "1e300"],
])
def test_cli_numbers_out_of_range_are_one_line(capsys, argv):
    assert_one_line_exit_2(capsys, argv, "argument --")


def test_eval_seeds_that_pass_the_largest_seed_are_one_line(capsys, tmp_path):
    argv = ["eval", "--scenarios", "paper-a", "--policies", "uchain-k", "--first-seed", limits.MAX_SEED,
            "--replicates", "2", "--out", tmp_path / "e"]
    assert_one_line_exit_2(capsys, argv, "--first-seed")


# ---------------------------------------------------------------- policies
def shipped(tmp_path, **changes):
    """A copy of the shipped description with ``changes``, its weights beside it."""
    description = json.loads(shipped_policy_path().read_text()) | changes
    (tmp_path / "ppo.npz").write_bytes(shipped_policy_path().with_suffix(".npz").read_bytes())
    return write(tmp_path / "ppo.json", description | {"weights": "ppo.npz"})


def normalisation(**changes):
    return json.loads(shipped_policy_path().read_text())["normalisation"] | changes


@pytest.mark.parametrize("norm, field", [
    (normalisation(epsilon=math.nan), "normalisation.epsilon: must be finite"),
    (normalisation(epsilon=-1e-8), "normalisation.epsilon"),
    (normalisation(epsilon=True), "normalisation.epsilon"),
    (normalisation(clip=math.nan), "normalisation.clip"),
    (normalisation(clip=-1), "normalisation.clip"),
    (normalisation(clip="10"), "normalisation.clip"),
    (normalisation(clip=10**400), "normalisation.clip"),
    (normalisation(mean=[True] * 27), r"normalisation.mean\[0\]"),
    (normalisation(var=[-1.0] * 27), r"normalisation.var\[0\]"),
    (normalisation(var=[0.0] * 27, epsilon=0.0), "normalisation.epsilon: var \\+ epsilon must be > 0"),
    (normalisation(mean=[0.0] * 3), "normalisation.mean: must be a list of 27"),
    (normalisation(extra=1), "normalisation: must be an object"),
])
def test_normalisation_numbers_are_checked_at_load_naming_the_file(tmp_path, norm, field):
    with pytest.raises(PolicyError, match=f"ppo.json: {field}"):
        load_policy(shipped(tmp_path, normalisation=norm))


@pytest.mark.parametrize("name", ["../x", "a/b", "a*/b", "x\n__attribute__((constructor))", "a\0",
                                  "n" * 65, "", 5, True])
def test_policy_names_are_held_to_the_name_pattern_at_load(tmp_path, name):
    with pytest.raises(PolicyError, match="ppo.json: name: must be a name"):
        load_policy(shipped(tmp_path, name=name))


@pytest.mark.parametrize("schedule, field", [
    ({"momentum": math.nan}, "schedule.momentum"),
    ({"momentum": 0.5, "anneal_s": -1}, "schedule.anneal_s"),
    ({"momentum": True}, "schedule.momentum"),
    ({"momentum": 10**400}, "schedule.momentum"),
])
def test_schedule_numbers_are_checked_at_load(tmp_path, schedule, field):
    description = shipped(tmp_path, schedule=schedule)
    with pytest.raises(PolicyError, match=f"ppo.json: {field}"):
        load_policy(description)


def npz_with(tmp_path, **arrays):
    """The shipped weights with ``arrays`` replaced or added (values or (name, bytes) members)."""
    with np.load(shipped_policy_path().with_suffix(".npz")) as data:
        merged = {key: data[key] for key in data.files}
    merged |= arrays
    np.savez(tmp_path / "ppo.npz", **merged)


@pytest.mark.parametrize("arrays, needle", [
    ({"w0": np.zeros((64, 26), np.float32)},
     r"layers\[0\].weight 'w0': expected a weight of shape \(out, 27\)"),
    ({"b1": np.zeros(63, np.float32)}, r"layers\[1\].bias 'b1': expected a bias of shape \(64,\)"),
    ({"w1": np.zeros((64, 64), np.int32)}, "expected float32 or float64"),
    ({"w1": np.zeros((64, 64), np.complex64)}, "expected float32 or float64"),
    ({"w2": np.zeros((2, 64), np.float32), "b2": np.zeros(2, np.float32)},
     "the last layer must have one output"),
    ({"w0": np.zeros((64, 27, 1), np.float32)}, r"layers\[0\].weight 'w0': expected a weight of shape"),
    ({"w1": np.full((64, 64), np.nan, np.float32)}, "NaN"),
])
def test_weights_are_checked_against_the_layer_chain(tmp_path, arrays, needle):
    description = shipped(tmp_path)
    npz_with(tmp_path, **arrays)
    with pytest.raises(PolicyError, match=needle):
        load_policy(description)


def test_a_huge_unused_member_is_refused_from_the_directory_unread(tmp_path, monkeypatch):
    description = shipped(tmp_path)
    with zipfile.ZipFile(tmp_path / "ppo.npz", "a", compression=zipfile.ZIP_DEFLATED) as zf:
        with zf.open("unused.npy", "w", force_zip64=True) as fh:
            chunk = bytes(2**20)
            for _ in range(16):
                fh.write(chunk)
    read = []
    original = zipfile.ZipFile.open
    monkeypatch.setattr(zipfile.ZipFile, "open", lambda self, name, *a, **k: (
        read.append(getattr(name, "filename", name)), original(self, name, *a, **k))[1])
    with pytest.raises(PolicyError, match="'unused.npy': 16777216 bytes, larger than any layer"):
        load_policy(description)
    assert "unused.npy" not in read


def test_only_the_named_arrays_are_read(tmp_path, monkeypatch):
    description = shipped(tmp_path)
    npz_with(tmp_path, extra=np.zeros(10, np.float32))
    read = []
    original = np.lib.format.read_array
    monkeypatch.setattr(np.lib.format, "read_array",
                        lambda fh, *a, **k: (read.append(fh.name), original(fh, *a, **k))[1])
    assert load_policy(description).name == "ppo"
    assert sorted(read) == sorted(f"{k}{i}.npy" for k in "wb" for i in range(3))


def test_a_weights_file_of_too_many_members_is_refused(tmp_path):
    description = shipped(tmp_path)
    npz_with(tmp_path, **{f"x{k}": np.zeros(1, np.float32) for k in range(limits.MAX_POLICY_MEMBERS)})
    with pytest.raises(PolicyError, match="more than"):
        load_policy(description)


@pytest.mark.parametrize("layers, needle", [
    ([], "layers: must be a list of 1 to"),
    ([{"weight": "w0", "bias": "b0"}], r"layers\[0\]: must be an object with exactly"),
    ([{"weight": "../w0", "bias": "b0", "activation": "tanh"}], r"layers\[0\].weight: must be a name"),
    ([{"weight": "w0", "bias": "b0", "activation": "relu"}], r"layers\[0\].activation"),
    ([{"weight": "w0", "bias": "b0", "activation": "tanh"}] * (limits.MAX_POLICY_LAYERS + 1), "layers"),
])
def test_layer_descriptions_are_checked(tmp_path, layers, needle):
    with pytest.raises(PolicyError, match=needle):
        load_policy(shipped(tmp_path, layers=layers))


# ------------------------------------------------------------ train configs
@pytest.mark.parametrize("data, field", [
    ({"total_timesteps": True}, "total_timesteps"),
    ({"total_timesteps": 10**400}, "total_timesteps"),
    ({"seed": 2**63}, "seed"),
    ({"ppo": {"learning_rate": "3e-4"}}, "ppo.learning_rate"),
    ({"ppo": {"gamma": math.nan}}, "ppo.gamma"),
    ({"ppo": {"net_arch": [64, True]}}, r"ppo.net_arch\[1\]"),
    ({"ppo": {"net_arch": [10**9]}}, r"ppo.net_arch\[0\]"),
    ({"ppo": {"norm_reward": 1}}, "ppo.norm_reward"),
    ({"ppo": {"log_std_init": math.inf}}, "ppo.log_std_init"),
    ({"groups": [{"n_envs": 10**6}]}, r"groups\[0\].n_envs"),
    ({"groups": [{"packet_loss": [0.1, 2.0]}]}, r"groups\[0\].packet_loss"),
    ({"groups": [{"noise_var_db2": [True, 2.0]}]}, r"groups\[0\].noise_var_db2"),
    ({"groups": [{"scenario": {"tunnel": {}}}]}, r"groups\[0\].scenario"),
    ({"groups": [{"scenario": "paper-a", "overrides": {"duration_s": 1e9}}]},
     r"groups\[0\].scenario: paper-a: duration_s"),
    ({"eval": {"scenarios": ["paper-a", 3]}}, r"eval.scenarios\[1\]"),
    ({"eval": {"episodes": 1.5}}, "eval.episodes"),
    ({"eval": {"seed_offset": -1}}, "eval.seed_offset"),
    ({"eval": {"oracle": "yes"}}, "eval.oracle"),
    ({"torch_threads": -1}, "torch_threads"),
    ({"reward": {"quality": 10**400}}, "reward.quality"),
    ({"action_schedule": {"momentum": math.nan}}, "action_schedule.momentum"),
])
def test_train_configs_are_as_strict_as_scenarios(data, field):
    with pytest.raises(ConfigError, match=field):
        config_from_dict(data)


def test_the_shipped_training_config_still_loads():
    assert load_config("configs/ppo-train.json").total_timesteps > 0


def test_batched_seeds_past_the_largest_are_a_value_error():
    from uchain_marl.sim.core import ChainSim

    sim = ChainSim(parse_scenario(TINY), 3, dynamics="centerline")
    with pytest.raises(ValueError, match="seed: .* pass 2\\*\\*63 - 1"):
        sim.reset(limits.MAX_SEED - 1)
    with pytest.raises(ValueError, match="seed: seeds must be integers"):
        sim.reset(2**63)
    sim.reset(limits.MAX_SEED - 2)
    assert sim.step_count.tolist() == [0, 0, 0]


def test_a_policy_without_a_name_takes_a_safe_one_from_its_file(tmp_path):
    description = json.loads(shipped(tmp_path).read_text())
    del description["name"]
    path = write(tmp_path / "_my policy (v2)!.json", description)
    assert load_policy(path).name == "my_policy__v2"


@pytest.mark.parametrize("separator", ["\n", "\r", "\x0b", "\x1c", "\x85", "\u2028"])
def test_error_lines_stay_one_line_whatever_separator_a_name_holds(capsys, tmp_path, separator):
    argv = ["simulate", "--scenario", f"a{separator}b", "--out", tmp_path / "o"]
    line = assert_one_line_exit_2(capsys, argv, "no such scenario")
    assert line.isprintable()
