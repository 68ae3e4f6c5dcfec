"""Bad input at every boundary: one test per class, each a clear error naming the field.

API: a ValueError (ScenarioError / UChainError) whose message names the field.
CLI: exit code 2 and one line on stderr, never a traceback.
"""

import json
import math

import numpy as np
import pytest

from uchain_marl.cli import main
from uchain_marl.envs import uchain_v0
from uchain_marl.errors import UChainError
from uchain_marl.policies.learned import shipped_policy_path
from uchain_marl.policies.registry import make_policy
from uchain_marl.robust.harness import run_batch, sweep_rows
from uchain_marl.sim.core import ChainSim
from uchain_marl.sim.radio import radio_preset
from uchain_marl.sim.scenario import ScenarioError, load_scenario, parse_scenario

VALID = {
    "name": "l-turn",
    "tunnel": {"centerline": [[0, 0], [12, 0], [12, 10]], "width_m": 1.2},
    "head": {"mode": "static", "position_m": 20.0},
    "relays": 4,
    "start": "random",
    "duration_s": 20,
    "radio": "paper",
    "seed": 0,
}


def with_(path: str, value):
    """VALID with the dotted ``path`` set to ``value`` (``...=DELETE`` removes it)."""
    data = json.loads(json.dumps(VALID))
    *parents, leaf = path.split(".")
    node = data
    for key in parents:
        node = node[key]
    if value is DELETE:
        del node[leaf]
    else:
        node[leaf] = value
    return data


DELETE = object()


def test_the_valid_scenario_loads():
    assert parse_scenario(VALID).relays == 4


# ------------------------------------------------------------- scenario files
def test_syntax_error_names_the_file_and_line(tmp_path):
    path = tmp_path / "broken.json"
    path.write_text('{\n  "name": "x",\n  "relays": 4,,\n}\n')
    with pytest.raises(ScenarioError, match=r"broken\.json: not valid JSON: .* line 3"):
        load_scenario(path)


def test_unreadable_bytes_are_a_scenario_error(tmp_path):
    path = tmp_path / "binary.json"
    path.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(ScenarioError, match="binary.json"):
        load_scenario(path)


@pytest.mark.parametrize("key", ["tunnel", "head", "relays"])
def test_missing_top_level_key(key):
    with pytest.raises(ScenarioError, match=rf"{key}: missing required key"):
        parse_scenario(with_(key, DELETE))


@pytest.mark.parametrize("path", ["tunnel.centerline", "tunnel.width_m", "head.position_m"])
def test_missing_nested_key(path):
    with pytest.raises(ScenarioError, match=rf"{path}: missing"):
        parse_scenario(with_(path, DELETE))


@pytest.mark.parametrize("typo, field, suggestion", [
    ("relay", "relay", "relays"),
    ("duration", "duration", "duration_s"),
    ("tunnel.widht_m", "tunnel.widht_m", "width_m"),
    ("head.positon_m", "head.positon_m", "position_m"),
])
def test_unknown_key_suggests_the_closest(typo, field, suggestion):
    with pytest.raises(ScenarioError, match=rf"{field}: unknown key \(did you mean '{suggestion}'\?\)"):
        parse_scenario(with_(typo, 1))


@pytest.mark.parametrize("path, value, field", [
    ("relays", "4", "relays"),
    ("relays", True, "relays"),
    ("relays", 4.5, "relays"),
    ("tunnel.width_m", "wide", "tunnel"),
    ("tunnel.centerline", "north", "tunnel.centerline"),
    ("tunnel.centerline", [[0, 0]], "tunnel.centerline"),
    ("tunnel", [1, 2], "tunnel"),
    ("head", "static", "head"),
    ("head.position_m", "far", "head.position_m"),
    ("head.mode", "teleport", "head.mode"),
    ("start", "middle", "start"),
    ("seed", -1, "seed"),
    ("seed", 1.5, "seed"),
    ("duration_s", "long", "duration_s"),
    ("dynamics", "3d", "dynamics"),
    ("name", 7, "name"),
    ("faults", {"kind": "relay_loss"}, "faults"),
])
def test_wrong_types_name_the_field(path, value, field):
    with pytest.raises(ScenarioError, match=rf"{field}"):
        parse_scenario(with_(path, value))


@pytest.mark.parametrize("path, value, field", [
    ("head.position_m", math.nan, "head.position_m"),
    ("head.position_m", math.inf, "head.position_m"),
    ("duration_s", math.nan, "duration_s"),
    ("tunnel.centerline", [[0, 0], [12, math.nan], [12, 10]], "tunnel.centerline"),
    ("tunnel.width_m", math.nan, "tunnel.width_m"),
])
def test_nan_and_infinity_are_rejected(path, value, field):
    with pytest.raises(ScenarioError, match=field):
        parse_scenario(with_(path, value))


def test_nan_literal_in_a_file_is_rejected(tmp_path):
    # Python's json accepts the NaN literal: the loader must still refuse it
    path = tmp_path / "nan.json"
    path.write_text(json.dumps(VALID).replace('"position_m": 20.0', '"position_m": NaN'))
    with pytest.raises(ScenarioError, match="head.position_m: must be finite"):
        load_scenario(path)


def test_self_intersecting_centerline():
    figure_eight = [[0, 0], [10, 0], [10, 6], [5, 6], [5, -6]]
    with pytest.raises(ScenarioError, match="tunnel.centerline: self-intersecting"):
        parse_scenario(with_("tunnel.centerline", figure_eight))


def test_doubled_back_centerline():
    with pytest.raises(ScenarioError, match="tunnel.centerline: doubles back"):
        parse_scenario(with_("tunnel.centerline", [[0, 0], [12, 0], [4, 0]]))


@pytest.mark.parametrize("width", [0, -1.2, [1.2, 0.0]])
def test_width_must_be_positive(width):
    with pytest.raises(ScenarioError, match="tunnel.width_m"):
        parse_scenario(with_("tunnel.width_m", width))


def test_head_past_the_tunnel_end():
    with pytest.raises(ScenarioError, match="head: the head would reach 30.00 m, past the tunnel's end"):
        parse_scenario(with_("head.position_m", 30.0))


def test_explore_head_past_the_tunnel_end():
    head = {"mode": "explore", "speed_mps": 0.3, "travel_s": 100.0}
    with pytest.raises(ScenarioError, match="past the tunnel's end"):
        parse_scenario(with_("head", head) | {"start": "base"})


def test_unknown_preset_name_suggests_the_closest():
    with pytest.raises(ScenarioError, match=r"paper-x: no such scenario preset or file \(did you mean"):
        load_scenario("paper-x")


# -------------------------------------------------------------- radio overrides
@pytest.mark.parametrize("radio, field", [
    ({"packet_los": 0.3}, r"radio.packet_los: unknown radio parameter \(did you mean 'packet_loss'\?\)"),
    ({"packet_loss": 1.5}, "radio.packet_loss: must be in"),
    ({"noise_var_db2": -3}, "radio.noise_var_db2: must be >= 0"),
    ({"noise_var_db2": "loud"}, "radio.noise_var_db2: must be a number"),
    ({"control_dt_s": 0}, r"radio.control_dt_s: must be in \[0.01, 10\]"),
    ({"settle_time_scale_s": 0}, "radio.settle_time_scale_s: must be > 0"),
    ({"settle_band_db": -1}, "radio.settle_band_db: must be >= 0"),
    ({"kalman_q_db2": math.nan}, "radio.kalman_q_db2: must be finite"),
    ({"rssi_takeoff_db": 80}, "radio.rssi_takeoff_db: thresholds"),
    ({"physics_substeps": 0}, "radio.physics_substeps"),
    ({"shadowing": "fog"}, "radio.shadowing"),
    ({"preset": "papr"}, r"unknown preset 'papr' \(did you mean 'paper'\?\)"),
    ("firmwar", r"radio: unknown preset 'firmwar' \(did you mean 'firmware'\?\)"),
    (3, "radio: expected a preset name or an object"),
])
def test_radio_overrides(radio, field):
    with pytest.raises(ScenarioError, match=field):
        parse_scenario(with_("radio", radio))
    with pytest.raises(ValueError, match=field.split(":")[0]):
        radio_preset(radio)


# -------------------------------------------------------------------- faults
@pytest.mark.parametrize("fault, message", [
    ({"kind": "relay_los", "relay": 1, "at_s": 5},
     r"faults\[0\].kind: unknown fault kind 'relay_los' \(did you mean 'relay_loss'\?\)"),
    ({"relay": 1, "at_s": 5}, r"faults\[0\].kind: missing required key"),
    ({"kind": "relay_loss", "relay": 1, "at": 5},
     r"faults\[0\].at: unknown key for relay_loss \(did you mean 'at_s'\?\)"),
    ({"kind": "link_blackout", "relay": 1, "at_s": 5, "durations": 2},
     r"faults\[0\].durations: unknown key for link_blackout \(did you mean 'duration_s'\?\)"),
    ({"kind": "link_blackout", "relay": 1, "at_s": 5}, r"faults\[0\].duration_s: missing"),
    ({"kind": "relay_loss", "relay": 5, "at_s": 5}, r"faults\[0\].relay: must be an integer in \[1, 4\]"),
    ({"kind": "relay_loss", "relay": 0, "at_s": 5}, r"faults\[0\].relay"),
    ({"kind": "relay_loss", "relay": "one", "at_s": 5}, r"faults\[0\].relay"),
    ({"kind": "relay_loss", "relay": 1, "at_s": 25}, r"faults\[0\].at_s: must be in \[0, duration_s = 20\)"),
    ({"kind": "relay_loss", "relay": 1, "at_s": -1}, r"faults\[0\].at_s"),
    ({"kind": "relay_loss", "relay": 1, "at_s": math.nan}, r"faults\[0\].at_s: must be finite"),
    ({"kind": "packet_loss_burst", "at_s": 1, "duration_s": 2, "probability": 1.5},
     r"faults\[0\].probability: must be in \[0, 1\]"),
    ({"kind": "packet_loss_burst", "at_s": 1, "duration_s": 0, "probability": 0.5},
     r"faults\[0\].duration_s: must be in \(0, "),
    ({"kind": "head_too_fast", "at_s": 1, "duration_s": 2, "speed_mps": -1},
     r"faults\[0\].speed_mps: must be in \(0, "),
    ({"kind": "pool_exhausted", "at_s": True}, r"faults\[0\].at_s: must be a number"),
    ("relay_loss", r"faults\[0\]: a fault must be an object"),
])
def test_bad_faults(fault, message):
    with pytest.raises(ScenarioError, match=message):
        parse_scenario(with_("faults", [fault]))


# ------------------------------------------------------ environment constructor
@pytest.mark.parametrize("kwargs, field", [
    ({"relays": -1}, "relays"),
    ({"relays": 100}, "relays"),
    ({"relay": 3}, r"unknown argument 'relay' \(did you mean 'relays'\?\)"),
    ({"render_mode": "ascii"}, "render_mode"),
    ({"dynamics": "3d"}, "dynamics"),
    ({"base_signal": "psychic"}, "base_signal"),
    ({"max_cycles": 0}, "max_cycles"),
    ({"reward": {"quality": -1.0}}, "reward.quality"),
    ({"reward": {"qualty": 1.0}}, "reward"),
    ({"scenario": "nowhere"}, "nowhere: no such scenario"),
    ({"radio": {"packet_loss": 2.0}}, "radio.packet_loss"),
    ({"duration_s": -5}, "duration_s"),
])
def test_environment_constructor_arguments(kwargs, field):
    with pytest.raises(ValueError, match=field):
        uchain_v0.parallel_env(**kwargs)


def test_environment_rejects_bad_actions():
    env = uchain_v0.parallel_env(scenario="paper-a", max_cycles=5)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action of relay_1"):
        env.step({"relay_1": np.array([np.nan])})
    with pytest.raises(ValueError, match="action of relay_2"):
        env.step({"relay_2": np.array([0.1, 0.2])})


@pytest.mark.parametrize("kwargs, field", [
    ({"batch_size": 0}, "batch_size"),
    ({"dynamics": "3d"}, "dynamics"),
    ({"base_signal": "psychic"}, "base_signal"),
])
def test_core_constructor_arguments(kwargs, field):
    with pytest.raises(ValueError, match=field):
        ChainSim(load_scenario("paper-a"), **kwargs)


def test_core_rejects_bad_seeds_and_actions():
    sim = ChainSim(load_scenario("paper-a"), 2)
    with pytest.raises(ValueError, match="seed: seeds must be non-negative"):
        sim.reset(-1)
    with pytest.raises(ValueError, match="seed: expected one seed or 2"):
        sim.reset([1, 2, 3])
    sim.reset(0)
    with pytest.raises(ValueError, match="relay actions: expected shape"):
        sim.step(np.zeros((2, 4)))
    with pytest.raises(ValueError, match="relay actions: contain NaN"):
        sim.step(np.full((2, 3), np.nan))


# ------------------------------------------------------------- policy files
def test_unknown_policy_name_suggests_the_closest():
    with pytest.raises(ValueError, match=r"uchain-kk: unknown policy \(did you mean 'uchain-k'\?\)"):
        make_policy("uchain-kk")


@pytest.mark.parametrize("content", [b"\x00\x01 not json", b'{"format": "something-else"}', b"[1, 2]"])
def test_corrupt_or_wrong_layout_policy_file(tmp_path, content):
    path = tmp_path / "policy.json"
    path.write_bytes(content)
    with pytest.raises(UChainError, match="policy.json"):
        make_policy(str(path))


def test_policy_file_with_another_observation_layout(tmp_path):
    description = json.loads(shipped_policy_path().read_text())
    description["observation_layout"]["fields"] = description["observation_layout"]["fields"][::-1]
    description["weights"] = str(shipped_policy_path().with_suffix(".npz"))
    path = tmp_path / "reordered.json"
    path.write_text(json.dumps(description))
    with pytest.raises(UChainError, match="observation layout does not match: observation_layout.fields"):
        make_policy(str(path))


# ------------------------------------------------------- robustness harness API
@pytest.mark.parametrize("kwargs, field", [
    ({"seeds": []}, "seeds"),
    ({"seeds": [0, 1], "packet_loss": [0.1]}, "packet_loss"),
    ({"seeds": [0], "packet_loss": [1.5]}, "packet_loss"),
    ({"seeds": [0], "noise_var_db2": [-1.0]}, "noise_var_db2"),
    ({"seeds": [0], "noise_var_db2": [math.nan]}, "noise_var_db2"),
    ({"seeds": [-1]}, "seed"),
])
def test_run_batch_arguments(kwargs, field):
    with pytest.raises(ValueError, match=field):
        run_batch("paper-a", "uchain-k", **kwargs)


def test_sweep_parameter_name():
    with pytest.raises(ValueError, match="parameter: must be 'packet_loss' or 'noise_var_db2'"):
        sweep_rows("paper-a", ["uchain-k"], [0], "packet_los", [0.1])


# ----------------------------------------------------------------------- CLI
def cli_error(capsys, argv):
    """Run the CLI in-process; return (exit code, stderr lines)."""
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse's own usage errors
        code = exc.code
    err = capsys.readouterr().err.strip().splitlines()
    return code, err


@pytest.mark.parametrize("argv, needle", [
    (["simulate", "--scenario", "paper-x", "--out", "{tmp}"], "did you mean"),
    (["simulate", "--scenario", "paper-a", "--policy", "uchain-kk", "--out", "{tmp}"],
     "did you mean 'uchain-k'"),
    (["simulate", "--tunnel", "{tmp}/broken.json", "--out", "{tmp}"], "not valid JSON"),
    (["simulate", "--tunnel", "{tmp}/typo.json", "--out", "{tmp}"], "did you mean 'relays'"),
    (["simulate", "--tunnel", "{tmp}/fault.json", "--out", "{tmp}"], "did you mean 'relay_loss'"),
    (["faults", "--out", "{tmp}", "--policies", "nothing-here"], "none of nothing-here is available"),
    (["faults", "--out", "{tmp}/broken.json", "--policies", "uchain-k"], "is not a folder"),
    (["faults", "--out", "{tmp}", "--policies", ","], "at least one policy"),
])
def test_cli_bad_values_exit_2_with_one_line(capsys, tmp_path, argv, needle):
    (tmp_path / "broken.json").write_text("{ nope")
    (tmp_path / "typo.json").write_text(json.dumps(with_("relays", DELETE) | {"relay": 3}))
    (tmp_path / "fault.json").write_text(json.dumps(
        with_("faults", [{"kind": "relay_lost", "relay": 1, "at_s": 1}])))
    code, err = cli_error(capsys, [a.replace("{tmp}", str(tmp_path)) for a in argv])
    assert code == 2
    assert len(err) == 1 and err[0].startswith("uchain") and "error:" in err[0] and needle in err[0]
    assert "Traceback" not in err[0]


@pytest.mark.parametrize("argv, needle", [
    (["simulate", "--scenario", "paper-a", "--seed", "-1"], "--seed"),
    (["simulate", "--scenario", "paper-a", "--seed", "many"], "--seed"),
    (["simulate", "--scenario", "paper-a", "--dynamics", "3d"], "--dynamics"),
    (["simulate"], "--scenario"),
    (["faults", "--out", "x", "--seeds", "0"], "--seeds"),
    (["nosuchcommand"], "invalid choice"),
])
def test_cli_bad_arguments_exit_2(capsys, argv, needle):
    code, err = cli_error(capsys, argv)
    assert code == 2
    assert len(err) == 1 and err[0].startswith("uchain") and "error:" in err[0] and needle in err[0]
    assert "Traceback" not in err[0]


def test_faults_take_a_policy_file_as_every_other_command_does(tmp_path, capsys):
    from tests.random_policy import random_mlp

    path = random_mlp(np.random.default_rng(0), hidden=(8,)).save(tmp_path / "net" / "policy")
    argv = ["faults", "--out", str(tmp_path / "out"), "--seeds", "1", "--policies", f"{path},uchain-k"]
    assert main(argv) == 0
    table = (tmp_path / "out" / "faults.md").read_text()
    assert f"| relay_loss | {path} | 1 |" in table and "missing" not in table
