"""uchain-ma's schedule (uchain_marl.schedule's annealing and momentum) and the policy built on it."""

from __future__ import annotations

import numpy as np
import pytest

from uchain_marl.policies.registry import make_policy
from uchain_marl.policies.uchain import ScheduledUChainPolicy, UChainPolicy
from uchain_marl.schedule import ActionSchedule
from uchain_marl.sim.observation import OBS_INDEX, OBS_SIZE
from uchain_marl.sim.radio import RadioParams

I = OBS_INDEX


def scheduled_speed_mps(speed, obs, params, momentum, anneal_s, reset_db=None):
    """A speed through the annealing (and its reset) and momentum stages alone."""
    schedule = ActionSchedule.from_json({"momentum": momentum, "anneal_s": anneal_s, "reset_db": reset_db},
                                        "test")
    return schedule.speed_mps(speed, obs, params)


def _obs(settled_s: float, last_command: float, params: RadioParams) -> np.ndarray:
    obs = np.zeros(OBS_SIZE, dtype=np.float32)
    obs[I["active"]] = 1.0
    obs[I["settled"]] = settled_s / (settled_s + params.settle_time_scale_s)
    obs[I["last_command"]] = last_command
    return obs


def test_annealing_divides_by_one_plus_t_over_t_anneal_and_momentum_adds_the_last_command():
    params = RadioParams()
    speed = np.array(0.4)
    # 3 s settled with a 3 s anneal: half the speed
    halved = scheduled_speed_mps(speed, _obs(3.0, 0.0, params), params, 0.0, 3.0)
    assert halved == pytest.approx(0.2, rel=1e-6)
    # never settled: the speed is unchanged; momentum adds m x last command x top speed
    pushed = scheduled_speed_mps(speed, _obs(0.0, -0.5, params), params, 0.6, 3.0)
    assert pushed == pytest.approx(0.4 - 0.6 * 0.5 * params.max_speed_mps, rel=1e-6)
    # no schedule: the speed itself
    assert scheduled_speed_mps(speed, _obs(10.0, 0.9, params), params, 0.0, None) == 0.4


def test_uchain_ma_is_eq12_through_the_schedule():
    params = RadioParams()
    rng = np.random.default_rng(3)
    obs = rng.uniform(-1.0, 1.0, (64, OBS_SIZE)).astype(np.float32)
    for name in ("active", "front_filtered_valid", "back_filtered_valid"):
        obs[:, I[name]] = 1.0
    obs[:, I["settled"]] = rng.uniform(0.0, 0.9, 64)
    ma = make_policy("uchain-ma").bind(params)
    assert isinstance(ma, ScheduledUChainPolicy)
    plain = UChainPolicy("eq12", "filtered").bind(params)
    eq12 = plain.eq12_speed_mps(plain.link_difference_db(obs))
    expected = plain.speed_action(scheduled_speed_mps(eq12, obs, params, ma.momentum, ma.anneal_s), obs)
    np.testing.assert_allclose(ma.act(obs), expected)
    # and the schedule matters: without it the actions differ
    assert not np.allclose(ma.act(obs), plain.speed_action(eq12, obs))


def test_reset_db_restarts_the_annealing_while_the_filtered_estimates_differ():
    params = RadioParams()
    speed = np.array(0.4)
    obs = _obs(3.0, 0.0, params)  # 3 s settled: the 3 s anneal would halve the speed
    obs[I["front_filtered_valid"]] = obs[I["back_filtered_valid"]] = 1.0
    obs[I["front_filtered"]], obs[I["back_filtered"]] = 0.5, 0.2  # 3 dB apart (x RSSI_SCALE_DB 10)
    assert scheduled_speed_mps(speed, obs, params, 0.0, 3.0, reset_db=2.0) == pytest.approx(0.4)
    assert scheduled_speed_mps(speed, obs, params, 0.0, 3.0, reset_db=4.0) == pytest.approx(0.2, rel=1e-6)
    obs[I["back_filtered_valid"]] = 0.0  # one side unknown: no spread to judge, the annealing stays
    assert scheduled_speed_mps(speed, obs, params, 0.0, 3.0, reset_db=2.0) == pytest.approx(0.2, rel=1e-6)
