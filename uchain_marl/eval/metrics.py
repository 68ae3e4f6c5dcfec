"""Episode metrics from a trace (SPEC section 4, DESIGN section 4): one
implementation used by ``uchain simulate``, ``uchain eval`` and the
environment, so the same seed gives the same numbers through every path.

All signal measures use the true, noiseless link RSSI. Keys that need the
oracle are filled by :func:`compute_metrics` when an oracle is given, else null.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from ..trace import Trace

METRIC_KEYS = (
    "scenario", "policy", "seed", "duration_s", "relays_launched", "oracle_relays",
    "excess_relays", "unneeded_takeoffs", "bottleneck_rssi_mean", "oracle_bottleneck_rssi_mean",
    "bottleneck_gap_db", "converged", "convergence_time_s", "position_std_m",
    "mean_speed_mps", "connected_fraction", "delivery_ratio",
)
#: spread of the links under which the chain counts as converged, dB
CONVERGENCE_TOLERANCE_DB = 3.0
FLYING = 2


def link_spread_db(link_true_db: np.ndarray) -> np.ndarray:
    """max - min of the chain's links at each step (T,)."""
    return np.nanmax(link_true_db, axis=1) - np.nanmin(link_true_db, axis=1)


def convergence_index(spread_db: np.ndarray, start: int, tolerance_db: float) -> int | None:
    """First step index >= start after which the spread stays under tolerance."""
    above = np.flatnonzero(spread_db[start:] >= tolerance_db)
    if len(above) == 0:
        return start
    last_bad = start + int(above[-1])
    return last_bad + 1 if last_bad + 1 < len(spread_db) else None


def evaluation_start_index(trace: Trace) -> int:
    """Index from which convergence is counted: 0 (static) or the head's stop."""
    head = trace.meta.get("head", {})
    if head.get("mode") == "explore":
        t = trace["time_s"]
        return int(np.searchsorted(t, float(head.get("travel_s", 0.0)) - 1e-9))
    return 0


def compute_metrics(
    trace: Trace,
    oracle: Callable[[Trace], dict] | None = None,
    tolerance_db: float = CONVERGENCE_TOLERANCE_DB,
) -> dict:
    """The DESIGN.md section 4 keys for one episode (null where undefined)."""
    t = trace["time_s"]
    links = trace["link_true_db"]
    status = trace["status"]
    pos = trace["position_m"]
    bottleneck = np.nanmax(links, axis=1)
    spread = link_spread_db(links)
    start = evaluation_start_index(trace)
    # convergence is judged with the chain's final membership
    final_members = ~np.isnan(links[-1])
    conv = convergence_index(spread, start, tolerance_db)
    converged = conv is not None
    flying_final = status[-1] == FLYING
    position_std = None
    mean_speed = None
    if converged and flying_final.any():
        window = pos[conv:, 1:-1][:, flying_final]
        if len(window) > 1:
            position_std = float(np.mean(np.std(window, axis=0)))
            speeds = np.abs(np.diff(window, axis=0)) / np.diff(t[conv:])[:, None]
            mean_speed = float(np.mean(speeds))
    out = {
        "scenario": trace.meta.get("scenario"),
        "policy": trace.meta.get("policy"),
        "seed": trace.meta.get("seed"),
        "duration_s": float(t[-1] - t[0]),
        "relays_launched": int(np.sum(np.any(status >= FLYING, axis=0))),
        "oracle_relays": None,
        "excess_relays": None,
        "unneeded_takeoffs": None,
        "bottleneck_rssi_mean": float(np.mean(bottleneck)),
        "oracle_bottleneck_rssi_mean": None,
        "bottleneck_gap_db": None,
        "converged": bool(converged and final_members.sum() >= 1),
        "convergence_time_s": float(t[conv] - t[start]) if converged else None,
        "position_std_m": position_std,
        "mean_speed_mps": mean_speed,
        "connected_fraction": float(np.mean(trace["connected"])),
        "delivery_ratio": float(np.mean(trace["delivered"])),
    }
    if oracle is not None:
        out.update(oracle(trace))
    return {k: _clean(out.get(k)) for k in METRIC_KEYS}


def _clean(value):
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, np.generic):
        return value.item()
    return value
