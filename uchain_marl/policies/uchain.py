"""The analytic U-Chain relays (paper Eq. 12 and Algorithm 1) and their variants.

Eq. 12: each control step a relay moves by ``eps = (RSSI_front - RSSI_back) /
(3 k)`` metres toward the head (negative: toward the base), where ``k`` bounds
how fast RSSI changes with position (dB/m, a Lipschitz constant; an upper
bound is enough for convergence). As a speed command that is ``eps / dt``,
capped at the top speed.

The choice of k (``RadioParams.lipschitz_k_db_per_m``, 20 dB/m by default):
in line of sight, RSSI = 20 log10(d / d0) grows at 8.7 / d dB/m, i.e. under
9 dB/m for links longer than 1 m, which the too-close rule (RSSI 40, 1 m)
keeps; past a corner the continuous shadowing adds about 0.25 x 10 log10(d / d0)
~ 7 dB per metre of rock, so 20 dB/m bounds both for the paper's maps. A
larger k converges more slowly but never overshoots; a smaller one turns the
filtered noise into a random walk of the relays (measured on paper-a/b/c,
centerline mode: position std 0.15 m at k = 10, 0.10 m at k = 20).

Variants (paper Fig. 4D-F): ``uchain-k`` Kalman-filtered RSSI (the U-Chain
algorithm); ``uchain-t0`` raw RSSI; ``uchain-t5`` raw RSSI, moving only when
the difference exceeds 5 dB; ``uchain-firmware`` the authors' Crazyflie code:
bang-bang at +-0.3 m/s outside a +-1.5 dB dead band on the filtered RSSI.

Extension: ``uchain-ma`` (:class:`ScheduledUChainPolicy`), Eq. 12 with
heavy-ball momentum (a share of the relay's last command is kept) and a gain
annealed by the time the relay has been balanced (the ``settled`` field). The
momentum shortens the convergence tail that makes most of uchain-k's position
std, the annealing keeps the noise it would amplify out once balanced
(docs/research/position-std.md#the-convergence-tail,
docs/research/momentum-annealing.md). It is memoryless in the observation,
so an MLP can be cloned from it (the PPO warm start, ``TrainConfig.teacher``).
"""

from __future__ import annotations

import numpy as np

from ..sim.observation import OBS_INDEX, RSSI_SCALE_DB
from ..sim.radio import RadioParams
from .base import Policy

#: T5's tolerance, dB
T5_TOLERANCE_DB = 5.0
#: uchain-ma: the share of the last command kept each step, and the anneal time, s
MA_MOMENTUM = 0.7
MA_ANNEAL_S = 2.0
#: the firmware's dead band, dB, and its bang-bang speed, m/s
FIRMWARE_DEAD_BAND_DB = 1.5
FIRMWARE_SPEED_MPS = 0.3


class UChainPolicy(Policy):
    """Eq. 12 on filtered (``signal="filtered"``) or raw (``signal="raw"``) RSSI.

    With raw RSSI a lost packet leaves the last received value in place (a
    per-relay memory cleared by ``reset``). ``tolerance_db`` is a dead band:
    no move while ``|front - back| <= tolerance_db``.
    """

    def __init__(self, name: str = "uchain-k", signal: str = "filtered", tolerance_db: float = 0.0,
                 k_db_per_m: float | None = None):
        if signal not in ("filtered", "raw"):
            raise ValueError(f"signal: must be 'filtered' or 'raw', got {signal!r}")
        if k_db_per_m is not None and k_db_per_m <= 0:
            raise ValueError(f"k_db_per_m: must be > 0, got {k_db_per_m}")
        if tolerance_db < 0:
            raise ValueError(f"tolerance_db: must be >= 0, got {tolerance_db}")
        self.name = name
        self.signal = signal
        self.base_signal = signal
        self.tolerance_db = tolerance_db
        self.k_override = k_db_per_m
        self._last: np.ndarray | None = None

    @property
    def k_db_per_m(self) -> float:
        return self.k_override if self.k_override is not None else self.params.lipschitz_k_db_per_m

    def reset(self, batch_shape=None, mask=None) -> None:
        if mask is None or self._last is None:
            self._last = None
        else:
            self._last[np.asarray(mask, dtype=bool)] = np.nan

    def link_difference_db(self, obs: np.ndarray) -> np.ndarray:
        """front - back RSSI in dB (NaN where a side is unknown)."""
        i = OBS_INDEX
        if self.signal == "filtered":
            front = np.where(obs[..., i["front_filtered_valid"]] > 0, obs[..., i["front_filtered"]], np.nan)
            back = np.where(obs[..., i["back_filtered_valid"]] > 0, obs[..., i["back_filtered"]], np.nan)
        else:
            current = np.stack([
                np.where(obs[..., i["front_raw_valid"]] > 0, obs[..., i["front_raw"]], np.nan),
                np.where(obs[..., i["back_raw_valid"]] > 0, obs[..., i["back_raw"]], np.nan),
            ], -1)
            if self._last is None or self._last.shape != current.shape:
                self._last = np.full(current.shape, np.nan)
            inactive = obs[..., i["active"]] <= 0
            self._last[inactive] = np.nan
            self._last = np.where(np.isnan(current), self._last, current)
            front, back = self._last[..., 0], self._last[..., 1]
        return (front - back) * RSSI_SCALE_DB

    def eq12_speed_mps(self, diff_db: np.ndarray) -> np.ndarray:
        """Eq. 12 as a speed: a step of diff / (3 k) metres per control period (0 where NaN)."""
        step_m = np.nan_to_num(diff_db, nan=0.0) / (3.0 * self.k_db_per_m)
        return step_m / self.params.control_dt_s

    def speed_action(self, speed_mps: np.ndarray, obs: np.ndarray) -> np.ndarray:
        """A speed command as the action in [-1, 1] (x top speed), 0 for inactive relays."""
        action = np.clip(speed_mps / self.params.max_speed_mps, -1.0, 1.0)
        return action * (obs[..., OBS_INDEX["active"]] > 0)

    def act(self, obs: np.ndarray) -> np.ndarray:
        diff = self.link_difference_db(obs)
        speed = np.where(np.abs(diff) > self.tolerance_db, self.eq12_speed_mps(diff), 0.0)
        return self.speed_action(speed, obs)

    def describe(self) -> dict:
        return {"name": self.name, "signal": self.signal, "tolerance_db": self.tolerance_db,
                "k_db_per_m": self.k_db_per_m if hasattr(self, "params") else self.k_override}


class FirmwarePolicy(Policy):
    """The authors' firmware: bang-bang outside a dead band, on filtered RSSI."""

    name = "uchain-firmware"

    def __init__(self, dead_band_db: float = FIRMWARE_DEAD_BAND_DB, speed_mps: float = FIRMWARE_SPEED_MPS):
        self.dead_band_db = dead_band_db
        self.speed_mps = speed_mps
        self._law = UChainPolicy(signal="filtered")

    def act(self, obs: np.ndarray) -> np.ndarray:
        diff = np.nan_to_num(self._law.link_difference_db(obs), nan=0.0)
        speed = np.where(diff > self.dead_band_db, self.speed_mps,
                         np.where(diff < -self.dead_band_db, -self.speed_mps, 0.0))
        action = np.clip(speed / self.params.max_speed_mps, -1.0, 1.0)
        return action * (obs[..., OBS_INDEX["active"]] > 0)

    def describe(self) -> dict:
        return {"name": self.name, "dead_band_db": self.dead_band_db, "speed_mps": self.speed_mps}


def scheduled_speed_mps(speed_mps: np.ndarray, obs: np.ndarray, params: RadioParams, momentum: float,
                        anneal_s: float | None, reset_db: float | None = None) -> np.ndarray:
    """ScheduledUChainPolicy's schedule on a speed command (m/s): divided by ``1 + t / anneal_s``
    (t read back from the ``settled`` field; None: no annealing), plus ``momentum`` times the
    ``last_command`` field. Not clipped. ``reset_db``: t counts as 0 while the relay's two
    (fast) filtered estimates differ by more than this (the slow ones, which ``settled``
    follows, lag behind a chain pulled apart)."""
    i = OBS_INDEX
    if anneal_s is not None:
        settled = np.clip(obs[..., i["settled"]].astype(float), 0.0, 1.0 - 1e-9)
        settled_s = settled / (1.0 - settled) * params.settle_time_scale_s
        if reset_db is not None:
            spread_db = np.abs(obs[..., i["front_filtered"]].astype(float) - obs[..., i["back_filtered"]]) \
                * RSSI_SCALE_DB
            both = (obs[..., i["front_filtered_valid"]] > 0) & (obs[..., i["back_filtered_valid"]] > 0)
            settled_s = np.where(both & (spread_db > reset_db), 0.0, settled_s)
        speed_mps = speed_mps / (1.0 + settled_s / anneal_s)
    if momentum:
        speed_mps = speed_mps + momentum * obs[..., i["last_command"]] * params.max_speed_mps
    return speed_mps


def scheduled_action(action: np.ndarray, obs: np.ndarray, params: RadioParams, schedule: dict,
                     drift_mps: np.ndarray | None = None) -> np.ndarray:
    """An action in [-1, 1] through a schedule (policies.learned.check_schedule's dict): as a
    speed, scheduled_speed_mps, then back to [-1, 1]. The learned policies' step 4, and what
    the training wrapper hands the chains.

    A schedule with ``drift_gain`` also keeps a drift integral per relay, ``drift_mps``
    (shaped like ``action``, m/s; the caller keeps it between steps and zeroes it at an
    episode's start), updated in place here: while the relay sways (its lateral speed's rms,
    from the ``sway`` field, over ``drift_sway_mps``) it adds ``drift_gain`` times the annealed
    speed, otherwise it decays by ``drift_leak``; it is clipped to +-``drift_max_mps``,
    zero while the relay is not active, and added to the command. Near a turn a relay's
    ToF centering can swing it from wall to wall, and the swing pushes it along the tunnel
    (docs/research/corner-relay.md#the-corner-relay-drifts-with-its-own-centering): an
    annealed gain alone holds it away from balance there, the integral holds it against
    the push."""
    top = params.max_speed_mps
    speed = np.asarray(action, dtype=float) * top
    if "drift_gain" not in schedule:
        speed = scheduled_speed_mps(speed, obs, params, schedule["momentum"], schedule["anneal_s"],
                                    schedule.get("reset_db"))
        return np.clip(speed / top, -1.0, 1.0)
    if drift_mps is None or np.shape(drift_mps) != np.shape(speed):
        raise ValueError(f"schedule with a drift integral: drift_mps must be an array of shape "
                         f"{np.shape(speed)}, got {None if drift_mps is None else np.shape(drift_mps)}")
    i = OBS_INDEX
    annealed = scheduled_speed_mps(speed, obs, params, 0.0, schedule["anneal_s"], schedule.get("reset_db"))
    swaying = obs[..., i["sway"]].astype(float) * (top * top) > schedule["drift_sway_mps"] ** 2
    drift = np.where(swaying, drift_mps + schedule["drift_gain"] * annealed,
                     schedule["drift_leak"] * drift_mps)
    drift = np.clip(drift, -schedule["drift_max_mps"], schedule["drift_max_mps"])
    drift_mps[...] = np.where(obs[..., i["active"]] > 0, drift, 0.0)
    speed = annealed + schedule["momentum"] * obs[..., i["last_command"]] * top + drift_mps
    return np.clip(speed / top, -1.0, 1.0)


class ScheduledUChainPolicy(UChainPolicy):
    """Eq. 12 on the fast or slow Kalman estimates, with an optional gain schedule.

    - ``anneal_s``: the Eq. 12 speed is divided by ``1 + t / anneal_s``, t the
      seconds the relay's slow estimates have stayed within ``settle_band_db``
      (the ``settled`` observation field read back as t);
    - ``momentum``: ``momentum`` times the last command (the ``last_command``
      field, m/s) is added (heavy ball);
    - ``slow``: Eq. 12 on the slow bank (``kalman_slow_q_db2``) instead of the
      fast one.

    Everything it reads is in the observation: it keeps no memory of its own.
    """

    def __init__(self, name: str = "uchain-ma", k_db_per_m: float | None = None, slow: bool = False,
                 anneal_s: float | None = MA_ANNEAL_S, momentum: float = MA_MOMENTUM):
        super().__init__(name, "filtered", k_db_per_m=k_db_per_m)
        if anneal_s is not None and anneal_s <= 0:
            raise ValueError(f"anneal_s: must be > 0, got {anneal_s}")
        if not 0.0 <= momentum < 1.0:
            raise ValueError(f"momentum: must be in [0, 1), got {momentum}")
        self.slow, self.anneal_s, self.momentum = slow, anneal_s, momentum

    def act(self, obs: np.ndarray) -> np.ndarray:
        i, prm = OBS_INDEX, self.params
        diff_db = self.link_difference_db(obs)  # NaN where a side is unknown
        if self.slow:  # the slow bank is valid exactly where the fast one is
            diff_db = np.where(np.isnan(diff_db), np.nan,
                               (obs[..., i["front_slow"]] - obs[..., i["back_slow"]]) * RSSI_SCALE_DB)
        speed = scheduled_speed_mps(self.eq12_speed_mps(diff_db), obs, prm, self.momentum, self.anneal_s)
        return self.speed_action(speed, obs)

    def describe(self) -> dict:
        return {**super().describe(), "slow": self.slow, "anneal_s": self.anneal_s,
                "momentum": self.momentum}
