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

from ..schedule import ActionSchedule
from ..sim.observation import OBS_INDEX, RSSI_SCALE_DB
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


class ScheduledUChainPolicy(UChainPolicy):
    """Eq. 12 on the fast or slow Kalman estimates, with an optional gain schedule.

    - ``anneal_s``: the Eq. 12 speed is divided by ``1 + t / anneal_s``, t the
      seconds the relay's slow estimates have stayed within ``settle_band_db``
      (the ``settled`` observation field read back as t; None: no annealing);
    - ``momentum``: ``momentum`` times the last command (the ``last_command``
      field, m/s) is added (heavy ball; 0: none);
    - ``slow``: Eq. 12 on the slow bank (``kalman_slow_q_db2``) instead of the
      fast one.

    Both are stages of an :class:`~uchain_marl.schedule.ActionSchedule` (``schedule``), the
    learned policies' schedule. Everything it reads is in the observation: it keeps no
    memory of its own.
    """

    def __init__(self, name: str = "uchain-ma", k_db_per_m: float | None = None, slow: bool = False,
                 anneal_s: float | None = MA_ANNEAL_S, momentum: float = MA_MOMENTUM):
        super().__init__(name, "filtered", k_db_per_m=k_db_per_m)
        #: the schedule's annealed gain and momentum (uchain_marl.schedule), on Eq. 12's speed
        self.schedule = ActionSchedule.from_json({"anneal_s": anneal_s, "momentum": momentum}, name)
        self.slow, self.anneal_s, self.momentum = slow, anneal_s, momentum

    def act(self, obs: np.ndarray) -> np.ndarray:
        i, prm = OBS_INDEX, self.params
        diff_db = self.link_difference_db(obs)  # NaN where a side is unknown
        if self.slow:  # the slow bank is valid exactly where the fast one is
            diff_db = np.where(np.isnan(diff_db), np.nan,
                               (obs[..., i["front_slow"]] - obs[..., i["back_slow"]]) * RSSI_SCALE_DB)
        speed = self.schedule.speed_mps(self.eq12_speed_mps(diff_db), obs, prm)
        return self.speed_action(speed, obs)

    def describe(self) -> dict:
        return {**super().describe(), "slow": self.slow, "anneal_s": self.anneal_s,
                "momentum": self.momentum}
