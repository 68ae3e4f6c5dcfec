"""What every schedule stage is: a frozen, validated config with its three forms.

A stage is a frozen dataclass whose fields are its keys in a policy file's ``schedule``
object (and in ``TrainConfig.action_schedule``). The first field switches the stage on:
absent, null, or the stage's ``OFF_JSON`` value means no such stage; the other fields
have defaults. Each field carries a :class:`Rule` (``number(rule, default)``); a value
that breaks it raises :class:`ScheduleError` naming the key.

Stages come in three roles, one base class each, and the schedule walks them in that
order (:class:`~uchain_marl.schedule.action_schedule.ActionSchedule`):

- :class:`ObservationStage`: rewrites the observation before the network (and before
  every later stage, which reads the rewritten one);
- :class:`GainStage`: scales the network's speed command (m/s);
- :class:`TermStage`: adds a term to the command, computed from the gained speed. A term
  may keep one float of state per relay (``STATE``, its name in every form; 0 at an
  episode's start and after a reset).

Each role has its numpy step, its C emitter (statements for the generated
``uchain_policy.c``, in float) and its ONNX emitter (nodes on an
:class:`~uchain_marl.schedule.emit.OnnxGraph`), side by side in the stage's file.
"""

from __future__ import annotations

import dataclasses
import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, ClassVar, Self

import numpy as np

from ..errors import UChainError
from ..sim.radio import RadioParams
from .emit import OnnxGraph


class ScheduleError(UChainError):
    """An action schedule that cannot be used; the message names the key."""


@dataclass(frozen=True)
class Rule:
    """What a stage's number must satisfy: a test and its text for the error message."""

    holds: Callable[[float], bool]
    text: str


POSITIVE = Rule(lambda v: v > 0, "> 0")
FRACTION = Rule(lambda v: 0 <= v < 1, "in [0, 1)")


def number(rule: Rule, default: Any = dataclasses.MISSING) -> Any:
    """A stage field: a finite number obeying ``rule``; a default of None makes it optional."""
    return dataclasses.field(default=default, metadata={"rule": rule})


def _is_off(value: Any, off: Any) -> bool:
    return value is None or (not isinstance(value, bool) and isinstance(value, int | float) and value == off)


@dataclass(frozen=True)
class Stage(ABC):
    """The config of one schedule stage (see the module docstring)."""

    #: the stage's name in messages ("the drift integral")
    TITLE: ClassVar[str]
    #: what the schedule's JSON holds for this stage when it is off (the file format has
    #: always written ``momentum`` and ``anneal_s``)
    OFF_JSON: ClassVar[Mapping[str, Any]] = {}

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if value is None and f.default is None:
                continue
            rule: Rule = f.metadata["rule"]
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value) \
                    or not rule.holds(value):
                text = rule.text + (" or null" if f.default is None else "")
                raise ScheduleError(f"{f.name}: must be a number {text}, got {value!r}")
            object.__setattr__(self, f.name, float(value))
        switch = dataclasses.fields(self)[0].name
        if _is_off(getattr(self, switch), self.OFF_JSON.get(switch)):
            raise ScheduleError(f"{switch}: {getattr(self, switch)!r} switches the {self.TITLE} off; "
                                "leave the stage out instead")

    @classmethod
    def keys(cls) -> tuple[str, ...]:
        """The stage's JSON keys; the first one switches it on."""
        return tuple(f.name for f in dataclasses.fields(cls))

    @classmethod
    def from_json(cls, data: Mapping[str, Any], where: str) -> Self | None:
        """The stage read from a schedule object's keys (None: off). ``where`` prefixes errors."""
        switch, *rest = cls.keys()
        if _is_off(data.get(switch), cls.OFF_JSON.get(switch)):
            orphans = [key for key in rest if data.get(key) is not None]
            if orphans:
                raise ScheduleError(f"{where}.{orphans[0]}: {', '.join(orphans)} set the {cls.TITLE}, "
                                    f"which needs {switch}")
            return None
        try:
            return cls(**{key: data[key] for key in cls.keys() if key in data})
        except ScheduleError as exc:
            raise ScheduleError(f"{where}.{exc}") from None

    def to_json(self) -> dict[str, float | None]:
        """The stage's keys as a schedule object holds them (optional ones only when set)."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
                if not (f.default is None and getattr(self, f.name) is None)}


class ObservationStage(Stage):
    """A stage that rewrites the observation the network and the later stages read."""

    @abstractmethod
    def observe(self, obs: np.ndarray, params: RadioParams) -> np.ndarray:
        """The rewritten observations (..., OBS_SIZE), a new float32 array."""

    @abstractmethod
    def c_observe(self) -> list[str]:
        """C statements rewriting ``float leaned[UCHAIN_OBS_SIZE]`` in place."""

    @abstractmethod
    def onnx_observe(self, graph: OnnxGraph, obs: str, params: RadioParams) -> str:
        """Nodes from the observations ``obs`` (N, OBS_SIZE); returns the rewritten ones' name."""


class GainStage(Stage):
    """A stage that scales the network's speed command."""

    @abstractmethod
    def gain(self, speed_mps: np.ndarray, obs: np.ndarray, params: RadioParams) -> np.ndarray:
        """The scaled speed command, m/s (float64)."""

    @abstractmethod
    def c_gain(self) -> list[str]:
        """C statements updating ``float speed`` (m/s), reading ``observation[]``."""

    @abstractmethod
    def onnx_gain(self, graph: OnnxGraph, speed: str, obs: str, params: RadioParams) -> str:
        """Nodes from the speed ``speed`` (N, 1); returns the scaled speed's name."""


class TermStage(Stage):
    """A stage that adds a term to the command, computed from the gained speed."""

    #: the name of its per-relay state (m/s or the stage's unit), None: stateless
    STATE: ClassVar[str | None] = None

    @abstractmethod
    def term(self, speed_mps: np.ndarray, obs: np.ndarray, params: RadioParams,
             state: np.ndarray | None) -> np.ndarray:
        """The term added to the command, m/s; updates ``state`` (shaped like the speed) in place."""

    @abstractmethod
    def c_term(self) -> list[str]:
        """C statements adding the term to ``float command``, reading ``speed`` and ``observation[]``
        (the state is ``emit.c_state(STATE)``)."""

    @abstractmethod
    def onnx_term(self, graph: OnnxGraph, speed: str, obs: str, params: RadioParams) -> str:
        """Nodes from the gained speed ``speed`` (N, 1); returns the term's name. A stateful term
        reads the graph input ``STATE`` and writes ``emit.next_state(STATE)``."""
