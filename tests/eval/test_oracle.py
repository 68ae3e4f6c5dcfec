"""The oracle: closed form in a straight line-of-sight tunnel, optimality against
sampled configurations, the cache, and the exactness check."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from uchain_marl.eval.oracle import MapOracle, exact_below_db, oracle_for
from uchain_marl.sim.radio import RADIO_PRESETS
from uchain_marl.sim.tunnel import Tunnel

PAPER = RADIO_PRESETS["paper"]
STRAIGHT = Tunnel.from_centerline([[0, 0], [30, 0]], 1.5)
#: paper-a's map: 10 m east, a 90 degree left turn, 10 m north
L_TURN = Tunnel.from_centerline([[0, 0], [10, 0], [10, 10]], 1.2)
#: how far the table-based oracle may sit above the exact optimum, dB
TABLE_TOL_DB = 0.05


def los_level_db(head_m: float, n_relays: int) -> float:
    """Equal spacing in line of sight: every link is head / (n + 1) long."""
    return 10 * PAPER.alpha_los * math.log10(head_m / (n_relays + 1) / PAPER.d0_m)


@pytest.mark.parametrize(("head_m", "n_relays"), [(20.0, 3), (12.5, 1), (7.0, 0), (28.0, 5)])
def test_straight_tunnel_matches_the_closed_form(head_m, n_relays):
    oracle = oracle_for(STRAIGHT, PAPER)
    level, positions = oracle.solve(head_m, n_relays)
    assert level[0] == pytest.approx(los_level_db(head_m, n_relays), abs=1e-3)
    spacing = head_m / (n_relays + 1)
    assert positions[0] == pytest.approx(spacing * np.arange(1, n_relays + 1), abs=5e-3)


def test_exact_bisection_matches_the_closed_form_and_the_table():
    oracle = oracle_for(STRAIGHT, PAPER)
    level, positions = oracle.solve_exact([20.0, 15.0], [3, 2])
    assert level == pytest.approx([los_level_db(20.0, 3), los_level_db(15.0, 2)], abs=1e-3)
    assert positions[0] == pytest.approx([5.0, 10.0, 15.0], abs=1e-3)
    table, _ = oracle_for(L_TURN, PAPER).solve([18.0, 14.0], [3, 2])
    exact, _ = oracle_for(L_TURN, PAPER).solve_exact([18.0, 14.0], [3, 2])
    assert np.all(table >= exact - 1e-3)
    assert np.all(table <= exact + TABLE_TOL_DB)


@pytest.mark.parametrize(("head_m", "expected"), [(9.0, 0), (10.0, 0), (10.5, 1), (20.0, 1), (25.0, 2)])
def test_min_relays_in_line_of_sight(head_m, expected):
    # links at s_min = 60 dB are 10 m long: ceil(head / 10) - 1 relays
    assert oracle_for(STRAIGHT, PAPER).min_relays(head_m) == expected


@settings(max_examples=40, deadline=None, derandomize=True)
@given(head_m=st.floats(3.0, 19.5), n_relays=st.integers(0, 3),
       fractions=st.lists(st.floats(0.0, 1.0), min_size=3, max_size=3), straight=st.booleans())
def test_oracle_is_never_worse_than_a_sampled_configuration(head_m, n_relays, fractions, straight):
    oracle = oracle_for(STRAIGHT if straight else L_TURN, PAPER)
    level, _ = oracle.solve(head_m, n_relays)
    sampled = np.sort(np.asarray(fractions[:n_relays]) * head_m)
    chain = np.concatenate([[0.0], sampled, [head_m]])
    sampled_bottleneck = oracle.link_db(chain[:-1], chain[1:]).max()
    assert level[0] <= sampled_bottleneck + TABLE_TOL_DB


def test_the_cached_series_matches_direct_solves():
    oracle = MapOracle(L_TURN, PAPER)
    heads = np.array([4.0, 9.73, 12.31, 17.9])
    counts = np.array([0, 1, 2, 3])
    cached = oracle.bottleneck_db(heads, counts)
    direct, _ = oracle.solve(heads, counts)
    assert cached == pytest.approx(direct, abs=0.02)
    assert oracle.bottleneck_db(heads, counts) == pytest.approx(cached)  # served from the cache


def test_exactness_check_finds_monotone_and_non_monotone_maps():
    assert math.isinf(exact_below_db(STRAIGHT, PAPER)[0])
    assert math.isinf(exact_below_db(L_TURN, PAPER)[0])
    # a U: a link along the second arm is in line of sight again after the first turn
    u_turn = Tunnel.from_centerline([[0, 0], [8, 0], [8, 8], [0, 8]], 1.2)
    level, a_m, b_m = exact_below_db(u_turn, PAPER)
    assert 50.0 < level < 70.0
    assert a_m < 8.0 < b_m or b_m < 8.0 < a_m


def test_bad_relay_count_is_a_clear_error():
    with pytest.raises(ValueError, match="n_relays"):
        oracle_for(STRAIGHT, PAPER).solve(10.0, -1)
