"""The team reward of the relay chain: one implementation for every adapter.

The PettingZoo environment (one chain) and the batched SB3 VecEnv (B chains)
both call :func:`team_reward`, so the same seed and actions give the same
rewards through either path. Each step::

    quality * clip((s_min - bottleneck_db) / RSSI_SCALE_DB, -quality_clip, quality_clip)
    - relay_cost * airborne_relays
    - oscillation * mean |a_t - a_(t-1)| over flying relays
    - motion * mean |a_t| over flying relays
    - disconnection * [some link is past the lost threshold]

with ``bottleneck_db`` the worst true link after the step and actions clipped
to [-1, 1]. A relay that is not flying has a previous action of 0.

Optional local term (``balance``, 0 by default: the reward is then the team
reward for every relay): each flying relay also pays
``balance * |front link - back link| / RSSI_SCALE_DB`` on its own true links,
a per-relay signal of the equal-links optimum that eases credit assignment
under parameter sharing (:func:`relay_rewards`).

Optional hold term (``hold``, 0 by default): each flying relay pays
``hold * |a_t|`` while its own true links are within ``hold_band_db`` of each
other. Unlike ``motion`` it leaves the approach free (a relay far from
equality may move at full speed) and only makes motion at equality cost:
what the position-std metric measures after convergence.

Optional settled-motion term (``settled_motion``, 0 by default): each flying
relay pays ``settled_motion * settled * |a_t|``, with ``settled`` its
observation field t / (t + settle_time_scale_s) (t: the seconds its slow link
estimates have stayed within settle_band_db). Motion costs nothing on the
approach and more the longer the relay has been balanced: the annealed gain
that lowers the position std of the hand-made laws
(docs/research/position-std.md#the-settled-timer), as a cost the policy can see
coming in its own observation. It does not lower a trained policy's std
(docs/research/position-std.md#the-convergence-tail: the std is made in the
convergence tail, before the relays have been balanced for long).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from numba import njit

from .. import limits
from ..errors import UChainError
from ..sim.observation import RSSI_SCALE_DB, settled_fraction
from ..sim.radio import RadioParams


@dataclass(frozen=True)
class RewardWeights:
    """Weights of the team reward (see the module docstring)."""

    #: weight of the bottleneck quality (s_min - worst link) / RSSI_SCALE_DB
    quality: float = 1.0
    #: the quality term is clipped to [-quality_clip, quality_clip]
    quality_clip: float = 3.0
    #: cost per airborne relay per step
    relay_cost: float = 0.05
    #: cost per unit of mean |action change| over flying relays
    oscillation: float = 0.2
    #: cost per step with a link past the lost threshold
    disconnection: float = 1.0
    #: cost per unit of mean |action| over flying relays (0: off; training uses it
    #: to make relays hold still once the links are equal)
    motion: float = 0.0
    #: per-relay cost of its own link imbalance |front - back| / RSSI_SCALE_DB (0: off)
    balance: float = 0.0
    #: per-relay cost of |action| while its own true links are within hold_band_db (0: off)
    hold: float = 0.0
    #: the link imbalance under which the hold term applies, dB
    hold_band_db: float = 1.0
    #: per-relay cost of settled * |action| (settled: the observation field; 0: off)
    settled_motion: float = 0.0

    @property
    def per_relay(self) -> bool:
        """A term that differs between the relays of one chain is on."""
        return self.balance > 0 or self.hold > 0 or self.settled_motion > 0



def reward_weights(spec: RewardWeights | dict | None) -> RewardWeights:
    """Weights from a RewardWeights, a dict of overrides or None (defaults), validated."""
    if spec is None:
        return RewardWeights()
    if isinstance(spec, dict):
        try:
            spec = RewardWeights(**spec)
        except TypeError as exc:
            raise UChainError(f"reward: {exc}") from None
    if not isinstance(spec, RewardWeights):
        raise UChainError(f"reward: expected RewardWeights or a dict, got {type(spec).__name__}")
    for f in dataclasses.fields(spec):
        limits.number(getattr(spec, f.name), f"reward.{f.name}", UChainError, 0.0)
    return spec


def team_reward(
    weights: RewardWeights,
    params: RadioParams,
    flying: np.ndarray,
    action: np.ndarray,
    prev_action: np.ndarray,
    bottleneck_db: np.ndarray,
    connected: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Team rewards (B,) and the next previous actions (B, R).

    ``flying`` (B, R) is the relays' flying status after the step, ``action``
    (B, R) the actions sent, ``prev_action`` (B, R) the clipped actions of the
    last step (0 where not flying), ``bottleneck_db`` and ``connected`` (B,)
    the step's worst true link and connectivity.
    """
    w = weights
    flying = np.asarray(flying, dtype=np.bool_)
    action = np.asarray(action, dtype=np.float64)
    prev_action = np.asarray(prev_action, dtype=np.float64)
    bottleneck_db = np.asarray(bottleneck_db, dtype=np.float64)
    connected = np.asarray(connected, dtype=np.bool_)
    reward = np.empty(len(bottleneck_db))
    next_prev = np.empty(action.shape)
    _team_reward_kernel(flying, action, prev_action, bottleneck_db, connected,
                        params.rssi_takeoff_db, RSSI_SCALE_DB, w.quality, w.quality_clip,
                        w.relay_cost, w.oscillation, w.disconnection, w.motion, reward, next_prev)
    return reward, next_prev


@njit(cache=True)
def _team_reward_kernel(flying, action, prev_action, bottleneck_db, connected, takeoff_db, scale_db,
                        quality_w, quality_clip, relay_cost, oscillation, disconnection, motion,
                        reward, next_prev):
    """team_reward's arithmetic, one chain at a time (numba: a dozen numpy calls cost
    more than the whole compiled core step of one environment)."""
    for b in range(len(bottleneck_db)):
        quality = min(max((takeoff_db - bottleneck_db[b]) / scale_db, -quality_clip), quality_clip)
        n_flying = 0
        change_sum = 0.0
        speed_sum = 0.0
        for i in range(action.shape[1]):
            clipped = min(max(action[b, i], -1.0), 1.0)
            if flying[b, i]:
                n_flying += 1
                change_sum += abs(clipped - prev_action[b, i])
                speed_sum += abs(clipped)
                next_prev[b, i] = clipped
            else:
                next_prev[b, i] = 0.0
        change = change_sum / n_flying if n_flying > 0 else 0.0
        value = quality_w * quality - relay_cost * n_flying - oscillation * change
        if not connected[b]:
            value -= disconnection
        if motion > 0 and n_flying > 0:
            value -= motion * (speed_sum / n_flying)
        reward[b] = value


def link_imbalance_db(link_true_db: np.ndarray, neighbours: np.ndarray, flying: np.ndarray) -> np.ndarray:
    """|front link - back link| true RSSI of every relay (B, R), 0 where not flying.

    ``link_true_db`` (B, R + 1) holds each member's back link by slot (the
    core's StepResult), ``neighbours`` (B, R + 2, 2) the chain's front/back
    slots: relay ``i``'s front link is its front neighbour's back link.
    """
    n_relays = flying.shape[1]
    back = link_true_db[:, 1:n_relays + 1]
    front = np.take_along_axis(link_true_db, neighbours[:, 1:n_relays + 1, 0], axis=1)
    return np.where(flying, np.abs(np.nan_to_num(front - back)), 0.0)


def relay_settled(settled_s: np.ndarray, params: RadioParams) -> np.ndarray:
    """The relays' observation field ``settled`` (B, R) from the core's timers (B, R + 2)."""
    return settled_fraction(settled_s[:, 1:-1], params.settle_time_scale_s)


def relay_rewards(
    weights: RewardWeights,
    team: np.ndarray,
    imbalance_db: np.ndarray | None,
    action: np.ndarray | None = None,
    flying: np.ndarray | None = None,
    settled: np.ndarray | None = None,
) -> np.ndarray:
    """Per-relay rewards (B, R): the team reward, less the optional per-relay terms.

    The hold term needs ``action`` and ``flying`` (B, R) besides the imbalance,
    the settled-motion term ``action``, ``flying`` and ``settled`` (B, R, see
    :func:`relay_settled`).
    """
    shape = (len(team), imbalance_db.shape[1]) if imbalance_db is not None else (len(team), 1)
    out = np.broadcast_to(team[:, None], shape)
    if weights.balance > 0 and imbalance_db is not None:
        out = out - weights.balance * imbalance_db / RSSI_SCALE_DB
    if weights.hold > 0 and imbalance_db is not None:
        if action is None or flying is None:
            raise ValueError("relay_rewards: the hold term needs the actions and the flying mask")
        at_equality = flying & (imbalance_db < weights.hold_band_db)
        out = out - weights.hold * np.where(at_equality, np.abs(np.clip(action, -1.0, 1.0)), 0.0)
    if weights.settled_motion > 0 and imbalance_db is not None:
        if action is None or flying is None or settled is None:
            raise ValueError("relay_rewards: the settled-motion term needs the actions, the flying "
                             "mask and the settled fractions")
        cost = np.where(flying, settled * np.abs(np.clip(action, -1.0, 1.0)), 0.0)
        out = out - weights.settled_motion * cost
    return np.array(out)
