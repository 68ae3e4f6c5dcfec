"""The paper's convergence claim (Section 4.1) as a property test.

Claim: with Eq. 12, ``eps_i = (RSSI_front - RSSI_back) / (3k)`` and ``k`` an upper bound of
how fast RSSI changes with position (a Lipschitz constant), the worst link never gets worse
from one step to the next and the chain converges to equal links.

Set-up where the claim's assumptions hold: no measurement noise, no packet loss, exact optic
flow, the fast ``centerline`` dynamics (the 1-D world of the proof), straight line-of-sight
tunnels. There RSSI = 10 alpha log10(d / d0), whose slope in either end's position is
10 alpha log10(e) / d dB/m: largest for the shortest link. Random starts keep drones at least
RANDOM_START_GAP_M apart and, by the proof (Eq. 15), the strongest link only weakens, so
k = 10 alpha log10(e) / RANDOM_START_GAP_M (about 29 dB/m) is a valid bound for the whole run.
(With turns the bound can be far larger or infinite: a link parallel to a wall that slides
across it gains the wall's whole length of rock at once in the continuous shadowing mode.)

Why the raw-signal law: the claim is about Eq. 12 on the true signal. U-Chain-K feeds Eq. 12
Kalman estimates; even with zero noise they do not track the true RSSI exactly (the predict
step adds A u dt with one fixed A, while the true slope is 8.7 / d dB/m, and the update
only moves a fraction K < 1 toward the measurement), so its relays act on slightly stale
values and the worst link can get worse by a few hundredths of a dB in a step (measured:
up to 0.07 dB). ``uchain-t0`` under zero noise is Eq. 12 on the true signal exactly, so it
carries the per-step claim; U-Chain-K is held to the end result (equal links).
"""

from __future__ import annotations

import math

import numpy as np
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

from uchain_marl.policies.uchain import UChainPolicy
from uchain_marl.sim.core import RANDOM_START_GAP_M, ChainSim
from uchain_marl.sim.scenario import parse_scenario

QUIET = {"noise_var_db2": 0.0, "packet_loss": 0.0, "flow_noise_mps": 0.0}
#: steps flown (120 s at 5 Hz): enough for four relays to equalise from any start
STEPS = 600
#: envs per drawn example (seeds seed .. seed + ENVS - 1): a step costs about the same for
#: 1 or 16 envs, so each example checks 16 random starts
ENVS = 16
#: per-step tolerance on "never worsens", dB (floating-point noise only)
MONOTONE_TOLERANCE_DB = 1e-6
#: "equal links" at the end, dB
EQUAL_SPREAD_DB = 0.5


def _chain(link_m: float, relays: int, width_m: float, base_signal: str) -> ChainSim:
    head_m = link_m * (relays + 1)
    scenario = parse_scenario({
        "tunnel": {"centerline": [[0, 0], [head_m + 5.0, 0]], "width_m": width_m},
        "head": {"mode": "static", "position_m": head_m},
        "relays": relays,
        "start": "random",
        "duration_s": STEPS * 0.2,
        "dynamics": "centerline",
        "radio": QUIET,
    })
    return ChainSim(scenario, ENVS, base_signal=base_signal)


def _line_of_sight_k(sim: ChainSim) -> float:
    """Lipschitz bound of 10 alpha log10(d / d0) for links at least RANDOM_START_GAP_M long."""
    return 10 * sim.params.alpha_los * math.log10(math.e) / RANDOM_START_GAP_M


def _fly(sim: ChainSim, policy: UChainPolicy) -> np.ndarray:
    """Worst true link per step, (STEPS + 1, ENVS); also checks the chain's last links."""
    worst = [np.nanmax(sim.link_true_db(), axis=1)]
    for _ in range(STEPS):
        result = sim.step(policy.act(sim.observations()))
        worst.append(result.bottleneck_db)
    links = result.link_true_db
    spread = np.nanmax(links, axis=1) - np.nanmin(links, axis=1)
    assert np.all(spread < EQUAL_SPREAD_DB), f"links did not equalise: {np.round(links, 2)}"
    assert np.all(result.connected)
    return np.array(worst)


#: the equal-link length: from 1.5 m (43.5 dB, clear of the too-close rule at 1 m, whose push
#: is not Eq. 12) to 5 m (54 dB); up to 4 relays, so heads up to 25 m out
chains = {
    "link_m": st.floats(min_value=1.5, max_value=5.0),
    "relays": st.integers(min_value=1, max_value=4),
    "width_m": st.floats(min_value=1.0, max_value=2.0),
    "seed": st.integers(min_value=0, max_value=10**6),
}


#: a few examples of 16 starts each keep the file near 20 s; derandomised so CI is
#: reproducible, and without shrinking (a failure prints its example at once)
PROPERTY = settings(deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow],
                    phases=[Phase.explicit, Phase.generate])


@settings(PROPERTY, max_examples=5)
@given(**chains)
def test_eq12_on_the_true_signal_never_worsens_the_worst_link_and_equalises(link_m, relays, width_m,
                                                                           seed):
    sim = _chain(link_m, relays, width_m, base_signal="raw")
    sim.reset(seed)
    policy = UChainPolicy("uchain-t0", "raw", k_db_per_m=_line_of_sight_k(sim)).bind(sim.params)
    policy.reset()
    worst = _fly(sim, policy)
    step_change = np.diff(worst, axis=0)
    assert step_change.max() <= MONOTONE_TOLERANCE_DB, (
        f"worst link got worse by {step_change.max():.2e} dB at step {np.argmax(step_change.max(1))}"
    )


@settings(PROPERTY, max_examples=3)
@given(**chains)
def test_uchain_k_without_noise_equalises_the_links(link_m, relays, width_m, seed):
    sim = _chain(link_m, relays, width_m, base_signal="filtered")
    sim.reset(seed)
    policy = UChainPolicy("uchain-k", "filtered", k_db_per_m=_line_of_sight_k(sim)).bind(sim.params)
    worst = _fly(sim, policy)
    # it ends no worse than it started
    assert np.all(worst[-1] <= worst[0] + MONOTONE_TOLERANCE_DB)


def test_the_noiseless_filter_lags_a_moving_link():
    """Why U-Chain-K is not held to the per-step claim: with zero noise the Kalman estimate
    of a link whose length changes differs from the true RSSI."""
    sim = _chain(link_m=10.0, relays=1, width_m=1.5, base_signal="filtered")
    sim.reset(3)
    gaps = []
    for _ in range(30):
        sim.step(np.ones((ENVS, 1)))  # the relay flies toward the head at top speed
        true_front = sim.link_true_db()[:, 0]
        gaps.append(np.abs(sim.est[:, 1, 0] - true_front))
    assert np.max(gaps) > 0.05
