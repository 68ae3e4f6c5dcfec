"""Episode traces: what happened, step by step, in one format for every path.

``uchain simulate``, ``uchain eval``, the PettingZoo environment and the
Crazyflie bridge all produce a :class:`Trace`, and the harness computes every
metric from it. Links are indexed by their front-end slot: link ``i`` joins
slot ``i`` (0 = head, 1..R relays) to its back neighbour; NaN where slot ``i``
is not in the chain. Saved as a compressed ``.npz`` plus JSON metadata.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .io import open_atomic
from .sim.common import ARMING, BACK, FLYING, StepResult
from .sim.core import ChainSim
from .sim.scenario import Scenario
from .sim.tunnel import Tunnel

TRACE_VERSION = 1
#: per-step arrays and their shapes (T steps, N slots, L = N - 1 links)
TRACE_ARRAYS = {
    "time_s": "(T,)",
    "position_m": "(T, N) abscissa of every slot (head, relays, base)",
    "xy_m": "(T, N, 2)",
    "status": "(T, R) 0 ground, 1 arming, 2 flying, 3 gone (landed, lost, or lost on the ground)",
    "link_true_db": "(T, L) true noiseless RSSI of each member's back link",
    "link_raw_db": "(T, L) raw RSSI that slot i received from its back neighbour (NaN if lost)",
    "link_filtered_db": "(T, L) slot i's Kalman estimate of its back link (NaN if none)",
    "head_command_mps": "(T,) the head's commanded speed after the override",
    "relay_command_mps": "(T, R) relays' commanded speeds after the safety rules",
    "connected": "(T,) every link below the lost threshold",
    "delivered": "(T,) a packet sent by the head this step would reach the base",
}


def relays_flown(status: np.ndarray) -> np.ndarray:
    """(R,) the relays that joined the chain at some step of ``status`` (T, R); a relay
    the pool lost on the ground is gone without ever having flown."""
    return np.any(status == FLYING, axis=0)


def in_air(status: np.ndarray) -> np.ndarray:
    """Where a relay has left the ground and is still up: arming or flying (same shape)."""
    return (status == ARMING) | (status == FLYING)


@dataclass
class Trace:
    """One episode; arrays as in TRACE_ARRAYS, ``meta`` JSON-able."""

    arrays: dict[str, np.ndarray]
    meta: dict = field(default_factory=dict)

    def __getitem__(self, name: str) -> np.ndarray:
        return self.arrays[name]

    @property
    def n_steps(self) -> int:
        return len(self.arrays["time_s"])

    def launch_times_s(self) -> list[float]:
        """Times at which each relay joined the chain (start: random ones at 0)."""
        status = self.arrays["status"]
        t = self.arrays["time_s"]
        out = []
        for r in range(status.shape[1]):
            flying = np.flatnonzero(status[:, r] == FLYING)
            if len(flying):
                out.append(float(t[flying[0]]))
        return sorted(out)

    def save(self, path: str | Path) -> Path:
        """Write atomically (a temp file renamed into place)."""
        meta = {"trace_version": TRACE_VERSION, **self.meta}
        with open_atomic(path, "wb") as fh:
            np.savez_compressed(fh, meta=np.array(json.dumps(meta)), **self.arrays)
        return Path(path)

    @staticmethod
    def load(path: str | Path) -> Trace:
        try:
            with np.load(path, allow_pickle=False) as data:
                meta = json.loads(str(data["meta"]))
                arrays = {k: data[k] for k in data.files if k != "meta"}
        except (OSError, ValueError, KeyError) as exc:
            raise ValueError(f"{path}: not a uchain trace ({exc})") from None
        missing = set(TRACE_ARRAYS) - set(arrays)
        if missing:
            raise ValueError(f"{path}: trace lacks {sorted(missing)}")
        return Trace(arrays, meta)


def episode_meta(scenario: Scenario, policy_name: str, seed: int | None, tunnel: Tunnel,
                 dynamics: str | None = None, duration_s: float | None = None) -> dict:
    """The metadata every trace carries (what the harness needs to score it).

    ``tunnel``: the map the episode flew; ``dynamics`` and ``duration_s`` default
    to the scenario's.
    """
    return {
        "scenario": scenario.name,
        "policy": policy_name,
        "seed": seed,
        "dynamics": scenario.dynamics if dynamics is None else dynamics,
        "duration_s": scenario.duration_s if duration_s is None else duration_s,
        "relays": scenario.relays,
        "start": scenario.start,
        "head": {"mode": scenario.head.mode, "travel_s": scenario.head.travel_s},
        "radio": scenario.radio.to_json(),
        "tunnel": tunnel.to_json(),
    }


def step_rows(sim: ChainSim, result: StepResult | None) -> dict[str, np.ndarray]:
    """Every environment's row (B, ...) of each trace array but the commands, from the
    sim's state after ``result``'s step (``None``: the state after a reset).

    Fresh arrays: the sim may overwrite its own in the next step.
    """
    true = sim.link_true_db() if result is None else result.link_true_db
    back = np.s_[:, :-1, BACK]
    received = sim.received[back]
    members = ~np.isnan(true)
    return {
        "time_s": sim.t.copy(),
        "position_m": sim.s.copy(),
        "xy_m": sim.xy.copy(),
        "status": sim.status.copy(),
        "link_true_db": true.copy(),
        "link_raw_db": np.where(received, sim.raw[back], np.nan),
        "link_filtered_db": np.where(sim.init[back], sim.est[back], np.nan),
        "connected": np.all(~members | (true <= sim.params.rssi_lost_db), axis=1),
        # a head packet crosses every hop: each hop's packet must arrive (both ends hear)
        "delivered": np.all(~members | received, axis=1),
    }


class BatchRecorder:
    """Collects every environment of a ChainSim batch, one row per step, with no loop
    over the environments; :meth:`traces` splits the rows into one trace each."""

    def __init__(self, sim: ChainSim):
        self.sim = sim
        self.rows: dict[str, list[np.ndarray]] = {name: [] for name in TRACE_ARRAYS}

    def record(self, result: StepResult | None) -> None:
        """One row per environment: after ``result``'s step, or after the reset (``None``,
        commands zero)."""
        sim = self.sim
        for name, value in step_rows(sim, result).items():
            self.rows[name].append(value)
        if result is None:
            self.rows["head_command_mps"].append(np.zeros(sim.batch_size))
            self.rows["relay_command_mps"].append(np.zeros((sim.batch_size, sim.n_relays)))
        else:
            self.rows["head_command_mps"].append(sim.head_cmd.copy())
            self.rows["relay_command_mps"].append(sim.relay_cmd.copy())

    def traces(self, metas: list[dict]) -> list[Trace]:
        """One trace per environment, with its metadata."""
        stacked = {name: np.stack(rows) for name, rows in self.rows.items()}
        return [Trace({name: np.ascontiguousarray(arr[:, k]) for name, arr in stacked.items()}, meta)
                for k, meta in enumerate(metas)]


class TraceRecorder:
    """Collects one environment of a ChainSim batch, one row per step, with the commands
    given by the caller (the PettingZoo environment's view)."""

    def __init__(self, sim: ChainSim, env_index: int = 0):
        self.sim = sim
        self.k = env_index
        self.rows: dict[str, list] = {name: [] for name in TRACE_ARRAYS}

    def record(self, result: StepResult | None, head_cmd: float, relay_cmd: np.ndarray) -> None:
        for name, value in step_rows(self.sim, result).items():
            self.rows[name].append(value[self.k])
        self.rows["head_command_mps"].append(float(head_cmd))
        self.rows["relay_command_mps"].append(np.asarray(relay_cmd, dtype=float).copy())

    def trace(self, meta: dict) -> Trace:
        return Trace({name: np.asarray(rows) for name, rows in self.rows.items()}, meta)
