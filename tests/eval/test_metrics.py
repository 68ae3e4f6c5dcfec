"""Each metric on synthetic traces whose answer is known."""

from __future__ import annotations

import math

import numpy as np
import pytest

from uchain_marl.eval.metrics import (
    ALL_METRIC_KEYS,
    METRIC_KEYS,
    compute_metrics,
)
from uchain_marl.runner import run_episode
from uchain_marl.sim.common import ARMING, FLYING, GROUND
from uchain_marl.sim.radio import RADIO_PRESETS
from uchain_marl.trace import Trace

DT_S = 0.2
STRAIGHT = {"centerline": [[0.0, 0.0], [30.0, 0.0]], "width_m": 1.5}


def make_trace(links_db, positions_m=None, status=None, head_mode="static", travel_s=0.0,
               connected=None, delivered=None, commands=None) -> Trace:
    """A trace with one relay slot per link minus one (head, relays, base)."""
    links = np.asarray(links_db, dtype=float)
    steps, n_links = links.shape
    n_relays = n_links - 1
    if positions_m is None:
        positions_m = np.tile(np.linspace(20.0, 0.0, n_links + 1), (steps, 1))
    if status is None:
        status = np.full((steps, n_relays), FLYING)
    arrays = {
        "time_s": np.arange(steps) * DT_S,
        "position_m": np.asarray(positions_m, dtype=float),
        "xy_m": np.zeros((steps, n_links + 1, 2)),
        "status": np.asarray(status, dtype=np.int8),
        "link_true_db": links,
        "link_raw_db": links.copy(),
        "link_filtered_db": links.copy(),
        "head_command_mps": np.zeros(steps),
        "relay_command_mps": np.zeros((steps, n_relays)) if commands is None else np.asarray(commands),
        "connected": np.ones(steps, bool) if connected is None else np.asarray(connected),
        "delivered": np.ones(steps, bool) if delivered is None else np.asarray(delivered),
    }
    meta = {"scenario": "synthetic", "policy": "none", "seed": 7, "tunnel": STRAIGHT,
            "radio": RADIO_PRESETS["paper"].to_json(), "head": {"mode": head_mode, "travel_s": travel_s}}
    return Trace(arrays, meta)


def settling_links(steps: int, settle_step: int, spread_db: float = 8.0) -> np.ndarray:
    links = np.full((steps, 2), 55.0)
    links[:settle_step, 0] += spread_db
    return links


def test_keys_are_the_design_contract_then_the_extensions():
    m = compute_metrics(make_trace(settling_links(100, 10)), oracle=False)
    assert tuple(m) == ALL_METRIC_KEYS
    assert ALL_METRIC_KEYS[: len(METRIC_KEYS)] == METRIC_KEYS
    assert m["oracle_relays"] is None and m["bottleneck_gap_db"] is None


def test_a_trace_that_settles_at_12_s_converges_at_12_s():
    m = compute_metrics(make_trace(settling_links(600, 60)), oracle=False)
    assert m["converged"] is True
    assert m["convergence_time_s"] == pytest.approx(12.0)
    assert compute_metrics(make_trace(settling_links(600, 60)), oracle=False,
                           window_s=0.0)["convergence_time_s"] == pytest.approx(12.0)


def test_isolated_flicker_after_settling_is_averaged_out_but_not_a_sustained_excursion():
    links = settling_links(600, 60)
    links[300, 0] += 6.0  # one step over the tolerance at t = 60 s
    averaged = compute_metrics(make_trace(links), oracle=False)
    instant = compute_metrics(make_trace(links), oracle=False, window_s=0.0)
    assert averaged["convergence_time_s"] == pytest.approx(12.0)
    assert instant["convergence_time_s"] == pytest.approx(60.2)
    links[300:330, 0] += 6.0  # six seconds over: no averaging hides that
    assert compute_metrics(make_trace(links), oracle=False)["convergence_time_s"] == pytest.approx(66.0)


def test_never_settling_is_not_converged():
    links = settling_links(200, 200)
    m = compute_metrics(make_trace(links), oracle=False)
    assert m["converged"] is False
    assert m["convergence_time_s"] is None and m["position_std_m"] is None


def test_exploration_counts_from_the_heads_stop():
    m = compute_metrics(make_trace(settling_links(600, 300), head_mode="explore", travel_s=50.0),
                        oracle=False)
    assert m["convergence_time_s"] == pytest.approx(10.0)


def test_position_std_mean_speed_and_reversals_after_convergence():
    steps = 600
    t = np.arange(steps) * DT_S
    pos = np.tile([20.0, 10.0, 0.0], (steps, 1))
    amplitude_m, period_s = 0.1, 4.0
    pos[:, 1] += amplitude_m * np.sin(2 * np.pi * t / period_s)
    commands = np.cos(2 * np.pi * t / period_s)[:, None]
    m = compute_metrics(make_trace(np.full((steps, 2), 55.0), positions_m=pos, commands=commands),
                        oracle=False)
    assert m["convergence_time_s"] == 0.0
    assert m["position_std_m"] == pytest.approx(amplitude_m / math.sqrt(2), rel=0.02)
    mean_speed = amplitude_m * 2 * np.pi / period_s * 2 / np.pi  # mean |cos| = 2 / pi
    assert m["mean_speed_mps"] == pytest.approx(mean_speed, rel=0.02)
    # the command changes sign twice per period: 30 per minute
    assert m["direction_reversals_per_min"] == pytest.approx(30.0, rel=0.05)


def test_bottleneck_connectivity_delivery_and_relays_launched():
    steps = 100
    links = np.tile([50.0, 58.0], (steps, 1))
    connected = np.arange(steps) % 4 != 0
    delivered = np.arange(steps) % 2 == 0
    m = compute_metrics(make_trace(links, connected=connected, delivered=delivered), oracle=False)
    assert m["bottleneck_rssi_mean"] == pytest.approx(58.0)
    assert m["connected_fraction"] == pytest.approx(0.75)
    assert m["delivery_ratio"] == pytest.approx(0.5)
    assert m["relays_launched"] == 1


def _launch_trace(base_link_db: float, head_m: float = 20.0) -> Trace:
    """One relay flying, a second launched at step 50 while the base link read base_link_db."""
    steps = 100
    status = np.full((steps, 2), GROUND)
    status[:, 0] = FLYING
    status[50:55, 1] = ARMING
    status[55:, 1] = FLYING
    links = np.full((steps, 3), np.nan)
    links[:, 0] = 55.0
    links[:55, 1] = base_link_db
    links[55:, 1:] = 52.0
    pos = np.tile([head_m, head_m / 2, head_m / 4, 0.0], (steps, 1))
    return make_trace(links, positions_m=pos, status=status)


@pytest.mark.parametrize(("base_link_db", "noise_triggered"), [(58.0, 1), (63.0, 0)])
def test_a_takeoff_is_noise_triggered_when_the_true_base_link_was_under_s_min(base_link_db,
                                                                              noise_triggered):
    m = compute_metrics(_launch_trace(base_link_db), oracle=False)
    assert m["relays_launched"] == 2
    assert m["noise_triggered_takeoffs"] == noise_triggered


@pytest.mark.parametrize(("head_m", "unneeded"), [(15.0, 1), (25.0, 0)])
def test_a_takeoff_is_unneeded_when_the_relays_already_up_sufficed(head_m, unneeded):
    # straight tunnel: one relay keeps both links at or under 60 dB up to a head at 20 m
    m = compute_metrics(_launch_trace(61.0, head_m))
    assert m["unneeded_takeoffs"] == unneeded
    assert m["oracle_relays"] == (1 if head_m <= 20.0 else 2)


def test_oracle_keys_on_a_straight_tunnel():
    # head at 20 m, one relay: the oracle puts it at 10 m, both links 20 log10(10 / 0.01) = 60 dB
    steps = 200
    pos = np.tile([20.0, 10.0, 0.0], (steps, 1))
    links = np.full((steps, 2), 62.0)
    m = compute_metrics(make_trace(links, positions_m=pos))
    assert m["oracle_bottleneck_rssi_mean"] == pytest.approx(60.0, abs=0.02)
    assert m["bottleneck_gap_db"] == pytest.approx(2.0, abs=0.02)
    assert m["settled_bottleneck_gap_db"] == pytest.approx(2.0, abs=0.02)
    assert m["oracle_relays"] == 1  # 60 dB is at s_min: one relay is enough
    assert m["excess_relays"] == 0


def test_settling_only_in_the_last_seconds_is_not_convergence():
    steps = 600  # 120 s
    assert compute_metrics(make_trace(settling_links(steps, steps - 10)), oracle=False)["converged"] is False
    assert compute_metrics(make_trace(settling_links(steps, steps - 50)), oracle=False)["converged"] is True


@pytest.mark.parametrize(("relay_m", "placement_db"), [(10.0, 0.0), (12.0, 20 * np.log10(12.0 / 10.0))])
def test_placement_gap_judges_the_centred_chain_and_leaves_the_flown_links_to_the_gap(relay_m, placement_db):
    # head at 20 m, one relay: the flown links read 62 dB (as off the centerline), the centred
    # chain reads 60 / 60 dB at 10 m, and 20 log10(12 / 0.01) over the oracle's 60 at 12 m
    steps = 100
    pos = np.tile([20.0, relay_m, 0.0], (steps, 1))
    m = compute_metrics(make_trace(np.full((steps, 2), 62.0), positions_m=pos))
    assert m["placement_gap_db"] == pytest.approx(placement_db, abs=0.02)
    assert m["bottleneck_gap_db"] == pytest.approx(2.0, abs=0.02)


def test_placement_gap_is_the_gap_in_centerline_flight_and_differs_in_2d():
    scenario = {"name": "short-l", "tunnel": {"centerline": [[0, 0], [8, 0], [8, 8]], "width_m": 1.2},
                "head": {"mode": "static", "position_m": 14.0}, "relays": 2, "start": "random",
                "duration_s": 20, "radio": "paper", "seed": 0}
    flat = compute_metrics(run_episode(scenario, "uchain-k", seed=3, dynamics="centerline"))
    assert flat["placement_gap_db"] == pytest.approx(flat["bottleneck_gap_db"], abs=1e-9)
    flown = compute_metrics(run_episode(scenario, "uchain-k", seed=3, dynamics="2d"))
    assert flown["placement_gap_db"] != pytest.approx(flown["bottleneck_gap_db"], abs=1e-6)
