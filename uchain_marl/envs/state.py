"""What the environments report beside the observations: per-relay infos and the global state.

Both are computed for a whole :class:`~uchain_marl.sim.core.ChainSim` batch at
once, so the PettingZoo environment (one chain) and the batched TorchRL
environment (B chains) report the same numbers from the same code.

Infos (:func:`relay_infos`): one float64 array (B, R) per key in
``INFO_KEYS``; ``flying`` is 1.0 or 0.0, so every value is a number of one
type. The links of a relay that is not flying are undefined: they read
``UNDEFINED_LINK_DB`` (+inf, an absent link is infinitely attenuated), not
NaN, because NaN is unequal to itself and would fail equality checks of
identical runs (PettingZoo's seed test compares infos with ``==``).

Global state (:func:`global_state`), for centralised critics: a float32
vector per chain laid out as ``state_fields(R)``: the simulated time as a
fraction of the scenario's duration, the head's and the relays' positions
along the tunnel as a fraction of its length, the true RSSI of every
member's back link scaled like the observations (``(rssi_db -
RSSI_CENTER_DB) / RSSI_SCALE_DB``, 0 where the slot is not a chain member)
with its validity flag, and each relay's status one-hot (ground, arming,
flying, gone). The base sits at the tunnel entrance and is not listed.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

from ..sim.core import ARMING, FLYING, GONE, GROUND, ChainSim
from ..sim.observation import OBS_HIGH, OBS_LOW, RSSI_CENTER_DB, RSSI_SCALE_DB

#: keys of every relay's info, in order
INFO_KEYS = ("position_m", "x_m", "y_m", "flying", "link_front_true_db", "link_back_true_db",
             "bottleneck_db", "head_position_m")
#: the true RSSI reported for a link a relay does not hold (not flying), dB
UNDEFINED_LINK_DB = np.inf
#: the relay statuses of the state's one-hot, in order
STATUS_NAMES = (("ground", GROUND), ("arming", ARMING), ("flying", FLYING), ("gone", GONE))
#: row ``code`` of this table is the one-hot of status ``code`` over STATUS_NAMES
_STATUS_ONE_HOT = np.stack([np.arange(max(code for _, code in STATUS_NAMES) + 1) == code
                            for _, code in STATUS_NAMES], axis=1).astype(np.float32)


def relay_infos(sim: ChainSim, link_true_db: np.ndarray, bottleneck_db: np.ndarray) -> dict[str, np.ndarray]:
    """Per-relay infos (see the module docstring): ``INFO_KEYS`` -> float64 arrays (B, R).

    ``link_true_db`` (B, R + 1) and ``bottleneck_db`` (B,) are the step's
    (StepResult) or, after a reset, ``sim.link_true_db()`` and its maximum.
    """
    r = sim.n_relays
    flying = sim.status == FLYING
    front = np.take_along_axis(link_true_db, sim.neighbours[:, 1:r + 1, 0], axis=1)
    back = link_true_db[:, 1:r + 1]
    shape = flying.shape
    return {
        "position_m": sim.s[:, 1:r + 1],
        "x_m": sim.xy[:, 1:r + 1, 0],
        "y_m": sim.xy[:, 1:r + 1, 1],
        "flying": flying.astype(np.float64),
        "link_front_true_db": np.where(flying, front, UNDEFINED_LINK_DB),
        "link_back_true_db": np.where(flying, back, UNDEFINED_LINK_DB),
        "bottleneck_db": np.broadcast_to(np.asarray(bottleneck_db, dtype=np.float64)[:, None], shape),
        "head_position_m": np.broadcast_to(sim.s[:, :1], shape),
    }


def state_fields(n_relays: int) -> list[str]:
    """Names of the global state's entries, in order, for a chain of ``n_relays`` relays."""
    slots = ["head"] + [f"relay_{i + 1}" for i in range(n_relays)]
    fields = ["time"]
    fields += [f"{slot}_position" for slot in slots]
    fields += [f"{slot}_back_link" for slot in slots]
    fields += [f"{slot}_back_link_valid" for slot in slots]
    fields += [f"relay_{i + 1}_{name}" for i in range(n_relays) for name, _ in STATUS_NAMES]
    return fields


def state_space(n_relays: int) -> spaces.Box:
    """The global state's space for a chain of ``n_relays`` relays."""
    size = len(state_fields(n_relays))
    return spaces.Box(OBS_LOW, OBS_HIGH, (size,), np.float32)


def global_state(sim: ChainSim, link_true_db: np.ndarray | None = None) -> np.ndarray:
    """The global state (B, len(state_fields(R))) float32 of every chain of ``sim``.

    ``link_true_db`` (B, R + 1): the step's true links when at hand (StepResult),
    else computed from the sim.
    """
    r = sim.n_relays
    links = sim.link_true_db() if link_true_db is None else link_true_db
    valid = ~np.isnan(links)
    scaled = np.where(valid, np.clip((links - RSSI_CENTER_DB) / RSSI_SCALE_DB, OBS_LOW, OBS_HIGH), 0.0)
    parts = [np.minimum(sim.t / sim.scenario.duration_s, OBS_HIGH)[:, None],
             sim.s[:, :r + 1] / sim.tunnels.length[:, None],
             scaled,
             valid,
             np.take(_STATUS_ONE_HOT, sim.status, axis=0).reshape(sim.batch_size, -1)]
    return np.concatenate(parts, axis=1, dtype=np.float32, casting="same_kind")
