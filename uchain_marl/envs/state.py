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
from numba import njit

from ..sim.common import ARMING, FLYING, GONE, GROUND
from ..sim.core import ChainSim
from ..sim.observation import OBS_HIGH, OBS_LOW, RSSI_CENTER_DB, RSSI_SCALE_DB

#: keys of every relay's info, in order
INFO_KEYS = ("position_m", "x_m", "y_m", "flying", "link_front_true_db", "link_back_true_db",
             "bottleneck_db", "head_position_m")
#: the true RSSI reported for a link a relay does not hold (not flying), dB
UNDEFINED_LINK_DB = np.inf
#: the relay statuses of the state's one-hot, in order
STATUS_NAMES = (("ground", GROUND), ("arming", ARMING), ("flying", FLYING), ("gone", GONE))
#: the status codes of the state's one-hot, in STATUS_NAMES order
_STATUS_CODES = np.array([code for _, code in STATUS_NAMES], dtype=np.int8)


def relay_info_array(sim: ChainSim, link_true_db: np.ndarray, bottleneck_db: np.ndarray,
                     dtype: type = np.float64) -> np.ndarray:
    """Per-relay infos (see the module docstring) as one array (B, R, len(INFO_KEYS)) of ``dtype``,
    the keys in INFO_KEYS order along the last axis.

    ``link_true_db`` (B, R + 1) and ``bottleneck_db`` (B,) are the step's
    (StepResult) or, after a reset, ``sim.link_true_db()`` and its maximum.
    """
    out = np.empty((sim.batch_size, sim.n_relays, len(INFO_KEYS)), dtype=dtype)
    _info_kernel(sim.s, sim.xy, sim.status, sim.neighbours, np.asarray(link_true_db, dtype=np.float64),
                 np.asarray(bottleneck_db, dtype=np.float64), FLYING, UNDEFINED_LINK_DB, out)
    return out


def relay_infos(sim: ChainSim, link_true_db: np.ndarray, bottleneck_db: np.ndarray) -> dict[str, np.ndarray]:
    """Per-relay infos as ``INFO_KEYS`` -> float64 arrays (B, R) (views of relay_info_array's)."""
    infos = relay_info_array(sim, link_true_db, bottleneck_db)
    return {key: infos[..., j] for j, key in enumerate(INFO_KEYS)}


@njit(cache=True)
def _info_kernel(s, xy, status, neighbours, links, bottleneck, flying_code, undefined, out):
    """relay_info_array's values, chain by chain (numba: the numpy version's dozen array
    passes cost more than the core's compiled step at large batches)."""
    for b in range(out.shape[0]):
        for i in range(out.shape[1]):
            slot = i + 1
            flying = status[b, i] == flying_code
            out[b, i, 0] = s[b, slot]
            out[b, i, 1] = xy[b, slot, 0]
            out[b, i, 2] = xy[b, slot, 1]
            out[b, i, 3] = 1.0 if flying else 0.0
            out[b, i, 4] = links[b, neighbours[b, slot, 0]] if flying else undefined
            out[b, i, 5] = links[b, slot] if flying else undefined
            out[b, i, 6] = bottleneck[b]
            out[b, i, 7] = s[b, 0]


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
    links = sim.link_true_db() if link_true_db is None else link_true_db
    out = np.empty((sim.batch_size, len(state_fields(sim.n_relays))), dtype=np.float32)
    # one tunnel length for every chain, or one per chain (procedural tunnels)
    length_m = np.ascontiguousarray(np.broadcast_to(sim.tunnels.length, (sim.batch_size,)))
    _state_kernel(sim.t, sim.scenario.duration_s, sim.s, length_m, np.asarray(links, dtype=np.float64),
                  sim.status, _STATUS_CODES, RSSI_CENTER_DB, RSSI_SCALE_DB, OBS_LOW, OBS_HIGH, out)
    return out


@njit(cache=True)
def _state_kernel(t, duration_s, s, length, links, status, codes, center_db, scale_db, low, high, out):
    """global_state's values, chain by chain, in state_fields order (numba, as _info_kernel)."""
    n_links = links.shape[1]
    n_relays = status.shape[1]
    for b in range(out.shape[0]):
        out[b, 0] = min(t[b] / duration_s, high)
        for k in range(n_links):
            out[b, 1 + k] = s[b, k] / length[b]
            link = links[b, k]
            valid = not np.isnan(link)
            out[b, 1 + n_links + k] = min(max((link - center_db) / scale_db, low), high) if valid else 0.0
            out[b, 1 + 2 * n_links + k] = 1.0 if valid else 0.0
        base = 1 + 3 * n_links
        for i in range(n_relays):
            for c in range(len(codes)):
                out[b, base + i * len(codes) + c] = 1.0 if status[b, i] == codes[c] else 0.0
