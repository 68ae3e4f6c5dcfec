"""The onboard safety rules every drone runs on its own estimates (paper 4.3, firmware).

Pure functions of what a drone knows (its two Kalman estimates, whether they
are initialised, and how long each side has not been heard), shared by the
simulation core, the deploy reference step and the exported C code. Arrays
carry the sides on the last axis: ``[..., 0]`` front, ``[..., 1]`` back.

Priority, highest first:

1. lost back link (not heard for ``link_timeout_s`` or estimate above
   ``rssi_lost_db``): roll back toward the base at ``rollback_speed_mps``;
2. the head only: stop advancing when its back estimate is within
   ``head_stop_margin_db`` of lost (the head override);
3. lost front link: hover;
4. too close (an estimate below ``rssi_too_close_db``): at least
   ``push_speed_mps`` away from that neighbour (nothing if both are too close).
   The head ignores this rule: it follows its script.
"""

from __future__ import annotations

import numpy as np

from .radio import RadioParams

FRONT, BACK = 0, 1
#: slack on the silence timer: it sums control periods in floating point, and ten
#: periods of 0.1 s add up to just under 1.0 s
TIMER_SLACK_S = 1e-9


def lost_flags(
    params: RadioParams, est_db: np.ndarray, init: np.ndarray, unheard_s: np.ndarray
) -> np.ndarray:
    """(..., 2) bool: the side counts as lost."""
    timed_out = unheard_s >= params.link_timeout_s - TIMER_SLACK_S
    return timed_out | (init & (est_db > params.rssi_lost_db))


def onboard_rules(
    params: RadioParams,
    cmd_mps: np.ndarray,
    est_db: np.ndarray,
    init: np.ndarray,
    unheard_s: np.ndarray,
    is_head: np.ndarray,
) -> np.ndarray:
    """Commanded forward speeds (...,) after the safety rules."""
    prm = params
    lost = lost_flags(prm, est_db, init, unheard_s)
    close = init & (est_db < prm.rssi_too_close_db) & ~is_head[..., None]
    out = np.asarray(cmd_mps, dtype=float).copy()
    only_back = close[..., BACK] & ~close[..., FRONT]
    only_front = close[..., FRONT] & ~close[..., BACK]
    out = np.where(only_back, np.maximum(out, prm.push_speed_mps), out)
    out = np.where(only_front, np.minimum(out, -prm.push_speed_mps), out)
    out = np.where(close[..., FRONT] & close[..., BACK], 0.0, out)
    out = np.where(lost[..., FRONT] & ~is_head, 0.0, out)
    near_lost = is_head & init[..., BACK] & (est_db[..., BACK] > prm.rssi_lost_db - prm.head_stop_margin_db)
    out = np.where(near_lost, np.minimum(out, 0.0), out)
    return np.where(lost[..., BACK], -prm.rollback_speed_mps, out)
