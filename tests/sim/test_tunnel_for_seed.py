"""Scenario.tunnel_for_seed gives the map a seed's episode flies, without a simulation."""

from uchain_marl.sim.core import ChainSim
from uchain_marl.sim.scenario import load_scenario

FIRST_SEED = 11
BATCH = 3


def test_procedural_tunnels_match_the_batch_the_core_draws():
    scenario = load_scenario("random")
    sim = ChainSim(scenario, BATCH, backend="numpy")
    sim.reset(FIRST_SEED)
    drawn = [scenario.tunnel_for_seed(FIRST_SEED + k).to_json() for k in range(BATCH)]
    assert drawn == [sim.tunnel_of(k).to_json() for k in range(BATCH)]
    assert drawn[0] != drawn[1]  # a new map per seed
    assert scenario.tunnel_for_seed(FIRST_SEED).to_json() == drawn[0]  # and the same map every time


def test_a_fixed_map_is_the_same_for_every_seed():
    scenario = load_scenario("paper-a")
    assert scenario.tunnel_for_seed(0) is scenario.tunnel
    assert scenario.tunnel_for_seed(FIRST_SEED) is scenario.tunnel
