"""The oracle on non-monotone maps: the dynamic programme against brute force, its stated
error against a finer grid, and the dispatch from greedy placement."""

from __future__ import annotations

import math

import numpy as np
import pytest

from uchain_marl.eval.oracle import LEVEL_TOL_DB, MapOracle
from uchain_marl.sim.radio import RADIO_PRESETS
from uchain_marl.sim.scenario import load_scenario
from uchain_marl.sim.tunnel import Tunnel

MULTIWALL = RADIO_PRESETS["paper"].replace(shadowing="multiwall", wall_loss_db=5.0)
#: two 4 m legs joined by a U-turn, 0.4 m of rock between them: small enough for brute force
HAIRPIN = Tunnel.from_centerline([[0, 0], [4, 0], [4, 1.6], [0, 1.6]], 1.2)
HEADS_M = np.array([2.5, 4.6, 6.1, 7.3, 8.4, 9.5])
#: how far the table-based greedy search may sit above an exact optimum, dB (test_oracle.py)
TABLE_TOL_DB = 0.05
#: how many times finer than the oracle's table the brute-force grid is
FINE_FACTOR = 4


def _brute_force_db(oracle: MapOracle, grid_m: np.ndarray, head_m: float, n_relays: int) -> float:
    """min over ordered relays on ``grid_m`` (up to the head) of the worst link, every
    configuration of one or two relays enumerated (exact radio model)."""
    grid = grid_m[grid_m <= head_m]
    if n_relays == 0:
        return float(oracle.link_db(0.0, head_m))
    first = oracle.link_db(np.zeros_like(grid), grid)
    last = oracle.link_db(grid, np.full_like(grid, head_m))
    if n_relays == 1:
        return float(np.maximum(first, last).min())
    a, b = np.meshgrid(grid, grid, indexing="ij")
    between = oracle.link_db(a, b)
    worst = np.maximum(np.maximum(first[:, None], between), last[None, :])
    return float(np.where(a <= b, worst, np.inf).min())


def test_the_hairpin_is_not_monotone_and_greedy_placement_misses_its_optimum(monkeypatch):
    oracle = MapOracle(HAIRPIN, MULTIWALL)
    assert math.isfinite(oracle.exact_below_level_db())
    greedy_only = MapOracle(HAIRPIN, MULTIWALL)
    # greedy placement alone: no problem is handed to the programme
    monkeypatch.setattr(greedy_only, "_exact_below_upto", lambda head_m: np.full(len(head_m), math.inf))
    greedy, _ = greedy_only.solve(HEADS_M, 1)
    level, _ = oracle.solve(HEADS_M, 1)
    assert np.all(level <= greedy + 1e-9)
    # at the leg's far end the relay is better off at the base, linking through the rock
    assert greedy[-1] - level[-1] > 3.0


@pytest.mark.parametrize("n_relays", [0, 1, 2])
def test_the_dynamic_programme_is_the_brute_force_optimum_on_its_grid(n_relays):
    oracle = MapOracle(HAIRPIN, MULTIWALL)
    grid, _, _ = oracle._table()
    level, positions = oracle.solve_dp(HEADS_M, n_relays)
    for k, head in enumerate(HEADS_M):
        assert level[k] == pytest.approx(_brute_force_db(oracle, grid, head, n_relays), abs=1e-9)
        chain = positions[k]
        assert np.all(np.diff(chain) >= 0) and np.all(np.isin(chain, grid)) and np.all(chain <= head)


@pytest.mark.parametrize("n_relays", [1, 2])
def test_the_stated_error_bounds_a_finer_grid(n_relays):
    """The optimum over any abscissae is at most dp_error_bound_db under the grid optimum:
    a grid FINE_FACTOR times finer (holding the coarse one) lands in between."""
    oracle = MapOracle(HAIRPIN, MULTIWALL)
    grid, _, _ = oracle._table()
    fine = np.linspace(0.0, HAIRPIN.length_m, FINE_FACTOR * (len(grid) - 1) + 1)
    level, _ = oracle.solve_dp(HEADS_M, n_relays)
    for k, head in enumerate(HEADS_M):
        finer = _brute_force_db(oracle, fine, head, n_relays)
        bound = oracle.dp_error_bound_db(finer)
        assert 0.0 < bound < 1.0
        assert finer <= level[k] + 1e-9
        assert level[k] - finer <= bound + 1e-9


def test_the_dynamic_programme_agrees_with_greedy_on_a_monotone_map():
    straight = Tunnel.from_centerline([[0, 0], [30, 0]], 1.5)
    oracle = MapOracle(straight, MULTIWALL)
    assert math.isinf(oracle.exact_below_level_db())
    heads = np.array([6.0, 13.0, 21.0, 29.0])
    greedy, _ = oracle.solve(heads, 3)
    dp, _ = oracle.solve_dp(heads, 3)
    assert np.all(dp >= greedy - LEVEL_TOL_DB)
    assert np.all(dp - greedy <= [oracle.dp_error_bound_db(level) for level in greedy])


def test_min_relays_counts_a_link_through_the_rock():
    oracle = MapOracle(HAIRPIN, MULTIWALL)
    # the end of the second leg sits 1.6 m from the base through one wall: 49.1 dB, no relay
    assert oracle.min_relays(HAIRPIN.length_m, s_min_db=50.0) == 0
    level, _ = oracle.solve(HAIRPIN.length_m, 0)
    assert level[0] == pytest.approx(10 * MULTIWALL.alpha_los * math.log10(1.6 / MULTIWALL.d0_m) + 5.0)


@pytest.mark.parametrize("name", ["serpentine", "rooms"])
def test_non_monotone_presets_solve_by_the_programme(name):
    scenario = load_scenario(name)
    oracle = MapOracle(scenario.tunnel, scenario.radio)
    heads = np.linspace(1.0, scenario.tunnel.length_m - 0.5, 7)
    level, positions = oracle.solve(heads, scenario.relays)
    dp, _ = oracle.solve_dp(heads, scenario.relays)
    # under the exact-below level greedy's table search stays (its own interpolation error)
    assert np.all(level <= dp + TABLE_TOL_DB)
    assert np.array_equal(oracle.chain_bottleneck_db(heads, positions), level)


@pytest.mark.parametrize("step_m", [0.0, -0.05, float("nan"), float("inf")])
def test_a_bad_table_spacing_is_a_clear_error(step_m):
    with pytest.raises(ValueError, match="table_grid_m: must be a finite number > 0"):
        MapOracle(HAIRPIN, MULTIWALL, table_grid_m=step_m)


def test_non_monotone_solves_do_not_depend_on_how_far_the_table_was_filled():
    # the greedy/programme dispatch reads the exact-below level of the map up to each
    # problem's head, so a problem gets the same answer whatever was solved before it
    scenario = load_scenario("serpentine")
    stepwise, at_once = (MapOracle(scenario.tunnel, scenario.radio) for _ in range(2))
    heads = np.array([6.0, 14.0, 22.0, scenario.tunnel.length_m - 0.5])
    counts = np.array([1, 2, 3, scenario.relays])
    for head, count in zip(heads, counts, strict=True):
        stepwise.solve([head], [count])
    at_once.exact_below_level_db()  # fills the whole table first
    assert np.array_equal(stepwise.solve(heads, counts)[0], at_once.solve(heads, counts)[0])
    alone = [MapOracle(scenario.tunnel, scenario.radio).solve([h], [c])[0][0]
             for h, c in zip(heads, counts, strict=True)]
    assert np.array_equal(stepwise.solve(heads, counts)[0], alone)
    assert np.isfinite(at_once.exact_below_level_db())
