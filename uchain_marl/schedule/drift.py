"""The drift integral: a per-relay integral of the gained speed while the relay sways.

Near a turn a relay's ToF centering can swing it from wall to wall, and the swing pushes
it along the tunnel (docs/research/corner-relay.md#the-corner-relay-drifts-with-its-own-centering):
an annealed gain alone holds it away from balance there, the integral holds it against
the push. While the relay sways (its lateral speed's rms, from
the ``sway`` field, over ``drift_sway_mps``) the integral adds ``drift_gain`` times the
gained speed each step, otherwise it decays by ``drift_leak``; it is clipped to
+-``drift_max_mps``, zero while the relay is not active, and added to the command.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..sim.observation import OBS_INDEX
from ..sim.radio import RadioParams
from .emit import OnnxGraph, c_clip, c_float, c_state, next_state
from .stage import FRACTION, POSITIVE, TermStage, number

#: the defaults: the sway that starts the integral (m/s rms), its decay per step otherwise,
#: and its limit (m/s)
SWAY_MPS_DEFAULT = 0.1
LEAK_DEFAULT = 0.95
MAX_MPS_DEFAULT = 0.05


@dataclass(frozen=True)
class DriftIntegral(TermStage):
    """``drift_gain`` (> 0), ``drift_sway_mps`` (m/s, > 0), ``drift_leak`` in [0, 1) and
    ``drift_max_mps`` (m/s, > 0); its state ``drift`` is the integral, m/s."""

    TITLE = "drift integral"
    STATE = "drift"

    drift_gain: float = number(POSITIVE)
    drift_sway_mps: float = number(POSITIVE, SWAY_MPS_DEFAULT)
    drift_leak: float = number(FRACTION, LEAK_DEFAULT)
    drift_max_mps: float = number(POSITIVE, MAX_MPS_DEFAULT)

    def term(self, speed_mps: np.ndarray, obs: np.ndarray, params: RadioParams,
             state: np.ndarray | None) -> np.ndarray:
        i, top = OBS_INDEX, params.max_speed_mps
        swaying = obs[..., i["sway"]].astype(float) * (top * top) > self.drift_sway_mps ** 2
        drift = np.where(swaying, state + self.drift_gain * speed_mps, self.drift_leak * state)
        drift = np.clip(drift, -self.drift_max_mps, self.drift_max_mps)
        state[...] = np.where(obs[..., i["active"]] > 0, drift, 0.0)
        return state

    def c_term(self) -> list[str]:
        limit, integral = c_float(self.drift_max_mps), c_state(self.STATE)
        return [
            "/* the drift integral: grows while the relay sways, decays otherwise */",
            f"float drift = {integral};",
            "if (observation[UCHAIN_OBS_SWAY] * (UCHAIN_MAX_SPEED_MPS * UCHAIN_MAX_SPEED_MPS) > "
            f"{c_float(self.drift_sway_mps ** 2)}) {{",
            f"  drift = drift + {c_float(self.drift_gain)} * speed;",
            "} else {",
            f"  drift = {c_float(self.drift_leak)} * drift;",
            "}",
            f"drift = {c_clip('drift', '-' + limit, limit)};",
            f"{integral} = observation[UCHAIN_OBS_ACTIVE] > 0.0f ? drift : 0.0f;",
            f"command = command + {integral};",
        ]

    def onnx_term(self, graph: OnnxGraph, speed: str, obs: str, params: RadioParams) -> str:
        g, top, state = graph, params.max_speed_mps, self.STATE
        sway_ms2 = g.node("Mul", [g.field(obs, "sway"), g.scalar("top_speed_squared", top * top)],
                          "drift_sway_ms2")
        threshold = g.scalar("drift_sway_threshold_ms2", self.drift_sway_mps ** 2)
        swaying = g.node("Greater", [sway_ms2, threshold], "drift_swaying")
        step = g.node("Mul", [g.scalar("drift_gain", self.drift_gain), speed], "drift_step")
        grown = g.node("Add", [state, step], "drift_grown")
        decayed = g.node("Mul", [g.scalar("drift_leak", self.drift_leak), state], "drift_decayed")
        raw = g.node("Where", [swaying, grown, decayed], "drift_raw")
        clipped = g.node("Clip", [raw, g.scalar("drift_low", -self.drift_max_mps),
                                  g.scalar("drift_high", self.drift_max_mps)], "drift_clipped")
        active = g.node("Greater", [g.field(obs, "active"), g.scalar("zero", 0.0)], "drift_active")
        return g.node("Where", [active, clipped, g.const("drift_zero", np.zeros((1, 1), np.float32))],
                      next_state(state))
