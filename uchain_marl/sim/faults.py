"""Fault injection: the failures that happen underground, scripted in scenario files.

A scenario's ``faults`` list holds fault specs such as::

    {"kind": "relay_loss", "relay": 1, "at_s": 120}
    {"kind": "link_blackout", "relay": 2, "at_s": 60, "duration_s": 10}
    {"kind": "packet_loss_burst", "at_s": 60, "duration_s": 20, "probability": 0.8}

Kinds (``relay`` is a pool slot, 1..relays, in launch order; times in seconds
of simulated time; a fault is active on ``[at_s, at_s + duration_s)``):

``relay_loss``
    ``relay``, ``at_s``: the relay lands (battery or crash) and is gone for
    the rest of the episode; its neighbours close the gap and the base may
    launch a spare.
``link_blackout``
    ``relay``, ``at_s``, ``duration_s``: the relay neither hears nor is heard.
``packet_loss_burst``
    ``at_s``, ``duration_s``, ``probability`` in [0, 1]: every link loses
    packets with that probability, then returns to its previous loss rate.
``optic_flow_failure``
    ``relay``, ``at_s``, optional ``duration_s`` (default: for good): the
    relay's optic flow reads 0.
``tof_failure``
    ``relay``, ``at_s``, optional ``duration_s`` (default: for good): the
    relay's ToF deck reads its maximum range and centering is off.
``head_too_fast``
    ``at_s``, ``duration_s``, ``speed_mps`` > 0: the operator drives the head
    forward at ``speed_mps``, which may exceed the relays' top speed (the
    head's speed limit is raised to it); the head override still applies.
``pool_exhausted``
    ``at_s``: every relay still on the ground is gone (no spare left).

:func:`parse_faults` validates specs (a :class:`ScenarioError` naming the
field, with the closest valid key or kind suggested); :class:`FaultInjector`
applies them to a :class:`~uchain_marl.sim.core.ChainSim` at the start of
each step by driving its per-environment arrays (``status``, ``blackout``,
``packet_loss``, ``flow_ok``, ``tof_ok``, ``head_speed_override_mps``,
``speed_limit_mps``), vectorised over the batch.
"""

from __future__ import annotations

import difflib
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from .. import limits
from ..errors import ScenarioError
from .common import GONE, GROUND

#: kind -> (required fields, optional fields), besides "kind"
FAULT_FIELDS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "relay_loss": (("relay", "at_s"), ()),
    "link_blackout": (("relay", "at_s", "duration_s"), ()),
    "packet_loss_burst": (("at_s", "duration_s", "probability"), ()),
    "optic_flow_failure": (("relay", "at_s"), ("duration_s",)),
    "tof_failure": (("relay", "at_s"), ("duration_s",)),
    "head_too_fast": (("at_s", "duration_s", "speed_mps"), ()),
    "pool_exhausted": (("at_s",), ()),
}
FAULT_KINDS = tuple(FAULT_FIELDS)


@dataclass(frozen=True)
class FaultSpec:
    """One validated fault; ``duration_s`` is ``inf`` for a fault that lasts."""

    kind: str
    at_s: float
    duration_s: float = math.inf
    relay: int | None = None
    probability: float | None = None
    speed_mps: float | None = None

    @property
    def end_s(self) -> float:
        return self.at_s + self.duration_s

    def to_json(self) -> dict:
        out: dict[str, Any] = {"kind": self.kind, "at_s": self.at_s}
        if math.isfinite(self.duration_s):
            out["duration_s"] = self.duration_s
        for name in ("relay", "probability", "speed_mps"):
            if getattr(self, name) is not None:
                out[name] = getattr(self, name)
        return out


#: a fault time within this fraction of a control period past a step's start falls on that
#: step (fault times are decimal seconds; step starts are multiples of the binary period)
STEP_SNAP = 1e-9


def first_step_at(time_s: float, dt_s: float) -> float:
    """Index of the first step that starts at or after ``time_s`` (inf for inf)."""
    if not math.isfinite(time_s):
        return math.inf
    return float(math.ceil(time_s / dt_s - STEP_SNAP))


def _suggest(value: str, valid: tuple[str, ...] | list[str]) -> str:
    close = difflib.get_close_matches(value, list(valid), n=1)
    return f" (did you mean {close[0]!r}?)" if close else ""


def _number(spec: dict, key: str, where: str, minimum: float | None = None,
            maximum: float | None = None, above: bool = False) -> float:
    return limits.number(spec[key], f"{where}.{key}", ScenarioError, minimum, maximum, above)


def parse_fault(spec: Any, index: int, relays: int, duration_s: float, source: str) -> FaultSpec:
    """Validate one fault spec (``faults[index]`` of a scenario with ``relays`` relays)."""
    where = f"{source}: faults[{index}]"
    if not isinstance(spec, dict):
        raise ScenarioError(f"{where}: a fault must be an object, got {type(spec).__name__}")
    if "kind" not in spec:
        raise ScenarioError(f"{where}.kind: missing required key; one of {', '.join(FAULT_KINDS)}")
    kind = spec["kind"]
    if not isinstance(kind, str) or kind not in FAULT_FIELDS:
        hint = _suggest(kind, FAULT_KINDS) if isinstance(kind, str) else ""
        raise ScenarioError(f"{where}.kind: unknown fault kind {limits.shown(kind)}{hint}; "
                            f"one of {', '.join(FAULT_KINDS)}")
    required, optional = FAULT_FIELDS[kind]
    valid = ("kind", *required, *optional)
    for key in sorted(set(spec) - set(valid), key=str):
        raise ScenarioError(f"{where}.{limits.key_text(key)}: unknown key for {kind}"
                            f"{_suggest(str(key), valid)}; {kind} takes {', '.join(valid)}")
    for key in required:
        if key not in spec:
            raise ScenarioError(f"{where}.{key}: missing (required for {kind})")
    values: dict[str, Any] = {"kind": kind}
    at_s = _number(spec, "at_s", where)
    if not 0.0 <= at_s < duration_s:
        raise ScenarioError(f"{where}.at_s: must be in [0, duration_s = {duration_s:g}), got {at_s:g}")
    values["at_s"] = at_s
    if "duration_s" in spec:
        values["duration_s"] = _number(spec, "duration_s", where, 0.0, limits.MAX_DURATION_S,
                                       above=True)
    if "relay" in spec:
        relay = spec["relay"]
        if isinstance(relay, bool) or not isinstance(relay, int) or not 1 <= relay <= relays:
            span = f"in [1, {relays}] (relays in launch order)" if relays else "absent: no relays"
            raise ScenarioError(f"{where}.relay: must be an integer {span}, got {limits.shown(relay)}")
        values["relay"] = relay
    if "probability" in spec:
        values["probability"] = _number(spec, "probability", where, 0.0, 1.0)
    if "speed_mps" in spec:
        values["speed_mps"] = _number(spec, "speed_mps", where, 0.0, limits.MAX_SPEED_MPS, above=True)
    return FaultSpec(**values)


def parse_faults(specs: Any, relays: int, duration_s: float, source: str) -> tuple[FaultSpec, ...]:
    """Validate a scenario's ``faults`` list."""
    if not isinstance(specs, list) or len(specs) > limits.MAX_FAULTS:
        raise ScenarioError(f"{source}: faults: must be a list of at most {limits.MAX_FAULTS} faults, "
                            f"got {limits.shown(specs) if isinstance(specs, list) else type(specs).__name__}")
    return tuple(parse_fault(spec, i, relays, duration_s, source) for i, spec in enumerate(specs))


class FaultInjector:
    """Applies a scenario's faults to a ChainSim, once per step, before the step.

    A fault is active on the steps that start in ``[at_s, end_s)`` (step ``k``
    starts at ``k * control_dt_s``, see :func:`first_step_at`). Each step the
    fault-driven arrays are recomputed from the schedule (so a fault ends by
    itself); ``packet_loss`` returns to the value it had when the burst began.
    A relay lost stays gone until the environment is reset.
    """

    def __init__(self, sim: Any, faults: tuple[FaultSpec, ...]):
        self.faults = faults
        dt = sim.params.control_dt_s
        #: per fault, the steps it is active on: [first, stop)
        self.steps = [(first_step_at(f.at_s, dt), first_step_at(f.end_s, dt)) for f in faults]
        self.n_slots = sim.n_slots
        self.top_speed_mps = sim.params.max_speed_mps
        self._burst_active = np.zeros(sim.batch_size, dtype=bool)
        self._loss_before = sim.packet_loss.copy()

    def apply(self, sim: Any) -> None:
        """Drive the simulation's fault arrays for the step about to run (``sim.step_count``)."""
        step = sim.step_count
        b = sim.batch_size
        blackout = np.zeros((b, self.n_slots), dtype=bool)
        flow_failed = np.zeros((b, self.n_slots), dtype=bool)
        tof_failed = np.zeros((b, self.n_slots), dtype=bool)
        burst_loss = np.full(b, np.nan)
        head_speed = np.full(b, np.nan)
        for fault, (first, stop) in zip(self.faults, self.steps, strict=True):
            active = (step >= first) & (step < stop)
            if fault.kind == "relay_loss":
                column = fault.relay - 1
                sim.status[:, column] = np.where(active, GONE, sim.status[:, column])
                # a landed drone's filters are not estimates of any link any more
                sim.init[:, fault.relay] &= ~active[:, None]
            elif fault.kind == "pool_exhausted":
                waiting = active[:, None] & (sim.status == GROUND)
                sim.status[:] = np.where(waiting, GONE, sim.status)
            elif fault.kind == "link_blackout":
                blackout[:, fault.relay] |= active
            elif fault.kind == "optic_flow_failure":
                flow_failed[:, fault.relay] |= active
            elif fault.kind == "tof_failure":
                tof_failed[:, fault.relay] |= active
            elif fault.kind == "packet_loss_burst":
                burst_loss = np.where(active, np.fmax(burst_loss, fault.probability), burst_loss)
            elif fault.kind == "head_too_fast":
                head_speed = np.where(active, np.fmax(head_speed, fault.speed_mps), head_speed)
        sim.blackout[:] = blackout
        sim.flow_ok[:] = ~flow_failed
        sim.tof_ok[:] = ~tof_failed
        bursting = ~np.isnan(burst_loss)
        starting = bursting & ~self._burst_active
        self._loss_before = np.where(starting, sim.packet_loss, self._loss_before)
        sim.packet_loss[:] = np.where(
            bursting, burst_loss, np.where(self._burst_active, self._loss_before, sim.packet_loss)
        )
        self._burst_active = bursting
        sim.head_speed_override_mps[:] = head_speed
        sim.speed_limit_mps[:, 0] = np.where(
            np.isnan(head_speed), self.top_speed_mps, np.fmax(head_speed, self.top_speed_mps)
        )

    def reset(self, sim: Any, mask: np.ndarray) -> None:
        """End the faults of the environments in ``mask`` (a burst gives its loss rate back)."""
        restore = mask & self._burst_active
        sim.packet_loss[:] = np.where(restore, self._loss_before, sim.packet_loss)
        self._burst_active &= ~mask
