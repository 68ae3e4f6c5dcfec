"""Numba fast path of :class:`~uchain_marl.sim.core.ChainSim`: a few compiled calls per control step.

``ChainSim(..., backend="auto" | "numpy" | "numba")`` picks it. The numpy code in
core.py stays the reference (and the fallback when numba is missing or the radio
uses an extension the kernels do not implement, see :func:`ineligible_reason`);
these kernels redo, per environment and per slot, the arithmetic of the reference
in the same order, for both dynamics modes:

* the head command (script, external speed, fault override, end clearances), the
  onboard rules (rules.py), the static-head hold;
* the physics sub-steps: along the centerline, or in 2-D with the ToF centering,
  the wall slide, the projection on the centerline and the four ToF ray casts;
* take-off (arming timers, joining, the base's launch rule);
* optic flow, and the radio pass: chain neighbours, true link RSSI (the
  crossing-parity obstruction of tunnel.py with the rock length summed in numpy's
  pairwise order), noise and packet loss from the counter-based streams of rng.py
  (the same splitmix64 words), the two Kalman filter banks;
* the relay observation (observation.py's layout).

The fault injector keeps running in Python before each step: it only writes
arrays the kernels read (status, blackouts, sensor flags, loss, speed limits).

Floating point: the result is bit-identical to the reference: the same IEEE
operation in the same order. The logarithms (the RSSI's log10, Box-Muller's log) are
rng.ln and rng.log10, fdlibm's algorithm from additions, multiplications and one
division, which the kernels log10_into, normals_into and tof_normals run on SIMD lanes
around the advance and radio kernels (numpy's own float64 log10 and log1p are the C
library's scalar routines on AVX2 machines, 12-18 ns per element, and SVML on AVX-512
ones, which round differently). The Box-Muller cosine
is rng.cos_2pi, a polynomial of additions and multiplications (the C library's
scalar cos cost about a fifth of a step). ``sin`` and ``cos`` of the 2-D headings are
the C library's, which is what numpy's float64 sin/cos compute on x86-64
(tests/sim/test_fastpath.py would show a machine where they do not); the ToF rays'
directions are that pair rotated (common.tof_directions), four multiplications a ray.
The link pass tests the polygon edges (as padded columns, edge_columns) without
branches: against a whole block of links when all environments share one tunnel
(_block_crossings, links on SIMD lanes), one link at a time over its tunnel's columns
when each has its own (_crossings_and_inside, edges on the lanes). The normal draws'
uniforms and their streams' words are drawn per block of environments along rows
(_block_draws). Batches of SPECIALIZE_MIN_BATCH environments and more step with
kernels compiled for their slot count (slot_tuple): a compilation per slot count,
for about 10 % less time a centerline step (2-D steps did not change measurably).
"""

from __future__ import annotations

import copy
import math
import operator
import os

import numba
import numpy as np
from numba import njit, prange

from . import rng as crng
from .common import (
    ARM_TIMER_SLACK_S,
    ARMING,
    BACK,
    END_CLEARANCE_M,
    FLYING,
    FRONT,
    GROUND,
    MAX_SUBSTEPS,
    MIN_TOF_READING_M,
    MIN_WALL_LENGTH2_M2,
    NE,
    NW,
    SE,
    STREAM_FADING,
    STREAM_FLOW,
    STREAM_MEAS_LOSS,
    STREAM_MEAS_NOISE,
    STREAM_TOF,
    SW,
    TOF_COS,
    TOF_SIN,
    StepResult,
)
from .observation import (
    OBS_HIGH,
    OBS_INDEX,
    OBS_LOW,
    OBS_SIZE,
    RSSI_CENTER_DB,
    RSSI_SCALE_DB,
    VAR_SCALE_DB2,
    sway_weights,
)
from .radio import RadioParams, fading_weights
from .rules import TIMER_SLACK_S
from .scenario import HeadScript
from .tunnel import INSIDE_RAY_DIRECTION, INSIDE_RAY_LENGTH_M, RAY_PARALLEL_EPS

#: batches at least this large step their environments on numba's thread pool, when
#: more than one thread is asked for
PARALLEL_MIN_BATCH = 256
#: environments per task of the parallel kernels (each task unpacks the state once)
PARALLEL_CHUNK = 64
#: environment variable: threads of the fast path (default 1; a busy machine's cores make
#: a parallel loop wait for its slowest thread)
THREADS_ENV = "UCHAIN_SIM_THREADS"
#: batches at least this large get kernels compiled for their slot count (slot_tuple)
SPECIALIZE_MIN_BATCH = 256
#: environment variable: "auto" (the default: from SPECIALIZE_MIN_BATCH environments on),
#: "1" (always) or "0" (never) compile the kernels for the slot count
SPECIALIZE_ENV = "UCHAIN_SIM_SPECIALIZE"

# numpy's error model: a float division follows IEEE (inf, nan) as in the numpy
# reference, without the checks that would raise ZeroDivisionError
kernel = njit(cache=True, error_model="numpy")
#: small helpers, inlined into the kernels by numba
inline_kernel = njit(cache=True, inline="always", error_model="numpy")
parallel_kernel = njit(cache=True, parallel=True, error_model="numpy")
#: kernels that allocate nothing, compiled without numba's runtime (``_nrt=False``, numba's
#: own switch for it): with the runtime, every array handed to an inlined helper is
#: reference-counted by an atomic call, about 280 calls in the advance kernel alone
#: (their callees inherit the switch, so their scratch comes from the caller)
nrt_free_kernel = njit(cache=True, error_model="numpy", _nrt=False)

# ------------------------------------------------------------------ parameters
#: indices into the parameter vector the kernels read (derived values computed in
#: Python with the reference's expressions, so they round the same way)
(P_DT, P_SUB_DT, P_MAX_DV, P_MAX_SPEED, P_LOST, P_TOO_CLOSE, P_TAKEOFF, P_TIMEOUT, P_HEAD_STOP,
 P_HEAD_SILENCE, P_HEAD_WAIT, P_PUSH, P_ROLLBACK, P_JOIN_M, P_COOLDOWN, P_DELAY, P_FLOW_NOISE, P_D0,
 P_ALPHA_LOS, P_ALPHA_MAX, P_ALPHA_PER_WALL, P_ALPHA_PER_ROCK, P_KALMAN_A, P_KALMAN_Q, P_KALMAN_SLOW_Q,
 P_KALMAN_R, P_KALMAN_P0, P_HEAD_SPEED, P_HEAD_TRAVEL, P_SETTLE_BAND, P_SETTLE_SCALE,
 # 2-D dynamics
 P_MAX_LATERAL, P_CT, P_CR, P_WALL_FOLLOW, P_WALL_RATIO, P_WALL_PUSH_M, P_WALL_PUSH_SPEED, P_MAX_YAW_RATE,
 P_TOF_RANGE, P_TOF_NOISE,
 # the sway average (observation.sway_weights)
 P_SWAY_KEEP, P_SWAY_GAIN,
 # multiwall shadowing
 P_WALL_LOSS,
 # the time-correlated fading (radio.fading_weights)
 P_FADING_SD, P_FADING_KEEP, P_FADING_INNOVATION, P_SIZE) = range(48)
HEAD_STATIC, HEAD_EXPLORE, HEAD_BACK_AND_FORTH = 0, 1, 2
#: the radio's shadowing modes (RadioParams.shadowing), as the kernels' switch
SHADOW_CONTINUOUS, SHADOW_WALLS, SHADOW_MULTIWALL = 0, 1, 2
_SHADOW_MODES = {"continuous": SHADOW_CONTINUOUS, "walls": SHADOW_WALLS, "multiwall": SHADOW_MULTIWALL}
_HEAD_MODES = {"static": HEAD_STATIC, "explore": HEAD_EXPLORE, "back_and_forth": HEAD_BACK_AND_FORTH}

# random streams: the constants of rng.py (numba freezes module globals as constants)
_GOLDEN = crng._GOLDEN
_MIX1 = crng._MIX1
_MIX2 = crng._MIX2
_STEP_MUL = crng._STEP_MUL
_STREAM_MUL = crng._STREAM_MUL
_INV_2_53 = crng._INV_2_53
_NORMAL_BASE = crng._NORMAL_STREAM_BASE
(_C0, _C1, _C2, _C3, _C4, _C5, _C6, _C7, _C8) = crng.COS_2PI_COEFFS
(_S0, _S1, _S2, _S3, _S4, _S5, _S6, _S7, _S8) = crng.SIN_2PI_COEFFS
(_LG1, _LG2, _LG3, _LG4, _LG5, _LG6, _LG7) = crng.LN_COEFFS
_LN2_HI, _LN2_LO, _SQRT_HALF = crng.LN2_HI, crng.LN2_LO, crng.SQRT_HALF
_INV_LN10, _LOG10_2_HI, _LOG10_2_LO = crng.INV_LN10, crng.LOG10_2_HI, crng.LOG10_2_LO
#: a float64's fraction bits, and the exponent field of [0.5, 1)
_FRACTION_BITS = np.uint64(0x000FFFFFFFFFFFFF)
_HALF_EXPONENT_BITS = np.uint64(1022 << 52)
#: the ToF rays' body-frame directions (common.tof_directions, ChainSim._centering)
_TOF_COS, _TOF_SIN = TOF_COS, TOF_SIN
#: the far end of TunnelBatch.inside's parity ray, relative to the point, metres
_INSIDE_RAY_X_M = INSIDE_RAY_DIRECTION[0] * INSIDE_RAY_LENGTH_M
_INSIDE_RAY_Y_M = INSIDE_RAY_DIRECTION[1] * INSIDE_RAY_LENGTH_M


def ineligible_reason(params: RadioParams) -> str | None:
    """Why the kernels cannot step this radio configuration, or None when they can."""
    for name in ("breakpoint_m", "corner_loss_db", "antenna_loss_db"):
        if getattr(params, name) > 0:
            return f"radio.{name} > 0 (an extension the fast path does not implement)"
    return None


def param_vector(params: RadioParams, head: HeadScript) -> np.ndarray:
    """The float parameters of the kernels, in P_* order."""
    prm = params
    sub_dt = prm.control_dt_s / prm.physics_substeps
    vec = np.zeros(P_SIZE)
    vec[P_DT] = prm.control_dt_s
    vec[P_SUB_DT] = sub_dt
    vec[P_MAX_DV] = prm.max_accel_mps2 * sub_dt
    vec[P_MAX_SPEED] = prm.max_speed_mps
    vec[P_LOST] = prm.rssi_lost_db
    vec[P_TOO_CLOSE] = prm.rssi_too_close_db
    vec[P_TAKEOFF] = prm.rssi_takeoff_db
    vec[P_TIMEOUT] = prm.link_timeout_s - TIMER_SLACK_S
    vec[P_HEAD_STOP] = prm.rssi_lost_db - prm.head_stop_margin_db
    vec[P_HEAD_SILENCE] = prm.head_silence_s - TIMER_SLACK_S
    vec[P_HEAD_WAIT] = prm.rssi_takeoff_db + prm.head_wait_margin_db
    vec[P_PUSH] = prm.push_speed_mps
    vec[P_ROLLBACK] = prm.rollback_speed_mps
    vec[P_JOIN_M] = prm.takeoff_join_m
    vec[P_COOLDOWN] = prm.takeoff_cooldown_s
    vec[P_DELAY] = prm.takeoff_delay_s
    vec[P_FLOW_NOISE] = prm.flow_noise_mps
    vec[P_D0] = prm.d0_m
    vec[P_ALPHA_LOS] = prm.alpha_los
    vec[P_ALPHA_MAX] = prm.alpha_max
    vec[P_ALPHA_PER_WALL] = prm.alpha_per_wall
    vec[P_ALPHA_PER_ROCK] = prm.alpha_per_rock_m
    vec[P_WALL_LOSS] = prm.wall_loss_db
    vec[P_KALMAN_A] = prm.kalman_a_db_per_m
    vec[P_KALMAN_Q] = prm.kalman_q_db2
    vec[P_KALMAN_SLOW_Q] = prm.kalman_slow_q_db2
    vec[P_KALMAN_R] = prm.kalman_r_db2
    vec[P_KALMAN_P0] = prm.kalman_p0_db2
    vec[P_SETTLE_BAND] = prm.settle_band_db
    vec[P_SETTLE_SCALE] = prm.settle_time_scale_s
    vec[P_SWAY_KEEP], vec[P_SWAY_GAIN] = sway_weights(prm.control_dt_s, prm.sway_time_s)
    vec[P_HEAD_SPEED] = head.speed_mps
    vec[P_HEAD_TRAVEL] = head.travel_s
    vec[P_MAX_LATERAL] = prm.max_lateral_mps
    vec[P_CT] = prm.centering_ct_mps_per_m
    vec[P_CR] = prm.centering_cr_radps_per_m
    vec[P_WALL_FOLLOW] = prm.wall_follow_m
    vec[P_WALL_RATIO] = prm.wall_invalid_ratio
    vec[P_WALL_PUSH_M] = prm.wall_push_m
    vec[P_WALL_PUSH_SPEED] = prm.wall_push_speed_mps
    vec[P_MAX_YAW_RATE] = prm.max_yaw_rate_radps
    vec[P_TOF_RANGE] = prm.tof_range_m
    vec[P_TOF_NOISE] = prm.tof_noise_m
    vec[P_FADING_SD] = prm.fading_std_db
    vec[P_FADING_KEEP], vec[P_FADING_INNOVATION] = fading_weights(prm)
    return vec


# ---------------------------------------------------------------- random words
@inline_kernel
def _mix(z):
    z = (z ^ (z >> np.uint64(30))) * _MIX1
    z = (z ^ (z >> np.uint64(27))) * _MIX2
    return z ^ (z >> np.uint64(31))


@inline_kernel
def stream_base(key, step, stream):
    """rng.uniform's per-(env, step, stream) word."""
    base = key ^ (np.uint64(step) * _STEP_MUL)
    return _mix(base ^ (np.uint64(stream) * _STREAM_MUL))


@inline_kernel
def uniform_at(base, element):
    """Element ``element`` (flat index) of rng.uniform's draw from ``base``."""
    word = _mix(base + np.uint64(element + 1) * _GOLDEN)
    return np.float64(word >> np.uint64(11)) * _INV_2_53


# -------------------------------------------------------------------- geometry
@inline_kernel
def _segment_of(cum_s, nseg, g, s):
    count = 0
    for k in range(cum_s.shape[1] - 1):
        if s >= cum_s[g, k + 1]:
            count += 1
    return min(count, nseg[g] - 1)


@inline_kernel
def _point_at(seg_start, seg_tangent, cum_s, nseg, seg_heading, g, s, xy_out, yaw_out, b, j):
    """TunnelBatch.point_at for one abscissa, written to xy_out[b, j], yaw_out[b, j]."""
    idx = _segment_of(cum_s, nseg, g, s)
    ds = s - cum_s[g, idx]
    xy_out[b, j, 0] = seg_start[g, idx, 0] + seg_tangent[g, idx, 0] * ds
    xy_out[b, j, 1] = seg_start[g, idx, 1] + seg_tangent[g, idx, 1] * ds
    yaw_out[b, j] = seg_heading[g, idx]


@inline_kernel
def _edge_hit(edges, g, e, ox, oy, dx, dy):
    """TunnelBatch._crossing_params for one edge: the hit parameter in (0, 1) of the
    segment o -> o + d on edge e, or -1 where it does not cross it."""
    e0x, e0y = edges[g, e, 0, 0], edges[g, e, 0, 1]
    e1x, e1y = edges[g, e, 1, 0], edges[g, e, 1, 1]
    edx, edy = e1x - e0x, e1y - e0y
    diffx, diffy = e0x - ox, e0y - oy
    straddles = (dx * diffy - dy * diffx > 0) != (dx * (e1y - oy) - dy * (e1x - ox) > 0)
    if not straddles:
        return -1.0
    t = (diffx * edy - diffy * edx) / (dx * edy - dy * edx)
    return t if t > 0 and t < 1 else -1.0


@inline_kernel
def _crossing_count(edges, g, ox, oy, qx, qy):
    """How many walls the segment o -> q crosses."""
    count = 0
    for e in range(edges.shape[1]):
        count += _edge_hit(edges, g, e, ox, oy, qx - ox, qy - oy) > 0
    return count


@inline_kernel
def _inside(edges, g, x, y):
    """TunnelBatch.inside for one point (crossing parity along a fixed long ray)."""
    return _crossing_count(edges, g, x, y, x + _INSIDE_RAY_X_M, y + _INSIDE_RAY_Y_M) % 2 == 1


#: the edge columns are padded to a multiple of this many edges (SIMD lanes)
EDGE_LANES = 8


def edge_columns(edges: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """TunnelBatch.edges (G, E, 2, 2) as four contiguous (G, E') arrays x0, y0, x1, y1, E'
    padded up to a multiple of EDGE_LANES with zero-length edges, which no segment crosses
    (both ends on the same side of every line; the hit parameter reads 0 / 0)."""
    g, e = edges.shape[:2]
    padded = -(-e // EDGE_LANES) * EDGE_LANES
    cols = np.zeros((4, g, padded))
    cols[:, :, e:] = 1e9  # far from any tunnel, and zero-length
    cols[0, :, :e], cols[1, :, :e] = edges[:, :, 0, 0], edges[:, :, 0, 1]
    cols[2, :, :e], cols[3, :, :e] = edges[:, :, 1, 0], edges[:, :, 1, 1]
    return cols[0].copy(), cols[1].copy(), cols[2].copy(), cols[3].copy()


#: links per block of the advance kernels' link pass (the length of its scratch arrays)
LINK_BLOCK = 256
#: rows of the link pass's integer and real scratch (link_scratch)
(_L_ENV, _L_SLOT, _L_HITS, _L_PARITY) = range(4)
(_L_OX, _L_OY, _L_DX, _L_DY, _L_RDX, _L_RDY) = range(6)


@inline_kernel
def _edge_test(e0x, e0y, e1x, e1y, ox, oy, dx, dy, rdx, rdy):
    """_edge_hit for the segment o -> o + d and, sharing its numerator, for _inside's ray
    o -> o + rd, without branches: (the segment's hit parameter or -1, hit, ray hit)."""
    edx, edy = e1x - e0x, e1y - e0y
    diffx, diffy = e0x - ox, e0y - oy
    endx, endy = e1x - ox, e1y - oy
    numerator = diffx * edy - diffy * edx
    t = numerator / (dx * edy - dy * edx)
    hit = ((dx * diffy - dy * diffx > 0) != (dx * endy - dy * endx > 0)) & (t > 0) & (t < 1)
    t_ray = numerator / (rdx * edy - rdy * edx)
    ray_straddles = (rdx * diffy - rdy * diffx > 0) != (rdx * endy - rdy * endx > 0)
    return (t if hit else -1.0), hit, ray_straddles & (t_ray > 0) & (t_ray < 1)


@inline_kernel
def _block_crossings(ex0, ey0, ex1, ey1, n_edges, ints, reals, count, t_all):
    """One tunnel for all: its first ``n_edges`` edges (edge_columns) against the first
    ``count`` links of a block (link_scratch): each edge's hit parameter (or -1) into
    t_all[e, k], the hit count and _inside's ray-crossing count into ints. Edges
    outermost, their coordinates scalars, and the links on SIMD lanes (unsigned indices:
    no wrap-around checks)."""
    for k in range(count):
        ints[_L_HITS, np.uint64(k)] = 0
        ints[_L_PARITY, np.uint64(k)] = 0
    for e in range(n_edges):
        e0x, e0y, e1x, e1y = ex0[0, e], ey0[0, e], ex1[0, e], ey1[0, e]
        for k in range(count):
            u = np.uint64(k)
            t, hit, ray_hit = _edge_test(e0x, e0y, e1x, e1y, reals[_L_OX, u], reals[_L_OY, u],
                                         reals[_L_DX, u], reals[_L_DY, u], reals[_L_RDX, u], reals[_L_RDY, u])
            t_all[e, u] = t
            ints[_L_HITS, u] += hit
            ints[_L_PARITY, u] += ray_hit


@inline_kernel
def _crossings_and_inside(ex0, ey0, ex1, ey1, g, ox, oy, qx, qy, t_all, t_out):
    """A tunnel per environment: the hit parameters of the segment o -> q in edge order
    into t_out, and _inside of o, in one pass over tunnel g's padded edge columns
    (edge_columns), on SIMD lanes: (how many hits, inside). Links on the lanes, as in
    _block_crossings, would gather every edge coordinate (measured 1.34x slower a step
    on the random scenario)."""
    dx, dy = qx - ox, qy - oy
    rdx, rdy = (ox + _INSIDE_RAY_X_M) - ox, (oy + _INSIDE_RAY_Y_M) - oy
    hits, parity = 0, 0
    for e in range(ex0.shape[1]):
        t, hit, ray_hit = _edge_test(ex0[g, e], ey0[g, e], ex1[g, e], ey1[g, e], ox, oy, dx, dy, rdx, rdy)
        t_all[e] = t
        hits += hit
        parity += ray_hit
    count = 0
    if hits:
        for e in range(ex0.shape[1]):
            if t_all[e] > 0:
                t_out[count] = t_all[e]
                count += 1
    return count, parity % 2 == 1


#: numpy's pairwise summation: blocks up to this size are summed with 8 accumulators
_PAIRWISE_BLOCK = 128
#: deepest halving pairwise_sum_into may need (2^32 terms)
_PAIRWISE_DEPTH = 32


@inline_kernel
def _block_sum(a, start, n):
    """numpy's pairwise sum of a[start:start + n] for n <= _PAIRWISE_BLOCK."""
    if n < 8:
        res = 0.0
        for i in range(start, start + n):
            res += a[i]
        return res
    r0, r1, r2, r3 = a[start], a[start + 1], a[start + 2], a[start + 3]
    r4, r5, r6, r7 = a[start + 4], a[start + 5], a[start + 6], a[start + 7]
    i = 8
    while i < n - (n % 8):
        k = start + i
        r0 += a[k]
        r1 += a[k + 1]
        r2 += a[k + 2]
        r3 += a[k + 3]
        r4 += a[k + 4]
        r5 += a[k + 5]
        r6 += a[k + 6]
        r7 += a[k + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[start + i]
        i += 1
    return res


@kernel
def pairwise_sum_into(a, start, n, frames, left):
    """numpy's pairwise summation of a[start:start + n] (the order ``np.sum`` adds in), with
    its stack in scratch arrays: ``frames`` (_PAIRWISE_DEPTH, 3) int64 and ``left``
    (_PAIRWISE_DEPTH,) float64 (kernels without numba's runtime cannot allocate).

    Longer runs are halved (the first half a multiple of 8) and the halves' sums
    added; written with an explicit stack because numba's cache mishandles recursion.
    """
    if n <= _PAIRWISE_BLOCK:
        return _block_sum(a, start, n)
    # post-order walk: each frame is (start, n, stage); stage 0 = not split yet,
    # 1 = left half summed, 2 = both halves summed
    depth = 0
    frames[0, 0], frames[0, 1], frames[0, 2] = start, n, 0
    result = 0.0
    while depth >= 0:
        f_start, f_n, stage = frames[depth, 0], frames[depth, 1], frames[depth, 2]
        half = f_n // 2
        half -= half % 8
        if stage == 0 and f_n <= _PAIRWISE_BLOCK:
            result = _block_sum(a, f_start, f_n)
            depth -= 1
        elif stage == 0:
            frames[depth, 2] = 1
            depth += 1
            frames[depth, 0], frames[depth, 1], frames[depth, 2] = f_start, half, 0
            continue
        elif stage == 1:
            left[depth] = result
            frames[depth, 2] = 2
            depth += 1
            frames[depth, 0], frames[depth, 1], frames[depth, 2] = f_start + half, f_n - half, 0
            continue
        else:
            result = left[depth] + result
            depth -= 1
        # a finished frame hands ``result`` to its parent, whose stage says which half it was
    return result


@inline_kernel
def _insertion_sort(a, n):
    """Sort a[:n] in place, ascending."""
    for i in range(1, n):
        value = a[i]
        k = i - 1
        while k >= 0 and a[k] > value:
            a[k + 1] = a[k]
            k -= 1
        a[k + 1] = value


@inline_kernel
def _link_factors(count, start_inside, t_hits, dx, dy, n_edges, prm, shadow_mode, widths, frames, left):
    """RadioModel.true_rssi's ``d / d0``, ``10 alpha`` and multi-wall loss (dB) of one link (no
    extensions), with tunnel.obstruction_runs's rock length and stretches of rock, from its
    crossings: ``count`` hit parameters in edge order in t_hits, whether its origin is
    inside, its direction d."""
    length = math.sqrt(dx * dx + dy * dy)
    wall_db = 0.0
    if shadow_mode == SHADOW_WALLS:
        extra = prm[P_ALPHA_PER_WALL] * count
    elif shadow_mode == SHADOW_MULTIWALL:
        extra = 0.0
        end_inside = start_inside == (count % 2 == 0)
        runs = (count + (0 if start_inside else 1) + (0 if end_inside else 1)) // 2
        wall_db = prm[P_WALL_LOSS] * runs
    elif count == 0:
        # no crossing: the one interval is free space or rock, and numpy's sum of
        # [1, 0, ...] or [0, ...] is exact
        extra = prm[P_ALPHA_PER_ROCK] * ((0.0 if start_inside else 1.0) * length)
    else:
        # the reference sorts every edge's parameter (misses read 1.0) and sums the rock
        # intervals' widths (E + 1 of them) with numpy's pairwise order
        # widths: scratch until filled below
        _insertion_sort(t_hits, count)  # a few hits: cheaper than np.sort's allocation
        prev = 0.0
        for i in range(n_edges + 1):
            bound = t_hits[i] if i < count else 1.0
            width = bound - prev
            prev = bound
            interval_inside = (i % 2 == 0) == start_inside
            widths[i] = 0.0 if interval_inside else width
        if n_edges + 1 <= _PAIRWISE_BLOCK:
            rock_m = _block_sum(widths, 0, n_edges + 1)
        else:
            rock_m = pairwise_sum_into(widths, 0, n_edges + 1, frames, left)
        extra = prm[P_ALPHA_PER_ROCK] * (rock_m * length)
    d = max(length, prm[P_D0])
    alpha = min(prm[P_ALPHA_LOS] + extra, prm[P_ALPHA_MAX])
    return d / prm[P_D0], 10 * alpha, wall_db


@inline_kernel
def _block_link_factors(k, ints, reals, t_all, prm, shadow_mode, t_hits, widths, frames, left):
    """_link_factors of link k of a block, from _block_crossings."""
    n_edges = t_all.shape[0]
    count = 0
    if ints[_L_HITS, k]:
        for e in range(n_edges):  # the hits in edge order
            if t_all[e, k] > 0:
                t_hits[count] = t_all[e, k]
                count += 1
    return _link_factors(count, ints[_L_PARITY, k] % 2 == 1, t_hits, reals[_L_DX, k], reals[_L_DY, k],
                         n_edges, prm, shadow_mode, widths, frames, left)


@inline_kernel
def _link_pass(ex0, ey0, ex1, ey1, prm, shadow_mode, scratch, count, ratio, ten_alpha, wall_db):
    """One tunnel for all: the ``d / d0``, ``10 alpha`` and wall loss of a block's first
    ``count`` links into ratio, ten_alpha and wall_db."""
    ints, reals, t_all, t_hits, widths, frames, left = scratch[:7]
    _block_crossings(ex0, ey0, ex1, ey1, t_all.shape[0], ints, reals, count, t_all)
    for k in range(count):
        b, j = ints[_L_ENV, k], ints[_L_SLOT, k]
        ratio[b, j], ten_alpha[b, j], wall_db[b, j] = _block_link_factors(
            k, ints, reals, t_all, prm, shadow_mode, t_hits, widths, frames, left)


# ------------------------------------------------------------------------ step
@inline_kernel
def _clip(x, low, high):
    return min(max(x, low), high)


# ------------------------------------------------------------------- 2-D flight
@inline_kernel
def _centering(nw, ne, sw, se, tof_on, prm):
    """ChainSim._centering (paper Eq. 20-21) for one drone: (forward push, lateral speed, yaw rate)."""
    ct, cr, ratio, follow = prm[P_CT], prm[P_CR], prm[P_WALL_RATIO], prm[P_WALL_FOLLOW]
    left_ok = abs(nw - sw) <= ratio * max(max(nw, sw), MIN_TOF_READING_M)
    right_ok = abs(ne - se) <= ratio * max(max(ne, se), MIN_TOF_READING_M)
    if left_ok and right_ok:
        lateral, yaw_rate = ct * (nw - ne), cr * (nw - sw) + cr * (se - ne)
    elif left_ok:
        lateral, yaw_rate = ct * min(nw - follow, 0.0), 2 * cr * (nw - sw)
    elif right_ok:
        lateral, yaw_rate = -ct * min(ne - follow, 0.0), 2 * cr * (se - ne)
    else:
        lateral, yaw_rate = 0.0, cr * (nw - ne)
    # the near-wall push: the reference sums over the four rays in order
    push_x, push_y = 0.0, 0.0
    for k, reading in enumerate((nw, ne, sw, se)):
        near = 1.0 if reading < prm[P_WALL_PUSH_M] else 0.0
        push_x += near * _TOF_COS[k]
        push_y += near * _TOF_SIN[k]
    push_x = -push_x * prm[P_WALL_PUSH_SPEED]
    push_y = -push_y * prm[P_WALL_PUSH_SPEED]
    if tof_on:
        lateral = lateral + push_y
    else:
        lateral, push_x, yaw_rate = 0.0, 0.0, 0.0
    return (push_x, _clip(lateral, -prm[P_MAX_LATERAL], prm[P_MAX_LATERAL]),
            _clip(yaw_rate, -prm[P_MAX_YAW_RATE], prm[P_MAX_YAW_RATE]))


@inline_kernel
def _tof_direction(cos_yaw, sin_yaw, k):
    """common.tof_directions of ray k: its world direction (x, y)."""
    return cos_yaw * _TOF_COS[k] - sin_yaw * _TOF_SIN[k], sin_yaw * _TOF_COS[k] + cos_yaw * _TOF_SIN[k]


@inline_kernel
def _tof_rays(edges, g, ox, oy, cos_yaw, sin_yaw, max_range_m):
    """TunnelBatch.ray_cast of a drone's four ToF rays (common.tof_directions of the heading's
    cosine and sine): the distances to the first wall, capped. Edge by edge, the
    ray-independent terms computed once."""
    (x0, y0), (x1, y1) = _tof_direction(cos_yaw, sin_yaw, 0), _tof_direction(cos_yaw, sin_yaw, 1)
    (x2, y2), (x3, y3) = _tof_direction(cos_yaw, sin_yaw, 2), _tof_direction(cos_yaw, sin_yaw, 3)
    dir_x, dir_y = (x0, x1, x2, x3), (y0, y1, y2, y3)
    # four scalars, not a list (which numba would allocate)
    near_nw, near_ne, near_sw, near_se = np.inf, np.inf, np.inf, np.inf
    for e in range(edges.shape[1]):
        e0x, e0y = edges[g, e, 0, 0], edges[g, e, 0, 1]
        edx, edy = edges[g, e, 1, 0] - e0x, edges[g, e, 1, 1] - e0y
        diffx, diffy = e0x - ox, e0y - oy
        along_ray = diffx * edy - diffy * edx
        near_nw = _ray_nearer(near_nw, dir_x[0], dir_y[0], edx, edy, diffx, diffy, along_ray)
        near_ne = _ray_nearer(near_ne, dir_x[1], dir_y[1], edx, edy, diffx, diffy, along_ray)
        near_sw = _ray_nearer(near_sw, dir_x[2], dir_y[2], edx, edy, diffx, diffy, along_ray)
        near_se = _ray_nearer(near_se, dir_x[3], dir_y[3], edx, edy, diffx, diffy, along_ray)
    return (min(near_nw, max_range_m), min(near_ne, max_range_m), min(near_sw, max_range_m),
            min(near_se, max_range_m))


#: a quotient a / b with |a| above this times |b| (>= RAY_PARALLEL_EPS) is a normal number
_QUOTIENT_NORMAL = 1e-290
#: a quotient a / b with |a| above (1 + this) |b| rounds above 1, whatever the rounding of the bound
_QUOTIENT_MARGIN = 1e-9


@inline_kernel
def _ray_nearer(nearest, dx, dy, edx, edy, diffx, diffy, along_ray):
    """One ray against one edge: the smaller of ``nearest`` and the edge's hit distance."""
    denom = dx * edy - dy * edx
    if not abs(denom) > RAY_PARALLEL_EPS:  # parallel (or NaN): never a hit
        return nearest
    across = diffx * dy - diffy * dx
    # the divisions' verdicts read off the signs first where they are certain: an IEEE
    # quotient has the sign of a / b, and a numerator above _QUOTIENT_NORMAL |denom| keeps it
    # clear of underflow to -0.0 (which would pass ``>= 0``); past (1 + _QUOTIENT_MARGIN) |denom|
    # it rounds above 1
    negative = denom < 0
    normal_floor = abs(denom) * _QUOTIENT_NORMAL
    if (along_ray < 0) != negative and abs(along_ray) > normal_floor:
        return nearest  # behind the ray: t < 0
    if (across < 0) != negative and abs(across) > normal_floor:
        return nearest  # before the edge's start: u < 0
    if (across < 0) == negative and abs(across) > abs(denom) * (1.0 + _QUOTIENT_MARGIN):
        return nearest  # past the edge's end: u > 1
    t = along_ray / denom
    u = across / denom
    if t >= 0 and u >= 0 and u <= 1 and t < nearest:
        return t
    return nearest


@inline_kernel
def _same_bits(a, b):
    """Whether two floats are the same value bit for bit (== but telling -0.0 from 0.0; NaN never)."""
    return a == b and math.copysign(1.0, a) == math.copysign(1.0, b)


@inline_kernel
def _slide(edges, g, x, y, tx, ty):
    """ChainSim._slide_along_walls for one blocked move x, y -> tx, ty."""
    best, wall_x, wall_y, wall_length2 = np.inf, 0.0, 0.0, 1.0
    for e in range(edges.shape[1]):
        ax, ay = edges[g, e, 0, 0], edges[g, e, 0, 1]
        abx, aby = edges[g, e, 1, 0] - ax, edges[g, e, 1, 1] - ay
        length2 = max(abx * abx + aby * aby, MIN_WALL_LENGTH2_M2)
        along = _clip(((x - ax) * abx + (y - ay) * aby) / length2, 0.0, 1.0)
        fx, fy = x - (ax + along * abx), y - (ay + along * aby)
        dist2 = fx * fx + fy * fy
        if dist2 < best:  # the first nearest wall, as argmin
            best, wall_x, wall_y, wall_length2 = dist2, abx, aby, length2
    norm = math.sqrt(wall_length2)
    tan_x, tan_y = wall_x / norm, wall_y / norm
    along_wall = (tx - x) * tan_x + (ty - y) * tan_y
    slid_x, slid_y = x + along_wall * tan_x, y + along_wall * tan_y
    if _inside(edges, g, slid_x, slid_y):
        return slid_x, slid_y
    return x, y


@inline_kernel
def _project(seg_start, seg_tangent, seg_length, seg_mask, cum_s, nseg, g, x, y):
    """TunnelBatch.project for one point: (segment, abscissa), the end segments extended."""
    best, seg, best_along, best_clipped = np.inf, 0, 0.0, 0.0
    for m in range(seg_length.shape[1]):
        rel_x, rel_y = x - seg_start[g, m, 0], y - seg_start[g, m, 1]
        tan_x, tan_y = seg_tangent[g, m, 0], seg_tangent[g, m, 1]
        along = rel_x * tan_x + rel_y * tan_y
        clipped = _clip(along, 0.0, seg_length[g, m])
        fx, fy = rel_x - clipped * tan_x, rel_y - clipped * tan_y
        dist2 = fx * fx + fy * fy if seg_mask[g, m] else np.inf
        if dist2 < best:  # the first nearest segment, as argmin
            best, seg, best_along, best_clipped = dist2, m, along, clipped
    s = cum_s[g, seg] + best_clipped
    if seg == 0 and best_along < 0:
        s = best_along
    if seg == nseg[g] - 1 and best_along > seg_length[g, seg]:
        s = s + (best_along - seg_length[g, seg])
    return seg, s


@inline_kernel
def _fly_2d(b, j, g, cmd, moving, substeps, xy, yaw, v_body, v_along, s, tof, tof_on, limit, tof_noise,
            tof_at, seg_start, seg_tangent, seg_length, seg_mask, cum_s, nseg, seg_cos, seg_sin, edges, prm):
    """ChainSim._physics' 2-D branch for slot j, every sub-step (a slot's flight only
    reads its own state), with the wall slide and the ToF readings (their noise from
    tof_noise[b, tof_at:], laid out by tof_normals), then the projection."""
    sub_dt, max_dv, max_lateral = prm[P_SUB_DT], prm[P_MAX_DV], prm[P_MAX_LATERAL]
    x, y, heading = xy[b, j, 0], xy[b, j, 1], yaw[b, j]
    vx, vy = v_body[b, j, 0], v_body[b, j, 1]
    # the noiseless ray casts are functions of the position and heading alone: a drone
    # that has not moved since the last sub-step (one on the ground, the base) reuses them
    # (NaN: nothing cached yet)
    cached_x, cached_y, cached_heading = np.nan, np.nan, np.nan
    ray_nw, ray_ne, ray_sw, ray_se = 0.0, 0.0, 0.0, 0.0
    trig_heading, c, sn, moved_x, moved_y = np.nan, 0.0, 0.0, 0.0, 0.0
    for sub in range(substeps):
        # a drone that does not move ignores its centering (its speeds are zeroed, its
        # yaw rate unused), so neither that nor its sub-step ToF readings are computed
        if moving:
            push_x, lateral, yaw_rate = _centering(tof[b, j, NW], tof[b, j, NE], tof[b, j, SW],
                                                   tof[b, j, SE], tof_on, prm)
        else:
            push_x, lateral, yaw_rate = 0.0, 0.0, 0.0
        vx = vx + _clip(cmd + push_x - vx, -max_dv, max_dv)
        vy = vy + _clip(lateral - vy, -max_dv, max_dv)
        vx = _clip(vx, -limit, limit)
        vy = _clip(vy, -max_lateral, max_lateral)
        if not moving:
            vx, vy = 0.0, 0.0
        heading = heading + (yaw_rate if moving else 0.0) * sub_dt
        if not _same_bits(heading, trig_heading):
            c, sn = math.cos(heading), math.sin(heading)
            trig_heading = heading
        tx = x + (c * vx - sn * vy) * sub_dt
        ty = y + (sn * vx + c * vy) * sub_dt
        if moving and not _inside(edges, g, tx, ty):
            tx, ty = _slide(edges, g, x, y, tx, ty)
        moved_x, moved_y = (tx - x) / sub_dt, (ty - y) / sub_dt
        # the real ground velocity (what the optic flow sees) in the body frame
        vx, vy = c * moved_x + sn * moved_y, -sn * moved_x + c * moved_y
        x, y = tx, ty
        if not (_same_bits(x, cached_x) and _same_bits(y, cached_y) and _same_bits(heading, cached_heading)):
            ray_nw, ray_ne, ray_sw, ray_se = _tof_rays(edges, g, x, y, c, sn, prm[P_TOF_RANGE])
            cached_x, cached_y, cached_heading = x, y, heading
        if not moving and sub < substeps - 1:
            continue  # only the last sub-step's readings outlive the step
        rays = (ray_nw, ray_ne, ray_sw, ray_se)
        for k in range(4):
            noise = tof_noise[b, tof_at + 4 * (sub if moving else 0) + k]
            dist = _clip(rays[k] + noise * prm[P_TOF_NOISE], 0.0, prm[P_TOF_RANGE])
            # a failed sensor deck reads its maximum range on every ray
            tof[b, j, k] = dist if tof_on else prm[P_TOF_RANGE]
    # the sub-steps read neither the abscissa nor the speed along the centerline: the last
    # sub-step's (physics_substeps >= 1) are the ones the step keeps
    seg, s[b, j] = _project(seg_start, seg_tangent, seg_length, seg_mask, cum_s, nseg, g, x, y)
    v_along[b, j] = moved_x * seg_cos[g, seg] + moved_y * seg_sin[g, seg]
    xy[b, j, 0], xy[b, j, 1], yaw[b, j] = x, y, heading
    v_body[b, j, 0], v_body[b, j, 1] = vx, vy


@inline_kernel
def _moves(status, b, j, n):
    """Whether slot j of environment b flies this step: the head and the flying relays."""
    return j == 0 or (j < n - 1 and status[b, j - 1] == FLYING)


@kernel
def tof_normals(keys, step_count, substeps, status, one_minus_u1, normals, exponent):
    """This step's ToF noise (rng.normal, stream STREAM_TOF, counted per sub-step, element
    4 slot + ray), only where a reading uses it: every sub-step's of a drone that moves, the
    last sub-step's of one that does not (_fly_2d reads no other). Row b of ``normals``
    (B, 4 sub-steps slots) gets environment b's slot by slot, a moving slot's sub-step by
    sub-step, four rays each; one_minus_u1 (the same shape) and exponent (a row's length)
    are scratch. Each row's uniforms are drawn, then made normals on SIMD lanes
    (_normals_range)."""
    n = status.shape[1] + 2
    bases = np.empty((2, substeps), dtype=np.uint64)
    for b in range(keys.shape[0]):
        for sub in range(substeps):
            counter = step_count[b] * MAX_SUBSTEPS + sub + 1
            bases[0, sub] = stream_base(keys[b], counter, _NORMAL_BASE + 2 * STREAM_TOF)
            bases[1, sub] = stream_base(keys[b], counter, _NORMAL_BASE + 2 * STREAM_TOF + 1)
        count = 0
        for j in range(n):
            for sub in range(0 if _moves(status, b, j, n) else substeps - 1, substeps):
                for k in range(4):
                    one_minus_u1[b, count + k] = 1.0 - uniform_at(bases[0, sub], 4 * j + k)
                    normals[b, count + k] = uniform_at(bases[1, sub], 4 * j + k)
                count += 4
        _normals_range(one_minus_u1[b], normals[b], exponent, count)


@inline_kernel
def _onboard_rules(cmd, is_head, relays_left, init_front, init_back, est_front, est_back, unheard_front,
                   unheard_back, prm):
    """rules.onboard_rules for one drone: its commanded forward speed after the rules."""
    lost_front = unheard_front >= prm[P_TIMEOUT] or (init_front and est_front > prm[P_LOST])
    lost_back = unheard_back >= prm[P_TIMEOUT] or (init_back and est_back > prm[P_LOST])
    close_front = init_front and est_front < prm[P_TOO_CLOSE] and not is_head
    close_back = init_back and est_back < prm[P_TOO_CLOSE] and not is_head
    out = cmd
    if close_back and not close_front:
        out = max(out, prm[P_PUSH])
    if close_front and not close_back:
        out = min(out, -prm[P_PUSH])
    if close_front and close_back:
        out = 0.0
    if lost_front and not is_head:
        out = 0.0
    if is_head and (not init_back or (relays_left and est_back > prm[P_HEAD_WAIT])):
        out = min(out, 0.0)
    near_lost = init_back and est_back > prm[P_HEAD_STOP]
    if (is_head and (near_lost or unheard_back >= prm[P_HEAD_SILENCE])) or lost_back:
        out = -prm[P_ROLLBACK]
    return out


#: the ChainSim arrays of the advance kernel's ``state`` tuple, in order (fewer arrays make
#: a cheaper call: numba checks each one's type)
ADVANCE_ARRAYS = ("keys", "step_count", "t", "s", "xy", "yaw", "v_body", "v_along", "status", "arm_timer",
                  "since_launch", "est", "init", "unheard_s", "neigh_speed", "neighbours", "raw", "received",
                  "relay_cmd", "head_cmd", "speed_limit_mps", "head_speed_override_mps",
                  "external_head_speed_mps", "launches", "tof", "tof_ok")
#: the ChainSim arrays of the radio kernel's ``state`` tuple, in order
RADIO_ARRAYS = ("keys", "step_count", "v_body", "status", "est", "var", "est_slow", "var_slow", "init",
                "unheard_s", "neigh_speed", "neighbours", "raw", "received", "flow", "flow_ok", "blackout",
                "noise_var_db2", "packet_loss")
#: the radio kernel's arrays passed on their own, not in its tuple: with settled_s inside,
#: traced memory grew by about 200 bytes a call (tests/robust/test_long_flight.py caught
#: it), the symptom of numba bug #9733 (arguments its dispatcher cannot fingerprint)
RADIO_EXTRA_ARRAYS = ("settled_s", "sway_ms2", "fading_db")
#: every ChainSim array the kernels read or write
STATE_ARRAYS = tuple(dict.fromkeys(ADVANCE_ARRAYS + RADIO_ARRAYS + RADIO_EXTRA_ARRAYS))


@inline_kernel
def _block_draws(keys, step_count, bases, first, stop, n, one_minus_u1, phase):
    """rng.normal's 1 - u1 and u2 of environments first..stop-1 from their stream words
    (bases[:, b - first], drawn first): the flow's of slots 0..n-2 (rows 0..n-2) and the measurement
    noise's of elements 1..2 n-2 (element 2 slot + side in row n - 2 + element),
    environments along each row (SIMD lanes).

    Counter-based draws are independent per element, so the three that no reading can use
    (the base's flow, the head's front side, the base's back side) are skipped, and the
    rest drawn without branches: the ones that no packet or flow reading of this step
    uses (non-members' sides, lost packets) are never read.
    """
    for k in range(stop - first):
        u = np.uint64(k)
        key, step = keys[first + k], step_count[first + k]
        bases[0, u] = stream_base(key, step, _NORMAL_BASE + 2 * STREAM_FLOW)
        bases[1, u] = stream_base(key, step, _NORMAL_BASE + 2 * STREAM_FLOW + 1)
        bases[2, u] = stream_base(key, step, _NORMAL_BASE + 2 * STREAM_MEAS_NOISE)
        bases[3, u] = stream_base(key, step, _NORMAL_BASE + 2 * STREAM_MEAS_NOISE + 1)
    for row in range(3 * n - 3):
        flow = row < n - 1
        element = row if flow else row - (n - 2)
        words_u1, words_u2 = (bases[0], bases[1]) if flow else (bases[2], bases[3])
        for k in range(stop - first):
            u = np.uint64(k)  # unsigned: no wrap-around checks, so the loop vectorises
            b = np.uint64(first + k)
            one_minus_u1[row, b] = 1.0 - uniform_at(words_u1[u], element)
            phase[row, b] = uniform_at(words_u2[u], element)


#: environments per pass of the centerline physics (_centerline_physics)
PHYS_BLOCK = 64
#: rows of the physics pass's lanes: speed, position, command, speed limit, tunnel length and
#: the position before the sub-steps
(_PH_V, _PH_POS, _PH_CMD, _PH_LIMIT, _PH_LENGTH, _PH_START, _PHYS_ROWS) = range(7)


@inline_kernel
def _centerline_physics(lanes, moving, count, substeps, sub_dt, max_dv):
    """The physics sub-steps along the centerline of ``count`` slots (lanes: _PH_* rows),
    sub-steps outermost and the slots on SIMD lanes (unsigned indices: no wrap-around checks).

    The same operations per slot as the reference: a slot is independent of the others
    within a step's motion. A slot that is not moving ends at speed 0 with its position
    clipped (what every sub-step does to it); the loop's values for it are dropped.
    """
    if substeps <= 0:
        return
    v_row, pos_row, cmd_row = lanes[_PH_V], lanes[_PH_POS], lanes[_PH_CMD]
    limit_row, length_row, first_pos = lanes[_PH_LIMIT], lanes[_PH_LENGTH], lanes[_PH_START]
    for k in range(count):
        first_pos[np.uint64(k)] = pos_row[np.uint64(k)]
    for _ in range(substeps):
        for k in range(count):
            u = np.uint64(k)
            v = v_row[u]
            v = v + _clip(cmd_row[u] - v, -max_dv, max_dv)
            v = _clip(v, -limit_row[u], limit_row[u])
            v_row[u] = v
            pos_row[u] = _clip(pos_row[u] + v * sub_dt, 0.0, length_row[u])
    for k in range(count):
        u = np.uint64(k)
        if not moving[u]:
            v_row[u] = 0.0
            pos_row[u] = _clip(first_pos[u], 0.0, length_row[u])


@kernel
def link_scratch(n_edges, n_columns, n_slots):
    """The scratch of the advance kernels' blocks of n_links = max(LINK_BLOCK, slots - 1)
    links (one environment's links always fit), for E polygon edges in E' edge columns
    (one per parallel task). The link pass's: per link, its environment,
    slot, hit count and ray-crossing count (4, n_links) and its origin, direction and
    _inside's ray direction (6, n_links); every edge's hit parameter (E, n_links); the hits' (E,),
    interval widths (E + 1,) and pairwise_sum_into's stack. Then the four normal-draw
    stream words of each environment of a block (4, n_links), and one link's parameter
    for each of the E' edge columns (_crossings_and_inside, a tunnel per environment).
    Last, the centerline physics pass's lanes (_PHYS_ROWS, PHYS_BLOCK slots) and their
    ``moving`` flags (_centerline_physics)."""
    n_links = max(LINK_BLOCK, n_slots - 1)
    return (np.empty((4, n_links), dtype=np.int64), np.empty((6, n_links)), np.empty((n_edges, n_links)),
            np.empty(n_edges), np.empty(n_edges + 1), np.empty((_PAIRWISE_DEPTH, 3), dtype=np.int64),
            np.empty(_PAIRWISE_DEPTH), np.empty((4, n_links), dtype=np.uint64), np.empty(n_columns),
            np.empty((_PHYS_ROWS, PHYS_BLOCK * n_slots)), np.empty(PHYS_BLOCK * n_slots, dtype=np.bool_))


@inline_kernel
def _advance_envs(first, stop, slots, action, state, geometry, prm, config, ratio, ten_alpha, wall_db,
                  one_minus_u1, phase, tof_noise, joined, scratch, two_d):
    """ChainSim.step up to the radio's RSSI for environments first..stop-1.

    Per block of PHYS_BLOCK environments: each slot's command and onboard rules (and, in
    2-D, its flight), then the block's centerline sub-steps in one SIMD pass
    (_centerline_physics), then each environment's points, take-off, neighbours and links.
    One call per range, not per environment. ``two_d`` is a constant in each of the
    kernels below, so each compiles only its own dynamics.

    Leaves, for the logarithm passes between the kernels (see FastPath.step), each link's
    ``d / d0``, ``10 alpha`` and multi-wall loss (RSSI = 10 alpha log10(d / d0) + wall loss)
    and the Box-Muller arguments ``1 - u1`` and ``u2`` of this step's optic-flow (rows
    0..slots-2) and measurement noise (row slots - 2 + 2 slot + side) normals, one column
    per environment (_block_draws).
    """
    (keys, step_count, t, s, xy, yaw, v_body, v_along, status, arm_timer, since_launch, est, init,
     unheard_s, neigh_speed, neighbours, raw, received, relay_cmd, head_cmd, speed_limit, head_override,
     external_head, launches, tof, tof_ok) = state
    (seg_start, seg_tangent, cum_s, nseg, seg_heading, edges, length, seg_length, seg_mask, seg_cos,
     seg_sin, ex0, ey0, ex1, ey1) = geometry
    substeps, head_mode, base_raw, shadow_mode = config[0], config[1], config[2], config[3]
    n = len(slots) if len(slots) > 0 else s.shape[1]  # a constant where slots has a length (slot_tuple)
    r = n - 2
    ints, reals, t_hits, widths, frames, left, bases, t_columns = scratch[0], scratch[1], *scratch[3:9]
    capacity, n_edges, single = ints.shape[1], edges.shape[1], ex0.shape[0] == 1
    block_links, block_first = 0, first
    lanes, lane_moving = scratch[9], scratch[10]
    sub_dt, max_dv = prm[P_SUB_DT], prm[P_MAX_DV]
    for chunk in range(first, stop, PHYS_BLOCK):
        chunk_stop = min(chunk + PHYS_BLOCK, stop)
        for b in range(chunk, chunk_stop):
            g = b if length.shape[0] > 1 else 0
            # 1. the head's script speed, the bridge's and the fault's overrides, the end clearances
            if head_mode == HEAD_STATIC:
                head_speed = 0.0
            elif head_mode == HEAD_EXPLORE:
                head_speed = prm[P_HEAD_SPEED] if t[b] < prm[P_HEAD_TRAVEL] else 0.0
            else:
                leg = int(np.floor(t[b] / prm[P_HEAD_TRAVEL]))
                head_speed = prm[P_HEAD_SPEED] if leg % 2 == 0 else -prm[P_HEAD_SPEED]
            if not np.isnan(external_head[b]):
                head_speed = external_head[b]
            if not np.isnan(head_override[b]):
                head_speed = head_override[b]
            if s[b, 0] >= length[g] - END_CLEARANCE_M and head_speed > 0:
                head_speed = 0.0
            if s[b, 0] <= END_CLEARANCE_M and head_speed < 0:
                head_speed = 0.0
            # a static head holds its position unless a fault or the bridge drives it
            head_held = head_mode == HEAD_STATIC and np.isnan(head_override[b]) and np.isnan(external_head[b])
            # the base can still launch a relay (the head waits for the chain while it can)
            relays_left = False
            for i in range(r):
                relays_left |= status[b, i] == GROUND or status[b, i] == ARMING
            # every slot on its own: command, onboard rules, physics sub-steps, centerline point
            # (slots do not interact within a step's motion, so this is the reference's order per slot)
            tof_at = 0  # where slot j's ToF noise starts in tof_noise[b] (tof_normals)
            for j in range(n):
                moving = _moves(status, b, j, n)
                if not moving:
                    cmd = 0.0  # whatever the rules say (a pure function, so not evaluated)
                else:
                    cmd = head_speed if j == 0 else _clip(action[b, j - 1], -1.0, 1.0) * prm[P_MAX_SPEED]
                    # 2. the onboard rules (rules.onboard_rules)
                    cmd = _onboard_rules(cmd, j == 0, relays_left, init[b, j, FRONT], init[b, j, BACK],
                                         est[b, j, FRONT], est[b, j, BACK], unheard_s[b, j, FRONT],
                                         unheard_s[b, j, BACK], prm)
                    if j == 0 and head_held:
                        cmd = 0.0
                if j == 0:
                    head_cmd[b] = cmd
                elif j < n - 1:
                    relay_cmd[b, j - 1] = cmd
                if two_d:
                    # 3. physics sub-steps in the plane, with the ToF centering
                    _fly_2d(b, j, g, cmd, moving, substeps, xy, yaw, v_body, v_along, s, tof, tof_ok[b, j],
                            speed_limit[b, j], tof_noise, tof_at, seg_start, seg_tangent, seg_length,
                            seg_mask, cum_s, nseg, seg_cos, seg_sin, edges, prm)
                    tof_at += 4 * (substeps if moving else 1)
                    continue
                # 3. the centerline physics of the chunk's slots in one pass, below (the base never moves)
                lane = (b - chunk) * n + j
                lanes[_PH_V, lane], lanes[_PH_POS, lane], lanes[_PH_CMD, lane] = v_along[b, j], s[b, j], cmd
                lanes[_PH_LIMIT, lane], lanes[_PH_LENGTH, lane] = speed_limit[b, j], length[g]
                lane_moving[lane] = moving
        if not two_d:
            _centerline_physics(lanes, lane_moving, (chunk_stop - chunk) * n, substeps, sub_dt, max_dv)
        for b in range(chunk, chunk_stop):
            g = b if length.shape[0] > 1 else 0
            if not two_d:
                for j in range(n):
                    lane = (b - chunk) * n + j
                    v, pos = lanes[_PH_V, lane], lanes[_PH_POS, lane]
                    v_along[b, j], s[b, j], v_body[b, j, 0] = v, pos, v
                    _point_at(seg_start, seg_tangent, cum_s, nseg, seg_heading, g, pos, xy, yaw, b, j)
            dt = prm[P_DT]
            step_count[b] += 1
            t[b] = step_count[b] * dt  # from the step index, as the reference
            since_launch[b] += dt
            # 4. take-off
            any_joined = False
            for i in range(r):
                joined[b, i] = False
                if status[b, i] == ARMING:
                    arm_timer[b, i] = arm_timer[b, i] - dt
                    if arm_timer[b, i] <= ARM_TIMER_SLACK_S:
                        joined[b, i] = True
                        any_joined = True
                        status[b, i] = FLYING
                        s[b, i + 1] = prm[P_JOIN_M]
                        _point_at(seg_start, seg_tangent, cum_s, nseg, seg_heading, g, prm[P_JOIN_M],
                                  xy, yaw, b, i + 1)
                else:
                    arm_timer[b, i] = 0.0
            if any_joined:
                since_launch[b] = 0.0
            if base_raw:
                signal = raw[b, n - 1, FRONT] if received[b, n - 1, FRONT] else -np.inf
            else:
                signal = est[b, n - 1, FRONT] if init[b, n - 1, FRONT] else -np.inf
            first_ground = -1
            any_arming = False
            for i in range(r):
                if status[b, i] == GROUND and first_ground < 0:
                    first_ground = i
                any_arming |= status[b, i] == ARMING
            if (first_ground >= 0 and not any_arming and since_launch[b] >= prm[P_COOLDOWN]
                    and signal > prm[P_TAKEOFF]):
                status[b, first_ground] = ARMING
                arm_timer[b, first_ground] = prm[P_DELAY]
                launches[b] += 1
                since_launch[b] = 0.0
            # 5. the step's normal draws (rng.normal): the streams' words and the uniforms with
            # the block's links (_block_draws), their logarithm after the kernel (normals_into)
            # 6. chain neighbours (a changed neighbour restarts that side's filters)
            front = 0
            for j in range(n):
                member = j == 0 or j == n - 1 or status[b, j - 1] == FLYING
                new_front = 0 if j == 0 else front
                if member:
                    front = j
                back = n - 1
                for k in range(j + 1, n):
                    if k == n - 1 or status[b, k - 1] == FLYING:
                        back = k
                        break
                for side in range(2):
                    new = new_front if side == FRONT else back
                    if neighbours[b, j, side] != new:
                        init[b, j, side] = False
                        unheard_s[b, j, side] = 0.0
                        neigh_speed[b, j, side] = 0.0
                        neighbours[b, j, side] = new
            # 7. each member's back link: distance and attenuation factor; with one tunnel for
            # all, in blocks of links (_link_pass), the link's ends and _inside's ray collected here
            for j in range(n - 1):
                ratio[b, j], ten_alpha[b, j], wall_db[b, j] = 1.0, 0.0, 0.0
                if j == 0 or status[b, j - 1] == FLYING:
                    q = neighbours[b, j, BACK]
                    ox, oy = xy[b, j, 0], xy[b, j, 1]
                    if not single:
                        hits, inside = _crossings_and_inside(ex0, ey0, ex1, ey1, g, ox, oy, xy[b, q, 0],
                                                             xy[b, q, 1], t_columns, t_hits)
                        ratio[b, j], ten_alpha[b, j], wall_db[b, j] = _link_factors(
                            hits, inside, t_hits, xy[b, q, 0] - ox, xy[b, q, 1] - oy, n_edges, prm,
                            shadow_mode, widths, frames, left)
                        continue
                    k = block_links
                    ints[_L_ENV, k], ints[_L_SLOT, k] = b, j
                    reals[_L_OX, k], reals[_L_OY, k] = ox, oy
                    reals[_L_DX, k], reals[_L_DY, k] = xy[b, q, 0] - ox, xy[b, q, 1] - oy
                    reals[_L_RDX, k] = (ox + _INSIDE_RAY_X_M) - ox
                    reals[_L_RDY, k] = (oy + _INSIDE_RAY_Y_M) - oy
                    block_links += 1
            if block_links > capacity - (n - 1) or b - block_first + 1 == capacity or b == stop - 1:
                if block_links:
                    _link_pass(ex0, ey0, ex1, ey1, prm, shadow_mode, scratch, block_links, ratio, ten_alpha,
                               wall_db)
                _block_draws(keys, step_count, bases, block_first, b + 1, n, one_minus_u1, phase)
                block_links = 0
                block_first = b + 1


@nrt_free_kernel
def _advance_range_centerline(first, stop, slots, action, state, geometry, prm, config, ratio,
                              ten_alpha, wall_db, one_minus_u1, phase, tof_noise, joined, scratch):
    """_advance_envs along the centerline."""
    _advance_envs(first, stop, slots, action, state, geometry, prm, config, ratio, ten_alpha, wall_db,
                  one_minus_u1, phase, tof_noise, joined, scratch, False)


@nrt_free_kernel
def _advance_range_2d(first, stop, slots, action, state, geometry, prm, config, ratio, ten_alpha, wall_db,
                      one_minus_u1, phase, tof_noise, joined, scratch):
    """_advance_envs in the plane."""
    _advance_envs(first, stop, slots, action, state, geometry, prm, config, ratio, ten_alpha, wall_db,
                  one_minus_u1, phase, tof_noise, joined, scratch, True)


@nrt_free_kernel
def _radio_range(first, stop, slots, state, settled_s, sway_ms2, fading_db, prm, ten_alpha, wall_db,
                 log10_ratio, normals, fading_normals, link_true, bottleneck, connected):
    """The rest of ChainSim.step for environments first..stop-1: optic flow, packets, Kalman filters.

    Takes log10_into's log10(d / d0) and the step's normals (normals_into), and
    finishes the RSSI with the reference's own operations. ``fading_normals`` (B, slots, 2)
    are the fading's draws (stream STREAM_FADING), read only when the fading is on.
    """
    (keys, step_count, v_body, status, est, var, est_slow, var_slow, init, unheard_s, neigh_speed,
     neighbours, raw, received, flow, flow_ok, blackout, noise_var, packet_loss) = state
    n = len(slots) if len(slots) > 0 else flow.shape[1]  # a constant where slots has a length (slot_tuple)
    sway_keep, sway_gain = prm[P_SWAY_KEEP], prm[P_SWAY_GAIN]
    for b in range(first, stop):
        for j in range(n - 1):
            if flow_ok[b, j]:
                flow[b, j] = v_body[b, j, 0] + normals[j, b] * prm[P_FLOW_NOISE]
                lateral = v_body[b, j, 1]
            else:
                flow[b, j] = 0.0
                lateral = 0.0
            sway_ms2[b, j] = sway_keep * sway_ms2[b, j] + sway_gain * (lateral * lateral)
        flow[b, n - 1] = 0.0
        sway_ms2[b, n - 1] = 0.0
        worst = -np.inf
        connected[b] = True
        for j in range(n - 1):
            if j == 0 or status[b, j - 1] == FLYING:
                rssi = ten_alpha[b, j] * log10_ratio[b, j] + wall_db[b, j]
                link_true[b, j] = rssi
                worst = max(worst, rssi)
                connected[b] &= rssi <= prm[P_LOST]
            else:
                link_true[b, j] = np.nan
        bottleneck[b] = worst
        noise_sd = math.sqrt(noise_var[b])
        loss_base = stream_base(keys[b], step_count[b], STREAM_MEAS_LOSS)
        kalman_a, dt, r_db2, p0_db2 = prm[P_KALMAN_A], prm[P_DT], prm[P_KALMAN_R], prm[P_KALMAN_P0]
        q_db2, slow_q_db2, lost_db = prm[P_KALMAN_Q], prm[P_KALMAN_SLOW_Q], prm[P_LOST]
        fading_on = prm[P_FADING_SD] > 0
        # the helpers below take scalars only: an array handed to a numba function costs
        # reference-count updates on every call, more than the arithmetic here
        for j in range(n):
            member = j == 0 or j == n - 1 or status[b, j - 1] == FLYING
            has_front = member and j != 0
            has_back = member and j != n - 1
            if not member and not init[b, j, FRONT] and not init[b, j, BACK]:
                # a drone outside the chain with empty filters (one never flown) hears nothing
                # and its filters stay empty: the loop below's outcome, without its draws
                for side in range(2):
                    est[b, j, side], var[b, j, side] = 0.0, p0_db2
                    est_slow[b, j, side], var_slow[b, j, side] = 0.0, p0_db2
                    unheard_s[b, j, side], raw[b, j, side], received[b, j, side] = 0.0, 0.0, False
                    if fading_on:
                        fading_db[b, j, side] = 0.0
                settled_s[b, j] = 0.0
                continue
            front, back = neighbours[b, j, FRONT], neighbours[b, j, BACK]
            # packets first (each one updates its sender's reported speed), then the filters
            true_front = link_true[b, min(front, n - 2)] if has_front else 0.0
            true_back = link_true[b, j] if has_back else 0.0
            if fading_on:
                # ChainSim._fading: what this drone reads on each side is the link plus its fading
                for side in range(2):
                    has_side = has_front if side == FRONT else has_back
                    fading = _fading_step(has_side, init[b, j, side], fading_db[b, j, side],
                                          fading_normals[b, j, side], prm[P_FADING_SD], prm[P_FADING_KEEP],
                                          prm[P_FADING_INNOVATION])
                    fading_db[b, j, side] = fading
                true_front = true_front + fading_db[b, j, FRONT]
                true_back = true_back + fading_db[b, j, BACK]
            # the reference draws (slots, 2) arrays, flattened in C order: element 2 slot + side;
            # a side without a link never reads its loss draw or its noise, and a packet lost at
            # random or to a blackout never reads its noise (no value of a lost packet is kept)
            loss_front = uniform_at(loss_base, 2 * j) if has_front else 1.0
            loss_back = uniform_at(loss_base, 2 * j + 1) if has_back else 1.0
            blackout_front = blackout[b, j] or blackout[b, front]
            blackout_back = blackout[b, j] or blackout[b, back]
            sent_front = has_front & (loss_front >= packet_loss[b]) & (not blackout_front)
            sent_back = has_back & (loss_back >= packet_loss[b]) & (not blackout_back)
            noise_front = normals[n - 2 + 2 * j, b] if sent_front else 0.0
            noise_back = normals[n - 1 + 2 * j, b] if sent_back else 0.0
            ok_front, meas_front = _packet(sent_front, true_front, noise_front * noise_sd, loss_front,
                                           packet_loss[b], lost_db, blackout_front)
            ok_back, meas_back = _packet(sent_back, true_back, noise_back * noise_sd, loss_back,
                                         packet_loss[b], lost_db, blackout_back)
            if ok_front:
                neigh_speed[b, j, FRONT] = flow[b, front]
            if ok_back:
                neigh_speed[b, j, BACK] = flow[b, back]
            own = flow[b, j]
            for side in range(2):
                ok = ok_front if side == FRONT else ok_back
                measurement = meas_front if side == FRONT else meas_back
                if side == FRONT:
                    separation = neigh_speed[b, j, FRONT] - own
                else:
                    separation = own - neigh_speed[b, j, BACK]
                has_side = has_front if side == FRONT else has_back
                initialised = init[b, j, side]
                est[b, j, side], var[b, j, side] = _kalman(
                    est[b, j, side], var[b, j, side], initialised, ok, measurement, separation, kalman_a, dt,
                    q_db2, r_db2, p0_db2)
                # the slow bank shares ``init`` with the fast one
                est_slow[b, j, side], var_slow[b, j, side] = _kalman(
                    est_slow[b, j, side], var_slow[b, j, side], initialised, ok, measurement, separation,
                    kalman_a, dt, slow_q_db2, r_db2, p0_db2)
                init[b, j, side] = initialised or ok
                unheard = 0.0 if ok else unheard_s[b, j, side] + dt
                unheard_s[b, j, side] = unheard if has_side else 0.0
                raw[b, j, side] = measurement if ok else 0.0
                received[b, j, side] = ok
            near = (init[b, j, FRONT] and init[b, j, BACK]
                    and abs(est_slow[b, j, FRONT] - est_slow[b, j, BACK]) < prm[P_SETTLE_BAND])
            settled_s[b, j] = settled_s[b, j] + dt if near else 0.0


@inline_kernel
def _split_range(x, exponent, first, stop):
    """np.frexp of x[first:stop] in place: x[i] becomes its mantissa m in [0.5, 1) and
    exponent[i] its exponent (as a float), by the bits (so the loop runs on SIMD lanes).
    A value that is not a positive normal float (rng._special) is left as it is, its
    exponent NaN. Returns how many there were."""
    bits = x.view(np.uint64)
    specials = 0
    for i in range(first, stop):
        word = bits[i]
        field = word >> np.uint64(52)  # the sign bit too: a negative x reads >= 2048
        special = field - np.uint64(1) >= np.uint64(2046)  # 0 (zero, subnormal), 2047 and up
        exponent[i] = np.nan if special else np.float64(np.int64(field) - 1022)
        bits[i] = word if special else (word & _FRACTION_BITS) | _HALF_EXPONENT_BITS
        specials += special
    return specials


@inline_kernel
def _log_terms(m, e):
    """rng._reduced_log of one number from frexp's m and e: (k, f, f^2 / 2, s (f^2 / 2 + R))."""
    low = m < _SQRT_HALF
    m = 2.0 * m if low else m
    k = e - 1.0 if low else e
    f = m - 1.0
    s = f / (2.0 + f)
    z = s * s
    w = z * z
    r = z * (_LG1 + w * (_LG3 + w * (_LG5 + w * _LG7))) + w * (_LG2 + w * (_LG4 + w * _LG6))
    half_f2 = 0.5 * f * f
    return k, f, half_f2, s * (half_f2 + r)


@inline_kernel
def _ln_of(m, e):
    """rng.ln of one number from frexp's split (m, e)."""
    k, f, half_f2, s_r = _log_terms(m, e)
    return k * _LN2_HI - ((half_f2 - (s_r + k * _LN2_LO)) - f)


@inline_kernel
def _log10_of(m, e):
    """rng.log10 of one number from frexp's split (m, e)."""
    k, f, half_f2, s_r = _log_terms(m, e)
    return (k * _LOG10_2_LO + _INV_LN10 * (f - (half_f2 - s_r))) + k * _LOG10_2_HI


@kernel
def log10_into(x, exponent):
    """x = rng.log10(x) in place, flat arrays (exponent: scratch of x's size), bit-identical."""
    n = x.shape[0]
    specials = _split_range(x, exponent, 0, n)
    for i in range(n):
        e = exponent[i]
        value = _log10_of(x[i], e)
        x[i] = x[i] if np.isnan(e) else value
    for i in range(n if specials else 0):
        if np.isnan(exponent[i]):  # the special inputs, as they were (_split_range)
            x[i] = math.log10(x[i])


@inline_kernel
def _cos_2pi(u):
    """rng.cos_2pi of one number: the same operations in the same order."""
    q = math.floor(4.0 * u + 0.5)
    w = u - 0.25 * q
    z = w * w
    c = ((((((((_C8 * z + _C7) * z + _C6) * z + _C5) * z + _C4) * z + _C3) * z + _C2) * z + _C1) * z + _C0)
    s = ((((((((_S8 * z + _S7) * z + _S6) * z + _S5) * z + _S4) * z + _S3) * z + _S2) * z + _S1) * z + _S0)
    s = s * w
    value = s if (q == 1.0) | (q == 3.0) else c
    return -value if (q == 1.0) | (q == 2.0) else value


@kernel
def normals_into(one_minus_u1, u2, exponent):
    """rng.normal's normals of flat arrays, written over ``u2``, 1 - u1 overwritten
    (exponent: scratch of their size): frexp's split (_split_range), then rng.ln's
    logarithm and _box_muller in one loop without branches, on SIMD lanes. Every 1 - u1
    is a multiple of 2^-53 in (0, 1], so none is special (the normals no reading uses come
    out too, and are never read).

    A serial call of its own, in the parallel path too: inlined into the radio kernel, or
    spread over numba's thread pool, it makes a step slower (by about 150 and 50 us at
    1,024 environments on two cores)."""
    _normals_range(one_minus_u1, u2, exponent, u2.shape[0])


@inline_kernel
def _normals_range(one_minus_u1, u2, exponent, n):
    """normals_into of the first n elements."""
    _split_range(one_minus_u1, exponent, 0, n)
    for i in range(n):
        u2[i] = _box_muller(_ln_of(one_minus_u1[i], exponent[i]), u2[i])


@inline_kernel
def _box_muller(ln_u, u2):
    """rng.normal's sqrt(-2 ln(1 - u1)) cos_2pi(u2) from ln(1 - u1)."""
    return math.sqrt(-2.0 * ln_u) * _cos_2pi(u2)


@inline_kernel
def _packet(has_side, true_db, noise_db, loss_u, packet_loss, lost_db, blacked_out):
    """One packet (rssi measure): (received, raw RSSI). Lost at random, when its RSSI
    reads past lost, and when either end is blacked out."""
    value = true_db + noise_db
    ok = has_side & (loss_u >= packet_loss) & (value <= lost_db) & (not blacked_out)
    return ok, value


@inline_kernel
def _fading_step(has_side, initialised, fading_db, draw, std_db, keep, innovation_db):
    """ChainSim._fading of one side: the next fading, dB."""
    if not has_side:
        return 0.0
    if initialised:
        return keep * fading_db + innovation_db * draw
    return std_db * draw


@inline_kernel
def _kalman(estimate, variance, initialised, ok, measurement, separation, kalman_a, dt, q_db2, r_db2,
            p0_db2):
    """kalman.kalman_step of one filter: (estimate, variance)."""
    if ok and not initialised:
        return measurement, p0_db2
    predicted = estimate + kalman_a * separation * dt
    predicted_var = variance + q_db2
    if ok:
        # the gain's division only where a measurement uses it
        gain = predicted_var / (predicted_var + r_db2)
        return predicted + gain * (measurement - predicted), (1.0 - gain) * predicted_var
    if not initialised:
        # filters never initialised stay empty
        return 0.0, p0_db2
    return predicted, predicted_var


@parallel_kernel
def _advance_parallel(slots, action, state, geometry, prm, config, ratio, ten_alpha, wall_db,
                      one_minus_u1, phase, tof_noise, joined):
    size = action.shape[0]
    n_edges, n_columns = geometry[5].shape[1], geometry[11].shape[1]
    for chunk in prange((size + PARALLEL_CHUNK - 1) // PARALLEL_CHUNK):
        first = np.int64(chunk) * PARALLEL_CHUNK  # prange's index is unsigned
        stop = min(first + PARALLEL_CHUNK, size)
        scratch = link_scratch(n_edges, n_columns, state[3].shape[1])
        if config[4]:  # two_d
            _advance_range_2d(first, stop, slots, action, state, geometry, prm, config, ratio,
                              ten_alpha, wall_db, one_minus_u1, phase, tof_noise, joined, scratch)
        else:
            _advance_range_centerline(first, stop, slots, action, state, geometry, prm, config, ratio,
                                      ten_alpha, wall_db, one_minus_u1, phase, tof_noise, joined, scratch)


@parallel_kernel
def _radio_parallel(slots, state, settled_s, sway_ms2, fading_db, prm, ten_alpha, wall_db, log10_ratio,
                    normals, fading_normals, link_true, bottleneck, connected):
    size = link_true.shape[0]
    for chunk in prange((size + PARALLEL_CHUNK - 1) // PARALLEL_CHUNK):
        first = np.int64(chunk) * PARALLEL_CHUNK
        _radio_range(first, min(first + PARALLEL_CHUNK, size), slots, state, settled_s, sway_ms2, fading_db,
                     prm, ten_alpha, wall_db, log10_ratio, normals, fading_normals, link_true, bottleneck,
                     connected)


# ------------------------------------------------------------------ observation
_I = OBS_INDEX
(O_ACTIVE, O_FRONT_RAW_VALID, O_FRONT_RAW, O_BACK_RAW_VALID, O_BACK_RAW, O_FRONT_FILT_VALID,
 O_BACK_FILT_VALID, O_FRONT_FILT, O_BACK_FILT, O_FRONT_VAR, O_BACK_VAR, O_OWN_SPEED, O_FRONT_SPEED,
 O_BACK_SPEED, O_FRONT_IS_HEAD, O_BACK_IS_BASE, O_FRONT_TAKEOFF, O_BACK_TAKEOFF, O_FRONT_LOST_MARGIN,
 O_BACK_LOST_MARGIN, O_FRONT_LOST, O_BACK_LOST, O_FRONT_SLOW, O_BACK_SLOW, O_LAST_COMMAND, O_SETTLED,
 O_SWAY) = (
    _I["active"], _I["front_raw_valid"], _I["front_raw"], _I["back_raw_valid"], _I["back_raw"],
    _I["front_filtered_valid"], _I["back_filtered_valid"], _I["front_filtered"], _I["back_filtered"],
    _I["front_variance"], _I["back_variance"], _I["own_speed"], _I["front_speed"], _I["back_speed"],
    _I["front_is_head"], _I["back_is_base"], _I["front_margin_takeoff"], _I["back_margin_takeoff"],
    _I["front_margin_lost"], _I["back_margin_lost"], _I["front_lost"], _I["back_lost"], _I["front_slow"],
    _I["back_slow"], _I["last_command"], _I["settled"], _I["sway"])
_SIDE_FIELDS = ((O_FRONT_RAW_VALID, O_FRONT_RAW, O_FRONT_FILT_VALID, O_FRONT_FILT, O_FRONT_VAR, O_FRONT_SPEED,
                 O_FRONT_TAKEOFF, O_FRONT_LOST_MARGIN, O_FRONT_LOST, O_FRONT_SLOW),
                (O_BACK_RAW_VALID, O_BACK_RAW, O_BACK_FILT_VALID, O_BACK_FILT, O_BACK_VAR, O_BACK_SPEED,
                 O_BACK_TAKEOFF, O_BACK_LOST_MARGIN, O_BACK_LOST, O_BACK_SLOW))


@inline_kernel
def _obs32(value):
    """One observation field as the reference stores it: float32, then clipped."""
    return min(max(np.float32(value), np.float32(OBS_LOW)), np.float32(OBS_HIGH))


@inline_kernel
def _observe_range(first, stop, status, received, raw, init, est, var, est_slow, settled_s, sway_ms2, flow,
                   neigh_speed, neighbours, unheard_s, relay_cmd, prm, obs):
    """ChainSim.observations of environments first..stop-1: every field computed in
    float64, stored once as float32, clipped (_obs32; the 0/1 flags need no clip; zero
    where the reference leaves its zeros)."""
    r = status.shape[1]
    n = r + 2
    for b in range(first, stop):
        for i in range(r):
            j = i + 1
            if status[b, i] != FLYING:
                for f in range(OBS_SIZE):
                    obs[b, i, f] = 0.0
                continue
            obs[b, i, O_ACTIVE] = 1.0
            obs[b, i, O_OWN_SPEED] = _obs32(flow[b, j] / prm[P_MAX_SPEED])
            obs[b, i, O_FRONT_IS_HEAD] = 1.0 if neighbours[b, j, FRONT] == 0 else 0.0
            obs[b, i, O_BACK_IS_BASE] = 1.0 if neighbours[b, j, BACK] == n - 1 else 0.0
            obs[b, i, O_LAST_COMMAND] = _obs32(relay_cmd[b, i] / prm[P_MAX_SPEED])
            obs[b, i, O_SETTLED] = _obs32(settled_s[b, j] / (settled_s[b, j] + prm[P_SETTLE_SCALE]))
            obs[b, i, O_SWAY] = _obs32(sway_ms2[b, j] / (prm[P_MAX_SPEED] * prm[P_MAX_SPEED]))
            for side in range(2):
                (f_raw_valid, f_raw, f_filt_valid, f_filt, f_var, f_speed, f_takeoff, f_lost_margin,
                 f_lost, f_slow) = _SIDE_FIELDS[side]
                heard = received[b, j, side]
                obs[b, i, f_raw_valid] = 1.0 if heard else 0.0
                raw_db = raw[b, j, side]
                obs[b, i, f_raw] = _obs32((raw_db - RSSI_CENTER_DB) / RSSI_SCALE_DB) if heard else 0.0
                e = est[b, j, side]
                valid = init[b, j, side]
                obs[b, i, f_filt_valid] = 1.0 if valid else 0.0
                obs[b, i, f_filt] = _obs32((e - RSSI_CENTER_DB) / RSSI_SCALE_DB) if valid else 0.0
                obs[b, i, f_takeoff] = _obs32((prm[P_TAKEOFF] - e) / RSSI_SCALE_DB) if valid else 0.0
                obs[b, i, f_lost_margin] = _obs32((prm[P_LOST] - e) / RSSI_SCALE_DB) if valid else 0.0
                obs[b, i, f_slow] = (_obs32((est_slow[b, j, side] - RSSI_CENTER_DB) / RSSI_SCALE_DB)
                                     if valid else 0.0)
                obs[b, i, f_var] = _obs32(var[b, j, side] / VAR_SCALE_DB2)
                obs[b, i, f_speed] = _obs32(neigh_speed[b, j, side] / prm[P_MAX_SPEED])
                lost = unheard_s[b, j, side] >= prm[P_TIMEOUT] or (valid and e > prm[P_LOST])
                obs[b, i, f_lost] = 1.0 if lost else 0.0


@nrt_free_kernel
def _observe(status, received, raw, init, est, var, est_slow, settled_s, sway_ms2, flow, neigh_speed,
             neighbours, unheard_s, relay_cmd, prm, obs):
    """ChainSim.observations (B, R, OBS_SIZE)."""
    _observe_range(0, status.shape[0], status, received, raw, init, est, var, est_slow, settled_s, sway_ms2,
                   flow, neigh_speed, neighbours, unheard_s, relay_cmd, prm, obs)


@parallel_kernel
def _observe_parallel(status, received, raw, init, est, var, est_slow, settled_s, sway_ms2, flow, neigh_speed,
                      neighbours, unheard_s, relay_cmd, prm, obs):
    """_observe on numba's thread pool."""
    size = status.shape[0]
    for chunk in prange((size + PARALLEL_CHUNK - 1) // PARALLEL_CHUNK):
        first = np.int64(chunk) * PARALLEL_CHUNK
        _observe_range(first, min(first + PARALLEL_CHUNK, size), status, received, raw, init, est, var,
                       est_slow, settled_s, sway_ms2, flow, neigh_speed, neighbours, unheard_s, relay_cmd,
                       prm, obs)


# ----------------------------------------------------------------------- driver
def slot_tuple(n_slots: int, batch_size: int) -> tuple:
    """The slot count handed to the advance and radio kernels, as the length of a tuple.

    A tuple's length is part of its numba type, so each slot count gets kernels of its
    own (compiled once, then loaded from numba's cache), in which ``len(slots)`` is a
    constant: LLVM unrolls the loops over slots and links and keeps fewer values in
    registers, which makes a step at 1,024 environments on one thread about a tenth
    faster. The price is a compilation per slot count (about 25 s for the serial
    centerline kernels, 27 s more for 2-D and 10 s for the parallel ones on two cores),
    so only batches of
    SPECIALIZE_MIN_BATCH environments and more get them unless SPECIALIZE_ENV says
    otherwise; the empty tuple selects the kernels that read the count from the arrays.
    """
    text = os.environ.get(SPECIALIZE_ENV, "auto").strip().lower()
    if text not in ("auto", "1", "0"):
        raise ValueError(f"{SPECIALIZE_ENV}: must be auto, 1 or 0, got {text!r}")
    if text == "1" or (text == "auto" and batch_size >= SPECIALIZE_MIN_BATCH):
        return (0,) * n_slots
    return ()


def _threads_from_env() -> int:
    text = os.environ.get(THREADS_ENV, "1")
    try:
        threads = int(text)
    except ValueError:
        threads = 0
    if threads < 1:
        raise ValueError(f"{THREADS_ENV}: must be an integer >= 1, got {text!r}")
    return threads


class FastPath:
    """The kernels bound to one ChainSim (its parameters; its arrays are read at each call)."""

    def __init__(self, sim) -> None:
        self.prm = param_vector(sim.params, sim.head)
        self.substeps = int(sim.params.physics_substeps)
        self.two_d = sim.dynamics == "2d"
        #: the slot count as a type, or () (slot_tuple)
        self.slots = slot_tuple(sim.n_slots, sim.batch_size)
        #: the kernels' switches: physics sub-steps, head script, the base's raw take-off
        #: signal, the shadowing mode, 2-D dynamics
        self.config = (self.substeps, _HEAD_MODES[sim.head.mode], sim.base_signal == "raw",
                       _SHADOW_MODES[sim.params.shadowing], self.two_d)
        self._tunnels = None
        self._n_slots = sim.n_slots
        self._geometry_arrays: tuple = ()
        self._link_scratch: tuple = ()
        self._warm = False
        self._advance_state = operator.attrgetter(*ADVANCE_ARRAYS)
        self._radio_state = operator.attrgetter(*RADIO_ARRAYS)
        b, n = sim.batch_size, sim.n_slots
        #: d / d0 (then its log10), 10 alpha, the multi-wall loss, 1 - u1 (then its log) and
        #: the Box-Muller phases (rows: the step's 3 n - 3 usable normals; columns:
        #: environments; see _block_draws)
        self._scratch = (np.empty((b, n - 1)), np.empty((b, n - 1)), np.empty((b, n - 1)),
                         np.empty((3 * n - 3, b)), np.empty((3 * n - 3, b)))
        #: the ToF noise's 1 - u1 and normals, per environment as many as it reads (2-D only,
        #: see tof_normals)
        self._tof_noise = np.empty((2, b, 4 * self.substeps * n) if self.two_d else (2, 1, 1))
        #: the exponents of the logarithm passes (log10_into, normals_into, tof_normals), as long as
        #: the largest
        self._exponents = np.empty(max(self._scratch[3].size, self._tof_noise.shape[2]))
        #: threads that step a batch of at least PARALLEL_MIN_BATCH environments
        self.threads = _threads_from_env()
        #: the fading draws' stand-in while the fading is off (the kernel reads none)
        self._no_fading = np.zeros((1, 1, 2))

    def _geometry(self, tunnels) -> tuple:
        """The kernels' ``geometry`` tuple, kept while the tunnels are: TunnelBatch's
        seg_start, seg_tangent, cum_s, segments per tunnel, seg_heading, edges, length,
        seg_length, seg_mask, the headings' cos and sin, and the edge columns (edge_columns)."""
        if tunnels is not self._tunnels:
            tb = tunnels
            # segment counts, and the headings' cos/sin as the reference's numpy calls give them
            self._geometry_arrays = (
                tb.seg_start, tb.seg_tangent, tb.cum_s, tb.seg_mask.sum(axis=1).astype(np.int64),
                tb.seg_heading, tb.edges, tb.length, tb.seg_length, tb.seg_mask, np.cos(tb.seg_heading),
                np.sin(tb.seg_heading), *edge_columns(tb.edges))
            self._link_scratch = link_scratch(tb.edges.shape[1], self._geometry_arrays[-1].shape[1],
                                              self._n_slots)
            self._tunnels = tunnels
        return self._geometry_arrays

    def warm_up(self, sim) -> None:
        """Run every kernel once on a copy of the sim's arrays: numba compiles them (or
        loads them from its cache) on a first call, which can take seconds."""
        if self._warm:
            return
        twin = copy.copy(sim)
        for name in STATE_ARRAYS:
            setattr(twin, name, getattr(sim, name).copy())
        self.step(twin, np.zeros((sim.batch_size, sim.n_relays)))
        self.observations(twin)
        self._warm = True

    def step(self, sim, action: np.ndarray) -> StepResult:
        """One control step of every environment, in place on the sim's arrays."""
        b, n = sim.batch_size, sim.n_slots
        geometry = self._geometry(sim.tunnels)
        parallel = self.threads > 1 and b >= PARALLEL_MIN_BATCH
        if parallel:
            numba.set_num_threads(min(self.threads, numba.config.NUMBA_NUM_THREADS))
        ratio, ten_alpha, wall_db, one_minus_u1, phase = self._scratch
        joined = np.empty((b, n - 2), dtype=bool)
        tof_noise = self._tof_noise
        if self.two_d:
            tof_normals(sim.keys, sim.step_count, self.substeps, sim.status, tof_noise[0], tof_noise[1],
                        self._exponents)
        args = (self.slots, action, self._advance_state(sim), geometry, self.prm, self.config, ratio,
                ten_alpha, wall_db, one_minus_u1, phase, tof_noise[1], joined)
        if parallel:
            _advance_parallel(*args)
        elif self.two_d:
            _advance_range_2d(0, b, *args, self._link_scratch)
        else:
            _advance_range_centerline(0, b, *args, self._link_scratch)
        # the logarithms on SIMD lanes, from IEEE operations (rng.log10, rng.ln)
        log10_into(ratio.reshape(-1), self._exponents[:ratio.size])
        # in place: phase holds the normals
        normals_into(one_minus_u1.reshape(-1), phase.reshape(-1), self._exponents[:phase.size])
        link_true = np.empty((b, n - 1))
        bottleneck = np.empty(b)
        connected = np.empty(b, dtype=bool)
        normals = phase
        args = (self.slots, self._radio_state(sim), sim.settled_s, sim.sway_ms2, sim.fading_db, self.prm,
                ten_alpha, wall_db, ratio, normals, self.fading_normals(sim), link_true, bottleneck,
                connected)
        if parallel:
            _radio_parallel(*args)
        else:
            _radio_range(0, b, *args)
        sim._link_true = link_true
        return StepResult(link_true, bottleneck, connected, joined)

    def fading_normals(self, sim) -> np.ndarray:
        """The radio kernel's fading draws for this step, as the reference makes them
        (ChainSim._fading), or a stand-in while the fading is off (the kernel reads none)."""
        if sim.params.fading_std_db > 0:
            return crng.normal(sim.keys, sim.step_count, STREAM_FADING, (sim.n_slots, 2))
        return self._no_fading

    def observations(self, sim) -> np.ndarray:
        """ChainSim.observations: (B, R, OBS_SIZE) float32."""
        obs = np.empty((sim.batch_size, sim.n_relays, OBS_SIZE), dtype=np.float32)
        parallel = self.threads > 1 and sim.batch_size >= PARALLEL_MIN_BATCH
        if parallel:
            numba.set_num_threads(min(self.threads, numba.config.NUMBA_NUM_THREADS))
        (_observe_parallel if parallel else _observe)(
            sim.status, sim.received, sim.raw, sim.init, sim.est, sim.var, sim.est_slow, sim.settled_s,
            sim.sway_ms2, sim.flow, sim.neigh_speed, sim.neighbours, sim.unheard_s, sim.relay_cmd, self.prm,
            obs)
        return obs
