"""The schedule's base-margin lean: what the relay next to the base reads near s_min."""

from __future__ import annotations

import numpy as np
import pytest

from tests.random_policy import random_mlp
from uchain_marl.policies.registry import make_policy
from uchain_marl.schedule import ActionSchedule, BaseLean, ScheduleError
from uchain_marl.schedule.lean import BAND_DB_DEFAULT
from uchain_marl.schedule.lean import LOWERED as LEAN_LOWERED
from uchain_marl.schedule.lean import RAISED as LEAN_RAISED
from uchain_marl.sim.observation import OBS_INDEX, OBS_SIZE, RSSI_CENTER_DB, RSSI_SCALE_DB
from uchain_marl.sim.radio import RadioParams

LEAN = {"momentum": 0.5, "anneal_s": 3.0, "base_lean_db": 1.2, "base_lean_band_db": 3.0}
I = OBS_INDEX


def check(schedule: dict) -> ActionSchedule:
    return ActionSchedule.from_json(schedule, "test: schedule")


def _scaled(db: float) -> float:
    return (db - RSSI_CENTER_DB) / RSSI_SCALE_DB


def _relay(back_db: float, front_db: float, back_is_base: float = 1.0, raw_valid: float = 1.0,
           filtered_valid: float = 1.0, active: float = 1.0, s_min: float = 60.0) -> np.ndarray:
    """One relay's observation with both links estimated (the other fields as the core writes them)."""
    obs = np.zeros(OBS_SIZE, np.float32)
    obs[I["active"]] = active
    obs[I["back_is_base"]] = back_is_base
    for side, db in (("back", back_db), ("front", front_db)):
        obs[I[f"{side}_raw_valid"]] = raw_valid
        obs[I[f"{side}_raw"]] = _scaled(db) * raw_valid
        obs[I[f"{side}_filtered_valid"]] = filtered_valid
        for field in ("filtered", "slow"):
            obs[I[f"{side}_{field}"]] = _scaled(db) * filtered_valid
        obs[I[f"{side}_margin_takeoff"]] = (s_min - db) / RSSI_SCALE_DB * filtered_valid
        obs[I[f"{side}_margin_lost"]] = (70.0 - db) / RSSI_SCALE_DB * filtered_valid
    return obs


def _shift_db(before: np.ndarray, after: np.ndarray) -> float:
    """The lean read back from the back filtered estimate, dB (and every touched field agrees)."""
    shift = float(after[I["back_filtered"]] - before[I["back_filtered"]])
    for name in LEAN_RAISED:
        assert after[I[name]] - before[I[name]] == pytest.approx(shift, abs=1e-6)
    for name in LEAN_LOWERED:
        assert before[I[name]] - after[I[name]] == pytest.approx(shift, abs=1e-6)
    untouched = np.ones(OBS_SIZE, bool)
    untouched[[I[n] for n in (*LEAN_RAISED, *LEAN_LOWERED, "back_raw")]] = False
    np.testing.assert_array_equal(after[untouched], before[untouched])
    return shift * RSSI_SCALE_DB


@pytest.mark.parametrize("back_db, want_db", [(55.0, 0.0), (57.0, 0.0), (57.75, 0.3), (58.5, 0.6),
                                              (60.0, 1.2), (63.0, 1.2)])
def test_the_lean_ramps_over_the_band_under_s_min(back_db: float, want_db: float) -> None:
    schedule = check(LEAN)
    obs = _relay(back_db, 58.0)
    got = schedule.observe(obs, RadioParams())
    assert got is not obs and got.dtype == np.float32
    assert _shift_db(obs, got) == pytest.approx(want_db, abs=1e-4)
    raw_shift = float(got[I["back_raw"]] - obs[I["back_raw"]]) * RSSI_SCALE_DB
    assert raw_shift == pytest.approx(want_db, abs=1e-4)


def test_the_lean_follows_the_presets_threshold() -> None:
    schedule = check(LEAN)
    params = RadioParams(rssi_takeoff_db=55.0, rssi_too_close_db=35.0)
    obs = _relay(53.5, 50.0, s_min=55.0)
    assert _shift_db(obs, schedule.observe(obs, params)) == pytest.approx(0.6, abs=1e-4)
    assert _shift_db(obs, schedule.observe(obs, RadioParams())) == 0.0


@pytest.mark.parametrize("case", ["not next to the base", "no estimate", "not flying"])
def test_only_a_flying_relay_next_to_the_base_with_an_estimate_leans(case: str) -> None:
    schedule = check(LEAN)
    kwargs = {"not next to the base": {"back_is_base": 0.0}, "no estimate": {"filtered_valid": 0.0},
              "not flying": {"active": 0.0}}[case]
    obs = _relay(59.5, 59.5, **kwargs)
    np.testing.assert_array_equal(schedule.observe(obs, RadioParams()), obs)


def test_a_lost_packet_leaves_the_raw_field_at_zero() -> None:
    obs = _relay(59.0, 59.0, raw_valid=0.0)
    got = check(LEAN).observe(obs, RadioParams())
    assert got[I["back_raw"]] == 0.0
    assert _shift_db(obs, got) == pytest.approx(0.8, abs=1e-4)


def test_without_a_lean_the_observation_is_untouched() -> None:
    obs = _relay(59.5, 59.5)
    schedule = check({"momentum": 0.5, "anneal_s": 3.0})
    assert schedule.observe(obs, RadioParams()) is obs
    assert ActionSchedule().observe(obs, RadioParams()) is obs


def test_schedule_checks_the_lean_keys() -> None:
    out = check({"momentum": 0.0, "base_lean_db": 1.0})
    assert out.to_json() == {"momentum": 0.0, "anneal_s": None, "base_lean_db": 1.0,
                             "base_lean_band_db": BAND_DB_DEFAULT}
    with pytest.raises(ScheduleError, match="base_lean_band_db set the base-margin lean"):
        check({"momentum": 0.5, "base_lean_band_db": 2.0})
    for bad in (-1.0, 0.0, float("nan"), True, "1"):
        with pytest.raises(ScheduleError, match="schedule.base_lean_db: must be a number > 0"):
            check({"momentum": 0.5, "base_lean_db": bad})
    with pytest.raises(ScheduleError, match="schedule.base_lean_band_db: must be a number > 0"):
        check({"momentum": 0.5, "base_lean_db": 1.0, "base_lean_band_db": -2.0})


def test_a_learned_policy_acts_on_the_leaned_observation() -> None:
    mlp = random_mlp(np.random.default_rng(5), hidden=(16,))
    mlp.schedule = check(LEAN)
    mlp.bind(RadioParams())
    obs = np.stack([_relay(db, 58.0) for db in np.linspace(55.0, 62.0, 15)])
    got = mlp.act(obs)
    plain = mlp.schedule
    mlp.schedule = check({"momentum": 0.5, "anneal_s": 3.0})
    np.testing.assert_array_equal(got, mlp.act(plain.observe(obs, mlp.params)))
    assert np.max(np.abs(got - mlp.act(obs))) > 1e-3  # the lean changed the commands near s_min


def test_the_shipped_policy_leans_toward_the_base_near_s_min() -> None:
    """Balanced links just under s_min: the shipped ppo backs toward the base next to it,
    and not elsewhere in the chain, nor far under s_min."""
    ppo = make_policy("ppo").bind(RadioParams())
    assert ppo.schedule.get(BaseLean).base_lean_db > 0
    near, inner, far = _relay(59.5, 59.5), _relay(59.5, 59.5, back_is_base=0.0), _relay(54.0, 54.0)
    actions = ppo.act(np.stack([near, inner, far]))
    assert actions[0] < actions[1] - 0.05
    assert actions[0] < actions[2] - 0.05
