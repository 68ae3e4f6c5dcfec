"""The exported C step, compiled on the host, against the Python reference step."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from tests.random_policy import random_mlp
from uchain_marl.deploy.export import (
    ONBOARD_PARAMS,
    TUNABLE_PARAMS,
    c_float,
    export_policy,
)
from uchain_marl.deploy.onboard import INPUT_SIZE, OnboardStep, link_timeout_steps, record_episode
from uchain_marl.policies.learned import MLPPolicy
from uchain_marl.schedule import ActionSchedule
from uchain_marl.sim.core import ChainSim
from uchain_marl.sim.observation import OBS_FIELDS, OBS_INDEX, OBS_SIZE
from uchain_marl.sim.radio import RADIO_PRESETS
from uchain_marl.sim.scenario import load_scenario

CC = shutil.which("gcc")
CFLAGS = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-Os"]
UCHAIN_POLICIES = ["uchain-k", "uchain-t0", "uchain-t5", "uchain-firmware"]
TOLERANCE = 1e-4
STEPS = 300
#: moving commands the recorded sequences must contain for a policy's comparison to mean much
MIN_MOVING_STEPS = 100


def _scenario(radio: str, start: str, head: dict, relays: int, packet_loss: float):
    return load_scenario({
        "name": f"export-c-{start}-{relays}",
        "tunnel": {"centerline": [[0, 0], [10, 0], [10, 15], [30, 15]], "width_m": 1.2},
        "head": head, "relays": relays, "start": start, "duration_s": 60, "seed": 0,
        "radio": {"preset": radio, "packet_loss": packet_loss, "takeoff_cooldown_s": 2.0,
                  "takeoff_delay_s": 1.0},
        "dynamics": "centerline",
    })


#: crowded (too-close pushes), launching from the base (joins), far and lossy (timeouts, rollbacks)
CASES = (
    ("random", {"mode": "static", "position_m": 5.0}, 6, 0.2),
    ("base", {"mode": "explore", "speed_mps": 0.3, "travel_s": 120.0}, 4, 0.2),
    ("random", {"mode": "static", "position_m": 40.0}, 3, 0.6),
)


@pytest.fixture(scope="module")
def recorded() -> dict[str, list[np.ndarray]]:
    """Per preset, every relay's recorded input sequence (steps, INPUT_SIZE)."""
    sequences: dict[str, list[np.ndarray]] = {}
    for radio in ("paper", "firmware"):
        sequences[radio] = []
        for case in CASES:
            ep = record_episode(ChainSim(_scenario(radio, *case)), "uchain-k", seed=1, steps=STEPS)
            sequences[radio] += [ep.inputs[:, r] for r in range(ep.inputs.shape[1])]
    return sequences


def _build(out: Path) -> Path:
    assert CC is not None, "gcc is needed to test the C export"
    sources = ["uchain_host_harness.c", "uchain_step.c", "uchain_policy.c"]
    subprocess.run([CC, *CFLAGS, "-o", "uchain_harness", *sources], cwd=out, check=True,
                   capture_output=True, text=True)
    return out / "uchain_harness"


def _run_harness(harness: Path, sequences: list[np.ndarray], tmp: Path) -> list[np.ndarray]:
    lines = []
    for seq in sequences:
        lines.append("reset")
        lines += [" ".join(repr(float(v)) for v in row) for row in seq]
    (tmp / "inputs.txt").write_text("\n".join(lines) + "\n")
    text = subprocess.run([str(harness), str(tmp / "inputs.txt")], check=True, capture_output=True,
                          text=True).stdout
    out = np.array([[float(v) for v in line.split()] for line in text.splitlines()])
    assert out.shape == (sum(len(s) for s in sequences), 2 + OBS_SIZE)
    return np.split(out, np.cumsum([len(s) for s in sequences])[:-1])


def _reference(params, policy, sequences: list[np.ndarray]) -> list[np.ndarray]:
    results = []
    for seq in sequences:
        relay = OnboardStep(params, policy)
        rows = []
        for x in seq:
            out = relay.step(x)
            rows.append([out.command_mps, out.action, *out.observation])
        results.append(np.array(rows))
    return results


def _compare(c_out: list[np.ndarray], ref: list[np.ndarray]) -> None:
    for got, want in zip(c_out, ref, strict=True):
        np.testing.assert_allclose(got[:, 0], want[:, 0], rtol=0, atol=TOLERANCE, err_msg="command")
        np.testing.assert_allclose(got[:, 2:], want[:, 2:], rtol=0, atol=TOLERANCE, err_msg="observation")


@pytest.mark.parametrize("radio", ["paper", "firmware"])
@pytest.mark.parametrize("policy", UCHAIN_POLICIES)
def test_c_step_matches_the_reference(policy: str, radio: str, recorded, tmp_path: Path) -> None:
    out = export_policy(policy, "c", tmp_path / "c", radio=radio)
    c_out = _run_harness(_build(out), recorded[radio], tmp_path)
    ref = _reference(RADIO_PRESETS[radio], policy, recorded[radio])
    _compare(c_out, ref)
    commands = np.concatenate([r[:, 0] for r in ref])
    # the recording must exercise the policy's moves, not only its dead band
    assert np.count_nonzero(commands) >= MIN_MOVING_STEPS, "the policy should move the relays"


@pytest.mark.parametrize("hidden, schedule", [((64, 64), None), ((16,), None),
                                              ((16,), {"momentum": 0.5, "anneal_s": 3.0}),
                                              ((16,), {"momentum": 0.5, "anneal_s": 3.0, "reset_db": 1.0})])
def test_c_step_with_an_mlp_matches_the_reference(hidden, schedule, recorded, tmp_path: Path) -> None:
    mlp = random_mlp(np.random.default_rng(len(hidden)), hidden=hidden)
    mlp.schedule = ActionSchedule.from_json(schedule, "test")
    out = export_policy(mlp, "c", tmp_path / "c", radio="paper")
    c_out = _run_harness(_build(out), recorded["paper"], tmp_path)
    ref = _reference(RADIO_PRESETS["paper"], mlp, recorded["paper"])
    _compare(c_out, ref)
    actions = np.concatenate([r[:, 1] for r in ref])
    assert np.ptp(actions) > 0.1, "a random network should not be constant"


def test_c_mlp_tanh_is_accurate(tmp_path: Path) -> None:
    """A one-neuron network reads tanh on a grid: the libm-free tanh is within 1e-6."""
    xs = np.linspace(-12.0, 12.0, 97)
    weight = np.zeros((1, OBS_SIZE))
    weight[0, OBS_INDEX["own_speed"]] = 1.0
    mlp = MLPPolicy([(weight, np.zeros(1), "tanh"), (np.ones((1, 1)), np.zeros(1), "linear")],
                    np.zeros(OBS_SIZE), np.ones(OBS_SIZE), obs_epsilon=0.0, obs_clip=30.0)
    out = export_policy(mlp, "c", tmp_path / "c", radio="paper")
    src = (out / "uchain_policy.c").read_text()
    # feed the observation directly: the policy's only input is own_speed = x
    driver = tmp_path / "tanh_driver.c"
    driver.write_text(
        '#include <stdio.h>\n#include "uchain_step.h"\n'
        "int main(void) {\n  uchain_state_t s; float obs[UCHAIN_OBS_SIZE] = {0}; double x;\n"
        "  obs[UCHAIN_OBS_ACTIVE] = 1.0f;\n"
        '  while (scanf("%lf", &x) == 1) { obs[UCHAIN_OBS_OWN_SPEED] = (float)x;\n'
        '    printf("%.9g\\n", (double)uchain_policy_act(&s, obs)); }\n  return 0;\n}\n'
    )
    assert "tanh_float" in src
    subprocess.run([CC, *CFLAGS, "-I", str(out), "-o", str(tmp_path / "tanh"), str(driver),
                    str(out / "uchain_policy.c")], check=True, capture_output=True, text=True)
    text = subprocess.run([str(tmp_path / "tanh")], input="\n".join(repr(float(x)) for x in xs),
                          check=True, capture_output=True, text=True).stdout
    got = np.array([float(v) for v in text.split()])
    np.testing.assert_allclose(got, np.clip(np.tanh(xs), -1, 1), rtol=0, atol=1e-6)


def test_c_step_needs_no_library(tmp_path: Path) -> None:
    """No malloc, no libm: the step's and the policy's objects reference nothing outside."""
    for policy in ("uchain-k", random_mlp(np.random.default_rng(0))):
        out = export_policy(policy, "c", tmp_path / "c", radio="paper", force=True)
        for source in ("uchain_step.c", "uchain_policy.c"):
            obj = tmp_path / (source + ".o")
            subprocess.run([CC, *CFLAGS, "-c", source, "-o", str(obj)], cwd=out, check=True)
            undefined = subprocess.run(["nm", "-u", str(obj)], check=True, capture_output=True,
                                       text=True).stdout.split()
            undefined = [s for s in undefined if s != "U"]
            expected = {"uchain_policy_act"} if source == "uchain_step.c" else set()
            assert set(undefined) <= expected, undefined


def test_header_carries_the_preset_and_the_layout(tmp_path: Path) -> None:
    params = RADIO_PRESETS["firmware"]
    out = export_policy("uchain-k", "c", tmp_path / "c", radio="firmware")
    header = (out / "uchain_config.h").read_text()
    defines = dict(re.findall(r"#define (UCHAIN_\w+) (\S+)", header))
    for name in ONBOARD_PARAMS:
        key = f"UCHAIN_DEFAULT_{name.upper()}" if name in TUNABLE_PARAMS else f"UCHAIN_{name.upper()}"
        assert defines[key] == c_float(getattr(params, name)), name
    assert defines["UCHAIN_LINK_TIMEOUT_PERIODS"] == str(link_timeout_steps(params))
    assert defines["UCHAIN_RUNTIME_THRESHOLDS"] == "0"
    for k, (name, _) in enumerate(OBS_FIELDS):
        assert defines[f"UCHAIN_OBS_{name.upper()}"] == str(k)
    harness = (out / "uchain_host_harness.c").read_text()
    assert f"#define HARNESS_INPUT_SIZE {INPUT_SIZE}" in harness


def test_harness_rejects_a_short_line(tmp_path: Path) -> None:
    out = export_policy("uchain-k", "c", tmp_path / "c", radio="paper")
    harness = _build(out)
    (tmp_path / "bad.txt").write_text("1 0 2\n")
    run = subprocess.run([str(harness), str(tmp_path / "bad.txt")], capture_output=True, text=True)
    assert run.returncode == 2 and "line 1" in run.stderr


def test_c_float_literals_round_trip() -> None:
    for value in (0.1, 1.0, 65.0, 1e-8, -0.3, 123456.789):
        text = c_float(value)
        assert text.endswith("f") and np.float32(float(text[:-1])) == np.float32(value)


@pytest.fixture(scope="module")
def recorded_2d() -> list[np.ndarray]:
    """paper-c flown in 2-D: a relay sways through a turn on its way (its lateral speed swings)."""
    ep = record_episode(ChainSim(load_scenario("paper-c")), "uchain-k", seed=1_000_000_000, steps=STEPS)
    return [ep.inputs[:, r] for r in range(ep.inputs.shape[1])]


def test_c_step_keeps_the_drift_integral_like_the_reference(recorded_2d, tmp_path: Path) -> None:
    # a threshold off the default 0.1 m/s, so that no step's sway sits within float32 rounding of
    # it, where the C's float32 and the reference's float64 could decide differently
    drift = {"momentum": 0.5, "anneal_s": 3.0, "reset_db": 4.0, "drift_gain": 0.05, "drift_sway_mps": 0.12}
    ref = _compare_schedule_option(7, drift, "drift", recorded_2d, tmp_path)
    sway = np.concatenate([r[:, 2 + OBS_INDEX["sway"]] for r in ref])
    assert sway.max() * RADIO_PRESETS["paper"].max_speed_mps ** 2 > 0.12 ** 2, "some relay should sway"


def _compare_schedule_option(seed: int, schedule: dict, option: str, sequences: list[np.ndarray],
                             tmp_path: Path) -> list[np.ndarray]:
    """A random network with ``schedule``: its C step against the reference, and the schedule's
    keys starting with ``option`` must change some command. Returns the reference's rows."""
    mlp = random_mlp(np.random.default_rng(seed), hidden=(16,))
    mlp.schedule = ActionSchedule.from_json(schedule, "test")
    out = export_policy(mlp, "c", tmp_path / "c", radio="paper")
    ref = _reference(RADIO_PRESETS["paper"], mlp, sequences)
    _compare(_run_harness(_build(out), sequences, tmp_path), ref)
    mlp.schedule = ActionSchedule.from_json({k: v for k, v in schedule.items() if not k.startswith(option)},
                                            "test")
    without = _reference(RADIO_PRESETS["paper"], mlp, sequences)
    assert max(np.max(np.abs(a[:, 0] - b[:, 0])) for a, b in zip(ref, without, strict=True)) > 1e-3, \
        f"the schedule's {option} keys should change some command"
    return ref


def test_c_step_leans_next_to_the_base_like_the_reference(tmp_path: Path) -> None:
    """One relay between the base and a head 19 m out: balanced, both links read about 59.6 dB,
    within the lean's band under s_min 60."""
    scenario = load_scenario({
        "name": "export-c-lean", "tunnel": {"centerline": [[0, 0], [40, 0]], "width_m": 1.2},
        "head": {"mode": "static", "position_m": 19.0}, "relays": 2, "start": "base", "duration_s": 60,
        "seed": 0, "radio": {"preset": "paper", "takeoff_cooldown_s": 2.0, "takeoff_delay_s": 1.0},
        "dynamics": "centerline",
    })
    ep = record_episode(ChainSim(scenario), "uchain-k", seed=2, steps=STEPS)
    sequences = [ep.inputs[:, r] for r in range(ep.inputs.shape[1])]
    lean = {"momentum": 0.5, "anneal_s": 3.0, "reset_db": 4.0, "base_lean_db": 1.5, "base_lean_band_db": 2.5}
    ref = _compare_schedule_option(11, lean, "base_lean", sequences, tmp_path)
    back = np.concatenate([r[:, 2 + OBS_INDEX["back_filtered"]] for r in ref]) * 10.0 + 60.0
    assert ((back > 57.5) & (back < 60.0)).sum() > 25, "the relay next to the base should reach the band"
