"""Episode metrics from a trace (docs/model.md#measures): one
implementation used by ``uchain simulate``, ``uchain eval`` and the
environment, so the same seed gives the same numbers through every path.

All signal measures use the true, noiseless link RSSI. The oracle keys come
from :mod:`uchain_marl.eval.oracle` (computed from the map and radio stored in
the trace's metadata); pass ``oracle=False`` to skip them (they are then null).

Definitions (beyond docs/model.md#measures, where it leaves a choice):

- ``unneeded_takeoffs`` (oracle): take-off decisions after which the relays
  already launched could have kept every link at or under s_min for the rest
  of the episode (the oracle bottleneck with that count, at the head's
  positions from the decision on, never exceeds s_min): the launch was not
  needed by the true signal, now or later. ``excess_relays`` is the final
  count's view: relays launched beyond the oracle's count for the final head
  position.
- ``noise_triggered_takeoffs`` (extension): take-off decisions taken while the
  true RSSI of the link the base reads was at or under s_min (the base acted
  on noise or on its estimate running ahead of the signal; such a launch may
  still be needed seconds later).
- convergence: the link spread (max - min over the chain's links), judged on
  its centred moving average over ``CONVERGENCE_WINDOW_S`` (see the constant
  for why; 0 judges every step), must stay under the tolerance until the end
  of the episode, and for at least ``CONVERGENCE_MIN_SETTLED_S``; the
  convergence time is the start of the settled stretch (see
  :func:`convergence_index`).
- ``position_std_m``: per relay flying at the end, the standard deviation of
  its abscissa after convergence, averaged over relays.
- ``settled_bottleneck_gap_db`` (extension): the gap averaged over the last
  ``SETTLED_WINDOW_S`` of the episode, where a chain that converged sits.
- ``placement_gap_db`` (extension, oracle): the gap of the chain's centred twin, every
  drone put on the centerline at its abscissa (the oracle's own assumption), averaged over
  the episode: what the relays' abscissae cost. ``bottleneck_gap_db - placement_gap_db`` is
  what their places off the centerline cost in 2-D flight (0 in centerline flight).
- ``direction_reversals_per_min`` (extension): sign changes of the relays'
  commanded speed after convergence, per relay and minute.
"""

from __future__ import annotations

import math

import numpy as np

from ..sim.common import BACK, FLYING, chain_neighbours
from ..trace import Trace, in_air, relays_flown
from .oracle import MapOracle, oracle_bottleneck_series_db, trace_oracle

METRIC_KEYS = (
    "scenario", "policy", "seed", "duration_s", "relays_launched", "oracle_relays",
    "excess_relays", "unneeded_takeoffs", "bottleneck_rssi_mean", "oracle_bottleneck_rssi_mean",
    "bottleneck_gap_db", "converged", "convergence_time_s", "position_std_m",
    "mean_speed_mps", "connected_fraction", "delivery_ratio",
)
#: keys beyond METRIC_KEYS, the contract (appended, so the contract's columns keep their order)
EXTRA_METRIC_KEYS = ("settled_bottleneck_gap_db", "direction_reversals_per_min",
                     "noise_triggered_takeoffs", "placement_gap_db")
#: bumped whenever a metric's definition changes (part of an evaluation's configuration)
METRICS_VERSION = 4
ALL_METRIC_KEYS = METRIC_KEYS + EXTRA_METRIC_KEYS
#: spread of the links under which the chain counts as converged, dB (docs/model.md#measures)
CONVERGENCE_TOLERANCE_DB = 3.0
#: the spread is judged on its moving average over this window, seconds. A
#: relay at equilibrium near a corner keeps moving by a few centimetres under
#: filtered noise, and past a corner RSSI changes by up to ~20 dB/m, so the
#: instantaneous spread of the true links flickers over 3 dB while the chain
#: is settled; 2 s (10 control steps) averages that flicker out while still
#: resolving the paper's convergence times (tens of seconds).
CONVERGENCE_WINDOW_S = 2.0
#: a chain counts as converged only if it stays so for at least this long before the
#: episode ends, seconds (a spread that first drops under the tolerance in the last
#: steps says nothing about convergence)
CONVERGENCE_MIN_SETTLED_S = 5.0
#: the window at the end of an episode over which the settled gap is averaged, seconds
SETTLED_WINDOW_S = 25.0
#: a commanded speed under this counts as hovering for direction reversals, m/s
REVERSAL_DEAD_BAND_MPS = 1e-3
SECONDS_PER_MINUTE = 60.0


def link_spread_db(link_true_db: np.ndarray) -> np.ndarray:
    """max - min of the chain's links at each step (T,)."""
    return np.nanmax(link_true_db, axis=1) - np.nanmin(link_true_db, axis=1)


def centred_average(values: np.ndarray, window: int) -> np.ndarray:
    """Moving average over ``window`` samples centred on each one (shorter at the ends)."""
    values = np.asarray(values, dtype=float)
    if window <= 1:
        return values
    csum = np.concatenate([[0.0], np.cumsum(values)])
    idx = np.arange(len(values))
    lo = np.maximum(idx - window // 2, 0)
    hi = np.minimum(idx + (window - window // 2), len(values))
    return (csum[hi] - csum[lo]) / (hi - lo)


def convergence_index(spread_db: np.ndarray, start: int, tolerance_db: float,
                      judged_db: np.ndarray | None = None) -> int | None:
    """First step index >= start from which the chain stays converged (None: never).

    ``judged_db`` (default: the spread itself) must stay under the tolerance
    until the end; the index is then moved back to the start of the run of
    steps whose instantaneous spread is already under it, so that a chain that
    settles cleanly at step k converges at k whatever the averaging.
    """
    judged = spread_db if judged_db is None else judged_db
    above = np.flatnonzero(judged[start:] >= tolerance_db)
    index = start if len(above) == 0 else start + int(above[-1]) + 1
    while index > start and spread_db[index - 1] < tolerance_db:
        index -= 1
    return index if index < len(spread_db) else None


def evaluation_start_index(trace: Trace) -> int:
    """Index from which convergence is counted: 0 (static) or the head's stop."""
    head = trace.meta.get("head", {})
    if head.get("mode") == "explore":
        t = trace["time_s"]
        return int(np.searchsorted(t, float(head.get("travel_s", 0.0)) - 1e-9))
    return 0


def judged_spread_db(trace: Trace, window_s: float = CONVERGENCE_WINDOW_S) -> np.ndarray:
    """The link spread convergence is judged on: its centred moving average (T,).

    The average restarts when the chain's membership changes (a relay joins),
    so a new link's transient is never averaged with the chain before it.
    """
    t = trace["time_s"]
    spread = link_spread_db(trace["link_true_db"])
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 1.0
    window = max(int(round(window_s / dt)), 1)
    members = ~np.isnan(trace["link_true_db"])
    change = np.concatenate([[0], np.flatnonzero(np.any(members[1:] != members[:-1], axis=1)) + 1,
                             [len(t)]])
    out = np.empty(len(t))
    for lo, hi in zip(change[:-1], change[1:], strict=True):
        out[lo:hi] = centred_average(spread[lo:hi], window)
    return out


def centred_links_db(trace: Trace, map_oracle: MapOracle) -> np.ndarray:
    """The chain's links (T, R + 1, laid out as ``link_true_db``) with every drone on the
    centerline at its abscissa: the links the oracle's placements are judged on."""
    pos = trace["position_m"]
    back = chain_neighbours(trace["status"])[:, :-1, BACK]
    front = np.broadcast_to(np.arange(back.shape[1]), back.shape)
    links = map_oracle.link_db(np.take_along_axis(pos, front, 1), np.take_along_axis(pos, back, 1))
    return np.where(np.isnan(trace["link_true_db"]), np.nan, links)


def takeoff_decision_rows(status: np.ndarray) -> np.ndarray:
    """Step indices at which the base decided a take-off (a relay left the ground)."""
    rows = []
    for r in range(status.shape[1]):
        left = np.flatnonzero(in_air(status[:, r]))
        if len(left) and left[0] > 0:  # relays flying from t = 0 (random starts) never took off
            rows.append(int(left[0]))
    return np.asarray(sorted(rows), dtype=np.int64)


def base_link_true_db(link_true_db: np.ndarray) -> np.ndarray:
    """True RSSI of the link the base reads (its airborne neighbour's back link), (T,)."""
    members = ~np.isnan(link_true_db)
    last = link_true_db.shape[1] - 1 - np.argmax(members[:, ::-1], axis=1)
    return link_true_db[np.arange(len(link_true_db)), last]


def settled_index(trace: Trace, tolerance_db: float = CONVERGENCE_TOLERANCE_DB,
                  window_s: float = CONVERGENCE_WINDOW_S) -> int | None:
    """Step index from which the chain counts as converged (None: it does not): the
    convergence rule of the module docstring, settled for CONVERGENCE_MIN_SETTLED_S."""
    t = trace["time_s"]
    conv = convergence_index(link_spread_db(trace["link_true_db"]), evaluation_start_index(trace),
                             tolerance_db, judged_spread_db(trace, window_s))
    if conv is not None and t[-1] - t[conv] < CONVERGENCE_MIN_SETTLED_S:
        return None
    return conv


def convergence_time_s(trace: Trace, tolerance_db: float = CONVERGENCE_TOLERANCE_DB,
                       window_s: float = CONVERGENCE_WINDOW_S) -> float | None:
    """The ``convergence_time_s`` metric alone: from the evaluation start to
    :func:`settled_index`, seconds (None: never converged)."""
    conv = settled_index(trace, tolerance_db, window_s)
    t = trace["time_s"]
    return None if conv is None else float(t[conv] - t[evaluation_start_index(trace)])


def compute_metrics(
    trace: Trace,
    oracle: bool = True,
    tolerance_db: float = CONVERGENCE_TOLERANCE_DB,
    window_s: float = CONVERGENCE_WINDOW_S,
    oracle_series_db: np.ndarray | None = None,
) -> dict:
    """The METRIC_KEYS (then EXTRA_METRIC_KEYS) for one episode.

    ``oracle``: fill the oracle keys from the map and radio in the trace's
    metadata (False leaves them null); ``oracle_series_db`` is the trace's
    :func:`~uchain_marl.eval.oracle.oracle_bottleneck_series_db` when the
    caller has it already.
    """
    t = trace["time_s"]
    links = trace["link_true_db"]
    status = trace["status"]
    pos = trace["position_m"]
    radio = trace.meta.get("radio", {})
    bottleneck = np.nanmax(links, axis=1)
    start = evaluation_start_index(trace)
    conv = settled_index(trace, tolerance_db, window_s)
    converged = conv is not None
    flying_final = status[-1] == FLYING
    position_std = mean_speed = reversals = None
    if converged and flying_final.any():
        window = pos[conv:, 1:-1][:, flying_final]
        if len(window) > 1:
            position_std = float(np.mean(np.std(window, axis=0)))
            speeds = np.abs(np.diff(window, axis=0)) / np.diff(t[conv:])[:, None]
            mean_speed = float(np.mean(speeds))
            cmd = trace["relay_command_mps"][conv:][:, flying_final]
            sign = np.sign(np.where(np.abs(cmd) > REVERSAL_DEAD_BAND_MPS, cmd, 0.0))
            flips = _sign_flips(sign)
            minutes = (t[-1] - t[conv]) / SECONDS_PER_MINUTE
            reversals = float(np.mean(flips) / minutes) if minutes > 0 else None
    decisions = takeoff_decision_rows(status)
    base_true = base_link_true_db(links)
    s_min = radio.get("rssi_takeoff_db")
    noise_triggered = None
    if s_min is not None:
        # the base decided on the estimate it had after the previous step
        noise_triggered = int(np.sum(base_true[decisions - 1] <= s_min))
    out = {
        "scenario": trace.meta.get("scenario"),
        "policy": trace.meta.get("policy"),
        "seed": trace.meta.get("seed"),
        "duration_s": float(t[-1] - t[0]),
        "relays_launched": int(np.sum(relays_flown(status))),
        "noise_triggered_takeoffs": noise_triggered,
        "bottleneck_rssi_mean": float(np.mean(bottleneck)),
        "converged": bool(converged),
        "convergence_time_s": float(t[conv] - t[start]) if converged else None,
        "position_std_m": position_std,
        "mean_speed_mps": mean_speed,
        "connected_fraction": float(np.mean(trace["connected"])),
        "delivery_ratio": float(np.mean(trace["delivered"])),
        "direction_reversals_per_min": reversals,
    }
    if oracle:
        out.update(trace_oracle_metrics(trace, oracle_series_db))
    return {k: _clean(out.get(k)) for k in ALL_METRIC_KEYS}


def trace_oracle_metrics(trace: Trace, series_db: np.ndarray | None = None) -> dict:
    """The oracle keys of METRIC_KEYS for one trace; ``series_db`` is the trace's
    :func:`~uchain_marl.eval.oracle.oracle_bottleneck_series_db` when the caller has it already."""
    if series_db is None:
        series_db = oracle_bottleneck_series_db(trace)
    return oracle_metrics(trace, trace_oracle(trace), series_db)


def oracle_metrics(trace: Trace, map_oracle: MapOracle, oracle_series_db: np.ndarray) -> dict:
    """Oracle keys from the per-step oracle bottleneck (T,) and the map's oracle."""
    t = trace["time_s"]
    links = trace["link_true_db"]
    gap = np.nanmax(links, axis=1) - oracle_series_db
    placement_gap = np.nanmax(centred_links_db(trace, map_oracle), axis=1) - oracle_series_db
    settled = t >= t[-1] - SETTLED_WINDOW_S
    oracle_relays = map_oracle.min_relays(float(trace["position_m"][-1, 0]))
    status = trace["status"]
    launched = int(np.sum(relays_flown(status)))
    s_min = map_oracle.params.rssi_takeoff_db
    head = trace["position_m"][:, 0]
    unneeded = 0
    for row in takeoff_decision_rows(status):
        before = int(np.sum(in_air(status[row - 1])))
        worst_after = map_oracle.bottleneck_db(head[row:], np.full(len(head) - row, before)).max()
        unneeded += bool(worst_after <= s_min)
    return {
        "oracle_relays": oracle_relays,
        "excess_relays": None if oracle_relays is None else launched - oracle_relays,
        "unneeded_takeoffs": unneeded,
        "oracle_bottleneck_rssi_mean": float(np.mean(oracle_series_db)),
        "bottleneck_gap_db": float(np.mean(gap)),
        "settled_bottleneck_gap_db": float(np.mean(gap[settled])),
        "placement_gap_db": float(np.mean(placement_gap)),
    }


def _sign_flips(sign: np.ndarray) -> np.ndarray:
    """Per column, how often a non-zero sign differs from the previous non-zero sign."""
    flips = np.zeros(sign.shape[1])
    for c in range(sign.shape[1]):
        nonzero = sign[:, c][sign[:, c] != 0]
        flips[c] = np.sum(nonzero[1:] != nonzero[:-1])
    return flips


def _clean(value):
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value
