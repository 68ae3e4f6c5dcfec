"""The onboard safety rules every drone runs on its own estimates (paper 4.3, firmware).

Pure functions of what a drone knows (its two Kalman estimates, whether they
are initialised, and how long each side has not been heard), shared by the
simulation core, the deploy reference step and the exported C code. Arrays
carry the sides on the last axis: ``[..., 0]`` front, ``[..., 1]`` back.

Priority, highest first:

1. lost back link (not heard for ``link_timeout_s`` or estimate above
   ``rssi_lost_db``): roll back toward the base at ``rollback_speed_mps``;
2. the head only, backing off: back toward the base at ``rollback_speed_mps`` when its
   back estimate is within ``head_stop_margin_db`` of lost, or its back link has been
   silent for ``head_silence_s`` (a packet that would read above lost never arrives, so
   silence is the first sign of a link past a corner);
3. the head only, waiting for the chain: no advance without a back estimate, nor while
   the base can still launch a relay and the back estimate is more than
   ``head_wait_margin_db`` above the take-off threshold ``rssi_takeoff_db`` (the chain
   is still to grow, and a link through a corner's rock can pass lost within a few
   centimetres; the margin lets the balanced chain carry the base's link past the
   threshold, so that the launch comes);
4. lost front link: hover;
5. too close (an estimate below ``rssi_too_close_db``): at least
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
    relays_left: np.ndarray,
) -> np.ndarray:
    """Commanded forward speeds (...,) after the safety rules.

    ``relays_left`` (broadcast like ``is_head``): the base still has a relay to launch
    (on the ground or arming); only the head reads it.
    """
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
    back_db, back_init = est_db[..., BACK], init[..., BACK]
    wait = ~back_init | (relays_left & (back_db > prm.rssi_takeoff_db + prm.head_wait_margin_db))
    out = np.where(is_head & wait, np.minimum(out, 0.0), out)
    silent = unheard_s[..., BACK] >= prm.head_silence_s - TIMER_SLACK_S
    near_lost = back_init & (back_db > prm.rssi_lost_db - prm.head_stop_margin_db)
    back_off = (is_head & (near_lost | silent)) | lost[..., BACK]
    return np.where(back_off, -prm.rollback_speed_mps, out)
