"""Heavy-ball momentum: a share of the relay's last command added to the new one.

The ``last_command`` observation field (x top speed) is the command the relay flew last
period, after the safety rules. Keeping a share of it shortens the convergence tail of
a proportional law: the relay keeps moving toward balance instead of slowing down as the
imbalance shrinks (docs/research/position-std.md#the-convergence-tail).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..sim.observation import OBS_INDEX
from ..sim.radio import RadioParams
from .emit import OnnxGraph, c_float
from .stage import FRACTION, TermStage, number


@dataclass(frozen=True)
class Momentum(TermStage):
    """``momentum`` in [0, 1) (0: off): that share of the last command, m/s, is added."""

    TITLE = "momentum"
    OFF_JSON = {"momentum": 0.0}

    momentum: float = number(FRACTION)

    def term(self, speed_mps: np.ndarray, obs: np.ndarray, params: RadioParams,
             state: np.ndarray | None) -> np.ndarray:
        return self.momentum * obs[..., OBS_INDEX["last_command"]] * params.max_speed_mps

    def c_term(self) -> list[str]:
        return ["/* heavy-ball momentum: a share of the last command */",
                f"command = command + {c_float(self.momentum)} "
                "* observation[UCHAIN_OBS_LAST_COMMAND] * UCHAIN_MAX_SPEED_MPS;"]

    def onnx_term(self, graph: OnnxGraph, speed: str, obs: str, params: RadioParams) -> str:
        g = graph
        share = g.node("Mul", [g.scalar("momentum", self.momentum), g.field(obs, "last_command")],
                       "momentum_share")
        return g.node("Mul", [share, g.scalar("top_speed", params.max_speed_mps)], "momentum_push")
