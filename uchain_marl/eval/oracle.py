"""The oracle: the best any chain could do on a map (docs/model.md#measures).

For a head abscissa ``h``, a relay count ``n`` and a map, the oracle bottleneck
is the smallest possible worst link ``min over x_1..x_n of max_i RSSI_i`` over
relay positions on the centerline (drones sit on the centerline, as a perfectly
centred chain would; the base is at abscissa 0). A 2-D chain's drones sit off it by what
their ToF centering leaves; the metrics' ``placement_gap_db`` judges the chain's abscissae
alone against this oracle, so that the lateral part of a 2-D gap is stated apart. Method: bisection on the
level ``L``; for one level, place each relay greedily from the base at the
farthest abscissa whose link to the previous drone is at or under ``L``
(bisection on the abscissa); the level is feasible when the last relay's link
to the head is at or under ``L``.

Exactness. The greedy placement is optimal, and the bisections find it, when
the link RSSI ``RSSI(p(a), p(b))`` of two centerline points is non-decreasing
in ``b`` for ``b >= a`` (and, by symmetry, non-increasing in ``a``): moving a
drone forward then never hurts the links ahead of it. In line of sight this
holds (RSSI grows with distance). Around a corner the distance may shrink
while the other end moves on (a U-turn), but the rock crossed grows; whether
RSSI stays monotone is a property of the map and radio, measured by
:func:`exact_below_db` (the reproduction report prints it for
each map): greedy is exact for every level under that one.

Non-monotone maps. Where a link through a wall reads better than a longer one
around it (the ``multiwall`` radio on the serpentine and rooms maps), greedy
placement is not optimal. A problem whose greedy bottleneck is not under the
map's exact-below level is solved again by dynamic programming over the table
grid (:meth:`MapOracle.solve_dp`): with ``f_k(i)`` the best worst link of a
chain base -> k relays ending at grid point ``s_i``, ``f_k(i) = min over
i' <= i of max(f_{k-1}(i'), RSSI(s_i', s_i))``; the bottleneck for a head at
``h`` is ``min over s_i <= h of max(f_n(i), RSSI(s_i, h))``. It is the exact
optimum over relays on the grid (spacing ``TABLE_GRID_M``, table values are the
exact model's), so it is achievable; the optimum over all abscissae is lower by
at most ``K * TABLE_GRID_M``, where ``K`` bounds the slope of a link's RSSI in
the abscissa of either end (each relay moves at most half a step to the grid,
and a link has two ends) on the stretch the optimal chain's links sweep, as
long as no such link is within half a step of grazing a wall corner (there a
multi-wall link jumps by ``wall_loss_db``). :meth:`MapOracle.dp_error_bound_db`
computes ``K * TABLE_GRID_M`` from the table away from those jumps; a finer
table (``MapOracle(..., table_grid_m=...)``) measures the actual error.
The oracle ignores the too-close rule (RSSI under 40 pushes drones apart): the optimum
of the paper's maps never asks for links that short.

Cost. Every (head, count) problem is solved in one vectorised batch. Along an
episode the head takes many nearby positions, so :class:`MapOracle` caches the
bottleneck on a lazy grid of head abscissae (``HEAD_GRID_M``) per relay count
and interpolates linearly; the level is smooth in ``h``, so the interpolation
error is far below the bisection tolerance on the paper's maps (tested).
"""

from __future__ import annotations

import json
import math
from functools import lru_cache

import numpy as np
from numba import njit

from ..sim.common import FLYING
from ..sim.radio import RadioModel, RadioParams
from ..sim.scenario import MAX_RELAYS
from ..sim.tunnel import Tunnel, TunnelBatch
from ..trace import Trace

#: bisection tolerance on the level, dB
LEVEL_TOL_DB = 1e-4
#: bisection tolerance on a relay's abscissa, metres
POSITION_TOL_M = 1e-5
#: spacing of the cached head-abscissa grid, metres
HEAD_GRID_M = 0.05
#: spacing of the per-map RSSI table, metres, and the levels tried at once per search round
TABLE_GRID_M = 0.05
TABLE_LEVELS = 16
#: grid points the table is filled past the cell it must cover (floating-point slack)
TABLE_SPARE_POINTS = 1
#: grid spacing of the monotonicity check, metres, and the drop it ignores, dB
MONOTONE_GRID_M = 0.05
MONOTONE_TOL_DB = 1e-6
#: largest batch of link evaluations at once (bounds the memory of ray crossings)
CHUNK_LINKS = 20000
#: a step of a link's RSSI between neighbouring table points larger than this counts as a
#: jump (a link grazing a wall corner), not as slope, in dp_error_bound_db; dB. In line of
#: sight a table step is at most 20 log10((d + step) / d), about 0.9 dB at d = 0.5 m
JUMP_DB = 1.0


class MapOracle:
    """Oracle bottleneck and relay count on one map under one radio preset."""

    def __init__(self, tunnel: Tunnel, params: RadioParams, table_grid_m: float = TABLE_GRID_M):
        self.tunnel = tunnel
        self.params = params
        if not (math.isfinite(table_grid_m) and table_grid_m > 0):
            raise ValueError(f"table_grid_m: must be a finite number > 0, got {table_grid_m!r}")
        #: spacing of the RSSI table (and of the dynamic programme's grid), metres
        self.table_grid_m = table_grid_m
        self.batch = TunnelBatch([tunnel])
        self.radio = RadioModel(params, self.batch)
        self.length_m = tunnel.length_m
        #: relay count -> level dB at every head grid index (NaN: not solved yet)
        self._grid: dict[int, np.ndarray] = {}
        self._rssi_table: tuple[np.ndarray, np.ndarray, float] | None = None
        #: grid points (from the base) between which the table is filled
        self._table_points = 0
        #: the dynamic programme's f_k (k+1, P) and its argmin pointers (k, P) over the
        #: table's first P points
        self._dp_best = np.zeros((0, 0))
        self._dp_from = np.zeros((0, 0), dtype=np.int64)
        #: exact-below level of the table's first j+1 points, for j < P (nonincreasing in j)
        self._exact_below = np.zeros(0)

    # ------------------------------------------------------------ primitives
    def link_db(self, a_m: np.ndarray, b_m: np.ndarray) -> np.ndarray:
        """True noiseless RSSI between centerline abscissae a and b (same shape)."""
        a = np.asarray(a_m, dtype=float)
        b = np.asarray(b_m, dtype=float)
        shape = np.broadcast_shapes(a.shape, b.shape)
        a = np.broadcast_to(a, shape).reshape(-1)
        b = np.broadcast_to(b, shape).reshape(-1)
        out = np.empty(a.shape)
        for lo in range(0, len(a), CHUNK_LINKS):
            sl = slice(lo, lo + CHUNK_LINKS)
            pa, _ = self.batch.point_at(a[sl][None])
            pb, _ = self.batch.point_at(b[sl][None])
            out[sl] = self.radio.true_rssi(pa, pb)[0]
        return out.reshape(shape)

    def _reach(self, start_m: np.ndarray, head_m: np.ndarray, level_db: np.ndarray) -> np.ndarray:
        """Farthest abscissa in [start, head] whose link to ``start`` is <= level."""
        whole = self.link_db(start_m, head_m) <= level_db
        lo = start_m.copy()
        hi = head_m.copy()
        iterations = int(np.ceil(np.log2(max(self.length_m, POSITION_TOL_M) / POSITION_TOL_M)))
        for _ in range(iterations):
            mid = 0.5 * (lo + hi)
            ok = self.link_db(start_m, mid) <= level_db
            lo = np.where(ok, mid, lo)
            hi = np.where(ok, hi, mid)
        return np.where(whole, head_m, lo)

    def _greedy(self, head_m: np.ndarray, n_relays: np.ndarray, level_db: np.ndarray,
                table: bool = False):
        """Greedy placement at a level: (feasible (K,), positions (K, max n) NaN-padded),
        on the exact radio model or (``table``) on the map's RSSI table."""
        reach, link = (self._reach_table, self._approx_link) if table else (self._reach, self.link_db)
        n_max = int(n_relays.max(initial=0))
        positions = np.full((len(head_m), n_max), np.nan)
        last = np.zeros(len(head_m))
        for j in range(n_max):
            active = j < n_relays
            last = np.where(active, reach(last, head_m, level_db), last)
            positions[:, j] = np.where(active, last, np.nan)
        feasible = link(last, head_m) <= level_db
        return feasible, positions

    # --------------------------------------------------------------- exact
    def solve_exact(self, head_m, n_relays) -> tuple[np.ndarray, np.ndarray]:
        """Oracle bottleneck (K,) in dB and relay positions (K, max n), by bisection
        on the exact radio model (slow: for validating :meth:`solve`'s greedy search;
        like it, optimal under :meth:`exact_below_level_db` only).

        ``head_m`` and ``n_relays`` broadcast to (K,); positions are abscissae
        ordered from the base, NaN past each problem's count.
        """
        head, count = self._problems(head_m, n_relays)
        hi = self.link_db(np.zeros_like(head), head)  # no relay: the base-head link
        lo = np.zeros_like(head)
        # a chain that cannot beat the direct link (non-monotone maps) keeps it
        feasible_hi, _ = self._greedy(head, count, hi)
        hi = np.where(feasible_hi, hi, hi + 1.0)
        iterations = int(np.ceil(np.log2(max(float(hi.max(initial=1.0)), 1.0) / LEVEL_TOL_DB)))
        for _ in range(iterations):
            mid = 0.5 * (lo + hi)
            ok, _ = self._greedy(head, count, mid)
            hi = np.where(ok, mid, hi)
            lo = np.where(ok, lo, mid)
        _, positions = self._greedy(head, count, hi)
        return hi, positions

    def _problems(self, head_m, n_relays) -> tuple[np.ndarray, np.ndarray]:
        head = np.atleast_1d(np.asarray(head_m, dtype=float))
        count = np.atleast_1d(np.asarray(n_relays))
        head, count = np.broadcast_arrays(head, count)
        if np.any(count < 0):
            raise ValueError("n_relays: must be >= 0")
        return np.clip(head.astype(float), 0.0, self.length_m), count.astype(np.int64)

    # --------------------------------------------------------------- table
    def _table(self) -> tuple[np.ndarray, np.ndarray, float]:
        """Grid abscissae (N+1,), RSSI between pairs of grid points (N+1, N+1), spacing.

        Filled from the base up to the point :meth:`_extend_table` was asked for (NaN past it).
        """
        if self._rssi_table is None:
            n = max(int(np.ceil(self.length_m / self.table_grid_m)), 1)
            s = np.linspace(0.0, self.length_m, n + 1)
            table = np.full((n + 1, n + 1), np.nan)
            table[0, 0] = 0.0
            self._rssi_table = (s, table, self.length_m / n)
            self._table_points = 1
        return self._rssi_table

    def _extend_table(self, upto_m: float) -> None:
        """Fill the table between every pair of grid points up to the cell after ``upto_m``
        (the reach and the links never read past the head's cell). Each entry is the link
        of its two points alone, so the table does not depend on the order it was filled in."""
        s, table, step = self._table()
        want = min(len(s), int(np.floor(upto_m / step)) + 2 + TABLE_SPARE_POINTS)
        old = self._table_points
        if want <= old:
            return
        j, i = np.nonzero(np.tri(want, want, k=-1, dtype=bool)[old:])  # i < j, j in [old, want)
        j = j + old
        table[i, j] = self.link_db(s[i], s[j])
        table[j, i] = table[i, j]
        new = np.arange(old, want)
        table[new, new] = 0.0
        self._table_points = want

    def _approx_link(self, a_m: np.ndarray, b_m: np.ndarray) -> np.ndarray:
        """Bilinear table RSSI between a and b (K,): linear in a between the table's rows,
        then in b between its columns."""
        s, table, step = self._table()
        i = _grid_cell(a_m, step, len(s))
        j = _grid_cell(b_m, step, len(s))
        wa = (a_m - s[i]) / step
        wb = (b_m - s[j]) / step
        row_j = (1.0 - wa) * table[i, j] + wa * table[i + 1, j]
        row_j1 = (1.0 - wa) * table[i, j + 1] + wa * table[i + 1, j + 1]
        return (1.0 - wb) * row_j + wb * row_j1

    def _reach_table(self, a_m: np.ndarray, head_m: np.ndarray, level_db: np.ndarray) -> np.ndarray:
        """Farthest abscissa in [a, head] whose table link to a stays <= level (K,).

        The link from ``a`` is read at the grid points ahead of it up to the first one
        past the level, and interpolated linearly between that one and the previous
        point; when none is past it, between the last grid point and the head.
        """
        s, table, step = self._table()
        a_m, head_m, level_db = (np.ascontiguousarray(x, dtype=float) for x in (a_m, head_m, level_db))
        return _reach_kernel(s, table, step, a_m, head_m, level_db, self._approx_link(a_m, head_m))

    def solve(self, head_m, n_relays) -> tuple[np.ndarray, np.ndarray]:
        """Oracle bottleneck (K,) in dB and relay positions (K, max n), base first.

        The level search runs on the map's RSSI table (grid TABLE_GRID_M,
        bilinear between grid points), TABLE_LEVELS levels at a time; the
        bottleneck returned is the exact radio model's worst link of the
        configuration found, so it is always achievable. Its excess over the
        exact optimum is the table's interpolation error (bounded in the tests
        against :meth:`solve_exact`). Problems whose level is not under
        :meth:`exact_below_level_db` (greedy placement is not optimal there) are
        solved again by :meth:`solve_dp`, and the lower of the two kept.
        """
        head, count = self._problems(head_m, n_relays)
        self._extend_table(float(head.max(initial=0.0)))
        # any chain's longest link spans at least 1/(n+1) of the base-head distance, in
        # line of sight at best: a lower bound; the direct link is an upper bound
        base_xy, _ = self.batch.point_at(np.zeros((1, len(head))))
        head_xy, _ = self.batch.point_at(head[None])
        dist = np.linalg.norm(head_xy[0] - base_xy[0], axis=-1) / (count + 1)
        lo = 10 * self.params.alpha_los * np.log10(np.maximum(dist, self.params.d0_m) / self.params.d0_m)
        lo = np.maximum(lo - LEVEL_TOL_DB, 0.0)
        hi = np.maximum(self._approx_link(np.zeros_like(head), head), lo) + LEVEL_TOL_DB
        frac = np.arange(1, TABLE_LEVELS + 1) / (TABLE_LEVELS + 1)
        # a problem leaves the search once its interval is under the tolerance: its level
        # is then a function of its own head and count, whatever it was solved beside
        open_ = np.flatnonzero(hi - lo > LEVEL_TOL_DB)
        while len(open_):
            lo_o, hi_o = lo[open_], hi[open_]
            levels = lo_o[:, None] + (hi_o - lo_o)[:, None] * frac[None, :]
            k = len(open_)
            ok, _ = self._greedy(np.repeat(head[open_], TABLE_LEVELS), np.repeat(count[open_], TABLE_LEVELS),
                                 levels.reshape(-1), table=True)
            ok = ok.reshape(k, TABLE_LEVELS)
            ok = np.cumprod(ok[:, ::-1], axis=1)[:, ::-1].astype(bool)  # feasible above the first ok
            first_ok = np.where(ok.any(axis=1), np.argmax(ok, axis=1), TABLE_LEVELS)
            rows = np.arange(k)
            best = levels[rows, np.minimum(first_ok, TABLE_LEVELS - 1)]
            hi[open_] = np.where(first_ok < TABLE_LEVELS, best, hi_o)
            lo[open_] = np.where(first_ok > 0, levels[rows, np.maximum(first_ok - 1, 0)], lo_o)
            open_ = open_[hi[open_] - lo[open_] > LEVEL_TOL_DB]
        _, positions = self._greedy(head, count, hi, table=True)
        level = self.chain_bottleneck_db(head, positions)
        # greedy is exact under the exact-below level of the map up to the head; elsewhere
        # the grid optimum
        redo = np.flatnonzero(level >= self._exact_below_upto(head))
        if len(redo):
            dp_level, dp_positions = self.solve_dp(head[redo], count[redo])
            better = dp_level < level[redo]
            level[redo] = np.where(better, dp_level, level[redo])
            width = max(positions.shape[1], dp_positions.shape[1])
            positions = _pad_columns(positions, width)
            positions[redo[better]] = _pad_columns(dp_positions, width)[better]
        return level, positions

    # ------------------------------------------------------ non-monotone maps
    def exact_below_level_db(self) -> float:
        """The level under which greedy placement is exact on this map's table (inf: monotone)."""
        self._extend_table(self.length_m)
        return float(self._exact_below_prefix()[-1])

    def _exact_below_prefix(self) -> np.ndarray:
        """Exact-below level of the table's first j+1 points, for every filled j (P,)."""
        s, table, _ = self._table()
        size = self._table_points
        if len(self._exact_below) != size:
            self._exact_below = _prefix_first_drop(s[:size], table[:size, :size], MONOTONE_TOL_DB)
        return self._exact_below

    def _exact_below_upto(self, head_m: np.ndarray) -> np.ndarray:
        """Exact-below level of the map from the base to each head (K,): computed from the
        table points a problem with that head reads (up to the head's cell), so it does not
        depend on how far the table was filled for other problems."""
        s, _, step = self._table()
        self._extend_table(float(np.max(head_m, initial=0.0)))
        last = np.minimum(_grid_cell(np.asarray(head_m, dtype=float), step, len(s)) + 1,
                          self._table_points - 1)
        return self._exact_below_prefix()[last]

    def _dp_tables(self, n_max: int) -> tuple[np.ndarray, np.ndarray]:
        """f_k for k = 0..n_max (rows) over the table's filled points, and each f_k's argmin
        pointers. f_k(i) reads table entries between points up to i only, so the values at
        the first points do not depend on how far the table was filled."""
        size = self._table_points
        if len(self._dp_best) <= n_max or self._dp_best.shape[1] != size:
            _, table, _ = self._table()
            table = table[:size, :size]
            best = [np.full(size, np.inf)]
            best[0][0] = 0.0  # no relay: the chain ends at the base
            pointers: list[np.ndarray] = []
            # cost[i', i]: a relay at s_i after one at s_i' (i' <= i)
            later = np.triu(np.ones((size, size), dtype=bool))
            for _ in range(n_max):
                cost = np.where(later, np.maximum(best[-1][:, None], table), np.inf)
                pointers.append(np.argmin(cost, axis=0))
                best.append(cost[pointers[-1], np.arange(size)])
            self._dp_best = np.stack(best)
            self._dp_from = np.stack(pointers) if pointers else np.zeros((0, size), dtype=np.int64)
        return self._dp_best, self._dp_from

    def solve_dp(self, head_m, n_relays) -> tuple[np.ndarray, np.ndarray]:
        """Grid optimum: bottleneck (K,) in dB and relay positions (K, max n), base first.

        The exact minimum of the worst link over relays at table grid points in order
        from the base, the head's link on the exact radio model (module docstring: the
        error against any abscissae). The bottleneck returned is the exact model's worst
        link of that configuration.
        """
        head, count = self._problems(head_m, n_relays)
        self._extend_table(float(head.max(initial=0.0)))
        n_max = int(count.max(initial=0))
        best, pointers = self._dp_tables(n_max)
        s = self._table()[0][:self._table_points]
        to_head = self.link_db(s[None, :], head[:, None])  # (K, P)
        reachable = s[None, :] <= head[:, None] + POSITION_TOL_M
        total = np.where(reachable, np.maximum(best[count], to_head), np.inf)
        last = np.argmin(total, axis=1)
        positions = np.full((len(head), n_max), np.nan)
        index = last
        for k in range(n_max, 0, -1):
            active = k <= count
            positions[:, k - 1] = np.where(active, s[index], np.nan)
            index = np.where(active, pointers[k - 1][index], index)
        return self.chain_bottleneck_db(head, positions), positions

    def dp_error_bound_db(self, level_db: float) -> float:
        """``K * TABLE_GRID_M`` at a bottleneck level: how far the grid optimum may sit above
        the optimum over all abscissae (module docstring).

        Moving each relay to its nearest grid point moves each end of a link by at most half
        a step, so a link changes by at most one table step in one end's abscissa. Only links
        reading within JUMP_DB of the level can become the bottleneck that way; their largest
        table step is the bound. Steps over JUMP_DB (a wall corner grazed) are left out.
        """
        self._extend_table(self.length_m)
        _, table, _ = self._table()
        steps = np.abs(np.diff(table, axis=1))
        near = np.minimum(table[:, :-1], table[:, 1:]) >= level_db - JUMP_DB
        return float(np.where(near & (steps <= JUMP_DB), steps, 0.0).max(initial=0.0))

    def chain_bottleneck_db(self, head_m: np.ndarray, positions_m: np.ndarray) -> np.ndarray:
        """Exact worst link (K,) of chains base -> positions (K, n, NaN-padded) -> head."""
        k = len(head_m)
        chain = np.concatenate([np.zeros((k, 1)), positions_m, head_m[:, None]], axis=1)
        # NaN padding repeats the previous drone: a zero-length link reads 0 dB
        chain = np.fmax.accumulate(np.where(np.isnan(chain), -np.inf, chain), axis=1)
        links = self.link_db(chain[:, :-1], chain[:, 1:])
        return links.max(axis=1)

    # -------------------------------------------------------------- cached
    def bottleneck_db(self, head_m, n_relays) -> np.ndarray:
        """Oracle bottleneck at head abscissae and relay counts (broadcast), cached.

        Linear interpolation on the lazy head grid of spacing HEAD_GRID_M.
        """
        head, count = np.broadcast_arrays(np.asarray(head_m, dtype=float), np.asarray(n_relays))
        head = np.clip(head, 0.0, self.length_m)
        pos = head / HEAD_GRID_M
        lo_idx = np.floor(pos).astype(np.int64)
        frac = pos - lo_idx
        # the grid points around each head position, solved once per map and count
        n_grid = int(np.floor(self.length_m / HEAD_GRID_M)) + 2
        counts = np.unique(count)
        missing = []
        for n in counts.tolist():
            grid = self._grid.setdefault(n, np.full(n_grid, np.nan))
            needed = np.unique(np.concatenate([lo_idx[count == n], lo_idx[count == n] + 1]))
            missing.append((n, needed[np.isnan(grid[needed])]))
        todo_idx = np.concatenate([idx for _, idx in missing])
        if len(todo_idx):
            todo_n = np.concatenate([np.full(len(idx), n) for n, idx in missing])
            levels, _ = self.solve(np.minimum(todo_idx * HEAD_GRID_M, self.length_m), todo_n)
            for n in counts.tolist():
                self._grid[n][todo_idx[todo_n == n]] = levels[todo_n == n]
        out = np.empty(head.shape)
        for n in counts.tolist():
            sel = count == n
            grid = self._grid[n]
            lo_val, hi_val = grid[lo_idx[sel]], grid[lo_idx[sel] + 1]
            out[sel] = lo_val + frac[sel] * (hi_val - lo_val)
        return out

    def min_relays(self, head_m: float, s_min_db: float | None = None,
                   max_relays: int = MAX_RELAYS) -> int | None:
        """Fewest relays keeping the oracle bottleneck at or under s_min (None: more than max).

        Greedy placement at the level s_min itself: relays are added from the
        base until the last one reaches the head at that level.
        """
        s_min = self.params.rssi_takeoff_db if s_min_db is None else s_min_db
        head = np.array([min(max(float(head_m), 0.0), self.length_m)])
        self._extend_table(float(head[0]))
        if s_min >= self._exact_below_upto(head)[0]:
            # non-monotone at that level: the grid optimum of each count, fewest first
            for n in range(max_relays + 1):
                if self.solve_dp(head, n)[0][0] <= s_min:
                    return n
            return None
        level = np.array([s_min])
        last = np.zeros(1)
        for n in range(max_relays + 1):
            if self._approx_link(last, head)[0] <= s_min:
                return n
            last = self._reach_table(last, head, level)
        return None


def exact_below_db(tunnel: Tunnel, params: RadioParams, grid_m: float = MONOTONE_GRID_M,
                   tol_db: float = MONOTONE_TOL_DB) -> tuple[float, float, float]:
    """The level under which the oracle is exact on a map, from a grid check.

    Greedy placement at level ``L`` is optimal when, for every drone at ``a``,
    the abscissae it can link to at ``L`` form one interval around it: RSSI
    never comes back under ``L`` once it has exceeded it, moving the other end
    away (forward from ``a`` or backward from it). A drop of RSSI from a
    running maximum ``m`` down to ``r`` breaks that for levels in ``[r, m)``.
    Returns ``(level dB, a, b)``: the lowest such ``r`` and the link where it
    occurs, or ``(inf, nan, nan)`` when RSSI is monotone along the centerline.
    """
    oracle = oracle_for(tunnel, params)
    s = np.arange(0.0, tunnel.length_m + 1e-9, grid_m)
    i, j = np.triu_indices(len(s), k=1)
    rssi = np.full((len(s), len(s)), np.nan)
    rssi[i, j] = oracle.link_db(s[i], s[j])
    rssi[j, i] = rssi[i, j]
    return _first_drop(s, rssi, tol_db)


def _first_drop(s: np.ndarray, rssi: np.ndarray, tol_db: float) -> tuple[float, float, float]:
    """exact_below_db's scan of a table ``rssi`` (N, N) between grid abscissae ``s`` (N,)."""
    worst = (math.inf, math.nan, math.nan)
    for row in range(len(s)):
        for ahead, others in ((rssi[row, row + 1:], s[row + 1:]),
                              (rssi[row, :row][::-1], s[:row][::-1])):
            if len(ahead) == 0:
                continue
            drop = np.maximum.accumulate(ahead) - ahead
            bad = np.flatnonzero(drop > tol_db)
            if len(bad):
                k = bad[int(np.argmin(ahead[bad]))]
                if ahead[k] < worst[0]:
                    worst = (float(ahead[k]), float(s[row]), float(others[k]))
    return worst


def _prefix_first_drop(s: np.ndarray, rssi: np.ndarray, tol_db: float) -> np.ndarray:
    """_first_drop's level for every prefix of the grid (N,): entry j is the lowest level at
    which a link between points up to j stops growing with separation (inf: none)."""
    lowest_ending_at = np.full(len(s), np.inf)
    for row in range(len(s)):
        ahead = rssi[row, row + 1:]
        if len(ahead):
            bad = np.flatnonzero(np.maximum.accumulate(ahead) - ahead > tol_db)
            np.minimum.at(lowest_ending_at, row + 1 + bad, ahead[bad])
        behind = rssi[row, :row][::-1]
        if len(behind):
            bad = np.flatnonzero(np.maximum.accumulate(behind) - behind > tol_db)
            if len(bad):
                lowest_ending_at[row] = min(lowest_ending_at[row], float(behind[bad].min()))
    return np.minimum.accumulate(lowest_ending_at)


def _grid_cell(x_m: np.ndarray, step_m: float, n_points: int) -> np.ndarray:
    """Index of the table cell [s_i, s_i+1] holding each abscissa (clipped to the table)."""
    return np.clip(np.floor(x_m / step_m).astype(np.int64), 0, n_points - 2)


@njit(cache=True, error_model="numpy")
def _unit_clip(x: float) -> float:
    """x clipped to [0, 1] (NaN stays NaN, as np.clip)."""
    if x < 0.0:
        return 0.0
    if x > 1.0:
        return 1.0
    return x


@njit(cache=True, error_model="numpy")
def _reach_kernel(s, table, step, a_m, head_m, level_db, head_link_db):
    """MapOracle._reach_table per problem: walks the table row of ``a`` from the first grid
    point past ``a`` to the first point past the level or the last point before the head."""
    out = np.empty(len(a_m))
    n_points = len(s)
    for k in range(len(a_m)):
        a, head, level = a_m[k], head_m[k], level_db[k]
        i = min(max(int(np.floor(a / step)), 0), n_points - 2)
        w = (a - s[i]) / step
        j = 0
        while j < n_points and not s[j] > a:
            j += 1
        prev_s, prev_v = a, 0.0
        crossed, crossing = False, 0.0
        while j < n_points and s[j] < head:
            v = (1.0 - w) * table[i, j] + w * table[i + 1, j]
            if v > level:
                span = v - prev_v
                frac = _unit_clip((level - prev_v) / (span if span > 0 else 1.0))
                crossed, crossing = True, prev_s + frac * (s[j] - prev_s)
                break
            prev_s, prev_v = s[j], v
            j += 1
        if crossed:
            out[k] = crossing
        elif head_link_db[k] <= level:
            out[k] = head
        else:
            # prev_s, prev_v: the last grid point before the head (or a itself, 0 dB)
            span = head_link_db[k] - prev_v
            frac = _unit_clip((level - prev_v) / (span if span > 0 else 1.0))
            out[k] = prev_s + frac * (head - prev_s)
    return out


def _pad_columns(positions: np.ndarray, width: int) -> np.ndarray:
    """NaN-pad relay positions (K, n) to (K, width) columns."""
    out = np.full((len(positions), width), np.nan)
    out[:, :positions.shape[1]] = positions
    return out


# ------------------------------------------------------------------ per map
def _map_key(tunnel_json: dict, radio_json: dict) -> str:
    return json.dumps([tunnel_json, radio_json], sort_keys=True)


@lru_cache(maxsize=32)
def _oracle_from_key(key: str) -> MapOracle:
    tunnel_json, radio_json = json.loads(key)
    tunnel = Tunnel.from_centerline(tunnel_json["centerline"], tunnel_json["width_m"])
    radio = RadioParams(**radio_json)
    return MapOracle(tunnel, radio)


def oracle_for(tunnel: Tunnel, params: RadioParams) -> MapOracle:
    """The (process-wide cached) oracle of a map and radio preset."""
    return _oracle_from_key(_map_key(tunnel.to_json(), params.to_json()))


def trace_oracle(trace: Trace) -> MapOracle:
    """The oracle of the map and radio a trace was flown with (from its metadata)."""
    try:
        return _oracle_from_key(_map_key(trace.meta["tunnel"], trace.meta["radio"]))
    except KeyError as exc:
        raise ValueError(f"trace: metadata lacks {exc} (needed by the oracle)") from None


def oracle_bottleneck_series_db(trace: Trace) -> np.ndarray:
    """Oracle bottleneck at every step (T,): the head's abscissa, the relays in flight."""
    oracle = trace_oracle(trace)
    flying = np.sum(trace["status"] == FLYING, axis=1)
    return oracle.bottleneck_db(trace["position_m"][:, 0], flying)

