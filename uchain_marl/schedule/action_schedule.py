"""ActionSchedule: the ordered stages around a relay network, and their walk in every form.

A learned policy with a schedule acts on an observation ``obs`` so:

1. ``obs`` goes through the observation stages (:meth:`ActionSchedule.observe`); the
   network and every later stage read the result;
2. the network's action ``a = clip(mean, -1, 1)`` becomes a speed, ``a x top speed``;
3. the gain stages scale that speed, in order;
4. the command is that speed plus every term stage's term, added in order (each term
   computed from the gained speed of step 3);
5. the action is ``clip(command / top speed, -1, 1)`` (then x the ``active`` field).

The stages run in that order of roles, each role in the order of :data:`STAGES`, whatever
order they are given in. The
numpy walk (:meth:`~ActionSchedule.action`, :meth:`~ActionSchedule.speed_mps`) is what the
learned policy, the training wrapper and ``uchain-ma`` (steps 3 and 4 on Eq. 12's speed)
fly; :meth:`~ActionSchedule.c_observation` / :meth:`~ActionSchedule.c_action` and
:meth:`~ActionSchedule.onnx_observation` / :meth:`~ActionSchedule.onnx_action` are the
same walk emitted for the C and ONNX exports.

In a policy file (and ``TrainConfig.action_schedule``) a schedule is one flat JSON object
of the stages' keys (:meth:`~ActionSchedule.from_json`, :meth:`~ActionSchedule.to_json`).
A schedule without stages is no schedule.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Any, TypeVar

import numpy as np

from ..sim.radio import RadioParams
from .anneal import Anneal
from .drift import DriftIntegral
from .emit import OnnxGraph, c_clip
from .lean import BaseLean
from .momentum import Momentum
from .stage import GainStage, ObservationStage, ScheduleError, Stage, TermStage

#: every stage kind, in the order of their keys in a schedule's JSON; the schedule runs the
#: observation stages, then the gain stages, then the term stages, each role in this order
STAGES: tuple[type[Stage], ...] = (Momentum, Anneal, DriftIntegral, BaseLean)
#: the roles, in the order the schedule runs them
ROLES: tuple[type[Stage], ...] = (ObservationStage, GainStage, TermStage)

S = TypeVar("S", bound=Stage)


@dataclass(frozen=True)
class ActionSchedule:
    """The stages of one schedule, at most one of each kind, in the order they run."""

    stages: tuple[Stage, ...] = ()

    def __post_init__(self) -> None:
        kinds = [type(stage) for stage in self.stages]
        for kind in kinds:
            if kind not in STAGES:
                raise ScheduleError(f"{kind.__name__}: not a schedule stage (one of "
                                    f"{', '.join(k.__name__ for k in STAGES)})")
            if kinds.count(kind) > 1:
                raise ScheduleError(f"{kind.__name__}: a schedule holds at most one {kind.TITLE}")
        object.__setattr__(self, "stages", tuple(sorted(self.stages, key=_run_order)))

    # ---------------------------------------------------------------- reading
    @classmethod
    def from_json(cls, data: Any, where: str) -> ActionSchedule:
        """The schedule of a JSON object (None: no schedule); errors name ``where``.KEY."""
        if data is None:
            return cls()
        known = [key for stage in STAGES for key in stage.keys()]
        unknown = sorted(set(data) - set(known)) if isinstance(data, dict) else []
        if not isinstance(data, dict) or unknown:
            raise ScheduleError(f"{where}: expected an object with some of {', '.join(known)}, got {data!r}"
                                + (f" (unknown: {', '.join(unknown)})" if unknown else ""))
        return cls(tuple(stage for stage in (kind.from_json(data, where) for kind in STAGES)
                         if stage is not None))

    def to_json(self) -> dict[str, float | None]:
        """The flat JSON object (stages that are off write their ``OFF_JSON``)."""
        out: dict[str, float | None] = {}
        for kind in STAGES:
            stage = self.get(kind)
            out.update(stage.to_json() if stage is not None else kind.OFF_JSON)
        return out

    def __bool__(self) -> bool:
        return bool(self.stages)

    def __iter__(self) -> Iterator[Stage]:
        return iter(self.stages)

    def get(self, kind: type[S]) -> S | None:
        """The stage of that kind, or None."""
        return next((stage for stage in self.stages if isinstance(stage, kind)), None)

    def without(self, kind: type[Stage]) -> ActionSchedule:
        """The same schedule without its stage of that kind."""
        return ActionSchedule(tuple(stage for stage in self.stages if not isinstance(stage, kind)))

    def _of_role(self, role: type[S]) -> list[S]:
        return [stage for stage in self.stages if isinstance(stage, role)]

    @property
    def state_names(self) -> tuple[str, ...]:
        """The per-relay states the schedule keeps, in stage order."""
        return tuple(stage.STATE for stage in self._of_role(TermStage) if stage.STATE is not None)

    # ------------------------------------------------------------------ numpy
    def initial_state(self, shape: tuple[int, ...]) -> dict[str, np.ndarray]:
        """Zeroed per-relay state for speeds of ``shape`` (an episode's start)."""
        return {name: np.zeros(shape) for name in self.state_names}

    def observe(self, obs: np.ndarray, params: RadioParams) -> np.ndarray:
        """Step 1: the observation the network reads (``obs`` itself without observation stages)."""
        for stage in self._of_role(ObservationStage):
            obs = stage.observe(obs, params)
        return obs

    def speed_mps(self, speed_mps: np.ndarray, obs: np.ndarray, params: RadioParams,
                  state: Mapping[str, np.ndarray] | None = None) -> np.ndarray:
        """Steps 3 and 4 on a speed command, m/s (not clipped); ``state`` (from
        :meth:`initial_state`) is updated in place."""
        for gain in self._of_role(GainStage):
            speed_mps = gain.gain(speed_mps, obs, params)
        command = speed_mps
        for term in self._of_role(TermStage):
            values = None
            if term.STATE is not None:
                values = None if state is None else state.get(term.STATE)
                if values is None or np.shape(values) != np.shape(speed_mps):
                    raise ValueError(f"the {term.TITLE} keeps state {term.STATE!r}: expected an array of "
                                     f"shape {np.shape(speed_mps)}, got "
                                     f"{None if values is None else np.shape(values)}")
            command = command + term.term(speed_mps, obs, params, values)
        return command

    def action(self, action: np.ndarray, obs: np.ndarray, params: RadioParams,
               state: Mapping[str, np.ndarray] | None = None) -> np.ndarray:
        """Steps 2 to 5: a network action in [-1, 1] through the schedule, back in [-1, 1]
        (``obs``: the observed ones of step 1)."""
        top = params.max_speed_mps
        speed = np.asarray(action, dtype=float) * top
        return np.clip(self.speed_mps(speed, obs, params, state) / top, -1.0, 1.0)

    # ---------------------------------------------------------------------- C
    def c_observation(self) -> str:
        """Step 1 in C: ``observation`` pointed at a rewritten copy (needs the local
        ``float leaned[UCHAIN_OBS_SIZE]``); "" without observation stages."""
        stages = self._of_role(ObservationStage)
        if not stages:
            return ""
        lines = ["/* the schedule's observation stages (uchain_marl.schedule) */",
                 "for (i = 0; i < UCHAIN_OBS_SIZE; i++) {", "  leaned[i] = observation_in[i];", "}"]
        for stage in stages:
            lines += _c_block(stage.c_observe())
        return _c_indent([*lines, "observation = leaned;"])

    def c_action(self) -> str:
        """Steps 2 to 5 in C, on ``mean`` (already clipped) in place; "" for no schedule."""
        if not self:
            return ""
        lines = ["/* the action schedule after the network (uchain_marl.schedule) */",
                 "float speed = mean * UCHAIN_MAX_SPEED_MPS;", "float command;"]
        for gain in self._of_role(GainStage):
            lines += _c_block(gain.c_gain())
        lines.append("command = speed;")
        for term in self._of_role(TermStage):
            lines += _c_block(term.c_term())
        lines += ["mean = command / UCHAIN_MAX_SPEED_MPS;", f"mean = {c_clip('mean', '-1.0f', '1.0f')};"]
        return _c_indent(_c_block(lines))

    # ------------------------------------------------------------------- ONNX
    def onnx_observation(self, graph: OnnxGraph, obs: str, params: RadioParams) -> str:
        """Step 1 as nodes; returns the name of the observations the network reads."""
        for stage in self._of_role(ObservationStage):
            obs = stage.onnx_observe(graph, obs, params)
        return obs

    def onnx_action(self, graph: OnnxGraph, action: str, obs: str, params: RadioParams) -> str:
        """Steps 2 to 5 as nodes from the clipped network action ``action`` (N, 1); returns the
        scheduled action's name. A stateful stage's state is a graph input ``STATE`` and an
        output ``STATE_next``."""
        g = graph
        top = g.scalar("top_speed", params.max_speed_mps)
        speed = g.node("Mul", [action, top], "network_speed")
        for gain in self._of_role(GainStage):
            speed = gain.onnx_gain(g, speed, obs, params)
        command = speed
        for k, term in enumerate(self._of_role(TermStage)):
            command = g.node("Add", [command, term.onnx_term(g, speed, obs, params)], f"command_{k}")
        scheduled = g.node("Div", [command, top], "scheduled_action")
        return g.node("Clip", [scheduled, g.scalar("action_low", -1.0), g.scalar("action_high", 1.0)],
                      "scheduled_clipped")


def _run_order(stage: Stage) -> tuple[int, int]:
    return next(k for k, role in enumerate(ROLES) if isinstance(stage, role)), STAGES.index(type(stage))


def _c_block(lines: list[str]) -> list[str]:
    """Statements in a block of their own (their locals stay theirs)."""
    return ["{", *(f"  {line}" for line in lines), "}"]


def _c_indent(lines: list[str]) -> str:
    return "".join(f"  {line}\n" for line in lines)
