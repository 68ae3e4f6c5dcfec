"""The ToF centering with one valid wall (Eq. 21) near a turn: it keeps the distance it holds
to that wall instead of pulling in to D, so a relay that settles at a turn stops swaying."""

import numpy as np
import pytest

from uchain_marl.policies.registry import make_policy
from uchain_marl.sim.common import NE, NW, SE, SW
from uchain_marl.sim.core import ChainSim
from uchain_marl.sim.scenario import load_scenario

#: a zigzag of four 90 degree turns, every relay settling just before one
FOUR_TURNS = {
    "name": "four-turns",
    "tunnel": {"centerline": [[0, 0], [5, 0], [5, 5], [10, 5], [10, 10], [15, 10]], "width_m": 1.2},
    "head": {"mode": "static", "position_m": 24.0},
    "relays": 4, "start": "random", "duration_s": 120, "radio": "paper", "seed": 0,
}
#: the relays' lateral speed std over the last 20 s, m/s, under which they count as still;
#: pulled in to D at every turn they swayed at 0.15-0.25 m/s
STILL_LATERAL_MPS = 0.05


def _centering_of(readings: dict[int, float]) -> tuple[float, float, float]:
    sim = ChainSim(load_scenario("paper-a"), 1, backend="numpy")
    for ray, value in readings.items():
        sim.tof[0, :, ray] = value
    push_x, lateral, yaw = sim._centering()
    return float(push_x[0, 1]), float(lateral[0, 1]), float(yaw[0, 1])


@pytest.mark.parametrize(("right_m", "away"), [(0.85, 0.0), (0.5, 0.0), (0.15, 1.0)])
def test_one_valid_wall_keeps_its_distance_and_pushes_out_only_inside_d(right_m, away):
    # left wall invalid (its front diagonal sees into a side corridor), right wall valid
    _, lateral, yaw = _centering_of({NW: 1.9, SW: 0.85, NE: right_m, SE: right_m})
    assert yaw == pytest.approx(0.0)  # aligned with the right wall
    assert np.sign(lateral) == away  # +: to the left, away from the right wall


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_relays_settled_at_turns_do_not_sway(backend):
    scenario = load_scenario(FOUR_TURNS)
    policy = make_policy("uchain-k").bind(scenario.radio)
    sim = ChainSim(scenario, 1, backend=backend)
    sim.reset(1_000_000_000)
    late = scenario.n_steps - int(round(20.0 / scenario.radio.control_dt_s))
    lateral = []
    for step in range(scenario.n_steps):
        sim.step(policy.act(sim.observations()))
        if step >= late:
            lateral.append(sim.v_body[0, 1:-1, 1].copy())
    assert np.all(np.std(lateral, axis=0) < STILL_LATERAL_MPS), np.std(lateral, axis=0)
