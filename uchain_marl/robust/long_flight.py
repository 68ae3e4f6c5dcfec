"""Long flights: the head goes back and forth for a long time; nothing may degrade.

Checks, per segment of the flight: no NaN or infinite value in the state, the
Kalman estimates stay centred on the true links (no drift of the filter
error), the filter variances stay bounded, and the traced memory stays flat
(no per-step growth: nothing is recorded, so any growth is a leak; the
figures this module keeps are left out of the count).
"""

from __future__ import annotations

import tracemalloc
from dataclasses import dataclass, field

import numpy as np

from ..rollout import rollout
from ..sim.common import BACK, FLYING
from ..sim.core import ChainSim
from ..sim.scenario import Scenario, parse_scenario

#: the long-flight map: paper-explore's tunnel (45 degree bend after 8 m), longer
LONG_FLIGHT_SCENARIO = {
    "name": "long-flight",
    "description": "The head shuttles forward and back at 0.2 m/s in 60 s legs from 6 m (the "
                   "head override may cut a forward leg short) in a 1.5 m wide tunnel with a 45 "
                   "degree bend at 8 m; 4 relays wait at the base.",
    "tunnel": {"centerline": [[0, 0], [8, 0], [20, 12]], "width_m": 1.5},
    "head": {"mode": "back_and_forth", "speed_mps": 0.2, "travel_s": 60.0, "start_m": 6.0},
    "relays": 4,
    "start": "base",
    "duration_s": 3600,
    "radio": "paper",
    "seed": 0,
}


@dataclass
class Segment:
    """Figures of one segment of the flight."""

    end_s: float
    head_min_m: float
    head_max_m: float
    relays_flying: int
    bottleneck_mean_db: float
    connected_fraction: float
    #: mean and std of (Kalman estimate - true link) over the members' back links, dB
    filter_error_mean_db: float
    filter_error_std_db: float
    filter_variance_max_db2: float
    non_finite_values: int
    traced_memory_kib: float


@dataclass
class LongFlight:
    segments: list[Segment] = field(default_factory=list)
    launches: int = 0
    head_direction_changes: int = 0


def long_flight_scenario(duration_s: float, dynamics: str = "centerline") -> Scenario:
    return parse_scenario({**LONG_FLIGHT_SCENARIO, "duration_s": duration_s, "dynamics": dynamics},
                          "long-flight")


def fly_long(duration_s: float, segment_s: float, dynamics: str = "centerline",
             policy: str = "uchain-k", seed: int = 0) -> LongFlight:
    """Fly the long-flight scenario and return per-segment figures (memory traced throughout)."""
    scn = long_flight_scenario(duration_s, dynamics)
    steps_per_segment = max(1, int(round(segment_s / scn.radio.control_dt_s)))
    out = LongFlight()
    state = {"step": 0, "previous_head_cmd": 0.0, "acc": _Accumulator()}

    def on_step(sim: ChainSim, result) -> None:
        state["step"] += 1
        head_cmd = float(sim.head_cmd[0])
        if head_cmd * state["previous_head_cmd"] < 0:
            out.head_direction_changes += 1
        if head_cmd != 0:
            state["previous_head_cmd"] = head_cmd
        state["acc"].add(sim, result)
        if state["step"] % steps_per_segment == 0 or state["step"] == scn.n_steps:
            out.segments.append(state["acc"].segment(sim, _simulation_memory_kib()))
            state["acc"] = _Accumulator()

    tracemalloc.start()
    try:
        # nothing is recorded: the flight's memory must stay flat
        flown = rollout(scn, policy, [seed], record=False, on_step=on_step)
    finally:
        tracemalloc.stop()
    out.launches = int(flown.sim.launches[0])
    return out


def _simulation_memory_kib() -> float:
    """Traced memory, less what this module holds itself (the growing list of segments)."""
    snapshot = tracemalloc.take_snapshot().filter_traces(
        [tracemalloc.Filter(False, __file__), tracemalloc.Filter(False, tracemalloc.__file__)]
    )
    return sum(stat.size for stat in snapshot.statistics("filename")) / 1024


class _Accumulator:
    def __init__(self) -> None:
        self.head: list[float] = []
        self.bottleneck: list[float] = []
        self.connected: list[bool] = []
        self.errors: list[np.ndarray] = []
        self.variance_max = 0.0
        self.non_finite = 0

    def add(self, sim: ChainSim, result) -> None:
        self.head.append(float(sim.s[0, 0]))
        self.bottleneck.append(float(result.bottleneck_db[0]))
        self.connected.append(bool(result.connected[0]))
        true = result.link_true_db[0]
        estimated = sim.init[0, :-1, BACK] & ~np.isnan(true)
        self.errors.append(sim.est[0, :-1, BACK][estimated] - true[estimated])
        self.variance_max = max(self.variance_max, float(sim.var[0].max()))
        state = (sim.s, sim.xy, sim.yaw, sim.v_body, sim.est, sim.var, sim.raw, sim.flow, sim.tof)
        self.non_finite += int(sum(np.count_nonzero(~np.isfinite(a)) for a in state))

    def segment(self, sim: ChainSim, memory_kib: float) -> Segment:
        errors = np.concatenate(self.errors) if self.errors else np.zeros(0)
        return Segment(
            end_s=float(sim.t[0]),
            head_min_m=min(self.head), head_max_m=max(self.head),
            relays_flying=int(np.sum(sim.status[0] == FLYING)),
            bottleneck_mean_db=float(np.mean(self.bottleneck)),
            connected_fraction=float(np.mean(self.connected)),
            filter_error_mean_db=float(np.mean(errors)) if len(errors) else float("nan"),
            filter_error_std_db=float(np.std(errors)) if len(errors) else float("nan"),
            filter_variance_max_db2=self.variance_max,
            non_finite_values=self.non_finite,
            traced_memory_kib=memory_kib,
        )
