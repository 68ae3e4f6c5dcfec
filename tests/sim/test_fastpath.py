"""The numba fast path (sim/fastpath.py) steps exactly like the numpy reference.

Both backends run the same scenario side by side under the same actions; every
state array, every StepResult field and the observations must agree bit for bit
(the fast path evaluates its logarithms and the Box-Muller cosine with the same IEEE
operations as the reference's rng.ln, rng.log10 and rng.cos_2pi, so nothing is left
to rounding).
"""

from __future__ import annotations

import numpy as np
import pytest

from uchain_marl.policies.registry import make_policy
from uchain_marl.sim import common, core, fastpath
from uchain_marl.sim.core import ChainSim
from uchain_marl.sim.scenario import load_scenario

#: drones that neither centre nor turn: the 2-D head runs into the wall after the bend and slides
NO_CENTERING = {"centering_cr_radps_per_m": 0.0, "centering_ct_mps_per_m": 0.0, "wall_push_speed_mps": 0.0}

#: scenario, overrides, batch size, steps, reset mask every this many steps (0: never); the
#: dynamics are the scenario's own (2-D for the paper maps) unless an override says centerline
CASES = {
    # one shared L-shaped map, random starts, head static
    "paper-a": ("paper-a", {"dynamics": "centerline"}, 3, 300, 0),
    "paper-a-2d": ("paper-a", {}, 3, 200, 0),
    # take-offs from the base while the head explores; the base's raw take-off signal
    "paper-explore": ("paper-explore", {"dynamics": "centerline"}, 2, 500, 0),
    # a procedural tunnel per environment, re-drawn by masked resets
    "random-masked-resets": ("random", {"dynamics": "centerline"}, 4, 400, 90),
    "random-masked-resets-2d": ("random", {"dynamics": "2d"}, 4, 200, 70),
    # more links in one step than a block of the link pass holds (fastpath.LINK_BLOCK)
    "many-links": ("paper-b", {"dynamics": "centerline"}, 100, 40, 0),
    # a tunnel per environment, more environments than a block's draws hold (fastpath.LINK_BLOCK)
    "many-tunnels": ("random", {"dynamics": "centerline"}, 300, 25, 0),
    # 2-D walls: slides along them after the bend
    "wall-slide-2d": ("paper-explore", {"radio": NO_CENTERING,
                                        "head": {"mode": "explore", "speed_mps": 0.3, "travel_s": 45.0}},
                      2, 250, 0),
    # the firmware preset (10 Hz, 2 sub-steps, other thresholds), walls shadowing, back-and-forth head
    "firmware": ("paper-explore", {"dynamics": "centerline",
                                   "radio": {"preset": "firmware", "shadowing": "walls"},
                                   "head": {"mode": "back_and_forth", "speed_mps": 0.4, "travel_s": 35.0}},
                 2, 600, 0),
    # faults: a relay blacked out, a packet-loss burst, a fast head, a relay lost
    "faults": ("faults-link_blackout", {"faults": [
        {"kind": "link_blackout", "relay": 1, "at_s": 20, "duration_s": 5},
        {"kind": "packet_loss_burst", "at_s": 40, "duration_s": 10, "probability": 0.7},
        {"kind": "relay_loss", "relay": 2, "at_s": 70},
        {"kind": "head_too_fast", "at_s": 55, "duration_s": 10, "speed_mps": 0.6}],
        "dynamics": "centerline"}, 2, 400, 0),
    # 2-D sensor faults: a ToF deck and an optic-flow sensor fail
    "faults-2d": ("faults-link_blackout", {"faults": [
        {"kind": "tof_failure", "relay": 1, "at_s": 30, "duration_s": 10},
        {"kind": "optic_flow_failure", "relay": 2, "at_s": 35}]}, 2, 300, 0),
    # multi-wall shadowing (links through the rock between legs), along the centerline and in 2-D
    "serpentine-multiwall": ("serpentine", {"dynamics": "centerline"}, 2, 600, 0),
    "rooms-multiwall-2d": ("rooms", {}, 2, 400, 0),
    # a procedural serpentine per environment (the link pass's per-tunnel branch), re-drawn
    "serpentine-random-2d": ("serpentine-random", {}, 3, 300, 110),
    # the kernels compiled for the slot count (fastpath.slot_tuple) in 2-D, on a small batch
    "specialized-2d": ("random", {"dynamics": "2d"}, 4, 150, 60),
    # time-correlated fading on every packet, with take-offs (new neighbours restart it) and
    # masked resets, along the centerline and in 2-D
    "fading": ("paper-explore", {"dynamics": "centerline",
                                 "radio": {"preset": "firmware", "fading_std_db": 4.0, "fading_time_s": 3.0}},
               3, 500, 170),
    "fading-white-2d": ("paper-b", {"radio": {"fading_std_db": 2.0, "fading_time_s": 0.0}}, 2, 150, 0),
}
#: cases run with the kernels compiled for their slot count (many-tunnels gets them by its size)
SPECIALIZED = {"specialized-2d", "many-tunnels"}

def _assert_same_state(ref: ChainSim, fast: ChainSim, where: str) -> None:
    for name in fastpath.STATE_ARRAYS:
        a, b = getattr(ref, name), getattr(fast, name)
        assert a.dtype == b.dtype and a.shape == b.shape, f"{where}: {name} dtype/shape"
        assert np.array_equal(a, b, equal_nan=True), f"{where}: {name} differs"


@pytest.mark.parametrize("case", sorted(CASES))
def test_numba_backend_steps_bit_identical_to_numpy(case, monkeypatch):
    name, overrides, batch, steps, reset_every = CASES[case]
    scenario = load_scenario(name).with_overrides(**overrides)
    base_signal = "raw" if case == "paper-explore" else "filtered"
    if case == "specialized-2d":
        monkeypatch.setenv(fastpath.SPECIALIZE_ENV, "1")
    ref = ChainSim(scenario, batch, base_signal=base_signal, backend="numpy")
    fast = ChainSim(scenario, batch, base_signal=base_signal, backend="numba")
    assert (ref.backend, fast.backend) == ("numpy", "numba")
    assert len(fast._fast.slots) == (fast.n_slots if case in SPECIALIZED else 0)
    ref.reset(11)
    fast.reset(11)
    policy = make_policy("uchain-k").bind(scenario.radio)
    noise = np.random.default_rng(3)
    launched = 0
    for k in range(steps):
        obs = ref.observations()
        assert np.array_equal(obs, fast.observations()), f"step {k}: observations differ"
        # the analytic policy plus noise (actions past +-1 exercise the clipping)
        action = policy.act(obs) + noise.normal(0.0, 0.5, (batch, scenario.relays))
        results = ref.step(action), fast.step(action)
        for field in ("link_true_db", "bottleneck_db", "connected", "joined"):
            a, b = (getattr(r, field) for r in results)
            assert np.array_equal(a, b, equal_nan=True), f"step {k}: StepResult.{field} differs"
        launched += int(results[0].joined.sum())
        _assert_same_state(ref, fast, f"step {k}")
        if reset_every and k % reset_every == reset_every - 1:
            mask = np.arange(batch) % 2 == (k // reset_every) % 2
            ref.reset(100 + k, mask=mask)
            fast.reset(100 + k, mask=mask)
            _assert_same_state(ref, fast, f"reset after step {k}")
    assert np.array_equal(ref.observations(), fast.observations())
    if case in ("paper-explore", "firmware", "fading"):
        assert launched > 0, "the case should exercise take-offs"
    if case.startswith("fading"):
        assert np.count_nonzero(ref.fading_db) > 0, "the case should read a fading"
    if case == "many-tunnels":
        assert batch > fastpath.LINK_BLOCK and len(ref.tunnels.length) == batch
    if case == "many-links":
        links = (ref.status == core.FLYING).sum() + batch  # the head's link and each flying relay's
        assert links > fastpath.LINK_BLOCK, "the case should fill more than one block of links"
    if case == "wall-slide-2d":
        assert ref.s[:, 0].max() > 10.0 and (ref.xy[:, 0, 1] > 1.0).all(), "the head should pass the bend"


def test_env_k_of_a_numba_batch_equals_a_single_numba_env():
    """Batch-size independence holds on the fast path too, serial or parallel."""
    scenario = load_scenario("random").with_overrides(dynamics="centerline")
    big = fastpath.PARALLEL_MIN_BATCH
    batch = ChainSim(scenario, big, backend="numba")
    batch._fast.threads = 2  # the parallel kernels (one thread runs them where there is one core)
    single = ChainSim(scenario, 1, backend="numba")
    # and the kernels compiled for the slot count against the ones that read it from the arrays
    assert len(batch._fast.slots) == batch.n_slots and single._fast.slots == ()
    batch.reset(20)
    single.reset(20 + big - 1)
    actions = np.random.default_rng(0).uniform(-1, 1, (60, big, scenario.relays))
    for action in actions:
        batch.step(action)
        single.step(action[-1:])
    for name in fastpath.STATE_ARRAYS:
        assert np.array_equal(getattr(batch, name)[-1:], getattr(single, name), equal_nan=True), name
    np.testing.assert_array_equal(batch.observations()[-1:], single.observations())


def test_slot_specialization_choice(monkeypatch):
    scenario = load_scenario("paper-a").with_overrides(dynamics="centerline")
    small, big = 2, fastpath.SPECIALIZE_MIN_BATCH
    monkeypatch.delenv(fastpath.SPECIALIZE_ENV, raising=False)
    assert ChainSim(scenario, small)._fast.slots == ()
    assert ChainSim(scenario, big)._fast.slots == (0,) * (scenario.relays + 2)
    monkeypatch.setenv(fastpath.SPECIALIZE_ENV, "1")
    assert len(ChainSim(scenario, small)._fast.slots) == scenario.relays + 2
    monkeypatch.setenv(fastpath.SPECIALIZE_ENV, "0")
    assert ChainSim(scenario, big)._fast.slots == ()
    monkeypatch.setenv(fastpath.SPECIALIZE_ENV, "yes")
    with pytest.raises(ValueError, match="UCHAIN_SIM_SPECIALIZE: must be auto, 1 or 0"):
        ChainSim(scenario, small)


def test_backend_choice():
    scenario = load_scenario("paper-a")
    assert ChainSim(scenario, 1, dynamics="centerline").backend == "numba"
    assert ChainSim(scenario, 1, dynamics="2d").backend == "numba"
    assert ChainSim(scenario, 1, backend="numpy").backend == "numpy"
    # what the kernels do not implement falls back to numpy under "auto", and is an error under "numba"
    corner = scenario.with_overrides(radio={"corner_loss_db": 3.0})
    assert ChainSim(corner, 1, dynamics="centerline").backend == "numpy"
    with pytest.raises(ValueError, match="corner_loss_db"):
        ChainSim(corner, 1, dynamics="centerline", backend="numba")
    with pytest.raises(ValueError, match="backend: must be one of"):
        ChainSim(scenario, 1, backend="fortran")


@pytest.mark.parametrize("length", [1, 7, 8, 9, 127, 128, 129, 300, 1000])
def test_pairwise_sum_adds_in_numpys_order(length):
    """The rock length sums interval widths like numpy's np.sum (pairwise, 8 accumulators)."""
    rng = np.random.default_rng(length)
    values = rng.standard_normal(length) * 10.0 ** rng.integers(-8, 9, length)
    frames, left = fastpath.link_scratch(1, fastpath.EDGE_LANES, 5)[5:7]  # kernels' stack
    assert fastpath.pairwise_sum_into(values, 0, length, frames, left) == values.sum()


@pytest.mark.parametrize("name", ["paper-explore", "random"])
def test_tof_rays_match_ray_cast_on_vertices_and_grazing_rays(name):
    """The kernels' four-ray cast (with its division-free rejections) agrees bit for bit with
    TunnelBatch.ray_cast where the verdicts are closest: origins on vertices and walls, rays
    aimed at vertices (an edge parameter of exactly 0 or 1) and rays parallel to walls."""
    sim = ChainSim(load_scenario(name), 1, dynamics="2d", backend="numpy")
    sim.reset(5)
    tunnels, range_m = sim.tunnels, sim.params.tof_range_m
    corners = tunnels.edges[0].reshape(-1, 2)
    rng = np.random.default_rng(7)
    along = rng.uniform(0.0, 1.0, (len(tunnels.edges[0]), 1))
    on_walls = tunnels.edges[0, :, 0] + along * (tunnels.edges[0, :, 1] - tunnels.edges[0, :, 0])
    origins = np.concatenate([corners, on_walls, sim.xy[0], corners + rng.normal(0.0, 0.3, corners.shape)])
    wall_headings = np.arctan2(*(tunnels.edges[0, :, 1] - tunnels.edges[0, :, 0]).T[::-1])
    cases = []
    for origin in origins:
        to_corners = np.arctan2(corners[:, 1] - origin[1], corners[:, 0] - origin[0])
        aimed = (to_corners[:, None] - common.TOF_ANGLES_RAD).ravel()
        parallel = (wall_headings[:, None] - common.TOF_ANGLES_RAD).ravel()
        for heading in np.concatenate([aimed, parallel, rng.uniform(-np.pi, np.pi, 8)]):
            cases.append((origin, heading))
    xy = np.array([c[0] for c in cases])[None]
    yaw = np.array([c[1] for c in cases])[None]
    expected = tunnels.ray_cast(xy, common.tof_directions(np.cos(yaw), np.sin(yaw)), range_m)[0]
    got = np.array([fastpath._tof_rays(tunnels.edges, 0, x, y, np.cos(h), np.sin(h), range_m)
                    for (x, y), h in cases])
    assert np.array_equal(got, expected)
    assert (expected < range_m).any() and (expected == range_m).any()
