"""The Python onboard step reproduces what the simulation core does for every relay."""

from __future__ import annotations

import numpy as np
import pytest

from uchain_marl.deploy.onboard import (
    INPUT_INDEX,
    INPUT_SIZE,
    OnboardStep,
    link_timeout_steps,
    record_episode,
)
from uchain_marl.sim.core import ChainSim
from uchain_marl.sim.observation import OBS_INDEX, OBS_SIZE
from uchain_marl.sim.radio import RADIO_PRESETS
from uchain_marl.sim.scenario import load_scenario

UCHAIN_POLICIES = ["uchain-k", "uchain-t0", "uchain-t5", "uchain-firmware"]
STEPS = 300


def _scenario(radio: str, start: str, head: dict, relays: int, packet_loss: float):
    """An L-and-back tunnel; short cooldowns so that several relays launch in a short run."""
    return load_scenario({
        "name": f"export-{start}-{relays}",
        "tunnel": {"centerline": [[0, 0], [10, 0], [10, 15], [30, 15]], "width_m": 1.2},
        "head": head, "relays": relays, "start": start, "duration_s": 60, "seed": 0,
        "radio": {"preset": radio, "packet_loss": packet_loss, "takeoff_cooldown_s": 2.0,
                  "takeoff_delay_s": 1.0},
        "dynamics": "centerline",
    })


#: crowded (too-close pushes), launching from the base (neighbours change), far and lossy (rollbacks)
CASES = {
    "crowded": ("random", {"mode": "static", "position_m": 5.0}, 6, 0.2),
    "launching": ("base", {"mode": "explore", "speed_mps": 0.3, "travel_s": 120.0}, 4, 0.2),
    "lossy": ("random", {"mode": "static", "position_m": 40.0}, 3, 0.6),
}


def _replay(params, policy: str, inputs: np.ndarray):
    """The reference step on each relay's recorded inputs: observations, commands."""
    steps, relays, _ = inputs.shape
    obs = np.zeros((steps, relays, len(OBS_INDEX)), dtype=np.float32)
    cmd = np.zeros((steps, relays))
    for r in range(relays):
        relay = OnboardStep(params, policy)
        for k in range(steps):
            out = relay.step(inputs[k, r])
            obs[k, r] = out.observation
            cmd[k, r] = out.command_mps
    return obs, cmd


@pytest.mark.parametrize("policy", UCHAIN_POLICIES)
@pytest.mark.parametrize("case", sorted(CASES))
def test_reference_step_reproduces_the_core(case: str, policy: str) -> None:
    scenario = _scenario("paper", *CASES[case])
    episode = record_episode(ChainSim(scenario), policy, seed=1, steps=STEPS)
    obs, cmd = _replay(scenario.radio, policy, episode.inputs)
    np.testing.assert_allclose(obs, episode.observations, rtol=0, atol=1e-9)
    np.testing.assert_allclose(cmd, episode.commands_mps, rtol=0, atol=1e-9)


def test_reference_step_reproduces_the_core_under_the_firmware_preset() -> None:
    """10 Hz, other thresholds and filter constants: nothing is hard-wired to the paper preset."""
    for case in sorted(CASES):
        scenario = _scenario("firmware", *CASES[case])
        episode = record_episode(ChainSim(scenario), "uchain-k", seed=2, steps=STEPS)
        obs, cmd = _replay(scenario.radio, "uchain-k", episode.inputs)
        np.testing.assert_allclose(obs, episode.observations, rtol=0, atol=1e-9)
        np.testing.assert_allclose(cmd, episode.commands_mps, rtol=0, atol=1e-9)


def test_recorded_cases_exercise_every_rule() -> None:
    """The comparison above means something only if the episodes hit the rules, the joins and
    the settled timer's long stretches and restarts."""
    seen = {"push": 0, "rollback": 0, "front_lost_hover": 0, "joins": 0, "packets_lost": 0,
            "settled_long": 0, "settled_restart": 0}
    for case in CASES.values():
        scenario = _scenario("paper", *case)
        prm = scenario.radio
        ep = record_episode(ChainSim(scenario), "uchain-k", seed=1, steps=STEPS)
        active = ep.inputs[..., INPUT_INDEX["active"]] > 0
        seen["push"] += np.isclose(np.abs(ep.commands_mps), prm.push_speed_mps).sum()
        seen["rollback"] += np.isclose(ep.commands_mps, -prm.rollback_speed_mps).sum()
        front_lost = ep.observations[..., OBS_INDEX["front_lost"]] > 0
        back_lost = ep.observations[..., OBS_INDEX["back_lost"]] > 0
        seen["front_lost_hover"] += (front_lost & ~back_lost & active & (ep.commands_mps == 0)).sum()
        seen["joins"] += (np.diff(active.astype(int), axis=0) > 0).sum()
        seen["packets_lost"] += (active & (ep.inputs[..., INPUT_INDEX["front_received"]] == 0)).sum()
        settled = ep.observations[..., OBS_INDEX["settled"]]
        seen["settled_long"] += (settled > 0.5).sum()
        seen["settled_restart"] += ((settled[1:] == 0) & (settled[:-1] > 0)).sum()
    assert all(count > 0 for count in seen.values()), seen


def test_nothing_that_did_not_arrive_is_read() -> None:
    """Raw RSSI and speeds of missing packets are NaN in the recording and never leak out."""
    scenario = _scenario("paper", *CASES["lossy"])
    ep = record_episode(ChainSim(scenario), "uchain-t0", seed=1, steps=100)
    assert np.isnan(ep.inputs).any()
    obs, cmd = _replay(scenario.radio, "uchain-t0", ep.inputs)
    assert np.isfinite(obs).all() and np.isfinite(cmd).all()


def test_neighbour_change_restarts_that_side() -> None:
    params = RADIO_PRESETS["paper"]
    relay = OnboardStep(params, "uchain-k")
    x = np.zeros(INPUT_SIZE)
    x[[INPUT_INDEX["active"], INPUT_INDEX["front_received"], INPUT_INDEX["back_received"]]] = 1
    x[INPUT_INDEX["front_id"]], x[INPUT_INDEX["back_id"]] = 0, 5
    x[INPUT_INDEX["front_raw_db"]], x[INPUT_INDEX["back_raw_db"]] = 55.0, 50.0
    relay.step(x)
    assert relay.state.initialised.all()
    x[INPUT_INDEX["back_id"]] = 2
    x[INPUT_INDEX["back_received"]] = 0
    relay.step(x)
    assert relay.state.initialised.tolist() == [True, False]


def test_link_timeout_steps_follow_the_simulator_timer() -> None:
    """1 s is 5 periods at 5 Hz and 10 at 10 Hz, although ten 0.1 s sum to just under 1 s."""
    assert link_timeout_steps(RADIO_PRESETS["paper"]) == 5
    assert link_timeout_steps(RADIO_PRESETS["firmware"]) == 10


def test_bad_input_shape_is_a_clear_error() -> None:
    with pytest.raises(ValueError, match="inputs: expected shape"):
        OnboardStep(RADIO_PRESETS["paper"], "uchain-k").step(np.zeros(3))


def test_reference_step_reproduces_the_core_with_a_learned_policy() -> None:
    from tests.random_policy import random_mlp

    mlp = random_mlp(np.random.default_rng(7), hidden=(16,))
    scenario = _scenario("paper", *CASES["launching"])
    episode = record_episode(ChainSim(scenario), mlp, seed=1, steps=STEPS)
    obs, cmd = _replay(scenario.radio, mlp, episode.inputs)
    # the network runs in float32 and BLAS sums a (1, OBS_SIZE) row in another order than
    # the core's (1, R, OBS_SIZE) batch: the last float32 bits of an action may differ
    # (~1e-7 m/s), and so may the last command the next observation reports
    last = OBS_INDEX["last_command"]
    others = np.arange(OBS_SIZE) != last
    np.testing.assert_allclose(obs[..., others], episode.observations[..., others], rtol=0, atol=1e-9)
    np.testing.assert_allclose(obs[..., last], episode.observations[..., last], rtol=0, atol=1e-6)
    np.testing.assert_allclose(cmd, episode.commands_mps, rtol=0, atol=1e-6)
    assert np.count_nonzero(cmd) > 0
