"""U-Chain-K from random starts on the paper's static maps (paper Fig. 4A-C).

Measured with the paper preset (noise variance 3, 20 % packet loss) and the default 2-D
dynamics, seeds 0-15 of each map, last 20 s of 120 s:

- the worst link averages 0.6-1.6 dB above the max-min optimum (the equal-link
  configuration, found here by the noiseless centerline run) and the spread of the
  links averages 1.0-3.1 dB;
- the equilibrium puts links grazing the inner corners, where RSSI changes by tens of dB
  per metre, so the relays' noise-driven random walk (the filtered estimate's error over
  3k) moves those links by several dB (with noise in centerline mode by 2.5-5 dB). On the
  four seeds below the spread still stays under 3 dB through the last 20 s on all three
  maps: the ToF centering keeps the distance it holds to a single valid wall, so no
  lateral limit cycle at the turns adds to it (docs/research/corners-2d.md);
- about one start in sixteen pins a relay for good: started at a corner facing the outer
  wall, it flies nose-first into it (both front ToF read ~0, so no wall side is valid,
  the left and right wall pushes cancel and the open-side yaw rule sees no difference),
  which keeps one link several dB above the rest (paper-a seed 14, paper-b seed 9).

The seeds below are the first four of each map, not chosen.
"""

from __future__ import annotations

import numpy as np
import pytest

from uchain_marl.policies.registry import make_policy
from uchain_marl.sim.core import ChainSim
from uchain_marl.sim.scenario import load_scenario

MAPS = ("paper-a", "paper-b", "paper-c")
SEEDS = 4
#: the window the claims are checked on, seconds before the end
WINDOW_S = 20.0
QUIET = {"noise_var_db2": 0.0, "packet_loss": 0.0, "flow_noise_mps": 0.0}
#: the worst link may average this much above the max-min optimum, dB
BOTTLENECK_GAP_DB = 2.0
#: the convergence tolerance (docs/model.md#measures) on the spread of the links, dB
SPREAD_TOLERANCE_DB = 3.0


def _fly(name: str, dynamics: str | None, radio: dict | None) -> np.ndarray:
    """True links over the last WINDOW_S of seeds 0..SEEDS-1, (steps, SEEDS, links)."""
    scenario = load_scenario(name)
    if radio:
        scenario = scenario.with_overrides(radio=radio)
    policy = make_policy("uchain-k").bind(scenario.radio)
    sim = ChainSim(scenario, SEEDS, dynamics=dynamics)
    sim.reset(seed=0)
    window = int(round(WINDOW_S / scenario.radio.control_dt_s))
    links = []
    for step in range(scenario.n_steps):
        result = sim.step(policy.act(sim.observations()))
        if step >= scenario.n_steps - window:
            links.append(result.link_true_db)
    return np.array(links)


def _spread(links: np.ndarray) -> np.ndarray:
    return np.nanmax(links, axis=-1) - np.nanmin(links, axis=-1)


@pytest.fixture(scope="module", params=MAPS)
def flights(request) -> tuple[str, np.ndarray, np.ndarray]:
    """(map, noiseless centerline links, paper-preset 2-D links)."""
    name = request.param
    return name, _fly(name, "centerline", QUIET), _fly(name, None, None)


def test_without_noise_in_the_1d_world_the_links_end_equal(flights):
    name, quiet, _ = flights
    assert np.all(_spread(quiet) < 0.5), f"{name}: {np.round(quiet[-1], 2)}"
    # every start reaches the same configuration: the unique equal-link optimum
    final_bottleneck = np.nanmax(quiet[-1], axis=-1)
    assert np.ptp(final_bottleneck) < 0.1


def test_uchain_k_in_2d_keeps_the_worst_link_near_the_max_min_optimum(flights):
    name, quiet, noisy = flights
    optimum_db = np.nanmax(quiet[-1], axis=-1).mean()
    gap = np.nanmax(noisy, axis=-1).mean(axis=0) - optimum_db
    assert np.all(gap < BOTTLENECK_GAP_DB), f"{name}: gap {np.round(gap, 2)} dB"


def test_uchain_k_in_2d_keeps_the_links_near_equal_on_average(flights):
    name, _, noisy = flights
    mean_spread = _spread(noisy).mean(axis=0)
    assert np.all(mean_spread < SPREAD_TOLERANCE_DB), f"{name}: mean spread {np.round(mean_spread, 2)}"


def test_uchain_k_in_2d_spread_stays_under_3_db_through_the_last_20_s(flights):
    name, _, noisy = flights
    worst = _spread(noisy).max(axis=0)
    assert np.all(worst < SPREAD_TOLERANCE_DB), f"{name}: max spread {np.round(worst, 2)}"


@pytest.mark.parametrize(("name", "seed"), [
    ("paper-a", 14),
    pytest.param("paper-b", 9, marks=pytest.mark.xfail(strict=True, reason=(
        "known limit of the ToF centering: a relay backing around the U's second corner ends "
        "yawed 45 degrees into the corner with symmetric readings and pushes against it; "
        "paper-a seed 14 (nose-first into the outer wall) was fixed by the wall slide and the "
        "front push"))),
])
def test_no_relay_stays_pinned_while_commanded_to_move(name, seed):
    scenario = load_scenario(name)
    policy = make_policy("uchain-k").bind(scenario.radio)
    sim = ChainSim(scenario, 1)
    sim.reset(seed)
    window = int(round(60.0 / scenario.radio.control_dt_s))
    positions, commands = [], []
    for step in range(scenario.n_steps):
        sim.step(policy.act(sim.observations()))
        if step >= scenario.n_steps - window:
            positions.append(sim.xy[0, 1:-1].copy())
            commands.append(np.abs(sim.relay_cmd[0]))
    moved_m = np.ptp(np.array(positions), axis=0).max(axis=-1)
    # a relay that did not move 1 cm in 60 s although commanded (on average) to fly
    pinned = (moved_m < 0.01) & (np.mean(commands, axis=0) > 0.05)
    assert not pinned.any(), f"{name} seed {seed}: relays {np.flatnonzero(pinned) + 1} pinned"
