"""The batched core: dynamics modes, take-off, onboard rules, batch invariance, input checks."""

from __future__ import annotations

import numpy as np
import pytest

from uchain_marl.policies.registry import make_policy
from uchain_marl.rollout import rollout
from uchain_marl.sim.common import ARMING, BACK, FLYING, FRONT, GROUND
from uchain_marl.sim.core import ChainSim
from uchain_marl.sim.observation import OBS_INDEX
from uchain_marl.sim.scenario import load_scenario, parse_scenario

#: a radio without randomness: exact measurements, every packet, exact optic flow
QUIET = {"noise_var_db2": 0.0, "packet_loss": 0.0, "flow_noise_mps": 0.0}


def _straight(length_m: float = 60.0, head: dict | None = None, relays: int = 1, start: str = "random",
              dynamics: str = "centerline", width_m: float = 1.5, **radio) -> dict:
    return {
        "tunnel": {"centerline": [[0, 0], [length_m, 0]], "width_m": width_m},
        "head": head or {"mode": "static", "position_m": 20.0},
        "relays": relays,
        "start": start,
        "duration_s": 60,
        "dynamics": dynamics,
        "radio": radio,
    }


def _sim(spec: dict, batch: int = 1, seed: int = 0) -> ChainSim:
    sim = ChainSim(parse_scenario(spec), batch)
    sim.reset(seed)
    return sim


def _place(sim: ChainSim, s_m: list[float]) -> None:
    """Put head and relays (centerline mode) at abscissae and restart every filter, as if the
    chain had just been switched on there: the next packet initialises each estimate."""
    sim.s[:, : len(s_m)] = s_m
    sim.xy, sim.yaw = sim.tunnels.point_at(sim.s)
    sim.init[:] = False
    sim.unheard_s[:] = 0.0


# ----------------------------------------------------------------- dynamics modes
def test_centerline_mode_gives_the_links_of_exactly_centred_2d_flight():
    """A straight tunnel, drones starting centred and aligned, ToF without noise: the ToF
    centering has nothing to correct, so the 2-D mode must produce the centerline links."""
    spec = _straight(relays=3, tof_noise_m=0.0)
    sims = {mode: _sim({**spec, "dynamics": mode}, batch=3, seed=5) for mode in ("2d", "centerline")}
    policies = {mode: make_policy("uchain-k").bind(sims[mode].params) for mode in sims}
    for _ in range(150):
        results = {mode: sims[mode].step(policies[mode].act(sims[mode].observations())) for mode in sims}
        np.testing.assert_allclose(results["2d"].link_true_db, results["centerline"].link_true_db,
                                   rtol=0, atol=1e-9)
    np.testing.assert_allclose(sims["2d"].s, sims["centerline"].s, rtol=0, atol=1e-9)
    # the relays did move (the comparison is not of a chain at rest)
    assert np.ptp(sims["2d"].s[:, 1:-1]) > 1.0


def test_2d_mode_keeps_drones_inside_the_tunnel():
    scenario = load_scenario("paper-b")
    sim = ChainSim(scenario, 2)
    sim.reset(3)
    policy = make_policy("uchain-k").bind(scenario.radio)
    for _ in range(200):
        sim.step(policy.act(sim.observations()))
        assert sim.tunnels.inside(sim.xy).all()


# ------------------------------------------------------------------------ take-off
def test_relay_takes_off_when_the_base_link_crosses_the_threshold_and_not_before():
    spec = _straight(length_m=40.0, head={"mode": "explore", "speed_mps": 0.3, "travel_s": 100.0},
                     relays=2, start="base", **QUIET)
    sim = _sim(spec, batch=1)
    prm = sim.params
    assert (sim.status == GROUND).all()
    policy = make_policy("uchain-k").bind(prm)
    for step in range(1000):
        # the estimate the base decides on in this step's take-off pass
        base_estimate = sim.est[0, -1, FRONT]
        crossed = sim.init[0, -1, FRONT] and base_estimate > prm.rssi_takeoff_db
        sim.step(policy.act(sim.observations()))
        launched = sim.launches[0] > 0
        assert launched == crossed, f"step {step}: estimate {base_estimate:.3f}, launched {launched}"
        if launched:
            break
    assert sim.status[0].tolist() == [ARMING, GROUND]
    # the true link is near 60 then (the noiseless filter lags or leads only a little)
    assert abs(sim.link_true_db()[0, 0] - prm.rssi_takeoff_db) < 1.0


def test_take_off_inserts_the_new_relay_next_to_the_base():
    spec = _straight(length_m=40.0, head={"mode": "explore", "speed_mps": 0.3, "travel_s": 100.0},
                     relays=2, start="base", **QUIET)
    sim = _sim(spec, batch=1)
    prm = sim.params
    base = sim.n_slots - 1
    policy = make_policy("uchain-k").bind(prm)
    joins = []
    for step in range(800):
        result = sim.step(policy.act(sim.observations()))
        for relay in np.flatnonzero(result.joined[0]):
            slot = relay + 1
            joins.append((step, slot))
            # it joins at the base's side of the chain, at the take-off abscissa
            assert sim.s[0, slot] == pytest.approx(prm.takeoff_join_m)
            assert sim.neighbours[0, base, FRONT] == slot
            assert sim.neighbours[0, slot, BACK] == base
            # its front neighbour is the member the base heard before: the last launched relay
            assert sim.neighbours[0, slot, FRONT] == (0 if slot == 1 else slot - 1)
            if slot > 1:
                assert sim.neighbours[0, slot - 1, BACK] == slot
    assert [slot for _, slot in joins] == [1, 2]
    # the arming delay and the cooldown between launches are respected
    assert joins[1][0] - joins[0][0] >= round(prm.takeoff_cooldown_s / prm.control_dt_s)
    assert (sim.status[0] == FLYING).all()


def test_no_take_off_without_relays_left_and_the_chain_still_equalises():
    spec = _straight(relays=2, start="random", head={"mode": "static", "position_m": 40.0}, **QUIET)
    sim = _sim(spec, batch=2, seed=1)
    policy = make_policy("uchain-k").bind(sim.params)
    for _ in range(600):
        result = sim.step(policy.act(sim.observations()))
    assert (sim.launches == 2).all()
    links = result.link_true_db[:, :3]
    # equal links above s_min: 40 m over three links reads about 62.5 dB each
    assert np.all(links.min(axis=1) > sim.params.rssi_takeoff_db)
    assert np.all(np.ptp(links, axis=1) < 0.5)


# ---------------------------------------------------------------------- safety rules
def test_lost_back_link_rolls_the_relay_back_until_it_is_heard_again():
    spec = _straight(head={"mode": "static", "position_m": 45.0}, relays=1, **QUIET)
    sim = _sim(spec)
    prm = sim.params
    # 40 m from the base reads 72 > 70: the back link is never heard; the head, 5 m ahead, is
    _place(sim, [45.0, 40.0])
    timeout_steps = round(prm.link_timeout_s / prm.control_dt_s)
    trail = []
    for step in range(300):
        lost = sim.lost_flags()[0, 1]
        sim.step(np.zeros((1, 1)))
        trail.append(sim.s[0, 1])
        if lost[BACK]:
            assert sim.relay_cmd[0, 0] == -prm.rollback_speed_mps
        else:
            assert sim.relay_cmd[0, 0] == 0.0
        if step < timeout_steps - 1:
            assert not lost[BACK]
    # it came back to where the base hears it (70 dB at 31.6 m) and stopped there
    heard_m = prm.d0_m * 10 ** (prm.rssi_lost_db / (10 * prm.alpha_los))
    assert trail[0] == pytest.approx(40.0)
    assert heard_m - 1.0 < trail[-1] <= heard_m
    assert trail[-1] == trail[-20]
    assert np.all(np.diff(trail) <= 1e-12)


def test_lost_front_link_hovers():
    spec = _straight(head={"mode": "static", "position_m": 49.0}, relays=1, **QUIET)
    sim = _sim(spec)
    # 38 m to the head (71.6 dB): the front link is lost; 10 m to the base is fine
    _place(sim, [49.0, 10.0])
    hover_from = None
    for _ in range(30):
        lost = sim.lost_flags()[0, 1]
        sim.step(np.ones((1, 1)))
        assert sim.relay_cmd[0, 0] == (0.0 if lost[FRONT] else sim.params.max_speed_mps)
        if lost[FRONT] and hover_from is None:
            # braking from top speed takes two steps at the acceleration limit
            sim.step(np.ones((1, 1)))
            hover_from = sim.s[0, 1]
    assert sim.lost_flags()[0, 1, FRONT] and not sim.lost_flags()[0, 1, BACK]
    assert hover_from is not None
    assert sim.s[0, 1] == hover_from


@pytest.mark.parametrize(("relay_m", "action", "away"), [(19.5, 1.0, -1.0), (0.5, -1.0, 1.0)],
                         ids=["close-to-head", "close-to-base"])
def test_too_close_pushes_the_drones_apart(relay_m, action, away):
    spec = _straight(head={"mode": "static", "position_m": 20.0}, relays=1, **QUIET)
    sim = _sim(spec)
    prm = sim.params
    # 0.5 m reads 34 dB, better than the too-close threshold of 40
    _place(sim, [20.0, relay_m])
    sim.step(np.zeros((1, 1)))  # the filters take their first packet
    start = sim.s[0, 1]
    for _ in range(10):
        sim.step(np.full((1, 1), action))
        assert away * sim.relay_cmd[0, 0] >= prm.push_speed_mps
    assert away * (sim.s[0, 1] - start) > 0.05


def test_head_stops_before_its_back_link_is_lost():
    spec = _straight(head={"mode": "explore", "speed_mps": 0.3, "travel_s": 190.0}, relays=0,
                     start="base", **QUIET)
    sim = _sim(spec)
    prm = sim.params
    stop_db = prm.rssi_lost_db - prm.head_stop_margin_db
    for _ in range(1000):
        near_lost = sim.init[0, 0, BACK] and sim.est[0, 0, BACK] > stop_db
        result = sim.step(np.zeros((1, 0)))
        assert result.connected[0]
        if near_lost:
            assert sim.head_cmd[0] <= 0.0
    # the head went out but no further than where the link reads about stop_db
    assert sim.s[0, 0] > 15.0
    assert result.link_true_db[0, 0] < stop_db + 0.5
    assert sim.s[0, 0] < prm.d0_m * 10 ** (prm.rssi_lost_db / (10 * prm.alpha_los))


def test_head_waits_for_the_chain_while_the_base_can_still_launch():
    # a long arming delay: the head's link passes the wait level before the relay joins
    spec = _straight(head={"mode": "explore", "speed_mps": 0.3, "travel_s": 190.0}, relays=1,
                     start="base", takeoff_delay_s=20.0, **QUIET)
    sim = _sim(spec)
    prm = sim.params
    policy = make_policy("uchain-k").bind(prm)
    wait_db = prm.rssi_takeoff_db + prm.head_wait_margin_db
    waited = 0
    for _ in range(1000):
        relay_left = bool(np.isin(sim.status[0], (GROUND, ARMING)).any())
        wait = relay_left and sim.init[0, 0, BACK] and sim.est[0, 0, BACK] > wait_db
        result = sim.step(policy.act(sim.observations()))
        assert result.connected[0]
        if wait:
            waited += 1
            assert sim.head_cmd[0] <= 0.0
    assert waited > 0, "the head should have waited while the relay armed"
    # with the pool spent, the head went on past the wait level, up to the back-off level
    assert sim.status[0, 0] == FLYING
    assert result.link_true_db[0, 0] > wait_db + 1.0


def test_head_backs_off_on_a_silent_back_link_before_it_times_out():
    spec = _straight(head={"mode": "explore", "speed_mps": 0.3, "travel_s": 190.0}, relays=0,
                     start="base", **QUIET)
    sim = _sim(spec)
    prm = sim.params
    # 40 m from the base reads 72 dB, above lost: no packet ever arrives
    _place(sim, [40.0])
    silence_steps = round(prm.head_silence_s / prm.control_dt_s)
    assert silence_steps < round(prm.link_timeout_s / prm.control_dt_s)
    for step in range(silence_steps + 2):
        sim.step(np.zeros((1, 0)))
        # without a back estimate the head holds; once silent for head_silence_s it backs off
        expected = 0.0 if step < silence_steps else -prm.rollback_speed_mps
        assert sim.head_cmd[0] == expected, f"step {step}"


def test_exploring_chain_keeps_its_link_past_paper_explores_bend():
    """The head passes the bend while the relay is still near the base: the link through
    the corner's rock passed lost on most seeds before the head waited for the chain."""
    flown = rollout("paper-explore", "uchain-k", np.arange(8) + 1_000_000_000, dynamics="centerline")
    assert all(trace["connected"].all() for trace in flown.traces)


# -------------------------------------------------------------------- batch invariance
def _state(sim: ChainSim) -> np.ndarray:
    """Everything a relay observes plus the ground truth it cannot see, as one flat vector per env."""
    return np.concatenate([
        sim.observations().reshape(sim.batch_size, -1), sim.xy.reshape(sim.batch_size, -1),
        sim.est.reshape(sim.batch_size, -1), sim.raw.reshape(sim.batch_size, -1),
        sim.received.reshape(sim.batch_size, -1), sim.yaw, sim.status,
    ], axis=1)


def _run(sim: ChainSim, policy, steps: int) -> np.ndarray:
    """(steps + 1, B, state) of a run driven by ``policy``."""
    out = [_state(sim)]
    for _ in range(steps):
        sim.step(policy.act(sim.observations()))
        out.append(_state(sim))
    return np.stack(out)


@pytest.mark.parametrize("name", ["paper-a", "random"])
def test_env_k_of_a_batch_equals_a_single_env_with_its_seed(name):
    """paper-a: one shared map, 2-D flight from random starts; random: a map per seed."""
    scenario = load_scenario(name)
    policy = make_policy("uchain-k").bind(scenario.radio)
    batch = ChainSim(scenario, 4)
    batch.reset(seed=30)
    batch_states = _run(batch, policy, 50)
    for k in (0, 3):
        single = ChainSim(scenario, 1)
        single.reset(seed=30 + k)
        np.testing.assert_array_equal(batch_states[:, k], _run(single, policy, 50)[:, 0])
    assert not np.array_equal(batch_states[:, 0], batch_states[:, 3])


def test_reset_with_a_mask_resets_only_those_envs():
    scenario = load_scenario("paper-c")
    policy = make_policy("uchain-k").bind(scenario.radio)
    sim = ChainSim(scenario, 3)
    sim.reset(seed=[4, 5, 6])
    reference = ChainSim(scenario, 3)
    reference.reset(seed=[4, 5, 6])
    _run(sim, policy, 20)
    _run(reference, policy, 20)
    before = _state(sim)
    sim.reset(seed=[0, 9, 0], mask=[False, True, False])
    after = _state(sim)
    fresh = ChainSim(scenario, 1)
    fresh.reset(seed=9)
    np.testing.assert_array_equal(after[[0, 2]], before[[0, 2]])
    np.testing.assert_array_equal(after[1], _state(fresh)[0])
    assert sim.t.tolist() == [reference.t[0], 0.0, reference.t[2]]
    # the untouched envs go on exactly as without the reset, the reset one as a fresh env
    sim_states = _run(sim, policy, 20)
    np.testing.assert_array_equal(sim_states[:, [0, 2]], _run(reference, policy, 20)[:, [0, 2]])
    np.testing.assert_array_equal(sim_states[:, 1], _run(fresh, policy, 20)[:, 0])


# --------------------------------------------------------------------- input checks
def test_bad_actions_raise_value_error():
    sim = _sim(_straight(relays=2), batch=3)
    with pytest.raises(ValueError, match=r"expected shape \(3, 2\)"):
        sim.step(np.zeros((3, 3)))
    with pytest.raises(ValueError, match=r"expected shape \(3, 2\)"):
        sim.step(np.zeros(6))
    bad = np.zeros((3, 2))
    bad[1, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        sim.step(bad)
    bad[1, 0] = np.inf
    with pytest.raises(ValueError, match="infinite"):
        sim.step(bad)


def test_out_of_range_actions_are_clipped_to_the_top_speed():
    sim = _sim(_straight(relays=1, head={"mode": "static", "position_m": 40.0}, **QUIET))
    _place(sim, [40.0, 20.0])
    for _ in range(10):
        sim.step(np.full((1, 1), 5.0))
    assert sim.relay_cmd[0, 0] == sim.params.max_speed_mps
    assert sim.v_along[0, 1] == pytest.approx(sim.params.max_speed_mps)


@pytest.mark.parametrize(("kwargs", "match"), [({"batch_size": 0}, "batch_size"),
                                                ({"dynamics": "3d"}, "dynamics"),
                                                ({"base_signal": "smoothed"}, "base_signal")])
def test_bad_construction_arguments_raise_value_error(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ChainSim(load_scenario("straight"), **kwargs)


def test_bad_seeds_raise_value_error():
    sim = ChainSim(load_scenario("straight"), 2)
    with pytest.raises(ValueError, match="seed"):
        sim.reset(seed=[1, 2, 3])
    with pytest.raises(ValueError, match="seed"):
        sim.reset(seed=-1)


# ------------------------------------------------------------- settled timer
@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_settled_counts_the_time_within_the_band_and_restarts_outside(backend):
    """``settled`` is t / (t + scale), t growing by one control period while the slow
    estimates differ by less than settle_band_db and restarting from 0 otherwise."""
    spec = _straight(head={"mode": "static", "position_m": 24.0}, relays=2, noise_var_db2=4.0)
    sim = ChainSim(parse_scenario(spec), 1, backend=backend)
    sim.reset(3)
    prm, i = sim.params, OBS_INDEX
    policy = make_policy("uchain-k").bind(prm)
    expected_s = np.zeros(2)
    restarts = 0
    for _ in range(300):
        obs = sim.observations()
        scale = prm.settle_time_scale_s
        np.testing.assert_allclose(obs[0, :, i["settled"]], expected_s / (expected_s + scale), rtol=1e-6)
        sim.step(policy.act(obs))
        slow = sim.est_slow[0, 1:3]
        near = sim.init[0, 1:3].all(-1) & (np.abs(slow[:, FRONT] - slow[:, BACK]) < prm.settle_band_db)
        restarts += int(np.sum(~near & (expected_s > 0)))
        expected_s = np.where(near, expected_s + prm.control_dt_s, 0.0)
    # the run must show both: long settled stretches and restarts
    assert expected_s.max() > scale and restarts > 0
