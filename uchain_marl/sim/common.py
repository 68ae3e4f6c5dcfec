"""What the numpy core (sim/core.py) and the numba fast path (sim/fastpath.py) share.

Drone status codes, link sides, the chain's neighbours, ToF directions, the ids of the counter-based
random streams, the clearances and tolerances of a step, and the step's result.
Both steppers import them from here, so neither depends on the other and the
two stay bit-identical by construction.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: drone status codes (``ChainSim.status``)
GROUND, ARMING, FLYING, GONE = 0, 1, 2, 3
#: link sides of a chain member: the link towards the head (front) or the base (back)
FRONT, BACK = 0, 1
#: ToF sensor directions relative to the body x axis: NW, NE, SW, SE
TOF_ANGLES_RAD = np.deg2rad([45.0, -45.0, 135.0, -135.0])
NW, NE, SW, SE = 0, 1, 2, 3
#: the ToF directions' cosines and sines in the body frame
TOF_COS, TOF_SIN = np.cos(TOF_ANGLES_RAD), np.sin(TOF_ANGLES_RAD)

# counter-based random streams (see rng.py); one id per use keeps them independent
STREAM_MEAS_NOISE, STREAM_MEAS_LOSS, STREAM_FLOW, STREAM_TOF, STREAM_FADING = 1, 2, 3, 4, 5
#: ToF draws are counted per physics sub-step: step * MAX_SUBSTEPS + sub-step
MAX_SUBSTEPS = 1024
#: keep the head and random starts this far from the tunnel's ends, metres
END_CLEARANCE_M = 0.5
#: an arming timer within this of zero has run out (it sums control periods), seconds
ARM_TIMER_SLACK_S = 1e-9
#: floor of a wall's squared length in the wall slide (padding edges are never degenerate), m^2
MIN_WALL_LENGTH2_M2 = 1e-12
#: floor of the larger ToF reading when a wall's two readings are compared, metres
MIN_TOF_READING_M = 1e-6


@dataclass
class StepResult:
    """What one step produced (arrays over the batch)."""

    #: true noiseless RSSI of each member's back link, (B, R + 1); NaN if not a member
    link_true_db: np.ndarray
    #: worst true link of the chain, (B,)
    bottleneck_db: np.ndarray
    #: every link below the lost threshold, (B,)
    connected: np.ndarray
    #: relays that joined the chain this step, (B, R)
    joined: np.ndarray


def tof_directions(cos_yaw: np.ndarray, sin_yaw: np.ndarray) -> np.ndarray:
    """The four ToF rays' unit directions in the world frame, (..., 4, 2), from the heading's
    cosine and sine: the body-frame directions rotated by the heading. A rotation, not the
    sine and cosine of heading + angle: the heading's pair is computed for the motion anyway,
    so the rays cost four multiplications each instead of two more C library calls (the fast
    path's kernels do the same operations on scalars)."""
    c, s = np.asarray(cos_yaw)[..., None], np.asarray(sin_yaw)[..., None]
    return np.stack([c * TOF_COS - s * TOF_SIN, s * TOF_COS + c * TOF_SIN], axis=-1)


def chain_neighbours(status: np.ndarray) -> np.ndarray:
    """Front and back neighbour slot of every slot, (..., R + 2, 2), from the relays' status
    (..., R): slots are head 0, relays 1..R, base R + 1, and the members are the head, the
    flying relays and the base. Works on a batch's status (B, R) and on a trace's (T, R)."""
    lead = status.shape[:-1]
    n = status.shape[-1] + 2
    member = np.ones(lead + (n,), dtype=bool)
    member[..., 1:-1] = status == FLYING
    ar = np.arange(n)
    front = np.maximum.accumulate(np.where(member, ar, -1), axis=-1)
    front = np.concatenate([np.zeros(lead + (1,), dtype=np.int64), front[..., :-1]], -1)
    back = np.flip(np.minimum.accumulate(np.flip(np.where(member, ar, n), -1), axis=-1), -1)
    back = np.concatenate([back[..., 1:], np.full(lead + (1,), n - 1)], -1)
    return np.stack([front, back], axis=-1).astype(np.int64)
