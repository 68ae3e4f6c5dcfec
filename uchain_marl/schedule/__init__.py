"""The action schedule of the learned relay policies: ordered, typed stages.

:class:`ActionSchedule` holds the stages (:data:`STAGES`: the base-margin lean, the
annealed gain, momentum, the drift integral); each stage's file holds its config, its
numpy step, its C emitter and its ONNX emitter side by side (``docs/schedule.md``: how to
add one).
"""

from .action_schedule import STAGES, ActionSchedule
from .anneal import Anneal
from .drift import DriftIntegral
from .lean import BaseLean
from .momentum import Momentum
from .stage import GainStage, ObservationStage, ScheduleError, Stage, TermStage

__all__ = ["STAGES", "ActionSchedule", "Anneal", "BaseLean", "DriftIntegral", "GainStage", "Momentum",
           "ObservationStage", "ScheduleError", "Stage", "TermStage"]
