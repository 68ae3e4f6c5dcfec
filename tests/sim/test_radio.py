"""Radio model: path loss, shadowing through rock, noise and loss statistics, validation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from uchain_marl.sim.common import BACK, FRONT
from uchain_marl.sim.core import ChainSim
from uchain_marl.sim.radio import RADIO_PRESETS, RadioModel, RadioParams, fading_weights, radio_preset
from uchain_marl.sim.scenario import parse_scenario
from uchain_marl.sim.tunnel import Tunnel, TunnelBatch

PAPER = RADIO_PRESETS["paper"]
STRAIGHT = TunnelBatch([Tunnel.from_centerline([[0, 0], [60, 0]], 1.5)])
L_TURN = TunnelBatch([Tunnel.from_centerline([[0, 0], [10, 0], [10, 10]], 1.2)])


def _pts(*xy: tuple[float, float]) -> np.ndarray:
    return np.asarray(xy, dtype=float)[None]


def test_line_of_sight_law_matches_the_paper_calibration():
    radio = RadioModel(PAPER, STRAIGHT)
    rssi = radio.true_rssi(_pts((0, 0), (0, 0)), _pts((1, 0), (10, 0)))
    # d0 = 1 cm: 40 at 1 m, 60 at 10 m (docs/model.md#radio-eq-22)
    np.testing.assert_allclose(rssi, [[40.0, 60.0]], atol=1e-9)


def test_rssi_grows_monotonically_with_distance_in_line_of_sight():
    radio = RadioModel(PAPER, STRAIGHT)
    x = np.linspace(0.05, 59.0, 400)
    p = np.zeros((1, len(x), 2))
    q = np.stack([x, np.full_like(x, 0.3)], -1)[None]
    rssi = radio.true_rssi(p, q)[0]
    assert np.all(np.diff(rssi) > 0)
    alpha, walls = radio.alpha(p, q)
    np.testing.assert_array_equal(alpha, PAPER.alpha_los)
    np.testing.assert_array_equal(walls, 0)


def test_continuous_alpha_grows_with_the_rock_around_a_corner():
    params = PAPER.replace(shadowing="continuous")
    radio = RadioModel(params, L_TURN)
    # from the first leg to ever deeper points of the second leg: ever more rock in between
    depth = np.linspace(1.0, 9.5, 30)
    q = np.stack([np.full_like(depth, 10.0), depth], -1)[None]
    p = np.broadcast_to(np.array([5.0, 0.0]), q.shape)
    alpha, _ = radio.alpha(p, q)
    _, rock = L_TURN.obstruction(p, q)
    assert np.all(np.diff(rock[0]) > 0)
    assert np.all(np.diff(alpha[0]) >= 0)
    assert alpha[0, 0] > params.alpha_los
    uncapped = params.alpha_los + params.alpha_per_rock_m * rock
    np.testing.assert_allclose(alpha, np.minimum(uncapped, params.alpha_max))
    # and through rock the signal is worse than the same distance in line of sight
    rssi = radio.true_rssi(p, q)
    los = 10 * params.alpha_los * np.log10(np.linalg.norm(q - p, axis=-1) / params.d0_m)
    assert np.all(rssi > los)


def test_continuous_rssi_is_continuous_across_the_line_of_sight_edge():
    radio = RadioModel(PAPER.replace(shadowing="continuous"), L_TURN)
    # sweep one end past the inner corner: the link goes from rock to line of sight
    s = np.linspace(8.0, 10.0, 2001)
    p = np.stack([s, np.zeros_like(s)], -1)[None]
    q = np.broadcast_to(np.array([10.0, 3.3]), p.shape)
    rssi = radio.true_rssi(p, q)[0]
    assert rssi[0] > rssi[-1] + 10.0
    # no jump between neighbouring points 1 mm apart (a wall count would jump by 10 log10(d/d0))
    assert np.max(np.abs(np.diff(rssi))) < 0.5


def test_walls_mode_counts_walls():
    params = PAPER.replace(shadowing="walls", alpha_per_wall=1.0)
    radio = RadioModel(params, L_TURN)
    p = _pts((5.0, 0.0), (5.0, 0.0), (2.0, 0.0))
    q = _pts((10.0, 5.0), (8.0, 0.3), (10.0, 9.0))
    alpha, walls = radio.alpha(p, q)
    assert walls.tolist() == [[2, 0, 2]]
    np.testing.assert_allclose(alpha, [[4.0, 2.0, 4.0]])
    capped = RadioModel(params.replace(alpha_per_wall=3.0), L_TURN).alpha(p, q)[0]
    np.testing.assert_allclose(capped, [[params.alpha_max, 2.0, params.alpha_max]])


#: three parallel legs 1.2 m wide, 0.4 m of rock between them (the serpentine preset's shape)
SERPENTINE = TunnelBatch([Tunnel.from_centerline([[0, 0], [10, 0], [10, 1.6], [0, 1.6], [0, 3.2], [10, 3.2]],
                                                 1.2)])


def test_multiwall_adds_exactly_the_wall_loss_per_wall_crossed():
    params = PAPER.replace(shadowing="multiwall", wall_loss_db=5.0)
    radio = RadioModel(params, SERPENTINE)
    # line of sight along a leg, one wall to the next leg, two walls (and a leg) to the third
    p = _pts((2.0, 0.0), (2.0, 0.0), (2.0, 0.0), (9.5, 0.3))
    q = _pts((7.0, 0.1), (2.0, 1.6), (5.0, 3.2), (9.5, 2.0))
    d = np.linalg.norm(q - p, axis=-1)
    los = 10 * params.alpha_los * np.log10(d / params.d0_m)
    alpha, walls = radio.alpha(p, q)
    assert walls.tolist() == [[0, 1, 2, 0]]  # the last link runs along the U-turn, in the open
    np.testing.assert_array_equal(alpha, params.alpha_los)
    np.testing.assert_allclose(radio.true_rssi(p, q) - los, [[0.0, 5.0, 10.0, 0.0]], atol=1e-12)
    # the wall loss scales the term and nothing else
    louder = RadioModel(params.replace(wall_loss_db=12.5), SERPENTINE).true_rssi(p, q)
    np.testing.assert_allclose(louder - los, [[0.0, 12.5, 25.0, 0.0]], atol=1e-12)


def test_multiwall_link_through_a_thin_wall_beats_the_longer_one_around():
    """RSSI is not monotone along the path: from a point of the first leg, a point of the
    second leg reads worse near the U-turn than straight across the rock."""
    radio = RadioModel(PAPER.replace(shadowing="multiwall"), SERPENTINE)
    across = radio.true_rssi(_pts((2.0, 0.0)), _pts((2.0, 1.6)))[0, 0]
    near_the_turn = radio.true_rssi(_pts((2.0, 0.0)), _pts((9.0, 1.6)))[0, 0]
    assert across + 5.0 < near_the_turn


def test_rock_runs_count_stretches_of_rock_and_ends_inside_it():
    p = _pts((2.0, 0.0), (2.0, 0.0), (2.0, 0.8), (2.0, 0.8), (2.0, -3.0))
    q = _pts((2.0, 1.6), (2.0, 3.2), (2.0, 1.6), (2.0, 0.9), (2.0, -2.0))
    edges, rock, runs = SERPENTINE.obstruction_runs(p, q)
    # an end inside the rock between the first two legs opens a stretch without an edge
    assert edges.tolist() == [[2, 4, 1, 0, 0]]
    assert runs.tolist() == [[1, 2, 1, 1, 1]]
    np.testing.assert_allclose(rock, [[0.4, 0.8, 0.2, 0.1, 1.0]], atol=1e-12)
    assert np.array_equal(SERPENTINE.obstruction(p, q)[0], edges)


def test_measure_noise_and_loss_statistics():
    radio = RadioModel(PAPER, STRAIGHT)
    n = 100_000
    true = np.full((1, n), 50.0)
    raw, received = radio.measure(np.random.default_rng(3), true, PAPER.noise_var_db2, PAPER.packet_loss)
    noise = (raw - true)[received]
    assert abs(np.var(noise) - 3.0) < 0.03 * 3.0
    assert abs(np.mean(noise)) < 0.05
    # "within 1 % of 20 %": one percentage point (about 8 standard errors at 1e5 samples)
    assert abs((1.0 - received.mean()) - 0.2) < 0.01


def test_measure_loses_every_packet_above_the_lost_threshold():
    radio = RadioModel(PAPER, STRAIGHT)
    true = np.array([[PAPER.rssi_lost_db - 1.0, PAPER.rssi_lost_db + 1.0]] * 1000)
    raw, received = radio.measure(np.random.default_rng(0), true, 0.0, 0.0)
    assert received[:, 0].all()
    assert not received[:, 1].any()


def _static_link_sim(head_m: float, batch: int, **radio) -> ChainSim:
    scenario = parse_scenario({
        "tunnel": {"centerline": [[0, 0], [60, 0]], "width_m": 1.5},
        "head": {"mode": "static", "position_m": head_m},
        "relays": 0,
        "start": "base",
        "dynamics": "centerline",
        "radio": radio,
    })
    return ChainSim(scenario, batch)


def test_chain_measurements_have_the_preset_noise_and_loss(monkeypatch):
    """The core's own path: a static head-base link in 1000 environments for 50 steps."""
    # the kernels that read the slot count from the arrays: compiling a set for this test's
    # two slots alone took about 50 s of a cold-cache suite (tests/sim/test_fastpath.py checks
    # the compiled-for-the-count ones against the reference)
    monkeypatch.setenv("UCHAIN_SIM_SPECIALIZE", "0")
    sim = _static_link_sim(head_m=5.0, batch=1000)
    sim.reset(seed=100)
    noise, sides, lost = [], 0, 0
    for _ in range(50):
        result = sim.step(np.zeros((sim.batch_size, 0)))
        true = result.link_true_db[:, 0]
        for slot, side in ((0, BACK), (-1, FRONT)):
            got = sim.received[:, slot, side]
            noise.append(sim.raw[got, slot, side] - true[got])
            sides += got.size
            lost += int((~got).sum())
    noise = np.concatenate(noise)
    assert noise.size > 60_000
    assert abs(np.var(noise) - PAPER.noise_var_db2) < 0.03 * PAPER.noise_var_db2
    assert abs(np.mean(noise)) < 0.05
    assert abs(lost / sides - PAPER.packet_loss) < 0.01
    # the head never moved: the link is 20 log10(5 m / 1 cm) throughout
    np.testing.assert_allclose(result.link_true_db[:, 0], 20 * math.log10(500.0), atol=1e-9)


def test_chain_link_above_the_lost_threshold_is_never_heard():
    # 40 m in line of sight reads 72 > 70: no packet passes, even without noise or loss
    sim = _static_link_sim(head_m=40.0, batch=8, noise_var_db2=0.0, packet_loss=0.0)
    sim.reset(seed=0)
    for _ in range(10):
        result = sim.step(np.zeros((8, 0)))
        assert not sim.received.any()
        assert not result.connected.any()
    assert not sim.init[:, 0, BACK].any()


def test_fading_is_a_gauss_markov_term_with_the_preset_std_and_correlation(monkeypatch):
    """What a drone reads is the link plus its fading; the fading is N(0, std^2) with a
    correlation exp(-dt / time) from one step to the next (white noise and loss off)."""
    monkeypatch.setenv("UCHAIN_SIM_SPECIALIZE", "0")
    std_db, time_s = 4.0, 1.0
    sim = _static_link_sim(head_m=5.0, batch=400, noise_var_db2=0.0, packet_loss=0.0,
                           fading_std_db=std_db, fading_time_s=time_s)
    sim.reset(seed=7)
    fading = []
    for _ in range(60):
        result = sim.step(np.zeros((sim.batch_size, 0)))
        got = sim.received[:, 0, BACK]  # a fading past the lost threshold loses the packet
        assert got.mean() > 0.9
        np.testing.assert_allclose(sim.raw[got, 0, BACK] - sim.fading_db[got, 0, BACK],
                                   result.link_true_db[got, 0], atol=1e-9)
        fading.append(sim.fading_db[:, [0, -1], [BACK, FRONT]].copy())
    f = np.stack(fading)  # (steps, envs, the two ends' readings)
    keep, innovation_db = fading_weights(sim.params)
    assert keep == pytest.approx(math.exp(-sim.params.control_dt_s / time_s))
    assert keep ** 2 * std_db ** 2 + innovation_db ** 2 == pytest.approx(std_db ** 2)
    assert abs(f.std() - std_db) < 0.05 * std_db
    lag1 = np.mean(f[1:] * f[:-1]) / np.mean(f * f)
    assert abs(lag1 - keep) < 0.02
    # the two ends of the link read fadings of their own
    assert abs(np.corrcoef(f[..., 0].ravel(), f[..., 1].ravel())[0, 1]) < 0.05


def test_fading_time_zero_is_white():
    keep, innovation_db = fading_weights(PAPER.replace(fading_std_db=2.0, fading_time_s=0.0))
    assert (keep, innovation_db) == (0.0, 2.0)
    assert fading_weights(PAPER) == (math.exp(-PAPER.control_dt_s / PAPER.fading_time_s), 0.0)


def test_per_environment_noise_and_loss_overrides():
    sim = _static_link_sim(head_m=5.0, batch=4)
    sim.reset(seed=0)
    sim.noise_var_db2[:] = [0.0, 0.0, 3.0, 3.0]
    sim.packet_loss[:] = [0.0, 1.0, 0.0, 1.0]
    for _ in range(20):
        result = sim.step(np.zeros((4, 0)))
        assert sim.received[[0, 2], 0, BACK].all()
        assert not sim.received[[1, 3], 0, BACK].any()
        np.testing.assert_allclose(sim.raw[0, 0, BACK], result.link_true_db[0, 0], atol=1e-12)


@pytest.mark.parametrize(
    ("overrides", "field"),
    [({"noise_var_db2": -1.0}, "radio.noise_var_db2"),
     ({"fading_std_db": -1.0}, "radio.fading_std_db"),
     ({"fading_time_s": float("inf")}, "radio.fading_time_s"),
     ({"packet_loss": 1.5}, "radio.packet_loss"),
     ({"packet_loss": float("nan")}, "radio.packet_loss"),
     ({"control_dt_s": 0.0}, "radio.control_dt_s"),
     ({"physics_substeps": 0}, "radio.physics_substeps"),
     ({"shadowing": "rock"}, "radio.shadowing"),
     ({"alpha_max": 1.0}, "radio.alpha_max"),
     ({"rssi_takeoff_db": 80.0}, "radio.rssi_takeoff_db"),
     ({"kalman_q_db2": "0.1"}, "radio.kalman_q_db2"),
     ({"shadowing": "multiwall", "wall_loss_db": -1.0}, "radio.wall_loss_db"),
     ({"shadowing": "multiwall", "wall_loss_db": float("inf")}, "radio.wall_loss_db"),
     ({"shadowing": "multiwall", "wall_loss_db": "5"}, "radio.wall_loss_db"),
     ({"shadowing": "multiwall", "wall_loss_db": 71.0}, "radio.wall_loss_db"),
     ({"shadowing": "multiwall", "corner_loss_db": 2.0}, "radio.corner_loss_db")],
)
def test_radio_params_validation_names_the_field(overrides, field):
    with pytest.raises(ValueError, match=field.replace(".", r"\.")):
        PAPER.replace(**overrides)


def test_unknown_radio_key_suggests_the_closest():
    suggestion = r"radio\.noise_var: unknown radio parameter \(did you mean 'noise_var_db2'\?\)"
    with pytest.raises(ValueError, match=suggestion):
        PAPER.replace(noise_var=1.0)
    with pytest.raises(ValueError, match="did you mean 'paper'"):
        radio_preset("papr")
    with pytest.raises(ValueError, match="packet_los"):
        radio_preset({"preset": "firmware", "packet_los": 0.1})


def test_presets_are_valid_and_overrides_keep_the_rest():
    assert set(RADIO_PRESETS) >= {"paper", "firmware"}
    assert RADIO_PRESETS["firmware"].control_dt_s == 0.1
    tweaked = radio_preset({"preset": "firmware", "packet_loss": 0.0})
    assert tweaked.packet_loss == 0.0
    assert tweaked.control_dt_s == RADIO_PRESETS["firmware"].control_dt_s
    assert isinstance(radio_preset(None), RadioParams)
