"""The base-margin lean: next to the base, the back link reads worse near s_min.

The relay whose back neighbour is the base reads its back link worse by up to
``base_lean_db`` once its back estimate is within ``base_lean_band_db`` of the take-off
threshold s_min: the shift ramps from 0 at s_min - band to the whole lean at s_min and
beyond (``back_raw`` where a packet arrived, ``back_filtered`` and ``back_slow`` raised;
the back margins lowered by as much). Near s_min that relay so balances with the base's
link a little stronger than its front one. The base launches a relay on its own noisy
estimate of that link: a chain balanced right at the level the head's position needs
keeps it within noise of s_min, and noise launches relays the chain never needed
(docs/research/take-offs.md#the-base-margin-lean).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..sim.observation import OBS_INDEX, OBS_SIZE, RSSI_CENTER_DB, RSSI_SCALE_DB
from ..sim.radio import RadioParams
from .emit import OnnxGraph, c_clip, c_float
from .stage import POSITIVE, ObservationStage, number

#: the back-link fields the lean raises, and the margins it lowers
RAISED = ("back_filtered", "back_slow")
LOWERED = ("back_margin_takeoff", "back_margin_lost")
#: the band under s_min over which the lean ramps in, dB
BAND_DB_DEFAULT = 3.0
#: a 0/1 observation flag counts as set above this
FLAG_SET = 0.5


@dataclass(frozen=True)
class BaseLean(ObservationStage):
    """``base_lean_db`` (dB, > 0) over ``base_lean_band_db`` (dB, > 0) under s_min."""

    TITLE = "base-margin lean"

    base_lean_db: float = number(POSITIVE)
    base_lean_band_db: float = number(POSITIVE, BAND_DB_DEFAULT)

    def observe(self, obs: np.ndarray, params: RadioParams) -> np.ndarray:
        i = OBS_INDEX
        x = np.array(obs, dtype=np.float32)
        band = np.float32(self.base_lean_band_db)
        back_db = x[..., i["back_filtered"]] * np.float32(RSSI_SCALE_DB) + np.float32(RSSI_CENTER_DB)
        ramp = np.clip((back_db - np.float32(params.rssi_takeoff_db - self.base_lean_band_db)) / band,
                       np.float32(0.0), np.float32(1.0))
        leaning = (x[..., i["active"]] > 0) & (x[..., i["back_is_base"]] > FLAG_SET) \
            & (x[..., i["back_filtered_valid"]] > FLAG_SET)
        shift = np.where(leaning, np.float32(self.base_lean_db / RSSI_SCALE_DB) * ramp, np.float32(0.0))
        for name in RAISED:
            x[..., i[name]] += shift
        x[..., i["back_raw"]] += np.where(x[..., i["back_raw_valid"]] > FLAG_SET, shift, np.float32(0.0))
        for name in LOWERED:
            x[..., i[name]] -= shift
        return x

    def c_observe(self) -> list[str]:
        # uchain_policy_act has returned already for a relay that is not active
        band, flag = c_float(self.base_lean_band_db), c_float(FLAG_SET)
        lines = [
            "/* the base-margin lean: next to the base, the back link reads worse by up to the lean",
            "   within the band under s_min */",
            f"if (leaned[UCHAIN_OBS_BACK_IS_BASE] > {flag} "
            f"&& leaned[UCHAIN_OBS_BACK_FILTERED_VALID] > {flag}) {{",
            "  float back = leaned[UCHAIN_OBS_BACK_FILTERED] * UCHAIN_RSSI_SCALE_DB + UCHAIN_RSSI_CENTER_DB;",
            f"  float ramp = (back - (UCHAIN_RSSI_TAKEOFF_DB - {band})) / {band};",
            "  float shift;",
            f"  ramp = {c_clip('ramp', '0.0f', '1.0f')};",
            f"  shift = {c_float(self.base_lean_db / RSSI_SCALE_DB)} * ramp;",
        ]
        lines += [f"  leaned[UCHAIN_OBS_{name.upper()}] += shift;" for name in RAISED]
        lines += [f"  if (leaned[UCHAIN_OBS_BACK_RAW_VALID] > {flag}) {{",
                  "    leaned[UCHAIN_OBS_BACK_RAW] += shift;",
                  "  }"]
        lines += [f"  leaned[UCHAIN_OBS_{name.upper()}] -= shift;" for name in LOWERED]
        return [*lines, "}"]

    def onnx_observe(self, graph: OnnxGraph, obs: str, params: RadioParams) -> str:
        g, band = graph, self.base_lean_band_db
        direction = np.zeros((1, OBS_SIZE), np.float32)
        direction[0, [OBS_INDEX[name] for name in RAISED]] = 1.0
        direction[0, [OBS_INDEX[name] for name in LOWERED]] = -1.0
        raw = np.zeros((1, OBS_SIZE), np.float32)
        raw[0, OBS_INDEX["back_raw"]] = 1.0
        zero, flag = g.scalar("zero", 0.0), g.scalar("flag_set", FLAG_SET)

        def flag_set(field: str) -> str:
            return g.node("Greater", [g.field(obs, field), flag], f"lean_{field}_set")

        spread = g.node("Mul", [g.field(obs, "back_filtered"), g.scalar("rssi_scale", RSSI_SCALE_DB)],
                        "lean_back_spread")
        back_db = g.node("Add", [spread, g.scalar("rssi_center", RSSI_CENTER_DB)], "lean_back_db")
        over = g.node("Sub", [back_db, g.scalar("lean_band_low", params.rssi_takeoff_db - band)], "lean_over")
        ramp_raw = g.node("Div", [over, g.scalar("lean_band", band)], "lean_ramp_raw")
        ramp = g.node("Clip", [ramp_raw, zero, g.scalar("one", 1.0)], "lean_ramp")
        full = g.node("Mul", [g.scalar("lean_size", self.base_lean_db / RSSI_SCALE_DB), ramp], "lean_full")
        next_to_base = g.node("And", [flag_set("back_is_base"), flag_set("back_filtered_valid")],
                              "lean_next_to_base")
        active = g.node("Greater", [g.field(obs, "active"), zero], "lean_active_set")
        leaning = g.node("And", [next_to_base, active], "leaning")
        shift = g.node("Where", [leaning, full, zero], "lean_shift")
        fields = g.node("Mul", [shift, g.const("lean_direction", direction)], "lean_fields")
        raw_gate = g.to_float(flag_set("back_raw_valid"), "lean_raw_gate")
        raw_shift = g.node("Mul", [shift, raw_gate], "lean_raw_shift")
        raw_field = g.node("Mul", [raw_shift, g.const("lean_raw_direction", raw)], "lean_raw_field")
        partial = g.node("Add", [obs, fields], f"{obs}_lean_partial")
        return g.node("Add", [partial, raw_field], f"{obs}_leaned")
