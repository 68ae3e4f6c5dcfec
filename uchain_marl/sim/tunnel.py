"""Tunnel geometry: a 2-D corridor around a centerline polyline.

A tunnel is a centerline polyline with a width per segment. The walls are the
two offset polylines (mitred at the vertices); together with a cap behind the
base and one past the far end they close a polygon, the free space. Everything
outside the polygon is rock.

Geometry of many tunnels is held in one :class:`TunnelBatch` of padded arrays so
that a batch of environments with different maps steps without a Python loop.
A batch made of a single tunnel broadcasts over any number of environments.

Units: metres and radians. Abscissa ``s`` is the curvilinear position along the
centerline, 0 at the base (the first centerline point).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from ..errors import UChainError

#: How far the free-space polygon extends behind the base and past the last
#: centerline point, in metres (so that a drone sitting at s = 0 is inside).
END_CAP_MARGIN_M = 0.5
#: Segments shorter than this are merged away when a tunnel is built, in metres.
MIN_SEGMENT_M = 1e-6
#: Below this |sin(turn)|, two consecutive segments are treated as collinear.
COLLINEAR_SIN = 1e-9
#: A mitred wall corner farther than this many half widths from its centerline
#: vertex is replaced by a step between the two walls.
MITRE_LIMIT = 4.0
#: Padding coordinate for unused polygon edges: far from any map, never hit.
PAD_COORD_M = 1e7
#: The parity ray of ``TunnelBatch.inside``: an irrational-ish direction avoids vertex
#: hits; long enough to leave any map, metres.
INSIDE_RAY_DIRECTION = (0.6, 0.8)
INSIDE_RAY_LENGTH_M = 1e6
#: A ray whose direction's cross product with a wall is below this is parallel to it.
RAY_PARALLEL_EPS = 1e-12
#: The turn directions of a procedural pattern (``random_tunnel``'s ``turns``): the sign
#: of the heading change, counter-clockwise positive.
TURN_SIGNS = {"L": 1.0, "R": -1.0}
#: Slack of the enclosure check's sweep across the parity ray, metres: edges within it of a
#: probe's line stay candidates (far above the rounding of the exact test).
ENCLOSURE_MARGIN_M = 1e-6


class TunnelError(UChainError):
    """An impossible tunnel (names the offending field)."""


@dataclass(frozen=True)
class Tunnel:
    """One tunnel: centerline ``points_m`` (K, 2) and ``widths_m`` (K-1,)."""

    points_m: np.ndarray
    widths_m: np.ndarray
    name: str = "tunnel"
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    @staticmethod
    def from_centerline(
        centerline: Sequence[Sequence[float]],
        width_m: float | Sequence[float],
        name: str = "tunnel",
    ) -> Tunnel:
        """Build and validate a tunnel (raises :class:`TunnelError`)."""
        try:
            points = np.asarray(centerline, dtype=float)
        except (TypeError, ValueError) as exc:
            raise TunnelError(f"tunnel.centerline: not a list of [x, y] pairs ({exc})") from None
        if points.ndim != 2 or points.shape[1] != 2:
            raise TunnelError("tunnel.centerline: must be a list of [x, y] pairs")
        if len(points) < 2:
            raise TunnelError("tunnel.centerline: needs at least two points")
        if not np.all(np.isfinite(points)):
            raise TunnelError("tunnel.centerline: contains NaN or infinite coordinates")
        seg = np.diff(points, axis=0)
        lengths = np.hypot(seg[:, 0], seg[:, 1])
        keep = np.concatenate([[True], lengths > MIN_SEGMENT_M])
        if np.isscalar(width_m) or np.ndim(width_m) == 0:
            widths = np.full(len(points) - 1, float(width_m))
        else:
            widths = np.asarray(width_m, dtype=float)
            if widths.shape != (len(points) - 1,):
                raise TunnelError(
                    f"tunnel.width_m: expected one width or {len(points) - 1} (one per segment),"
                    f" got {widths.size}"
                )
        if not np.all(np.isfinite(widths)) or np.any(widths <= 0):
            raise TunnelError("tunnel.width_m: every width must be a finite number > 0")
        widths = widths[keep[1:]]
        points = points[keep]
        if len(points) < 2:
            raise TunnelError("tunnel.centerline: all points coincide")
        tunnel = Tunnel(points, widths, name)
        tunnel._validate_shape()
        return tunnel

    # ----------------------------------------------------------------- derived
    @property
    def segment_lengths_m(self) -> np.ndarray:
        d = np.diff(self.points_m, axis=0)
        return np.hypot(d[:, 0], d[:, 1])

    @property
    def length_m(self) -> float:
        return float(self.segment_lengths_m.sum())

    @property
    def cum_s_m(self) -> np.ndarray:
        return np.concatenate([[0.0], np.cumsum(self.segment_lengths_m)])

    def walls(self) -> tuple[np.ndarray, np.ndarray]:
        """Left and right wall polylines (each (K', 2)), mitred at the vertices.

        "Left" is the left-hand side when facing away from the base.
        """
        if "walls" not in self._cache:
            self._cache["walls"] = (self._offset_line(+1.0), self._offset_line(-1.0))
        return self._cache["walls"]

    def polygon(self) -> np.ndarray:
        """Closed free-space polygon (P, 2): left wall out, end cap, right wall back."""
        if "polygon" not in self._cache:
            left, right = self.walls()
            self._cache["polygon"] = np.concatenate([left, right[::-1]])
        return self._cache["polygon"]

    def polygon_edges(self) -> np.ndarray:
        """Edges of the free-space polygon, (E, 2, 2) as [start, end]."""
        poly = self.polygon()
        return np.stack([poly, np.roll(poly, -1, axis=0)], axis=1)

    def _offset_line(self, side: float) -> np.ndarray:
        """Offset polyline at +-width/2, extended by the end-cap margin."""
        pts = self.points_m.copy()
        seg = np.diff(pts, axis=0)
        lengths = np.hypot(seg[:, 0], seg[:, 1])
        tangents = seg / lengths[:, None]
        normals = np.stack([-tangents[:, 1], tangents[:, 0]], axis=1) * side
        half = self.widths_m / 2.0
        out = [pts[0] - tangents[0] * END_CAP_MARGIN_M + normals[0] * half[0]]
        for j in range(1, len(pts) - 1):
            a0 = pts[j] + normals[j - 1] * half[j - 1]
            b0 = pts[j] + normals[j] * half[j]
            t_prev, t_next = tangents[j - 1], tangents[j]
            cross = t_prev[0] * t_next[1] - t_prev[1] * t_next[0]
            if abs(cross) < COLLINEAR_SIN:
                # collinear segments of different widths: a step in the wall
                out.extend([a0, b0] if abs(half[j - 1] - half[j]) > MIN_SEGMENT_M else [a0])
                continue
            # intersection of the two offset lines a0 + u t_prev and b0 + v t_next
            diff = b0 - a0
            u = (diff[0] * t_next[1] - diff[1] * t_next[0]) / cross
            v = (diff[0] * t_prev[1] - diff[1] * t_prev[0]) / cross
            mitre = a0 + u * t_prev
            # a width change at a slight turn puts that intersection far away (past the
            # segments): the wall then steps from one width to the other, as when collinear
            far = np.hypot(*(mitre - pts[j])) > MITRE_LIMIT * max(half[j - 1], half[j])
            if far or u <= -lengths[j - 1] or v >= lengths[j]:
                out.extend([a0, b0])
            else:
                out.append(mitre)
        out.append(pts[-1] + tangents[-1] * END_CAP_MARGIN_M + normals[-1] * half[-1])
        return np.asarray(out)

    def _validate_shape(self) -> None:
        seg = np.diff(self.points_m, axis=0)
        tangents = seg / np.hypot(seg[:, 0], seg[:, 1])[:, None]
        dots = np.einsum("ij,ij->i", tangents[:-1], tangents[1:])
        if np.any(dots < -1.0 + 1e-9):
            raise TunnelError("tunnel.centerline: doubles back on itself (a 180 degree turn)")
        segments = np.stack([self.points_m[:-1], self.points_m[1:]], axis=1)
        crossing = _first_crossing(segments, closed=False)
        if crossing is not None:
            raise TunnelError(f"tunnel.centerline: self-intersecting (segment {crossing[0]} crosses "
                              f"segment {crossing[1]})")
        if _first_crossing(self.polygon_edges(), closed=True) is not None:
            raise TunnelError("tunnel: the walls cross each other (a turn too sharp for the width, "
                              "or two parts of the tunnel overlap)")
        # every vertex and segment midpoint of the centerline must be in the free space
        probes = np.concatenate([self.points_m, (self.points_m[:-1] + self.points_m[1:]) / 2])
        if not _enclosed(probes, self.polygon_edges()).all():
            raise TunnelError("tunnel: the walls do not enclose the centerline (widths changing "
                              "too much at a turn)")

    def to_json(self) -> dict:
        widths = self.widths_m
        width = float(widths[0]) if np.all(widths == widths[0]) else widths.tolist()
        return {"centerline": self.points_m.tolist(), "width_m": width}


def _segments_intersect(p1: np.ndarray, p2: np.ndarray, q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """Proper or touching intersection of closed segments p1-p2 and q1-q2 (arrays (..., 2),
    broadcast against each other; a bool array of the broadcast shape).

    Touching counts (an end on the other segment, or collinear overlap): two
    non-adjacent walls that merely touch already make the free space degenerate.
    """

    def orient(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
        return (b[..., 0] - a[..., 0]) * (c[..., 1] - a[..., 1]) \
            - (b[..., 1] - a[..., 1]) * (c[..., 0] - a[..., 0])

    def on_segment(a: np.ndarray, b: np.ndarray, c: np.ndarray, area: np.ndarray) -> np.ndarray:
        """c lies on the closed segment a-b, given orient(a, b, c) = area."""
        ab = b - a
        ac = c - a
        scale = np.hypot(ab[..., 0], ab[..., 1]) * np.maximum(np.hypot(ac[..., 0], ac[..., 1]),
                                                              MIN_SEGMENT_M)
        within = np.ones(np.shape(area), dtype=bool)
        for axis in (0, 1):
            low = np.minimum(a[..., axis], b[..., axis]) - MIN_SEGMENT_M
            high = np.maximum(a[..., axis], b[..., axis]) + MIN_SEGMENT_M
            within &= (low <= c[..., axis]) & (c[..., axis] <= high)
        return (np.abs(area) <= COLLINEAR_SIN * scale) & within

    d1, d2 = orient(q1, q2, p1), orient(q1, q2, p2)
    d3, d4 = orient(p1, p2, q1), orient(p1, p2, q2)
    proper = (d1 * d2 < 0) & (d3 * d4 < 0)
    return proper | on_segment(q1, q2, p1, d1) | on_segment(q1, q2, p2, d2) \
        | on_segment(p1, p2, q1, d3) | on_segment(p1, p2, q2, d4)


def _first_crossing(segments: np.ndarray, closed: bool) -> tuple[int, int] | None:
    """The first pair (i, j), i < j, of non-adjacent segments (S, 2, 2) of a polyline that
    intersect, or None. ``closed``: the polyline is a polygon, so the last segment and the
    first are adjacent too.

    A sweep along the axis over which the segments spread most: sorted by their low
    end on that axis, each segment is only tested against those whose low end falls
    within its own extent there, and whose boxes overlap on the other axis; a
    tunnel's walls then give a few candidates per segment instead of all of them.
    """
    count = len(segments)
    low, high = segments.min(axis=1), segments.max(axis=1)
    axis = int(np.argmax(high.max(axis=0) - low.min(axis=0)))
    order = np.argsort(low[:, axis], kind="stable")
    sorted_low = low[order, axis]
    # segment order[k] meets order[k + 1 .. reach[k] - 1] on the sweep axis
    reach = np.searchsorted(sorted_low, high[order, axis] + MIN_SEGMENT_M, side="right")
    spans = reach - np.arange(count) - 1
    first = np.repeat(np.arange(count), spans)
    second = first + 1 + np.arange(len(first)) - np.repeat(np.cumsum(spans) - spans, spans)
    i, j = np.minimum(order[first], order[second]), np.maximum(order[first], order[second])
    other = 1 - axis
    keep = (j >= i + 2) & (low[j, other] <= high[i, other] + MIN_SEGMENT_M) \
        & (low[i, other] <= high[j, other] + MIN_SEGMENT_M)
    if closed:
        keep &= ~((i == 0) & (j == count - 1))
    i, j = i[keep], j[keep]
    hit = _segments_intersect(segments[i, 0], segments[i, 1], segments[j, 0], segments[j, 1])
    if not hit.any():
        return None
    pairs = np.stack([i[hit], j[hit]], axis=1)
    i_first, j_first = pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))[0]]
    return int(i_first), int(j_first)


# ====================================================================== batch
class TunnelBatch:
    """Padded geometry of G tunnels, G = 1 (shared map) or G = batch size.

    Arrays (``G`` leading): centerline points (G, M+1, 2), segment starts and
    unit tangents (G, M, 2), lengths (G, M), cumulative abscissa (G, M+1), half
    widths (G, M), segment mask (G, M), polygon edges (G, E, 2, 2).
    """

    def __init__(self, tunnels: Sequence[Tunnel]):
        if not tunnels:
            raise TunnelError("a tunnel batch needs at least one tunnel")
        self.tunnels = list(tunnels)
        g = len(tunnels)
        m = max(len(t.widths_m) for t in tunnels)
        e = max(len(t.polygon_edges()) for t in tunnels)
        self.seg_start = np.zeros((g, m, 2))
        self.seg_tangent = np.zeros((g, m, 2))
        self.seg_tangent[..., 0] = 1.0
        self.seg_length = np.zeros((g, m))
        self.cum_s = np.zeros((g, m + 1))
        self.half_width = np.ones((g, m))
        self.seg_mask = np.zeros((g, m), dtype=bool)
        self.edges = np.full((g, e, 2, 2), PAD_COORD_M)
        self.edges[:, :, 1, :] += 1.0  # non-degenerate pads far away
        self.length = np.zeros(g)
        for k, t in enumerate(tunnels):
            nseg = len(t.widths_m)
            seg = np.diff(t.points_m, axis=0)
            lengths = t.segment_lengths_m
            self.seg_start[k, :nseg] = t.points_m[:-1]
            self.seg_tangent[k, :nseg] = seg / lengths[:, None]
            self.seg_length[k, :nseg] = lengths
            self.cum_s[k, : nseg + 1] = t.cum_s_m
            self.cum_s[k, nseg + 1 :] = t.cum_s_m[-1]
            self.half_width[k, :nseg] = t.widths_m / 2
            self.seg_mask[k, :nseg] = True
            edges = t.polygon_edges()
            self.edges[k, : len(edges)] = edges
            self.length[k] = t.length_m
            # pad segments continue the last one (zero length, never nearest)
            self.seg_start[k, nseg:] = t.points_m[-1]
            self.seg_tangent[k, nseg:] = self.seg_tangent[k, nseg - 1]
            self.half_width[k, nseg:] = t.widths_m[-1] / 2
        self.seg_heading = np.arctan2(self.seg_tangent[..., 1], self.seg_tangent[..., 0])

    @property
    def size(self) -> int:
        return len(self.tunnels)

    _ARRAYS = ("seg_start", "seg_tangent", "seg_length", "cum_s", "half_width", "seg_mask",
               "edges", "length", "seg_heading")

    def rows(self, idx: np.ndarray) -> TunnelBatch:
        """The geometry of environments ``idx`` (itself when the map is shared)."""
        if self.size == 1:
            return self
        sub = TunnelBatch.__new__(TunnelBatch)
        sub.tunnels = [self.tunnels[k] for k in idx]
        for name in self._ARRAYS:
            setattr(sub, name, getattr(self, name)[idx])
        return sub

    def segment_heading(self, seg: np.ndarray) -> np.ndarray:
        """Heading (B, K) of segments ``seg`` (B, K)."""
        return _gather(self.seg_heading, seg)

    # --------------------------------------------------------------- abscissa
    def _segment_of(self, s: np.ndarray) -> np.ndarray:
        """Segment index holding abscissa s (B, K) -> (B, K) int."""
        nseg = self.seg_mask.sum(axis=1)  # (G,)
        idx = (s[..., None] >= self.cum_s[:, None, 1:]).sum(-1)
        return np.minimum(idx, nseg[:, None] - 1)

    def point_at(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Point (B, K, 2) and heading (B, K) on the centerline at abscissa s (B, K).

        Abscissae before the base or past the end extend the first/last segment.
        """
        idx = self._segment_of(s)
        start = _gather(self.seg_start, idx)
        tangent = _gather(self.seg_tangent, idx)
        s0 = _gather(self.cum_s[:, :-1], idx)
        return start + tangent * (s - s0)[..., None], _gather(self.seg_heading, idx)

    def project(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Nearest centerline point of xy (B, K, 2).

        Returns abscissa (B, K), signed lateral offset (B, K; + is left) and the
        segment index (B, K).
        """
        rel = xy[:, :, None, :] - self.seg_start[:, None, :, :]  # (B, K, M, 2)
        t = self.seg_tangent[:, None]
        along = np.einsum("bkmi,bkmi->bkm", rel, np.broadcast_to(t, rel.shape))
        clipped = np.clip(along, 0.0, self.seg_length[:, None])
        foot = rel - clipped[..., None] * t
        dist2 = np.einsum("bkmi,bkmi->bkm", foot, foot)
        dist2 = np.where(self.seg_mask[:, None], dist2, np.inf)
        idx = np.argmin(dist2, axis=-1)
        along_best = np.take_along_axis(clipped, idx[..., None], -1)[..., 0]
        s = _gather(self.cum_s[:, :-1], idx) + along_best
        # extend the first and last segments for points behind the base / past the end
        along_raw = np.take_along_axis(along, idx[..., None], -1)[..., 0]
        first = idx == 0
        last = idx == (self.seg_mask.sum(axis=1)[:, None] - 1)
        s = np.where(first & (along_raw < 0), along_raw, s)
        seg_len = _gather(self.seg_length, idx)
        s = np.where(last & (along_raw > seg_len), s + (along_raw - seg_len), s)
        tan = _gather(self.seg_tangent, idx)
        rel_best = np.take_along_axis(rel, idx[..., None, None], 2)[:, :, 0]
        lateral = tan[..., 0] * rel_best[..., 1] - tan[..., 1] * rel_best[..., 0]
        return s, lateral, idx

    # -------------------------------------------------------------- obstacles
    def ray_cast(self, origin: np.ndarray, direction: np.ndarray, max_range_m: float) -> np.ndarray:
        """Distance to the first wall along rays, capped at max_range_m.

        origin (B, K, 2), direction (B, K, R, 2) unit vectors -> (B, K, R).
        """
        e0 = self.edges[:, None, None, :, 0, :]  # (G, 1, 1, E, 2)
        ed = self.edges[:, None, None, :, 1, :] - e0
        o = origin[:, :, None, None, :]
        d = direction[:, :, :, None, :]
        denom = _cross(d, ed)
        diff = e0 - o
        with np.errstate(divide="ignore", invalid="ignore"):
            t = _cross(diff, ed) / denom  # along the ray
            u = _cross(diff, d) / denom  # along the edge
        hit = (np.abs(denom) > RAY_PARALLEL_EPS) & (t >= 0) & (u >= 0) & (u <= 1)
        t = np.where(hit, t, np.inf)
        return np.minimum(t.min(axis=-1), max_range_m)

    def inside(self, xy: np.ndarray) -> np.ndarray:
        """Whether points (B, K, 2) lie in the free space (crossing parity)."""
        ray = np.zeros(xy.shape[:-1] + (1, 2))
        ray[..., 0, :] = INSIDE_RAY_DIRECTION
        hits = self._crossing_params(xy, xy[..., None, :] + ray * INSIDE_RAY_LENGTH_M)[..., 0, :]
        return (np.isfinite(hits).sum(-1) % 2) == 1

    def _crossing_params(self, p: np.ndarray, q: np.ndarray) -> np.ndarray:
        """Parameters in [0, 1] where segments p->q cross polygon edges, else inf.

        p (B, K, 2), q (B, K, R, 2) -> (B, K, R, E).

        An edge counts when its two ends lie on different sides of the line
        p-q, a polygon vertex on the line counting as "right" of it. A segment
        through a vertex then crosses once where it passes from one side of
        the walls to the other and zero or two times where it only grazes a
        corner, so the parity of the count stays right (a half-open test on
        the edge parameter counted a grazed corner once and read the rest of
        the segment as rock).
        """
        # Computed edge-major, (E, N) over the N = B * K * R segments, with each
        # coordinate a contiguous array: the same products as _cross on
        # (..., 2) arrays, but numpy's inner loops run over N instead of the
        # few edges (this is the step's hot spot).
        b, k, r = q.shape[:3]
        n = b * k * r
        pq = np.empty((4, b, k, r))
        pq[0] = p[:, :, None, 0]
        pq[1] = p[:, :, None, 1]
        pq[2] = q[..., 0]
        pq[3] = q[..., 1]
        ox, oy, qx, qy = pq.reshape(4, 1, n)
        if self.edges.shape[0] == 1:
            corners = self.edges[0].reshape(-1, 4).T[:, :, None]  # (4, E, 1)
        else:
            rows = np.repeat(np.arange(b), k * r)
            corners = self.edges.reshape(self.edges.shape[0], -1, 4).transpose(2, 1, 0)[:, :, rows]
        return _crossing_t(ox, oy, qx, qy, *corners).T.reshape(b, k, r, -1)

    def obstruction(self, p: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Walls crossed and length inside rock of the segments p -> q.

        p, q (B, L, 2) -> (wall count (B, L) int, rock length (B, L) metres).
        The start point decides the first interval (inside or rock); each
        crossing flips it, so the rock length is exact for the polygon.
        """
        count, rock_m, _ = self.obstruction_runs(p, q)
        return count, rock_m

    def obstruction_runs(self, p: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`obstruction` and the stretches of rock (B, L) int the segments pass through.

        A stretch is a maximal run of rock along the segment: a wall between two
        parallel corridors is one stretch (two polygon edges). With both ends in
        free space it is half the edges crossed; an end inside rock opens or closes
        one more: (edges + ends in rock) / 2.
        """
        t = self._crossing_params(p, q[:, :, None, :])[:, :, 0, :]  # (B, L, E)
        count = np.isfinite(t).sum(-1)
        t_sorted = np.sort(np.where(np.isfinite(t), t, 1.0), axis=-1)
        bounds = np.concatenate([np.zeros(t_sorted.shape[:-1] + (1,)), t_sorted], axis=-1)
        widths = np.diff(np.concatenate([bounds, np.ones(bounds.shape[:-1] + (1,))], -1), axis=-1)
        start_inside = self.inside(p)
        interval_inside = (np.arange(widths.shape[-1]) % 2 == 0) == start_inside[..., None]
        frac_rock = np.where(interval_inside, 0.0, widths).sum(-1)
        length = np.linalg.norm(q - p, axis=-1)
        end_inside = start_inside == (count % 2 == 0)
        runs = (count + (~start_inside).astype(np.int64) + (~end_inside).astype(np.int64)) // 2
        return count, frac_rock * length, runs


def _crossing_t(ox: np.ndarray, oy: np.ndarray, qx: np.ndarray, qy: np.ndarray, e0x: np.ndarray,
                e0y: np.ndarray, e1x: np.ndarray, e1y: np.ndarray) -> np.ndarray:
    """Where segments o->q cross edges e0->e1 (coordinate arrays, broadcast together): the
    parameter along o->q in (0, 1), else inf (the rule of TunnelBatch._crossing_params)."""
    edx, edy = e1x - e0x, e1y - e0y
    dx, dy = qx - ox, qy - oy
    diffx, diffy = e0x - ox, e0y - oy
    straddles = (dx * diffy - dy * diffx > 0) != (dx * (e1y - oy) - dy * (e1x - ox) > 0)
    # straddling ends make the denominator non-zero
    denom = np.where(straddles, dx * edy - dy * edx, 1.0)
    t = (diffx * edy - diffy * edx) / denom
    hit = straddles & (t > 0) & (t < 1)
    return np.where(hit, t, np.inf)


def _enclosed(points: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Whether each point (P, 2) lies inside the polygon of ``edges`` (E, 2, 2): the parity of
    TunnelBatch.inside's ray, tested only against the edges that reach across the ray's line.

    Edges are swept by their extent across the ray (sorted by their low end, each point
    takes those whose low end lies within the longest extent below it); an edge the ray
    can cross straddles its line, so the others never count. ENCLOSURE_MARGIN_M keeps an
    edge whose end lies on the line among the candidates, for the exact rule to decide.
    """
    direction = np.asarray(INSIDE_RAY_DIRECTION)
    across = np.array([-direction[1], direction[0]])
    level = edges @ across  # (E, 2): each end's offset across the ray's direction
    low, high = level.min(axis=1) - ENCLOSURE_MARGIN_M, level.max(axis=1) + ENCLOSURE_MARGIN_M
    order = np.argsort(low, kind="stable")
    sorted_low = low[order]
    offset = points @ across
    first = np.searchsorted(sorted_low, offset - (high - low).max(), side="left")
    last = np.searchsorted(sorted_low, offset, side="right")
    counts = last - first
    point = np.repeat(np.arange(len(points)), counts)
    rank = first[point] + np.arange(len(point)) - np.repeat(np.cumsum(counts) - counts, counts)
    edge = order[rank]
    keep = high[edge] >= offset[point]
    point, edge = point[keep], edge[keep]
    origin = points[point]
    end = origin + direction * INSIDE_RAY_LENGTH_M
    t = _crossing_t(origin[:, 0], origin[:, 1], end[:, 0], end[:, 1],
                    edges[edge, 0, 0], edges[edge, 0, 1], edges[edge, 1, 0], edges[edge, 1, 1])
    return np.bincount(point[np.isfinite(t)], minlength=len(points)) % 2 == 1


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _gather(table: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """table (G, M, ...) indexed by idx (B, K) along axis 1, G broadcast to B."""
    # plain fancy indexing picks the same elements as take_along_axis, faster
    if table.shape[0] == 1:
        return table[0][idx]
    return table[np.arange(idx.shape[0])[:, None], idx]


# ============================================================ procedural maps
def random_tunnel(
    rng: np.random.Generator,
    n_segments: tuple[int, int] = (3, 6),
    segment_m: tuple[float, float] = (4.0, 10.0),
    width_m: tuple[float, float] = (1.0, 2.0),
    max_turn_deg: float = 90.0,
    room_probability: float = 0.2,
    room_width_m: tuple[float, float] = (2.5, 4.0),
    turns: str = "",
    n_turns: tuple[int, int] | None = None,
    turn_deg: tuple[float, float] = (90.0, 90.0),
    width_sd_m: float = 0.2,
    max_tries: int = 100,
) -> Tunnel:
    """A seeded procedural tunnel: straight runs, turns, width changes, rooms.

    Without ``turns``: ``n_segments`` runs, each turning by up to ``max_turn_deg``
    from the last, the heading held within +-80 degrees of the entrance
    direction, so the centerline never doubles back. With ``turns``, a pattern
    of turn directions (``L`` left, ``R`` right) repeated over ``n_turns``
    turns (default: the pattern's length) of ``turn_deg`` degrees each, and a
    run before, between and after them: an L (``"L"``), a U (``"LL"``), an S
    (``"LLRR"``) or a zigzag with a set number of turns (``"LR"``); the heading
    then goes where the pattern takes it. Runs keep the tunnel's base width
    changed by a normal draw of ``width_sd_m`` (within ``width_m``), or are rooms
    with ``room_probability``. Candidates whose walls cross are redrawn.
    """
    max_heading = np.deg2rad(80.0) if not turns else np.inf
    turn_counts = n_turns if n_turns is not None else (len(turns), len(turns))
    for _ in range(max_tries):
        if turns:
            n = int(rng.integers(turn_counts[0], turn_counts[1] + 1)) + 1
        else:
            n = int(rng.integers(n_segments[0], n_segments[1] + 1))
        heading = 0.0
        points = [np.zeros(2)]
        widths = []
        base_width = rng.uniform(*width_m)
        for k in range(n):
            length = rng.uniform(*segment_m)
            if k > 0 and turns:
                turn = TURN_SIGNS[turns[(k - 1) % len(turns)]] * np.deg2rad(rng.uniform(*turn_deg))
                heading += float(turn)
            elif k > 0:
                turn = np.deg2rad(rng.uniform(-max_turn_deg, max_turn_deg))
                heading = float(np.clip(heading + turn, -max_heading, max_heading))
            if k > 0 and rng.random() < room_probability:
                width = rng.uniform(*room_width_m)
                length = min(length, 2.5 * width)
            else:
                width = float(np.clip(base_width + rng.normal(0.0, width_sd_m), *width_m))
            points.append(points[-1] + length * np.array([np.cos(heading), np.sin(heading)]))
            widths.append(width)
        try:
            return Tunnel.from_centerline(np.asarray(points), np.asarray(widths), "random")
        except TunnelError:
            continue
    raise TunnelError("random tunnel: could not draw a valid tunnel (relax the ranges)")


def serpentine_tunnel(
    rng: np.random.Generator,
    legs: tuple[int, int] = (2, 4),
    leg_m: tuple[float, float] = (6.0, 12.0),
    width_m: tuple[float, float] = (1.0, 1.5),
    rock_m: tuple[float, float] = (0.3, 0.8),
    room_probability: float = 0.0,
    room_width_m: tuple[float, float] = (2.0, 2.5),
    room_m: tuple[float, float] = (3.0, 5.0),
    max_tries: int = 100,
) -> Tunnel:
    """A seeded serpentine: parallel legs, out and back, joined by U-turns.

    Thin rock (``rock_m``) separates neighbouring legs, so a link through it is
    shorter than the way round the U-turn. A leg is a corridor (the tunnel's
    width) or, with ``room_probability``, a row of rooms of width
    ``room_width_m`` and length ``room_m`` joined by doors as wide as the
    corridor through walls as thick as the rock. The U-turns are corridors;
    the serpentine turns left or right at random.
    """
    for _ in range(max_tries):
        n_legs = int(rng.integers(legs[0], legs[1] + 1))
        corridor = rng.uniform(*width_m)
        rock = rng.uniform(*rock_m)
        side = 1.0 if rng.random() < 0.5 else -1.0
        lengths = rng.uniform(*leg_m, size=n_legs)
        rooms = rng.random(n_legs) < room_probability
        room_widths = rng.uniform(*room_width_m, size=n_legs)
        half = np.where(rooms, room_widths, corridor) / 2.0
        points = [np.zeros(2)]
        widths: list[float] = []
        for k in range(n_legs):
            direction = 1.0 if k % 2 == 0 else -1.0
            start = points[-1]
            if rooms[k]:
                # rooms and doors along the leg: room, door, room, ..., room
                count = max(int(lengths[k] // rng.uniform(*room_m)), 1)
                room = (lengths[k] - (count - 1) * rock) / count
                pieces = [(room, 2 * half[k])] + [(rock, corridor), (room, 2 * half[k])] * (count - 1)
            else:
                pieces = [(lengths[k], corridor)]
            along = 0.0
            for piece_m, piece_width in pieces:
                along += piece_m
                points.append(start + np.array([direction * along, 0.0]))
                widths.append(piece_width)
            if k + 1 < n_legs:
                spacing = half[k] + half[k + 1] + rock
                points.append(points[-1] + np.array([0.0, side * spacing]))
                widths.append(corridor)
        try:
            return Tunnel.from_centerline(np.asarray(points), np.asarray(widths), "serpentine")
        except TunnelError:
            continue
    raise TunnelError("serpentine tunnel: could not draw a valid tunnel (relax the ranges)")
