"""Radio model: link RSSI between two drones in a tunnel.

RSSI is a positive attenuation in dB (40 means -40 dBm): larger is worse.
Paper Eq. 22 (after Vinogradov et al. 2018)::

    RSSI(p1, p2) = 10 * alpha * log10(d / d0) + eps,   eps ~ N(0, noise_var)

``alpha`` is ``alpha_los`` in line of sight and grows to ``alpha_max`` with the
rock between the drones, either by counting walls (the paper) or continuously
with the length of the segment inside rock (keeps RSSI continuous, which the
convergence proof assumes). The third mode, ``multiwall``, is the multi-wall
model of indoor propagation (COST 231): line-of-sight path loss at ``alpha_los``
plus a fixed ``wall_loss_db`` per wall crossed, a wall being one stretch of rock
the segment passes through. A link through a thin wall then reads better than a
longer one around it, so RSSI need not grow along the tunnel. Optional extensions beyond the paper (off in the
paper preset): corner loss per wall pair, a two-slope model, log-normal
correlated shadowing along the tunnel, a yaw-dependent antenna term, and a
time-correlated fading of what the drones read.

Every parameter lives in one validated :class:`RadioParams`; presets are
``paper`` (5 Hz loop), ``firmware`` (the authors' Crazyflie firmware: 10 Hz,
thresholds 40 / 60 / 65) and ``firmware-flight`` (the firmware preset with the in-flight
fading of the authors' real flights).
"""

from __future__ import annotations

import dataclasses
import difflib
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .. import limits
from .rng import log10
from .tunnel import TunnelBatch

SHADOWING_MODES = ("walls", "continuous", "multiwall")
#: the most a parameter may be, by the unit its name ends with (limits.py, docs/limits.md)
UNIT_MAXIMA = {"_mps": limits.MAX_SPEED_MPS, "_s": limits.MAX_DURATION_S, "_m": limits.MAX_COORDINATE_M}


def _unit_maximum(name: str) -> float | None:
    """The largest value a parameter named ``name`` may take (None: no bound beyond finite)."""
    return next((most for suffix, most in UNIT_MAXIMA.items() if name.endswith(suffix)), None)


@dataclass(frozen=True)
class RadioParams:
    """Radio, control-loop and onboard-filter parameters (one source of truth)."""

    #: control loop period of every drone, seconds (paper 5 Hz, firmware 10 Hz)
    control_dt_s: float = 0.2
    #: reference distance of the path-loss law, metres (1 cm: 40 at 1 m, 60 at 10 m)
    d0_m: float = 0.01
    #: attenuation factor in line of sight
    alpha_los: float = 2.0
    #: attenuation factor cap through rock
    alpha_max: float = 6.0
    #: "walls" (paper: alpha grows per wall crossed), "continuous" (per metre of rock) or
    #: "multiwall" (alpha_los plus wall_loss_db per stretch of rock crossed, COST 231)
    shadowing: str = "continuous"
    #: alpha added per wall crossed ("walls" mode)
    alpha_per_wall: float = 1.0
    #: alpha added per metre of rock crossed ("continuous" mode). The paper gives no
    #: rate; 0.25 is calibrated on its Fig. 4A-C claim (every static run converges):
    #: at 0.5, RSSI past a corner rises ~13 dB/m and the relays' 0.1 m random walk
    #: moves the links by more than 3 dB (docs/research/convergence.md)
    alpha_per_rock_m: float = 0.25
    #: loss per wall crossed ("multiwall" mode), dB; COST 231 measured a few dB for light
    #: internal walls to about 7 dB for concrete ones. At most rssi_lost_db: a larger loss
    #: loses every link through a wall, as that value already does
    wall_loss_db: float = 5.0
    #: measurement noise variance, dB^2 (paper: 3)
    noise_var_db2: float = 3.0
    #: probability that a packet is lost
    packet_loss: float = 0.2
    #: a packet whose RSSI would read above this is never received, dB
    rssi_lost_db: float = 70.0
    #: take-off threshold s_min: the base launches a relay above this, dB
    rssi_takeoff_db: float = 60.0
    #: too-close threshold: a link better (lower) than this pushes drones apart, dB
    rssi_too_close_db: float = 40.0
    #: a side not heard from for this long counts as lost, seconds
    link_timeout_s: float = 1.0
    #: head override: the head backs off when its back link is within this of lost, dB
    head_stop_margin_db: float = 3.0
    #: head override: the head backs off when its back link has been silent this long, s
    #: (three control periods at 5 Hz: 0.8 % of the time with 20 % packet loss)
    head_silence_s: float = 0.6
    #: head override: while the base can still launch a relay, the head waits when its back
    #: link is more than this above the take-off threshold, dB. It must exceed how much
    #: weaker than its front link a balanced relay keeps its link to the base (the shipped
    #: ppo's base lean, 1.2 dB), or the base's link never passes the threshold
    head_wait_margin_db: float = 2.0
    # --- extensions beyond the paper (0 = off) ---
    #: extra loss per pair of walls crossed (corner loss), dB
    corner_loss_db: float = 0.0
    #: two-slope model: breakpoint distance, metres (0 = single slope)
    breakpoint_m: float = 0.0
    #: two-slope model: alpha beyond the breakpoint in line of sight
    alpha_far: float = 4.0
    #: correlated shadowing standard deviation, dB (Gudmundson)
    shadowing_std_db: float = 0.0
    #: correlated shadowing decorrelation distance, metres
    shadowing_corr_m: float = 2.0
    #: yaw-dependent antenna loss amplitude, dB (peaks when the path crosses the motors)
    antenna_loss_db: float = 0.0
    #: standard deviation of the time-correlated fading each drone reads on each link, dB: a
    #: Gauss-Markov process (exponential autocorrelation) added to every packet's RSSI on top
    #: of the white noise. In flight the signal wanders with the drone's hovering, yaw and
    #: motors over times longer than one packet, which the onboard filter cannot average out
    #: (docs/research/real-flights.md). It moves what the drones read, not the true link
    fading_std_db: float = 0.0
    #: the fading's decorrelation time: its correlation over one control step is
    #: exp(-control_dt_s / this) (0: white), seconds
    fading_time_s: float = 1.0
    # --- onboard Kalman filter (paper Eq. 16-19) ---
    # A, Q and P0 chosen by `uchain tune-kalman` (uchain_marl/eval/tuning.py): the
    # smallest RMSE of the estimate against the true RSSI when the filter is replayed
    # on recorded paper-explore/a/b/c runs (0.93 dB, against 1.01 dB for a
    # hand-set A 1.5, Q 0.1, P0 0.1, and 1.74 dB for raw RSSI); R is the model's noise.
    #: A: dB of RSSI change per metre of separation (A * u * dt per step)
    kalman_a_db_per_m: float = 5.0
    #: process noise Q, dB^2 per step
    kalman_q_db2: float = 0.2
    #: measurement noise R, dB^2
    kalman_r_db2: float = 3.0
    #: initial variance P0, dB^2 (the paper initialises P with Q; the first measurement's
    #: variance R estimates better)
    kalman_p0_db2: float = 3.0
    #: process noise of the second, slow filter of each link, dB^2 per step (same A, R
    #: and P0). Not in the paper: a relay that holds still can average over a longer
    #: window (steady-state std 0.48 dB against 0.83 dB at Q = 0.2); the learned
    #: policies read it (observation fields ``*_slow``), the U-Chain laws do not
    kalman_slow_q_db2: float = 0.02
    #: a relay counts as settled while its two slow estimates differ by less than this,
    #: dB (observation field ``settled``). Not in the paper: after convergence the links
    #: only differ by noise, and a relay that knows how long that has lasted can lower
    #: its gain (a decreasing step size averages the noise out, as in stochastic
    #: approximation); 2 dB is about three steady-state std of the slow difference
    settle_band_db: float = 2.0
    #: time scale of ``settled``: settled_s / (settled_s + this), seconds
    settle_time_scale_s: float = 10.0
    #: time constant of ``sway``, the mean square of a relay's own lateral (body y) speed:
    #: an exponential average of vy^2 with weight min(1, control_dt_s / this) per step,
    #: seconds. Not in the paper: a relay whose ToF centering swings it from wall to wall
    #: (near a turn) is pushed along the tunnel by that swing, and the learned policies'
    #: schedule reads ``sway`` to hold such a relay against the push
    sway_time_s: float = 2.0
    # --- drones ---
    #: top forward speed along the tunnel, m/s
    max_speed_mps: float = 0.3
    #: acceleration limit, m/s^2
    max_accel_mps2: float = 1.0
    #: optic-flow ground-speed noise standard deviation, m/s
    flow_noise_mps: float = 0.02
    #: speed of the lost-link rollback toward the base, m/s
    rollback_speed_mps: float = 0.2
    #: speed of the too-close push apart, m/s
    push_speed_mps: float = 0.1
    #: physics and centering sub-steps per control step (centering runs faster than positioning)
    physics_substeps: int = 4
    #: centering lateral gain Ct, (m/s) per metre of ToF difference (firmware 0.02 per cm)
    centering_ct_mps_per_m: float = 2.0
    #: centering yaw gain Cr, (rad/s) per metre of ToF difference
    centering_cr_radps_per_m: float = 1.0
    #: wall-following distance D (Eq. 21), metres (firmware 20 cm): with one valid wall the
    #: drone keeps the reading it holds of that wall, and is pushed back out to D when closer
    wall_follow_m: float = 0.2
    #: a side whose two readings differ by more than this fraction is ignored
    wall_invalid_ratio: float = 0.4
    #: any ToF reading under this pushes the drone away, metres
    wall_push_m: float = 0.2
    #: speed of that push, m/s
    wall_push_speed_mps: float = 0.2
    #: lateral speed limit, m/s
    max_lateral_mps: float = 0.3
    #: yaw-rate limit, rad/s
    max_yaw_rate_radps: float = 1.5
    #: ToF usable range, metres, and noise standard deviation, metres
    tof_range_m: float = 2.0
    tof_noise_m: float = 0.01
    #: Lipschitz bound k of RSSI in position used by the Eq. 12 law, dB/m
    lipschitz_k_db_per_m: float = 20.0
    # --- take-off (firmware: 3 s arming, climb at 0.2 m/s to 0.3 m, 1 s hold) ---
    #: time from the launch decision to joining the chain, seconds
    takeoff_delay_s: float = 1.0
    #: abscissa at which a launched relay joins the chain, metres
    takeoff_join_m: float = 0.3
    #: minimum time between two launch decisions, seconds
    takeoff_cooldown_s: float = 5.0
    name: str = field(default="custom", compare=False)

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            where = f"radio.{f.name}"
            if f.name == "shadowing":
                continue
            if f.name == "name":
                limits.check_name(value, where, ValueError)
            elif f.name == "physics_substeps":
                limits.integer(value, where, ValueError, 1, limits.MAX_PHYSICS_SUBSTEPS)
            elif f.name == "control_dt_s":
                limits.number(value, where, ValueError, limits.MIN_CONTROL_DT_S, limits.MAX_CONTROL_DT_S)
            else:
                limits.number(value, where, ValueError, 0.0, _unit_maximum(f.name))
        if not isinstance(self.shadowing, str) or self.shadowing not in SHADOWING_MODES:
            raise ValueError(f"radio.shadowing: must be one of {SHADOWING_MODES}, "
                             f"got {limits.shown(self.shadowing)}")
        positive = ("control_dt_s", "d0_m", "alpha_los", "kalman_r_db2", "max_speed_mps",
                    "lipschitz_k_db_per_m", "max_accel_mps2", "shadowing_corr_m", "settle_time_scale_s",
                    "sway_time_s", "head_silence_s")
        for name in positive:
            if getattr(self, name) <= 0:
                raise ValueError(f"radio.{name}: must be > 0, got {getattr(self, name)!r}")
        if not 0.0 <= self.packet_loss <= 1.0:
            raise ValueError(f"radio.packet_loss: must be in [0, 1], got {self.packet_loss!r}")
        if self.shadowing == "multiwall" and self.wall_loss_db > self.rssi_lost_db:
            raise ValueError(f"radio.wall_loss_db: must be <= rssi_lost_db ({self.rssi_lost_db:g}), "
                             f"got {self.wall_loss_db!r}")
        if self.shadowing == "multiwall" and self.corner_loss_db > 0:
            raise ValueError("radio.corner_loss_db: must be 0 with shadowing multiwall (its wall loss "
                             "already counts every wall crossed)")
        if self.alpha_max < self.alpha_los:
            raise ValueError("radio.alpha_max: must be >= alpha_los")
        if not self.rssi_too_close_db < self.rssi_takeoff_db < self.rssi_lost_db:
            raise ValueError(
                "radio.rssi_takeoff_db: thresholds must satisfy too_close < takeoff < lost"
            )

    def replace(self, **overrides: Any) -> RadioParams:
        """A copy with overrides; unknown keys raise ValueError with a suggestion."""
        names = {f.name for f in dataclasses.fields(self)}
        for key in overrides:
            if key not in names:
                close = difflib.get_close_matches(key, sorted(names), n=1)
                hint = f" (did you mean {close[0]!r}?)" if close else ""
                raise ValueError(f"radio.{limits.key_text(key)}: unknown radio parameter{hint}")
        return dataclasses.replace(self, **overrides)

    def to_json(self) -> dict:
        return dataclasses.asdict(self)


RADIO_PRESETS: dict[str, RadioParams] = {
    "paper": RadioParams(name="paper"),
    "firmware": RadioParams(
        name="firmware",
        control_dt_s=0.1,
        physics_substeps=2,
        rssi_lost_db=65.0,
        rssi_takeoff_db=60.0,
        rssi_too_close_db=40.0,
        kalman_a_db_per_m=1.5,  # not the firmware's (its speed input was always zero): the hand-set value
        kalman_q_db2=0.5,
        kalman_r_db2=5.0,
        kalman_p0_db2=5.0,
        kalman_slow_q_db2=0.05,
        max_speed_mps=0.4,
        takeoff_delay_s=5.5,
        flow_noise_mps=0.03,
    ),
}
#: the firmware preset with the fading that the authors' real flights show: a 6 dB fading
#: decorrelating in 0.8 s brings the filtered links' std and step-to-step std, measured as
#: the flights' logs were (eval/flights.py), to the flights' means (docs/research/real-flights.md)
RADIO_PRESETS["firmware-flight"] = RADIO_PRESETS["firmware"].replace(
    name="firmware-flight", fading_std_db=6.0, fading_time_s=0.8)


def fading_weights(params: RadioParams) -> tuple[float, float]:
    """The fading's AR(1) step, ``f <- keep * f + innovation_db * n`` with n ~ N(0, 1):
    (keep, innovation_db), so that f stays N(0, fading_std_db^2). Both backends read these."""
    keep = math.exp(-params.control_dt_s / params.fading_time_s) if params.fading_time_s > 0 else 0.0
    return keep, params.fading_std_db * math.sqrt(1.0 - keep * keep)


def radio_preset(spec: str | dict | RadioParams | None) -> RadioParams:
    """A preset by name, a dict of overrides (optionally with ``preset``), or params."""
    if spec is None:
        return RADIO_PRESETS["paper"]
    if isinstance(spec, RadioParams):
        return spec
    if isinstance(spec, str):
        if spec not in RADIO_PRESETS:
            close = difflib.get_close_matches(spec, list(RADIO_PRESETS), n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ValueError(f"radio: unknown preset {spec!r}{hint}; one of {sorted(RADIO_PRESETS)}")
        return RADIO_PRESETS[spec]
    if isinstance(spec, dict):
        overrides = dict(spec)
        base = radio_preset(overrides.pop("preset", "paper"))
        return base.replace(**overrides)
    raise ValueError(f"radio: expected a preset name or an object, got {type(spec).__name__}")


class RadioModel:
    """Vectorised link RSSI over a :class:`TunnelBatch`."""

    def __init__(self, params: RadioParams, tunnels: TunnelBatch):
        self.params = params
        self.tunnels = tunnels

    def alpha(self, p: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Attenuation factor (B, L) and walls crossed (B, L) of links p -> q.

        Walls crossed are polygon edges in the ``walls`` and ``continuous`` modes (the
        corner loss counts them in pairs) and stretches of rock in ``multiwall``, whose
        alpha stays ``alpha_los`` (the walls add ``wall_loss_db`` each in :meth:`true_rssi`).
        """
        prm = self.params
        walls, rock_m, rock_runs = self.tunnels.obstruction_runs(p, q)
        if prm.shadowing == "walls":
            extra = prm.alpha_per_wall * walls
        elif prm.shadowing == "multiwall":
            extra = np.zeros(walls.shape)
            walls = rock_runs
        else:
            extra = prm.alpha_per_rock_m * rock_m
        return np.minimum(prm.alpha_los + extra, prm.alpha_max), walls

    def true_rssi(
        self,
        p: np.ndarray,
        q: np.ndarray,
        yaw_p: np.ndarray | None = None,
        yaw_q: np.ndarray | None = None,
        shadowing_db: np.ndarray | None = None,
    ) -> np.ndarray:
        """Noiseless RSSI (B, L) of links between points p and q (B, L, 2)."""
        prm = self.params
        d = np.maximum(np.linalg.norm(q - p, axis=-1), prm.d0_m)
        alpha, walls = self.alpha(p, q)
        if prm.breakpoint_m > 0:
            near = np.minimum(d, prm.breakpoint_m)
            far = np.maximum(d / prm.breakpoint_m, 1.0)
            rssi = 10 * alpha * log10(near / prm.d0_m)
            rssi += 10 * np.maximum(alpha, prm.alpha_far) * log10(far)
        else:
            rssi = 10 * alpha * log10(d / prm.d0_m)
        if prm.shadowing == "multiwall":
            rssi = rssi + prm.wall_loss_db * walls
        if prm.corner_loss_db > 0:
            rssi = rssi + prm.corner_loss_db * (walls // 2)
        if prm.antenna_loss_db > 0 and yaw_p is not None and yaw_q is not None:
            bearing = np.arctan2(q[..., 1] - p[..., 1], q[..., 0] - p[..., 0])
            # motors sit at +-45 and +-135 degrees: |sin(2 theta)| peaks there
            rssi = rssi + 0.5 * prm.antenna_loss_db * (
                np.abs(np.sin(2 * (bearing - yaw_p))) + np.abs(np.sin(2 * (bearing + np.pi - yaw_q)))
            )
        if shadowing_db is not None:
            rssi = rssi + shadowing_db
        return rssi

    def measure(
        self,
        rng: np.random.Generator,
        true_db: np.ndarray,
        noise_var_db2: np.ndarray | float,
        packet_loss: np.ndarray | float,
    ) -> tuple[np.ndarray, np.ndarray]:
        """One received packet per link: (raw RSSI, received mask), both (B, L).

        A packet is lost with probability ``packet_loss`` and always when the
        RSSI it would carry is above ``rssi_lost_db``. Noise variance and loss
        probability are per environment (arrays broadcasting to (B, L)) so that
        a batch can randomise them or inject loss bursts.
        """
        prm = self.params
        noise = rng.standard_normal(true_db.shape) * np.sqrt(noise_var_db2)
        raw = true_db + noise
        received = (rng.random(true_db.shape) >= packet_loss) & (raw <= prm.rssi_lost_db)
        return raw, received
