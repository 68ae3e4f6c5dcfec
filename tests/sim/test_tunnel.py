"""Tunnel geometry: abscissa <-> point, ray casting, obstruction, inside, validation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from uchain_marl.sim.tunnel import END_CAP_MARGIN_M, Tunnel, TunnelBatch, TunnelError, random_tunnel

#: a straight corridor along +x, 20 m long, walls at y = +-1
STRAIGHT = Tunnel.from_centerline([[0, 0], [20, 0]], 2.0)
#: an L: 10 m east, then 10 m north, 1.2 m wide (the inner corner is at (9.4, 0.6))
L_TURN = Tunnel.from_centerline([[0, 0], [10, 0], [10, 10]], 1.2)
#: a U with per-segment widths, to exercise the padded batch with several segments
U_TURN = Tunnel.from_centerline([[0, 0], [8, 0], [8, 8], [0, 8]], [1.2, 2.0, 1.5])


def _pts(*xy: tuple[float, float]) -> np.ndarray:
    """Points as a (1, K, 2) batch."""
    return np.asarray(xy, dtype=float)[None]


@pytest.mark.parametrize("tunnel", [STRAIGHT, L_TURN, U_TURN], ids=["straight", "l", "u"])
def test_point_at_then_project_returns_the_abscissa(tunnel):
    batch = TunnelBatch([tunnel])
    s = np.linspace(0.0, tunnel.length_m, 57)[None]
    xy, heading = batch.point_at(s)
    s_back, lateral, _ = batch.project(xy)
    np.testing.assert_allclose(s_back, s, atol=1e-9)
    np.testing.assert_allclose(lateral, 0.0, atol=1e-9)
    # the heading is the direction of travel along the centerline
    ahead, _ = batch.point_at(s + 1e-4)
    step = ahead - xy
    np.testing.assert_allclose(np.arctan2(step[..., 1], step[..., 0])[:, :-1], heading[:, :-1], atol=1e-6)


def test_project_reports_the_signed_lateral_offset():
    batch = TunnelBatch([L_TURN])
    # 0.3 m left of the first leg, 0.2 m right of the second leg (right of north is east)
    s, lateral, seg = batch.project(_pts((4.0, 0.3), (10.2, 6.0)))
    np.testing.assert_allclose(s, [[4.0, 16.0]], atol=1e-12)
    np.testing.assert_allclose(lateral, [[0.3, -0.2]], atol=1e-12)
    assert seg.tolist() == [[0, 1]]


def test_point_at_extends_the_end_segments():
    batch = TunnelBatch([L_TURN])
    xy, _ = batch.point_at(np.array([[-0.5, 20.5]]))
    np.testing.assert_allclose(xy, [[[-0.5, 0.0], [10.0, 10.5]]], atol=1e-12)


def test_ray_cast_in_a_straight_corridor_gives_exact_distances():
    batch = TunnelBatch([STRAIGHT])
    diag = math.sqrt(0.5)
    directions = np.array([[diag, diag], [diag, -diag], [-diag, diag], [-diag, -diag], [0.0, 1.0]])
    origin = _pts((5.0, 0.0), (5.0, 0.5))
    dist = batch.ray_cast(origin, np.broadcast_to(directions, (1, 2, 5, 2)), max_range_m=10.0)
    sqrt2 = math.sqrt(2.0)
    # centred: 1 m to either wall, so sqrt(2) along every 45 degree ray
    np.testing.assert_allclose(dist[0, 0], [sqrt2, sqrt2, sqrt2, sqrt2, 1.0], atol=1e-12)
    # 0.5 m left of the centre: 0.5 m to the left wall, 1.5 m to the right one
    np.testing.assert_allclose(dist[0, 1], [0.5 * sqrt2, 1.5 * sqrt2, 0.5 * sqrt2, 1.5 * sqrt2, 0.5],
                               atol=1e-12)


def test_ray_cast_is_capped_at_the_range_and_sees_the_end_cap():
    batch = TunnelBatch([STRAIGHT])
    along = np.array([[[[1.0, 0.0], [-1.0, 0.0]]]])
    dist = batch.ray_cast(_pts((10.0, 0.0)), along, max_range_m=2.0)
    np.testing.assert_allclose(dist, [[[2.0, 2.0]]])
    dist = batch.ray_cast(_pts((19.0, 0.0)), along, max_range_m=50.0)
    # forward: the cap END_CAP_MARGIN_M past the last point; back: the cap behind the base
    np.testing.assert_allclose(dist, [[[1.0 + END_CAP_MARGIN_M, 19.0 + END_CAP_MARGIN_M]]], atol=1e-12)


def test_no_rock_in_line_of_sight():
    batch = TunnelBatch([STRAIGHT])
    walls, rock = batch.obstruction(_pts((0.0, 0.0), (3.0, -0.9)), _pts((19.0, 0.9), (15.0, 0.5)))
    assert walls.tolist() == [[0, 0]]
    np.testing.assert_allclose(rock, 0.0)


def test_rock_around_an_l_turn():
    batch = TunnelBatch([L_TURN])
    p = _pts((5.0, 0.0), (5.0, 0.0), (5.0, 0.0))
    q = _pts((10.0, 4.0), (10.0, 7.0), (10.0, 9.5))
    walls, rock = batch.obstruction(p, q)
    # each segment leaves the first leg through its left wall and re-enters the second leg
    assert walls.tolist() == [[2, 2, 2]]
    assert np.all(rock > 0)
    assert rock[0, 0] < rock[0, 1] < rock[0, 2]
    # exact chord for the first one: from (5, 0) to (10, 4) the line y = 0.8 (x - 5) is in
    # rock between the left wall y = 0.6 (x = 5.75) and the second leg's wall x = 9.4 (y = 3.52)
    expected = math.hypot(9.4 - 5.75, 3.52 - 0.6)
    np.testing.assert_allclose(rock[0, 0], expected, atol=1e-9)


def test_obstruction_is_symmetric():
    batch = TunnelBatch([U_TURN])
    p = _pts((2.0, 0.0), (7.5, 2.0), (1.0, 8.0))
    q = _pts((8.0, 6.0), (3.0, 8.2), (6.0, 0.3))
    walls_pq, rock_pq = batch.obstruction(p, q)
    walls_qp, rock_qp = batch.obstruction(q, p)
    assert walls_pq.tolist() == walls_qp.tolist()
    np.testing.assert_allclose(rock_pq, rock_qp, atol=1e-9)


def test_inside_points_in_and_out():
    batch = TunnelBatch([L_TURN])
    inside_pts = [(0.0, 0.0), (5.0, 0.59), (-0.4, 0.0), (10.0, 10.4), (10.5, -0.5), (9.5, 5.0)]
    outside_pts = [(5.0, 0.61), (5.0, -0.7), (-0.6, 0.0), (10.0, 10.6), (8.0, 3.0), (11.0, 5.0)]
    assert batch.inside(_pts(*inside_pts)).tolist() == [[True] * len(inside_pts)]
    assert batch.inside(_pts(*outside_pts)).tolist() == [[False] * len(outside_pts)]


def test_batch_of_different_tunnels_matches_each_alone():
    batch = TunnelBatch([STRAIGHT, L_TURN, U_TURN])
    s = np.array([[1.0, 9.0, 15.0]] * 3)
    xy, _ = batch.point_at(s)
    for k, tunnel in enumerate(batch.tunnels):
        alone, _ = TunnelBatch([tunnel]).point_at(s[k : k + 1])
        np.testing.assert_array_equal(xy[k], alone[0])
    walls, rock = batch.obstruction(xy[:, :1], xy[:, 2:])
    for k, tunnel in enumerate(batch.tunnels):
        w1, r1 = TunnelBatch([tunnel]).obstruction(xy[k : k + 1, :1], xy[k : k + 1, 2:])
        assert walls[k].tolist() == w1[0].tolist()
        np.testing.assert_allclose(rock[k], r1[0], atol=1e-12)


@pytest.mark.parametrize(
    ("centerline", "width", "field"),
    [
        ([[0, 0]], 1.0, "tunnel.centerline"),
        ([], 1.0, "tunnel.centerline"),
        ([[0, 0], [10, 0], [10, 5], [5, -5]], 1.0, "tunnel.centerline"),
        ([[0, 0], [10, 0], [4, 0]], 1.0, "tunnel.centerline"),
        ([[0, 0], [float("nan"), 0]], 1.0, "tunnel.centerline"),
        ([[0, 0], [10, float("inf")]], 1.0, "tunnel.centerline"),
        ([[0, 0], [10, 0]], 0.0, "tunnel.width_m"),
        ([[0, 0], [10, 0]], -1.0, "tunnel.width_m"),
        ([[0, 0], [10, 0]], float("nan"), "tunnel.width_m"),
        ([[0, 0], [10, 0], [10, 10]], [1.0], "tunnel.width_m"),
        ([[0, 0], [1, 0, 2]], 1.0, "tunnel.centerline"),
        ([[0, 0], [0, 0]], 1.0, "tunnel.centerline"),
    ],
    ids=["one-point", "empty", "self-intersecting", "doubled-back", "nan", "inf", "width-zero",
         "width-negative", "width-nan", "width-count", "ragged", "coincident"],
)
def test_invalid_tunnels_raise_tunnel_error_naming_the_field(centerline, width, field):
    with pytest.raises(TunnelError, match=field.replace(".", r"\.")):
        Tunnel.from_centerline(centerline, width)


def test_self_intersection_and_doubling_back_are_named():
    with pytest.raises(TunnelError, match="self-intersecting"):
        Tunnel.from_centerline([[0, 0], [10, 0], [10, 5], [5, -5]], 1.0)
    with pytest.raises(TunnelError, match="doubles back"):
        Tunnel.from_centerline([[0, 0], [10, 0], [4, 0]], 1.0)


def test_walls_crossing_each_other_are_rejected():
    # a hairpin: the centerline never crosses itself but the 3 m wide walls overlap
    with pytest.raises(TunnelError, match="walls cross"):
        Tunnel.from_centerline([[0, 0], [10, 0], [10, 1], [0, 1]], 3.0)


def test_tunnel_error_is_a_value_error():
    assert issubclass(TunnelError, ValueError)


def test_random_tunnel_is_seeded():
    a = random_tunnel(np.random.default_rng(42))
    b = random_tunnel(np.random.default_rng(42))
    c = random_tunnel(np.random.default_rng(43))
    np.testing.assert_array_equal(a.points_m, b.points_m)
    np.testing.assert_array_equal(a.widths_m, b.widths_m)
    assert not (a.points_m.shape == c.points_m.shape and np.array_equal(a.points_m, c.points_m))


@settings(max_examples=40, deadline=None, derandomize=True)
@given(seed=st.integers(min_value=0, max_value=2**32 - 1))
def test_random_tunnels_are_always_valid(seed):
    tunnel = random_tunnel(np.random.default_rng(seed))
    # rebuilding from its own centerline and widths re-runs every validation check
    again = Tunnel.from_centerline(tunnel.points_m, tunnel.widths_m)
    np.testing.assert_array_equal(again.points_m, tunnel.points_m)
    assert tunnel.length_m > 0
    assert np.all(tunnel.widths_m > 0)
    seg = np.diff(tunnel.points_m, axis=0)
    # the generator keeps the heading within 80 degrees of the entrance direction
    assert np.all(np.abs(np.arctan2(seg[:, 1], seg[:, 0])) <= np.deg2rad(80.0) + 1e-9)
    # the whole centerline lies in the free space
    batch = TunnelBatch([tunnel])
    s = np.linspace(0.0, tunnel.length_m, 41)[None]
    assert batch.inside(batch.point_at(s)[0]).all()


def test_a_segment_grazing_a_corner_crosses_no_rock():
    batch = TunnelBatch([L_TURN])
    # the line from (9.34, 0) to (10, 6.6) touches the inner corner (9.4, 0.6) and stays inside
    walls, rock = batch.obstruction(_pts((9.34, 0.0)), _pts((10.0, 6.6)))
    assert walls[0, 0] in (0, 2)
    np.testing.assert_allclose(rock, 0.0, atol=1e-12)
    # and the rock length is continuous as one end slides past that corner
    x = np.linspace(9.30, 9.38, 81)
    p = np.stack([x, np.zeros_like(x)], -1)[None]
    _, rock = batch.obstruction(p, np.broadcast_to(np.array([10.0, 6.6]), p.shape))
    assert np.max(np.abs(np.diff(rock[0]))) < 0.05


def test_a_room_after_a_slight_turn_gets_a_step_in_the_wall():
    # 1.6 m corridor, then a 3.8 m room after a 5.7 degree turn: the mitre of the two walls would
    # lie far behind the vertex, so the walls step from one width to the other
    tunnel = Tunnel.from_centerline([[0, 0], [5, 0], [12, 0.7]], [1.6, 3.8])
    batch = TunnelBatch([tunnel])
    s = np.linspace(0.0, tunnel.length_m, 60)[None]
    assert batch.inside(batch.point_at(s)[0]).all()
    assert np.all(np.abs(tunnel.polygon() - [5.0, 0.0]).max(axis=1)[1:-1] < 8.0)
    assert batch.inside(_pts((6.0, 1.8), (6.0, -1.6))).all()
    assert not batch.inside(_pts((3.0, 1.8), (3.0, -1.6))).any()
