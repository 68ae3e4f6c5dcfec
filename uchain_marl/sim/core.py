"""The batched simulation core: B chains of drones stepping together.

Slots of every environment: ``0`` is the head, ``1..R`` the relay pool in
launch order, ``R + 1`` the base. The chain is the head, the relays in flight
(slot order) and the base: a relay's front neighbour is the previous member,
its back neighbour the next, so a relay launched later joins between the base
and the last launched relay. All state lives in arrays of shape (B, slots);
a step has no per-drone or per-environment Python loop.

One control step (``control_dt_s``):

1. the head's script speed, cut by the head override (it backs off near lost or on a
   silent back link, and waits for the chain while a relay is left to launch);
2. the relays' commanded forward speeds (actions in [-1, 1] x top speed),
   replaced by the onboard safety rules (lost back link: roll back toward the
   base; lost front link: hover; too close: push apart);
3. ``physics_substeps`` of dynamics: velocity-controlled point masses with
   speed and acceleration limits and yaw, and the ToF centering policy
   (``dynamics="2d"``), or motion along the centerline only
   (``dynamics="centerline"``, the fast training mode: drones sit exactly on
   the centerline, facing along it, so link RSSI equals 2-D mode with perfect
   centering);
4. take-off: arming relays join at the base, the base may launch the next one;
5. radio: every member hears each neighbour with noise and packet loss,
   updates its per-link Kalman filter with the separation speed from its own
   optic flow and the neighbour's reported speed (predict only when a packet
   is lost).
"""

from __future__ import annotations

import numpy as np

from .. import limits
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
    chain_neighbours,
    tof_directions,
)
from .faults import FaultInjector
from .kalman import kalman_step
from .observation import (
    OBS_INDEX,
    OBS_SIZE,
    RSSI_CENTER_DB,
    RSSI_SCALE_DB,
    VAR_SCALE_DB2,
    settled_fraction,
    sway_average,
    sway_field,
)
from .radio import RadioModel, RadioParams, fading_weights
from .rules import lost_flags, onboard_rules
from .scenario import HeadScript, Scenario
from .tunnel import Tunnel, TunnelBatch

#: minimum gap between random initial positions, metres
RANDOM_START_GAP_M = 0.3
#: candidates drawn for a connected random start, and the margin under the lost threshold, dB
RANDOM_START_CANDIDATES = 256
RANDOM_START_MARGIN_DB = 3.0
#: ``backend`` choices: numba's compiled step where eligible ("auto"), or one of them
BACKENDS = ("auto", "numpy", "numba")


class ChainSim:
    """B environments of one scenario (tunnels may differ when procedural).

    ``noise_var_db2`` and ``packet_loss`` may be overridden per environment
    (arrays (B,)) for domain randomisation and fault injection.
    """

    def __init__(
        self,
        scenario: Scenario,
        batch_size: int = 1,
        dynamics: str | None = None,
        base_signal: str = "filtered",
        backend: str = "auto",
    ):
        if batch_size < 1:
            raise ValueError(f"batch_size: must be >= 1, got {batch_size}")
        if base_signal not in ("filtered", "raw"):
            raise ValueError(f"base_signal: must be 'filtered' or 'raw', got {base_signal!r}")
        self.scenario = scenario
        self.params: RadioParams = scenario.radio
        self.batch_size = batch_size
        self.dynamics = dynamics or scenario.dynamics
        if self.dynamics not in ("2d", "centerline"):
            raise ValueError(f"dynamics: must be '2d' or 'centerline', got {self.dynamics!r}")
        self.base_signal = base_signal
        self.n_relays = scenario.relays
        self.n_slots = self.n_relays + 2
        self.head: HeadScript = scenario.head
        self.dt = self.params.control_dt_s
        self.noise_var_db2 = np.full(batch_size, self.params.noise_var_db2)
        self.packet_loss = np.full(batch_size, self.params.packet_loss)
        self.tunnels: TunnelBatch | None = None
        self._alloc()
        self.faults = None
        if scenario.faults:
            self.faults = FaultInjector(self, scenario.faults)
        self._fast = self._fast_path(backend)
        #: the backend that steps this sim: "numba" or "numpy"
        self.backend = "numpy" if self._fast is None else "numba"

    def _fast_path(self, backend: str):
        """The numba fast path (sim/fastpath.py) when ``backend`` asks for it and it applies."""
        if backend not in BACKENDS:
            raise ValueError(f"backend: must be one of {BACKENDS}, got {backend!r}")
        if backend == "numpy":
            return None
        from . import fastpath  # loads numba (half a second): only sims that may use it pay

        reason = fastpath.ineligible_reason(self.params)
        if reason is not None:
            if backend == "numba":
                raise ValueError(f"backend: 'numba' does not implement {reason}")
            return None
        return fastpath.FastPath(self)

    # ------------------------------------------------------------------ setup
    def _alloc(self) -> None:
        b, n = self.batch_size, self.n_slots
        self.keys = np.zeros(b, dtype=np.uint64)
        self.step_count = np.zeros(b, dtype=np.int64)
        self.t = np.zeros(b)
        self.s = np.zeros((b, n))
        self.xy = np.zeros((b, n, 2))
        self.yaw = np.zeros((b, n))
        self.v_body = np.zeros((b, n, 2))
        self.v_along = np.zeros((b, n))
        self.status = np.full((b, self.n_relays), GROUND, dtype=np.int8)
        self.arm_timer = np.zeros((b, self.n_relays))
        self.since_launch = np.full(b, np.inf)
        self.est = np.zeros((b, n, 2))
        self.var = np.full((b, n, 2), self.params.kalman_p0_db2)
        #: the slow filter bank (kalman_slow_q_db2): initialised with the fast one, so it
        #: shares ``init``
        self.est_slow = np.zeros((b, n, 2))
        self.var_slow = np.full((b, n, 2), self.params.kalman_p0_db2)
        self.init = np.zeros((b, n, 2), dtype=bool)
        #: seconds each member's slow link estimates have differed by less than
        #: settle_band_db (0 without both estimates)
        self.settled_s = np.zeros((b, n))
        #: each member's exponential average of its lateral speed squared (observation
        #: field ``sway``), m^2/s^2
        self.sway_ms2 = np.zeros((b, n))
        self.unheard_s = np.zeros((b, n, 2))
        self.neigh_speed = np.zeros((b, n, 2))
        self.neighbours = np.zeros((b, n, 2), dtype=np.int64)
        self.raw = np.zeros((b, n, 2))
        #: the time-correlated fading each member reads on each side (fading_std_db), dB
        self.fading_db = np.zeros((b, n, 2))
        self.received = np.zeros((b, n, 2), dtype=bool)
        self.flow = np.zeros((b, n))
        self.relay_cmd = np.zeros((b, self.n_relays))
        self.head_cmd = np.zeros(b)
        self.tof = np.full((b, n, 4), self.params.tof_range_m)
        self.tof_ok = np.ones((b, n), dtype=bool)
        self.flow_ok = np.ones((b, n), dtype=bool)
        self.blackout = np.zeros((b, n), dtype=bool)
        #: per-slot speed limit (the head_too_fast fault raises the head's), m/s
        self.speed_limit_mps = np.full((b, n), self.params.max_speed_mps)
        #: the head's commanded speed when a fault overrides its script (NaN: no override), m/s
        self.head_speed_override_mps = np.full(b, np.nan)
        self.launches = np.zeros(b, dtype=np.int64)
        #: the head's forward speed set from outside (the Crazyflie bridge's setpoints), used
        #: instead of the script where not NaN; an input, so reset() leaves it alone, m/s
        self.external_head_speed_mps = np.full(b, np.nan)

    def reset(self, seed: int | np.ndarray | None = None, mask: np.ndarray | None = None) -> None:
        """Reset all environments, or those in ``mask``, with seed(s).

        Environment k gets seed ``seed + k`` when one integer is given.
        """
        b = self.batch_size
        if seed is None:
            seed = self.scenario.seed
        try:
            seeds = np.asarray(seed, dtype=np.int64)
        except (OverflowError, TypeError, ValueError):
            raise ValueError(f"seed: seeds must be integers in [0, 2**63 - 1], "
                             f"got {limits.shown(seed)}") from None
        if seeds.ndim == 0:
            if int(seeds) > limits.MAX_SEED - (b - 1):
                raise ValueError(f"seed: {int(seeds)} and the next {b - 1} seeds (one per "
                                 f"environment) pass 2**63 - 1")
            seeds = seeds + np.arange(b)
        if seeds.shape != (b,):
            raise ValueError(f"seed: expected one seed or {b}, got shape {seeds.shape}")
        if np.any(seeds < 0):
            raise ValueError("seed: seeds must be non-negative")
        mask = np.ones(b, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
        idx = np.flatnonzero(mask)
        if len(idx) == 0:
            return
        self._reset_tunnels(idx, seeds)
        self.keys[idx] = crng.seed_key(seeds[idx].astype(np.uint64))
        self.step_count[idx] = 0
        self.t[idx] = 0.0
        self.since_launch[idx] = np.inf
        self.launches[idx] = 0
        n, r = self.n_slots, self.n_relays
        s0 = np.zeros((len(idx), n))
        s0[:, 0] = self.head.initial_position_m()
        status = np.full((len(idx), r), GROUND, dtype=np.int8)
        if self.scenario.start == "random" and r > 0:
            for row, k in enumerate(idx):
                s0[row, 1 : r + 1] = self._connected_random_start(int(seeds[k]), int(k))
            status[:] = FLYING
            self.launches[idx] = r
        self.status[idx] = status
        self.arm_timer[idx] = 0.0
        xy, heading = self._tunnel_point(s0, idx)
        self.s[idx] = s0
        self.xy[idx] = xy
        self.yaw[idx] = heading
        self.v_body[idx] = 0.0
        self.v_along[idx] = 0.0
        self.relay_cmd[idx] = 0.0
        self.head_cmd[idx] = 0.0
        for arr, value in ((self.est, 0.0), (self.est_slow, 0.0), (self.settled_s, 0.0), (self.sway_ms2, 0.0),
                           (self.unheard_s, 0.0), (self.neigh_speed, 0.0), (self.raw, 0.0), (self.flow, 0.0),
                           (self.fading_db, 0.0),
                           (self.tof, self.params.tof_range_m)):
            arr[idx] = value
        self.var[idx] = self.params.kalman_p0_db2
        self.var_slow[idx] = self.params.kalman_p0_db2
        self.init[idx] = False
        self.received[idx] = False
        self.tof_ok[idx] = True
        self.flow_ok[idx] = True
        self.blackout[idx] = False
        self.speed_limit_mps[idx] = self.params.max_speed_mps
        self.head_speed_override_mps[idx] = np.nan
        if self.faults is not None:
            self.faults.reset(self, mask)
        self.neighbours[idx] = self._chain_neighbours()[idx]
        if self.dynamics == "2d":
            tof_before = self.tof.copy()
            self._read_tof(self.step_count * MAX_SUBSTEPS)
            self.tof = np.where(mask[:, None, None], self.tof, tof_before)
        self._sense(mask)
        self._radio(mask)
        if self._fast is not None:
            # compile (or load) the kernels now, not in the middle of a timed first step
            self._fast.warm_up(self)

    def _reset_tunnels(self, idx: np.ndarray, seeds: np.ndarray) -> None:
        """Fixed maps share one geometry row; procedural maps draw one per environment."""
        if self.scenario.tunnel is not None:
            if self.tunnels is None:
                self.tunnels = TunnelBatch([self.scenario.tunnel])
        else:
            if self.tunnels is None:
                self._tunnel_list: list[Tunnel] = [None] * self.batch_size  # type: ignore[list-item]
            for k in idx:
                self._tunnel_list[k] = self.scenario.tunnel_for_seed(int(seeds[k]))
            self.tunnels = TunnelBatch(self._tunnel_list)
        self.radio = RadioModel(self.params, self.tunnels)

    def tunnel_of(self, env: int) -> Tunnel:
        """The tunnel environment ``env`` flies (fixed maps share one geometry row)."""
        tunnels = self.tunnels.tunnels
        return tunnels[min(env, len(tunnels) - 1)]

    def _connected_random_start(self, seed: int, env: int) -> np.ndarray:
        """Random ordered relay positions whose chain is connected.

        Candidates are drawn uniformly (ordered, at least RANDOM_START_GAP_M
        apart) and the first whose true links all read under the lost
        threshold (less RANDOM_START_MARGIN_DB) is kept: a relay that hears
        nobody hovers, so a disconnected start says nothing about convergence.
        If none of the candidates qualifies, the one with the best bottleneck.
        """
        rng = np.random.default_rng([seed, 11])
        head_m = self.head.initial_position_m()
        cand = np.stack([_ordered_random(rng, self.n_relays, head_m)
                         for _ in range(RANDOM_START_CANDIDATES)])
        s = np.concatenate([np.full((len(cand), 1), head_m), cand, np.zeros((len(cand), 1))], 1)
        rows = self.tunnels.rows(np.full(len(cand), env))
        xy, _ = rows.point_at(s)
        true = RadioModel(self.params, rows).true_rssi(xy[:, :-1], xy[:, 1:])
        bottleneck = true.max(axis=1)
        ok = np.flatnonzero(bottleneck <= self.params.rssi_lost_db - RANDOM_START_MARGIN_DB)
        return cand[ok[0]] if len(ok) else cand[int(np.argmin(bottleneck))]

    def _tunnel_point(self, s: np.ndarray, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Centerline points for the environments ``idx`` (rows of s)."""
        return self.tunnels.rows(idx).point_at(s)

    # ---------------------------------------------------------------- helpers
    @property
    def members(self) -> np.ndarray:
        """Chain members (B, slots): head, flying relays, base."""
        m = np.ones((self.batch_size, self.n_slots), dtype=bool)
        m[:, 1:-1] = self.status == FLYING
        return m

    def _chain_neighbours(self) -> np.ndarray:
        """Front and back neighbour slot of every slot, (B, slots, 2)."""
        return chain_neighbours(self.status)

    def link_true_db(self) -> np.ndarray:
        """True RSSI of each member's back link, (B, R + 1), NaN where not a member."""
        back = self.neighbours[:, :-1, BACK]
        p = self.xy[:, :-1]
        q = np.take_along_axis(self.xy, back[..., None], axis=1)
        yaw_q = np.take_along_axis(self.yaw, back, axis=1)
        true = self.radio.true_rssi(p, q, self.yaw[:, :-1], yaw_q)
        return np.where(self.members[:, :-1], true, np.nan)

    # ------------------------------------------------------------------- step
    def step(self, relay_action: np.ndarray) -> StepResult:
        """Advance one control step with relay actions (B, R) in [-1, 1]."""
        prm = self.params
        b, r = self.batch_size, self.n_relays
        action = np.asarray(relay_action, dtype=float)
        if action.shape != (b, r):
            raise ValueError(f"relay actions: expected shape {(b, r)}, got {action.shape}")
        if not np.isfinite(action).all():
            raise ValueError("relay actions: contain NaN or infinite values")
        if self.faults is not None:
            self.faults.apply(self)
        if self._fast is not None:
            return self._fast.step(self, np.ascontiguousarray(action))
        cmd = np.zeros((b, self.n_slots))
        cmd[:, 1:-1] = np.clip(action, -1.0, 1.0) * prm.max_speed_mps
        cmd[:, 0] = self._head_command()
        cmd = self.apply_onboard_rules(cmd)
        if self.head.mode == "static":
            # a static head holds its position (paper Fig. 4A-C) unless a fault or the
            # bridge drives it
            scripted = np.isnan(self.head_speed_override_mps) & np.isnan(self.external_head_speed_mps)
            cmd[:, 0] = np.where(scripted, 0.0, cmd[:, 0])
        cmd[:, 1:-1] = np.where(self.status == FLYING, cmd[:, 1:-1], 0.0)
        cmd[:, -1] = 0.0
        self.relay_cmd = cmd[:, 1:-1].copy()
        self.head_cmd = cmd[:, 0].copy()
        sub_dt = self.dt / prm.physics_substeps
        moving = self.members.copy()
        moving[:, -1] = False
        for sub in range(prm.physics_substeps):
            self._physics(cmd, moving, sub_dt, sub)
        if self.dynamics == "centerline":
            # positions on the centerline only matter once the sub-steps are done
            self.xy, self.yaw = self.tunnels.point_at(self.s)
        self.step_count += 1
        # time from the step index: a sum of control periods drifts off the step's start
        self.t = self.step_count * self.dt
        self.since_launch += self.dt
        joined = self._takeoff()
        self._sense(None)
        self._radio(None)
        true = self._link_true  # the radio pass computed it for this very state
        bottleneck = np.nanmax(true, axis=1)
        connected = np.all(np.where(np.isnan(true), -np.inf, true) <= prm.rssi_lost_db, axis=1)
        return StepResult(true, bottleneck, connected, joined)

    def _head_command(self) -> np.ndarray:
        speed = self.head.commanded_speed_mps(self.t)
        speed = np.where(np.isnan(self.external_head_speed_mps), speed, self.external_head_speed_mps)
        speed = np.where(np.isnan(self.head_speed_override_mps), speed, self.head_speed_override_mps)
        at_end = self.s[:, 0] >= self.tunnels.length - END_CLEARANCE_M
        at_start = self.s[:, 0] <= END_CLEARANCE_M
        speed = np.where(at_end & (speed > 0), 0.0, speed)
        return np.where(at_start & (speed < 0), 0.0, speed)

    def lost_flags(self) -> np.ndarray:
        """(B, slots, 2): the side is lost (not heard for the timeout, or estimate past lost)."""
        return lost_flags(self.params, self.est, self.init, self.unheard_s)

    def apply_onboard_rules(self, cmd: np.ndarray) -> np.ndarray:
        """The onboard safety rules (see :func:`uchain_marl.sim.rules.onboard_rules`)."""
        is_head = np.zeros(cmd.shape, dtype=bool)
        is_head[:, 0] = True
        relays_left = ((self.status == GROUND) | (self.status == ARMING)).any(axis=1)[:, None]
        return onboard_rules(self.params, cmd, self.est, self.init, self.unheard_s, is_head, relays_left)

    def _physics(self, cmd: np.ndarray, moving: np.ndarray, dt: float, sub: int) -> None:
        prm = self.params
        max_dv = prm.max_accel_mps2 * dt
        if self.dynamics == "centerline":
            v = self.v_along + np.clip(cmd - self.v_along, -max_dv, max_dv)
            v = np.where(moving, np.clip(v, -self.speed_limit_mps, self.speed_limit_mps), 0.0)
            self.v_along = v
            self.s = np.where(moving, self.s + v * dt, self.s)
            self.s = np.clip(self.s, 0.0, self.tunnels.length[:, None])
            self.v_body[..., 0] = v
            return
        push_x, lateral, yaw_rate = self._centering()
        target = np.stack([cmd + push_x, lateral], axis=-1)
        v = self.v_body + np.clip(target - self.v_body, -max_dv, max_dv)
        v[..., 0] = np.clip(v[..., 0], -self.speed_limit_mps, self.speed_limit_mps)
        v[..., 1] = np.clip(v[..., 1], -prm.max_lateral_mps, prm.max_lateral_mps)
        v = np.where(moving[..., None], v, 0.0)
        yaw = self.yaw + np.where(moving, yaw_rate, 0.0) * dt
        c, s_ = np.cos(yaw), np.sin(yaw)
        world_v = np.stack([c * v[..., 0] - s_ * v[..., 1], s_ * v[..., 0] + c * v[..., 1]], -1)
        new_xy = self._slide_along_walls(self.xy, self.xy + world_v * dt, moving)
        moved = (new_xy - self.xy) / dt
        # the drone's real ground velocity (what the optic flow sees) in the body frame
        v = np.stack([c * moved[..., 0] + s_ * moved[..., 1], -s_ * moved[..., 0] + c * moved[..., 1]], -1)
        self.xy = new_xy
        self.v_body = v
        self.yaw = yaw
        s_new, _, seg = self.tunnels.project(self.xy)
        tangent_heading = self.tunnels.segment_heading(seg)
        self.v_along = moved[..., 0] * np.cos(tangent_heading) + moved[..., 1] * np.sin(tangent_heading)
        self.s = s_new
        self._read_tof(self.step_count * MAX_SUBSTEPS + sub + 1)

    def _slide_along_walls(self, xy: np.ndarray, target: np.ndarray, moving: np.ndarray) -> np.ndarray:
        """Collision response: a move that would leave the free space slides along the
        nearest wall (its component along that wall), or stops if that fails too."""
        blocked = moving & ~self.tunnels.inside(target)
        if not blocked.any():
            return target
        env, slot = np.nonzero(blocked)
        start = xy[env, slot]
        step = target[env, slot] - start
        edges = self.tunnels.edges[env if self.tunnels.size > 1 else np.zeros_like(env)]
        a, b = edges[:, :, 0], edges[:, :, 1]
        ab = b - a
        length2 = np.maximum(np.einsum("kei,kei->ke", ab, ab), MIN_WALL_LENGTH2_M2)
        along = np.clip(np.einsum("kei,kei->ke", start[:, None] - a, ab) / length2, 0.0, 1.0)
        foot = a + along[..., None] * ab
        nearest = np.argmin(np.einsum("kei,kei->ke", start[:, None] - foot, start[:, None] - foot), 1)
        tangent = ab[np.arange(len(env)), nearest] / np.sqrt(length2[np.arange(len(env)), nearest])[:, None]
        slid = start + np.einsum("ki,ki->k", step, tangent)[:, None] * tangent
        ok = self.tunnels.rows(env).inside(slid[:, None])[:, 0] if self.tunnels.size > 1 else \
            self.tunnels.inside(slid[None])[0]
        out = target.copy()
        out[env, slot] = np.where(ok[:, None], slid, start)
        return out

    def _read_tof(self, counter: np.ndarray) -> None:
        prm = self.params
        dirs = tof_directions(np.cos(self.yaw), np.sin(self.yaw))
        dist = self.tunnels.ray_cast(self.xy, dirs, prm.tof_range_m)
        noise = crng.normal(self.keys, counter, STREAM_TOF, dist.shape[1:])
        dist = np.clip(dist + noise * prm.tof_noise_m, 0.0, prm.tof_range_m)
        # a failed sensor deck reads its maximum range on every ray
        self.tof = np.where(self.tof_ok[..., None], dist, prm.tof_range_m)

    def _centering(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Paper Eq. 20-21 from the four diagonal ToF: forward push, lateral speed, yaw rate."""
        prm = self.params
        d = self.tof
        ct, cr = prm.centering_ct_mps_per_m, prm.centering_cr_radps_per_m
        left_ok = _side_valid(d[..., NW], d[..., SW], prm.wall_invalid_ratio)
        right_ok = _side_valid(d[..., NE], d[..., SE], prm.wall_invalid_ratio)
        both_lat = ct * (d[..., NW] - d[..., NE])
        both_yaw = cr * (d[..., NW] - d[..., SW]) + cr * (d[..., SE] - d[..., NE])
        # one valid wall (Eq. 21): keep the distance held to it, never closer than D; pulling
        # in to D would move the drone off the middle, where the other wall turns valid again,
        # a lateral limit cycle at every turn
        left_lat = ct * np.minimum(d[..., NW] - prm.wall_follow_m, 0.0)
        left_yaw = 2 * cr * (d[..., NW] - d[..., SW])
        right_lat = -ct * np.minimum(d[..., NE] - prm.wall_follow_m, 0.0)
        right_yaw = 2 * cr * (d[..., SE] - d[..., NE])
        # neither wall valid (inside a turn or a room): turn toward the more open
        # front diagonal, the way out of the corner (beyond the paper's Eq. 21)
        open_yaw = cr * (d[..., NW] - d[..., NE])
        lateral = np.where(left_ok & right_ok, both_lat,
                           np.where(left_ok, left_lat, np.where(right_ok, right_lat, 0.0)))
        yaw = np.where(left_ok & right_ok, both_yaw,
                       np.where(left_ok, left_yaw, np.where(right_ok, right_yaw, open_yaw)))
        # any sensor under wall_push_m pushes the drone away from what it sees, along
        # and across the body axis: facing a wall, the two front pushes add up to a
        # push back instead of cancelling sideways
        near = d < prm.wall_push_m
        push_x = -(near * TOF_COS).sum(-1) * prm.wall_push_speed_mps
        push_y = -(near * TOF_SIN).sum(-1) * prm.wall_push_speed_mps
        lateral = np.where(self.tof_ok, lateral + push_y, 0.0)
        push_x = np.where(self.tof_ok, push_x, 0.0)
        yaw = np.where(self.tof_ok, yaw, 0.0)
        return (
            push_x,
            np.clip(lateral, -prm.max_lateral_mps, prm.max_lateral_mps),
            np.clip(yaw, -prm.max_yaw_rate_radps, prm.max_yaw_rate_radps),
        )

    def _takeoff(self) -> np.ndarray:
        """Arming relays join the chain; the base may launch the next relay."""
        prm = self.params
        arming = self.status == ARMING
        self.arm_timer = np.where(arming, self.arm_timer - self.dt, 0.0)
        joined = arming & (self.arm_timer <= ARM_TIMER_SLACK_S)
        if joined.any():
            self.status = np.where(joined, FLYING, self.status).astype(np.int8)
            s = self.s.copy()
            s[:, 1:-1] = np.where(joined, prm.takeoff_join_m, s[:, 1:-1])
            env = np.flatnonzero(joined.any(axis=1))
            xy, heading = self._tunnel_point(s[env], env)
            join_slots = np.concatenate([np.zeros((len(env), 1), bool), joined[env],
                                         np.zeros((len(env), 1), bool)], axis=1)
            self.xy[env] = np.where(join_slots[..., None], xy, self.xy[env])
            self.yaw[env] = np.where(join_slots, heading, self.yaw[env])
            self.s = s
            self.since_launch = np.where(joined.any(axis=1), 0.0, self.since_launch)
        # the base's view of its link to its airborne neighbour
        if self.base_signal == "raw":
            signal = np.where(self.received[:, -1, FRONT], self.raw[:, -1, FRONT], -np.inf)
        else:
            signal = np.where(self.init[:, -1, FRONT], self.est[:, -1, FRONT], -np.inf)
        on_ground = self.status == GROUND
        can_launch = (
            on_ground.any(axis=1)
            & ~(self.status == ARMING).any(axis=1)
            & (self.since_launch >= prm.takeoff_cooldown_s)
            & (signal > prm.rssi_takeoff_db)
        )
        if can_launch.any():
            first = np.argmax(on_ground, axis=1)
            launch = can_launch[:, None] & (np.arange(self.n_relays) == first[:, None])
            self.status = np.where(launch, ARMING, self.status).astype(np.int8)
            self.arm_timer = np.where(launch, prm.takeoff_delay_s, self.arm_timer)
            self.launches += can_launch
            # a zero delay joins at once (next step's take-off pass)
            self.since_launch = np.where(can_launch, 0.0, self.since_launch)
        return joined

    def _sense(self, mask: np.ndarray | None) -> None:
        """Optic-flow speeds (own ground speed along the body axis, noisy)."""
        prm = self.params
        noise = crng.normal(self.keys, self.step_count, STREAM_FLOW, (self.n_slots,))
        flow = self.v_body[..., 0] + noise * prm.flow_noise_mps
        flow = np.where(self.flow_ok, flow, 0.0)
        flow[:, -1] = 0.0
        self.flow = flow if mask is None else np.where(mask[:, None], flow, self.flow)
        # the lateral speed the flow deck reads too (noise-free here; its noise, like the
        # forward one's, is a fifth of what the schedule's sway threshold looks for)
        sway = sway_average(self.sway_ms2, self.lateral_flow_mps(), prm)
        sway[:, -1] = 0.0
        self.sway_ms2 = sway if mask is None else np.where(mask[:, None], sway, self.sway_ms2)

    def lateral_flow_mps(self) -> np.ndarray:
        """(B, slots): each drone's lateral (body y) speed as its flow deck reads it, noise-free
        (0 where the optic flow failed): the ``sway`` average's input."""
        return np.where(self.flow_ok, self.v_body[..., 1], 0.0)

    def _radio(self, mask: np.ndarray | None) -> None:
        """Packets between neighbours, and every member's Kalman filters."""
        prm = self.params
        b, n = self.batch_size, self.n_slots
        neighbours = self._chain_neighbours()
        changed = neighbours != self.neighbours
        if mask is not None:
            changed |= mask[:, None, None]
        self.init &= ~changed
        self.unheard_s = np.where(changed, 0.0, self.unheard_s)
        self.neigh_speed = np.where(changed, 0.0, self.neigh_speed)
        self.neighbours = neighbours
        true_link = self.link_true_db()  # by front-end slot 0..R
        self._link_true = true_link
        true_side = np.empty((b, n, 2))
        true_side[:, :-1, BACK] = true_link
        true_side[:, -1, BACK] = np.nan
        front_idx = np.minimum(neighbours[..., FRONT], n - 2)
        true_side[..., FRONT] = np.take_along_axis(true_link, front_idx, axis=1)
        true_side[:, 0, FRONT] = np.nan
        member = self.members
        has_side = np.stack([member, member], -1)
        has_side[:, 0, FRONT] = False
        has_side[:, -1, BACK] = False
        noise = crng.normal(self.keys, self.step_count, STREAM_MEAS_NOISE, (n, 2))
        loss_u = crng.uniform(self.keys, self.step_count, STREAM_MEAS_LOSS, (n, 2))
        safe_true = np.where(has_side, true_side, 0.0)
        fading = self._fading(has_side)
        if fading is not None:
            safe_true = safe_true + fading
        raw = safe_true + noise * np.sqrt(self.noise_var_db2)[:, None, None]
        received = (
            has_side
            & (loss_u >= self.packet_loss[:, None, None])
            & (raw <= prm.rssi_lost_db)
            & ~self.blackout[..., None]
        )
        # a blacked-out drone also cannot be heard by its neighbours
        nb_black = np.take_along_axis(self.blackout, neighbours.reshape(b, -1), 1).reshape(b, n, 2)
        received &= ~nb_black
        nb_flow = np.take_along_axis(self.flow, neighbours.reshape(b, -1), 1).reshape(b, n, 2)
        neigh_speed = np.where(received, nb_flow, self.neigh_speed)
        own = self.flow[..., None]
        separation = np.stack([neigh_speed[..., FRONT] - own[..., 0],
                               own[..., 0] - neigh_speed[..., BACK]], -1)
        est, var, init = kalman_step(
            self.est, self.var, self.init, raw, received, separation,
            prm.kalman_a_db_per_m, self.dt, prm.kalman_q_db2, prm.kalman_r_db2, prm.kalman_p0_db2,
        )
        est_slow, var_slow, _ = kalman_step(
            self.est_slow, self.var_slow, self.init, raw, received, separation,
            prm.kalman_a_db_per_m, self.dt, prm.kalman_slow_q_db2, prm.kalman_r_db2,
            prm.kalman_p0_db2,
        )
        unheard = np.where(received, 0.0, self.unheard_s + self.dt)
        if mask is not None:
            keep = ~mask[:, None, None]
            est = np.where(keep, self.est, est)
            var = np.where(keep, self.var, var)
            est_slow = np.where(keep, self.est_slow, est_slow)
            var_slow = np.where(keep, self.var_slow, var_slow)
            init = np.where(keep, self.init, init)
            unheard = np.where(keep, self.unheard_s, unheard)
            neigh_speed = np.where(keep, self.neigh_speed, neigh_speed)
            raw = np.where(keep, self.raw, raw)
            received = np.where(keep, self.received, received)
            if fading is not None:
                fading = np.where(keep, self.fading_db, fading)
        if fading is not None:
            self.fading_db = fading
        self.est, self.var, self.init = est, var, init
        self.est_slow, self.var_slow = est_slow, var_slow
        near = init.all(-1) & (np.abs(est_slow[..., FRONT] - est_slow[..., BACK]) < prm.settle_band_db)
        settled = np.where(near, self.settled_s + self.dt, 0.0)
        self.settled_s = settled if mask is None else np.where(mask[:, None], settled, self.settled_s)
        self.unheard_s = np.where(has_side, unheard, 0.0)
        self.neigh_speed = neigh_speed
        self.raw = np.where(received, raw, 0.0)
        self.received = received

    def _fading(self, has_side: np.ndarray) -> np.ndarray | None:
        """This step's fading of every (member, side), (B, slots, 2), or None when off.

        A Gauss-Markov step (radio.fading_weights) where the side's filter holds an estimate;
        a side whose filter is empty (a new neighbour, a reset) starts from the stationary
        N(0, fading_std_db^2); a side without a link reads none.
        """
        prm = self.params
        if prm.fading_std_db <= 0:
            return None
        keep, innovation_db = fading_weights(prm)
        draw = crng.normal(self.keys, self.step_count, STREAM_FADING, (self.n_slots, 2))
        moved = np.where(self.init, keep * self.fading_db + innovation_db * draw, prm.fading_std_db * draw)
        return np.where(has_side, moved, 0.0)

    # ------------------------------------------------------------ observation
    def observations(self) -> np.ndarray:
        """Relay observations (B, R, OBS_SIZE) float32 (see observation.py)."""
        if self._fast is not None:
            return self._fast.observations(self)
        prm = self.params
        b, r = self.batch_size, self.n_relays
        obs = np.zeros((b, r, OBS_SIZE), dtype=np.float32)
        sl = slice(1, r + 1)
        active = self.status == FLYING
        est = self.est[:, sl]
        init = self.init[:, sl]
        scaled_est = np.where(init, (est - RSSI_CENTER_DB) / RSSI_SCALE_DB, 0.0)
        lost = self.lost_flags()[:, sl]
        i = OBS_INDEX
        obs[..., i["active"]] = active
        obs[..., i["front_raw_valid"]] = self.received[:, sl, FRONT]
        obs[..., i["front_raw"]] = np.where(
            self.received[:, sl, FRONT], (self.raw[:, sl, FRONT] - RSSI_CENTER_DB) / RSSI_SCALE_DB, 0
        )
        obs[..., i["back_raw_valid"]] = self.received[:, sl, BACK]
        obs[..., i["back_raw"]] = np.where(
            self.received[:, sl, BACK], (self.raw[:, sl, BACK] - RSSI_CENTER_DB) / RSSI_SCALE_DB, 0
        )
        obs[..., i["front_filtered_valid"]] = init[..., FRONT]
        obs[..., i["back_filtered_valid"]] = init[..., BACK]
        obs[..., i["front_filtered"]] = scaled_est[..., FRONT]
        obs[..., i["back_filtered"]] = scaled_est[..., BACK]
        obs[..., i["front_variance"]] = self.var[:, sl, FRONT] / VAR_SCALE_DB2
        obs[..., i["back_variance"]] = self.var[:, sl, BACK] / VAR_SCALE_DB2
        obs[..., i["own_speed"]] = self.flow[:, sl] / prm.max_speed_mps
        obs[..., i["front_speed"]] = self.neigh_speed[:, sl, FRONT] / prm.max_speed_mps
        obs[..., i["back_speed"]] = self.neigh_speed[:, sl, BACK] / prm.max_speed_mps
        obs[..., i["front_is_head"]] = self.neighbours[:, sl, FRONT] == 0
        obs[..., i["back_is_base"]] = self.neighbours[:, sl, BACK] == self.n_slots - 1
        for side, name in ((FRONT, "front"), (BACK, "back")):
            obs[..., i[f"{name}_margin_takeoff"]] = np.where(
                init[..., side], (prm.rssi_takeoff_db - est[..., side]) / RSSI_SCALE_DB, 0.0
            )
            obs[..., i[f"{name}_margin_lost"]] = np.where(
                init[..., side], (prm.rssi_lost_db - est[..., side]) / RSSI_SCALE_DB, 0.0
            )
            obs[..., i[f"{name}_lost"]] = lost[..., side]
            obs[..., i[f"{name}_slow"]] = np.where(
                init[..., side], (self.est_slow[:, sl, side] - RSSI_CENTER_DB) / RSSI_SCALE_DB, 0.0
            )
        obs[..., i["last_command"]] = self.relay_cmd / prm.max_speed_mps
        obs[..., i["settled"]] = settled_fraction(self.settled_s[:, sl], prm.settle_time_scale_s)
        obs[..., i["sway"]] = sway_field(self.sway_ms2[:, sl], prm.max_speed_mps)
        obs *= active[..., None]
        obs[..., i["active"]] = active
        return np.clip(obs, -30.0, 30.0)


def _side_valid(front: np.ndarray, back: np.ndarray, ratio: float) -> np.ndarray:
    """A wall is valid when its two readings differ by at most ``ratio``."""
    return np.abs(front - back) <= ratio * np.maximum(np.maximum(front, back), MIN_TOF_READING_M)


def _ordered_random(rng: np.random.Generator, n: int, head_m: float) -> np.ndarray:
    """n ordered positions in (gap, head - gap), decreasing with the slot index."""
    low, high = RANDOM_START_GAP_M, head_m - RANDOM_START_GAP_M
    for _ in range(1000):
        pos = np.sort(rng.uniform(low, high, n))[::-1]
        gaps = np.diff(np.concatenate([[head_m], pos, [0.0]]))
        if np.all(-gaps >= RANDOM_START_GAP_M):
            return pos
    return np.linspace(high, low, n)
