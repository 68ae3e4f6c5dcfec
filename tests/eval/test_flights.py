"""The real-flight statistics: how they are computed, and the calibrated preset against them."""

from __future__ import annotations

import numpy as np
import pytest

from uchain_marl.eval.flights import (
    PING_PERIOD_S,
    REAL_FLIGHTS,
    WINDOW_S,
    link_statistics,
    ping_samples,
    simulated_statistics,
)
from uchain_marl.sim.scenario import load_scenario

#: the real flights' ranges over their links: (lowest, highest)
REAL_STD_DB = (min(v for f in REAL_FLIGHTS.values() for v in f.link_std_db),
               max(v for f in REAL_FLIGHTS.values() for v in f.link_std_db))
REAL_STEP_DB = (min(v for f in REAL_FLIGHTS.values() for v in f.step_std_db),
                max(v for f in REAL_FLIGHTS.values() for v in f.step_std_db))
REAL_WORST_DB = (min(f.worst_mean_db for f in REAL_FLIGHTS.values()),
                 max(f.worst_mean_db for f in REAL_FLIGHTS.values()))
#: seeds of the calibration check (the validation split)
SEEDS = range(1_000_000_000, 1_000_000_006)
#: how far the simulated worst link's mean may sit from the real flights' (the head's distance
#: in the real flights is the operator's, not in the logs), dB
WORST_TOLERANCE_DB = 1.0


def test_link_statistics_window_ends_at_the_last_full_ping():
    t = np.arange(0.0, 40.0, 0.5)
    links = np.stack([50 + (t % 3), 55 - (t % 2), np.full_like(t, 57.0)], axis=1)
    links[-3:, 1] = np.nan  # the flight's end: a link no longer reported
    links[10, 2] = np.nan  # a ping short of a link inside the window is left out
    got = link_statistics(t, links)
    end = t[-4]
    rows = links[(t > end - WINDOW_S) & (t <= end) & np.all(np.isfinite(links), axis=1)]
    assert got.pings == len(rows)
    assert got.worst_mean_db == pytest.approx(rows.max(axis=1).mean())
    np.testing.assert_allclose(got.link_mean_db, rows.mean(axis=0))
    np.testing.assert_allclose(got.link_std_db, rows.std(axis=0))
    np.testing.assert_allclose(got.step_std_db, np.diff(rows, axis=0).std(axis=0))
    with pytest.raises(ValueError, match="fewer than two pings"):
        link_statistics(t[:1], links[:1])


def test_pings_sample_every_period_and_truncate_like_a_uint8():
    dt = 0.1
    t = np.arange(1, 21) * dt
    est = np.stack([np.linspace(55.0, 58.9, 20), np.full(20, np.nan)], axis=1)
    pt, pings = ping_samples(t, est, dt)
    every = round(PING_PERIOD_S / dt)
    np.testing.assert_allclose(pt, t[every - 1::every])
    np.testing.assert_array_equal(pings[:, 0], np.trunc(est[every - 1::every, 0]))
    assert np.isnan(pings[:, 1]).all()


def test_firmware_flight_preset_matches_the_real_flights_and_firmware_does_not():
    """Averaged over 6 seeded flights and their 3 links, measured like the logs."""
    scenario = load_scenario("real-flight")
    flight = simulated_statistics(scenario, "uchain-firmware", SEEDS)
    smooth = simulated_statistics(scenario.with_overrides(radio="firmware"), "uchain-firmware", SEEDS)
    for stats, inside in ((flight, True), (smooth, False)):
        std = np.mean([s.link_std_db for s in stats])
        step = np.mean([s.step_std_db for s in stats])
        assert bool(REAL_STD_DB[0] <= std <= REAL_STD_DB[1]) is inside, std
        assert bool(REAL_STEP_DB[0] <= step <= REAL_STEP_DB[1]) is inside, step
    worst = np.mean([s.worst_mean_db for s in flight])
    assert REAL_WORST_DB[0] - WORST_TOLERANCE_DB <= worst <= REAL_WORST_DB[1] + WORST_TOLERANCE_DB
    assert all(s.pings > WINDOW_S / PING_PERIOD_S - 2 for s in flight)


def test_report_section_sets_each_preset_beside_the_real_flights():
    from uchain_marl.eval.flights import LinkStatistics
    from uchain_marl.eval.reproduce import flights_markdown

    smooth = LinkStatistics(60, 56.8, (56.0, 56.2, 56.4), (0.7, 0.8, 0.9), (0.9, 1.0, 1.1))
    rough = LinkStatistics(60, 58.9, (54.0, 56.0, 58.0), (3.5, 4.0, 4.5), (2.5, 2.7, 2.9))
    text = "\n".join(flights_markdown({"firmware": [smooth], "firmware-flight": [rough, rough]}, 2))
    assert "| real flights (4drones_S_good_novideo, 4drones_mid_good) | 59.12-59.20 |" in text
    assert "| `firmware` preset | 56.80-56.80 | 56.0-56.4 | 0.70-0.90 (0.80) |" in text
    assert "- `firmware`: mean link std 0.80 dB and step std 1.00 dB" in text
    assert text.count("**does not hold**") == 1 and text.count("**holds**") == 1


def test_report_section_sets_the_relay_laws_side_by_side():
    from uchain_marl.eval.reproduce import FLIGHT_SCENARIO, flight_policies_markdown

    keys = ("bottleneck_gap_db", "converged", "relays_launched", "oracle_relays", "unneeded_takeoffs",
            "connected_fraction")

    def metrics(value: float) -> dict:
        return {"metrics": {key: {"mean": value, "ci95": 0.1} for key in keys}}

    summary = {"reference": "uchain-k", "scenarios": {FLIGHT_SCENARIO: {
        "policies": {"uchain-k": metrics(1.0), "ppo": metrics(0.5)},
        "paired_vs_uchain-k": {"ppo": {"bottleneck_gap_db": {"mean": -0.5, "ci95": 0.2}}}}}}
    rows = [line for line in flight_policies_markdown(summary) if line.startswith("| uchain-k |")
            or line.startswith("| ppo |")]
    assert rows == [
        "| uchain-k | 1.00 ± 0.10 | - | 100 | 1.0 ± 0.1 (1.0 ± 0.1) | 1.0 ± 0.1 | 1.000 ± 0.100 |",
        "| ppo | 0.50 ± 0.10 | -0.50 ± 0.20 | 50 | 0.5 ± 0.1 (0.5 ± 0.1) | 0.5 ± 0.1 | 0.500 ± 0.100 |"]
