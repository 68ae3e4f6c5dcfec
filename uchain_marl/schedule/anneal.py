"""The annealed gain: the speed command divided by ``1 + t / anneal_s``.

t is the time the relay has been balanced, read back from the ``settled`` observation
field (``settled = t / (t + settle_time_scale_s)``). Once balanced, a smaller gain keeps
the filtered noise out of the command (docs/research/momentum-annealing.md).
``reset_db``: t counts as 0 while the relay's two (fast) filtered estimates differ by more
than this, so that a chain pulled apart regains its full gain at once (the slow
estimates, which ``settled`` follows, lag behind).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..sim.observation import OBS_INDEX, RSSI_SCALE_DB
from ..sim.radio import RadioParams
from .emit import OnnxGraph, c_clip, c_float
from .stage import POSITIVE, GainStage, number

#: the largest ``settled`` field read back as a time (1 would be an infinite one)
SETTLED_MAX = 1.0 - 1e-9
#: the same in float32 (C, ONNX), where 1 - 1e-9 rounds to 1
SETTLED_MAX_F32 = 1.0 - 1e-6


@dataclass(frozen=True)
class Anneal(GainStage):
    """``anneal_s`` (s, > 0), and optionally ``reset_db`` (dB, > 0)."""

    TITLE = "annealing"
    OFF_JSON = {"anneal_s": None}

    anneal_s: float = number(POSITIVE)
    reset_db: float | None = number(POSITIVE, None)

    def gain(self, speed_mps: np.ndarray, obs: np.ndarray, params: RadioParams) -> np.ndarray:
        i = OBS_INDEX
        settled = np.clip(obs[..., i["settled"]].astype(float), 0.0, SETTLED_MAX)
        settled_s = settled / (1.0 - settled) * params.settle_time_scale_s
        if self.reset_db is not None:
            spread_db = np.abs(obs[..., i["front_filtered"]].astype(float) - obs[..., i["back_filtered"]]) \
                * RSSI_SCALE_DB
            both = (obs[..., i["front_filtered_valid"]] > 0) & (obs[..., i["back_filtered_valid"]] > 0)
            settled_s = np.where(both & (spread_db > self.reset_db), 0.0, settled_s)
        return speed_mps / (1.0 + settled_s / self.anneal_s)

    def c_gain(self) -> list[str]:
        most = c_float(SETTLED_MAX_F32)
        lines = ["/* the annealed gain: divided by 1 + t / anneal_s, t the time balanced */",
                 "float settled = observation[UCHAIN_OBS_SETTLED];",
                 f"settled = {c_clip('settled', '0.0f', most)};"]
        if self.reset_db is not None:
            lines += [
                "if (observation[UCHAIN_OBS_FRONT_FILTERED_VALID] > 0.0f "
                "&& observation[UCHAIN_OBS_BACK_FILTERED_VALID] > 0.0f) {",
                "  float spread = (observation[UCHAIN_OBS_FRONT_FILTERED]"
                " - observation[UCHAIN_OBS_BACK_FILTERED]) * UCHAIN_RSSI_SCALE_DB;",
                f"  if ((spread < 0.0f ? -spread : spread) > {c_float(self.reset_db)}) {{",
                "    settled = 0.0f; /* the annealing restarts while the links are pulled apart */",
                "  }",
                "}",
            ]
        return [*lines, f"speed = speed / (1.0f + settled / (1.0f - settled) * UCHAIN_SETTLE_TIME_SCALE_S / "
                        f"{c_float(self.anneal_s)});"]

    def onnx_gain(self, graph: OnnxGraph, speed: str, obs: str, params: RadioParams) -> str:
        g = graph
        zero, one = g.scalar("zero", 0.0), g.scalar("one", 1.0)
        settled = g.node("Clip", [g.field(obs, "settled"), zero, g.scalar("settled_max", SETTLED_MAX_F32)],
                         "anneal_settled")
        unsettled = g.node("Sub", [one, settled], "anneal_unsettled")
        ratio = g.node("Div", [settled, unsettled], "anneal_settled_ratio")
        settled_s = g.node("Mul", [ratio, g.scalar("settle_scale", params.settle_time_scale_s)],
                           "anneal_settled_s")
        if self.reset_db is not None:
            difference = g.node("Sub", [g.field(obs, "front_filtered"), g.field(obs, "back_filtered")],
                                "anneal_filtered_difference")
            signed = g.node("Mul", [difference, g.scalar("rssi_scale", RSSI_SCALE_DB)],
                            "anneal_spread_signed")
            spread = g.node("Abs", [signed], "anneal_spread")
            pulled_apart = g.node("Greater", [spread, g.scalar("reset_db", self.reset_db)],
                                  "anneal_pulled_apart")
            front = g.node("Greater", [g.field(obs, "front_filtered_valid"), zero], "anneal_front_valid")
            back = g.node("Greater", [g.field(obs, "back_filtered_valid"), zero], "anneal_back_valid")
            both = g.node("And", [front, back], "anneal_both_valid")
            reset = g.node("And", [both, pulled_apart], "anneal_reset")
            settled_s = g.node("Where", [reset, zero, settled_s], "anneal_settled_s_reset")
        anneal_ratio = g.node("Div", [settled_s, g.scalar("anneal_s", self.anneal_s)], "anneal_ratio")
        divisor = g.node("Add", [one, anneal_ratio], "anneal_divisor")
        return g.node("Div", [speed, divisor], "annealed_speed")
