"""The whole pettingzoo.test battery on every scenario preset, plus the env's contract."""

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test, parallel_seed_test, render_test

from uchain_marl.envs import uchain_v0
from uchain_marl.errors import UChainError
from uchain_marl.sim.observation import OBS_INDEX, OBS_SIZE
from uchain_marl.sim.scenario import preset_names

PRESETS = [name for name in preset_names() if not name.startswith("faults-")]
SHORT = 40  # steps: the battery checks the API, not the physics


@pytest.mark.parametrize("scenario", PRESETS)
def test_parallel_api(scenario):
    parallel_api_test(uchain_v0.parallel_env(scenario=scenario, max_cycles=SHORT), num_cycles=SHORT)


@pytest.mark.parametrize("scenario", PRESETS)
def test_parallel_seed(scenario):
    parallel_seed_test(lambda: uchain_v0.parallel_env(scenario=scenario, max_cycles=SHORT))


@pytest.mark.parametrize("scenario", PRESETS)
def test_render(scenario):
    render_test(lambda render_mode=None: uchain_v0.env(scenario=scenario, max_cycles=10,
                                                        render_mode=render_mode))


def test_rgb_array_frame_shows_the_map():
    env = uchain_v0.parallel_env(scenario="paper-a", render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8
    assert len(np.unique(frame.reshape(-1, 3), axis=0)) > 10  # not a blank canvas
    env.close()


def test_agents_stay_for_the_whole_episode_with_active_flag():
    env = uchain_v0.parallel_env(scenario="paper-explore", max_cycles=30)
    obs, _ = env.reset(seed=3)
    assert env.agents == env.possible_agents == ["relay_1", "relay_2", "relay_3"]
    # start: base -> every relay on the ground, inactive, observing zeros
    for agent in env.agents:
        assert obs[agent].shape == (OBS_SIZE,)
        assert obs[agent][OBS_INDEX["active"]] == 0
        assert np.all(obs[agent] == 0)
    for _ in range(29):
        obs, rew, term, trunc, info = env.step({a: np.array([1.0]) for a in env.agents})
        assert set(obs) == set(env.possible_agents)
        assert len(set(rew.values())) == 1  # one team reward
    obs, rew, term, trunc, info = env.step({a: np.array([0.0]) for a in env.agents})
    assert all(trunc.values()) and env.agents == []


def test_inactive_actions_are_ignored():
    """Relays on the ground do not move, whatever they are told."""
    env = uchain_v0.parallel_env(scenario="paper-explore", max_cycles=20)
    env.reset(seed=1)
    for _ in range(10):
        _, _, _, _, info = env.step({a: np.array([1.0]) for a in env.agents})
    assert all(info[a]["position_m"] == 0.0 and not info[a]["flying"] for a in env.agents)


def test_infos_carry_true_links_and_positions():
    env = uchain_v0.parallel_env(scenario="paper-a")
    env.reset(seed=0)
    _, _, _, _, info = env.step({a: np.array([0.0]) for a in env.agents})
    links = [info[a]["link_back_true_db"] for a in env.agents]
    assert all(isinstance(v, float) and 20 < v < 100 for v in links)
    positions = [info[a]["position_m"] for a in env.agents]
    assert positions == sorted(positions, reverse=True)  # relay_1 nearest the head
    assert info["relay_1"]["bottleneck_db"] == pytest.approx(max(
        [info[a]["link_back_true_db"] for a in env.agents] + [info["relay_1"]["link_front_true_db"]]))


def test_reward_is_better_for_equal_links_than_for_a_broken_chain():
    """The team reward follows the bottleneck: U-Chain earns more than standing still in a bad start."""
    def episode_return(action_fn):
        env = uchain_v0.parallel_env(scenario="paper-a", max_cycles=300, dynamics="centerline")
        obs, _ = env.reset(seed=4)
        total = 0.0
        while env.agents:
            obs, rew, *_ = env.step({a: action_fn(obs[a]) for a in env.agents})
            total += next(iter(rew.values()))
        return total

    from uchain_marl.policies.registry import make_policy
    from uchain_marl.sim.scenario import load_scenario

    policy = make_policy("uchain-k").bind(load_scenario("paper-a").radio)
    rng = np.random.default_rng(0)
    assert episode_return(lambda o: np.array([policy.act(o)])) > episode_return(
        lambda o: rng.uniform(-1, 1, 1))


def test_overrides_and_bad_arguments():
    env = uchain_v0.parallel_env(scenario="paper-a", relays=5, radio={"packet_loss": 0.0})
    assert len(env.possible_agents) == 5
    assert env.sim.params.packet_loss == 0.0
    with pytest.raises(UChainError, match="relais.*did you mean 'relays'"):
        uchain_v0.parallel_env(scenario="paper-a", relais=3)
    with pytest.raises(ValueError, match="noise_var_db2"):
        uchain_v0.parallel_env(scenario="paper-a", radio={"noise_var_db2": -1.0})
    with pytest.raises(ValueError, match="render_mode"):
        uchain_v0.parallel_env(render_mode="ascii")
    with pytest.raises(ValueError, match="no such scenario"):
        uchain_v0.parallel_env(scenario="paper-z")
    env = uchain_v0.parallel_env(scenario="paper-a")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="relay_1"):
        env.step({"relay_1": np.array([np.nan])})


def test_env_trace_matches_runner_for_the_same_seed_and_policy():
    """The env and `uchain simulate`'s runner step the same core the same way."""
    from uchain_marl.policies.registry import make_policy
    from uchain_marl.runner import run_episode
    from uchain_marl.sim.scenario import load_scenario

    scn = load_scenario("paper-explore").with_overrides(duration_s=30)
    reference = run_episode(scn, "uchain-k", seed=7)
    policy = make_policy("uchain-k").bind(scn.radio)
    env = uchain_v0.parallel_env(scenario=scn)
    obs, _ = env.reset(seed=7)
    while env.agents:
        batch = np.stack([obs[a] for a in env.possible_agents])
        actions = policy.act(batch)
        obs, *_ = env.step({a: np.array([actions[i]]) for i, a in enumerate(env.possible_agents)})
    trace = env.trace()
    for key in ("position_m", "link_true_db", "link_raw_db", "link_filtered_db", "status"):
        np.testing.assert_array_equal(trace[key], reference[key], err_msg=key)


def test_infos_hold_numbers_of_one_type_per_key_inf_where_undefined():
    """Every info value is a float, the same keys for every relay at every step."""
    from uchain_marl.envs.state import INFO_KEYS

    env = uchain_v0.parallel_env(scenario="paper-explore", max_cycles=260)  # relay_1 joins at ~220
    _, info = env.reset(seed=2)
    seen_flying = False
    for _ in range(259):
        for agent in env.possible_agents:
            assert tuple(info[agent]) == INFO_KEYS
            assert all(type(v) is float for v in info[agent].values()), info[agent]
            flying = info[agent]["flying"] == 1.0
            seen_flying |= flying
            links = (info[agent]["link_front_true_db"], info[agent]["link_back_true_db"])
            assert all(np.isinf(links)) != flying
        _, _, _, _, info = env.step({a: np.array([1.0]) for a in env.agents})
    assert seen_flying  # the base launched a relay within the episode


def test_state_holds_true_links_positions_and_statuses():
    from uchain_marl.envs.state import state_fields

    env = uchain_v0.parallel_env(scenario="paper-a", max_cycles=5)
    env.reset(seed=0)
    _, _, _, _, info = env.step({a: np.array([0.0]) for a in env.agents})
    state = env.state()
    assert env.state_space.contains(state)
    field = dict(zip(state_fields(len(env.possible_agents)), state.tolist(), strict=True))
    length_m = env.sim.tunnels.length[0]
    for agent in env.possible_agents:
        assert field[f"{agent}_position"] == pytest.approx(info[agent]["position_m"] / length_m)
        assert field[f"{agent}_back_link"] == pytest.approx((info[agent]["link_back_true_db"] - 60) / 10,
                                                            abs=1e-5)
        assert field[f"{agent}_back_link_valid"] == 1.0 and field[f"{agent}_flying"] == 1.0
        assert field[f"{agent}_ground"] == 0.0
    assert field["head_back_link"] == pytest.approx((info["relay_1"]["link_front_true_db"] - 60) / 10,
                                                    abs=1e-5)
    assert field["time"] == pytest.approx(env.sim.t[0] / env.scenario.duration_s)
