"""Every schedule stage's numpy step, C emitter and ONNX emitter agree, step after step.

Each stage alone (and all of them together) behind a random network, on random
observations that straddle its thresholds: the numpy MLPPolicy, the compiled C policy and
onnxruntime give the same actions, and the same per-relay state where the stage keeps one.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import numpy as np
import onnxruntime as ort
import pytest

from tests.random_policy import random_mlp
from uchain_marl.deploy.export import export_policy
from uchain_marl.schedule import STAGES, ActionSchedule, Anneal, BaseLean, DriftIntegral, Momentum, Stage
from uchain_marl.schedule.emit import next_state
from uchain_marl.sim.observation import OBS_INDEX, OBS_SIZE, RSSI_CENTER_DB, RSSI_SCALE_DB
from uchain_marl.sim.radio import RADIO_PRESETS

CC = shutil.which("gcc")
CFLAGS = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-Os"]
RADIO = "paper"
STEPS, RELAYS = 20, 64
#: actions and per-relay states of STEPS steps: (STEPS, RELAYS) each
Flown = tuple[np.ndarray, dict[str, np.ndarray]]
#: float32 C against the float64 numpy step, and onnxruntime's float32 graph
C_TOLERANCE, ONNX_TOLERANCE = 1e-4, 1e-5
#: each stage kind with settings its random inputs exercise
EXAMPLES: dict[type[Stage], Stage] = {
    BaseLean: BaseLean(base_lean_db=1.5, base_lean_band_db=2.5),
    Anneal: Anneal(anneal_s=3.0, reset_db=2.0),
    Momentum: Momentum(momentum=0.6),
    DriftIntegral: DriftIntegral(drift_gain=0.3, drift_sway_mps=0.12, drift_leak=0.9, drift_max_mps=0.2),
}
#: the C driver: per relay a state, one observation per line (relays in turn), prints the
#: action and the state after it
DRIVER = r"""
#include <stdio.h>
#include "uchain_step.h"
#define RELAYS %d
int main(void)
{
  static uchain_state_t states[RELAYS];
  float obs[UCHAIN_OBS_SIZE];
  long row;
  int k;
  for (k = 0; k < RELAYS; k++) {
    uchain_reset(&states[k]);
  }
  for (row = 0;; row++) {
    uchain_state_t *state = &states[row %% RELAYS];
    float action;
    for (k = 0; k < UCHAIN_OBS_SIZE; k++) {
      if (scanf("%%f", &obs[k]) != 1) {
        return 0;
      }
    }
    action = uchain_policy_act(state, obs);
    printf("%%.9g", (double)action);
    for (k = 0; k < UCHAIN_POLICY_STATE_SIZE; k++) {
      printf(" %%.9g", (double)state->policy_state[k]);
    }
    printf("\n");
  }
}
"""


def _observations(rng: np.random.Generator) -> np.ndarray:
    """(STEPS, RELAYS, OBS_SIZE) float32: the network's inputs spread, every field a stage reads
    on both sides of its thresholds (settled times, link spreads, sway, s_min's band)."""
    obs = rng.uniform(-1.0, 1.0, (STEPS, RELAYS, OBS_SIZE)).astype(np.float32)
    for flag in ("active", "front_filtered_valid", "back_filtered_valid", "back_raw_valid", "back_is_base"):
        obs[..., OBS_INDEX[flag]] = rng.uniform(size=(STEPS, RELAYS)) < 0.85
    obs[..., OBS_INDEX["settled"]] = rng.uniform(0.0, 0.99, (STEPS, RELAYS))
    top = RADIO_PRESETS[RADIO].max_speed_mps
    obs[..., OBS_INDEX["sway"]] = rng.uniform(0.0, 0.25, (STEPS, RELAYS)) ** 2 / top ** 2
    back_db = rng.uniform(55.0, 63.0, (STEPS, RELAYS))
    obs[..., OBS_INDEX["back_filtered"]] = (back_db - RSSI_CENTER_DB) / RSSI_SCALE_DB
    obs[..., OBS_INDEX["front_filtered"]] = (back_db + rng.uniform(-4.0, 4.0, (STEPS, RELAYS))
                                             - RSSI_CENTER_DB) / RSSI_SCALE_DB
    return obs


def _numpy(mlp, steps: np.ndarray) -> Flown:
    mlp.bind(RADIO_PRESETS[RADIO]).reset()
    actions, states = [], {name: [] for name in mlp.schedule.state_names}
    for obs in steps:
        actions.append(mlp.act(obs))
        for name in states:
            states[name].append(mlp._state[name].copy())
    return np.array(actions), {name: np.array(values) for name, values in states.items()}


def _onnx(folder: Path, names: tuple[str, ...], steps: np.ndarray) -> Flown:
    runtime = ort.InferenceSession(str(folder / "policy.onnx"), providers=["CPUExecutionProvider"])
    assert [i.name for i in runtime.get_inputs()] == ["obs", *names]
    state = {name: np.zeros((RELAYS, 1), np.float32) for name in names}
    actions, states = [], {name: [] for name in names}
    for obs in steps:
        action, *after = runtime.run(["action", *map(next_state, names)], {"obs": obs, **state})
        state = dict(zip(names, after, strict=True))
        actions.append(action[:, 0])
        for name in names:
            states[name].append(state[name][:, 0])
    return np.array(actions), {name: np.array(values) for name, values in states.items()}


def _c(folder: Path, names: tuple[str, ...], steps: np.ndarray) -> Flown:
    assert CC is not None, "gcc is needed to test the C export"
    (folder / "driver.c").write_text(DRIVER % RELAYS)
    subprocess.run([CC, *CFLAGS, "-o", "driver", "driver.c", "uchain_step.c", "uchain_policy.c"], cwd=folder,
                   check=True, capture_output=True, text=True)
    text = "\n".join(" ".join(repr(float(v)) for v in row) for row in steps.reshape(-1, OBS_SIZE))
    out = subprocess.run([str(folder / "driver")], input=text, check=True, capture_output=True,
                         text=True).stdout
    rows = np.array([[float(v) for v in line.split()] for line in out.splitlines()])
    assert rows.shape[0] == STEPS * RELAYS
    rows = rows.reshape(STEPS, RELAYS, -1)
    return rows[..., 0], {name: rows[..., 1 + k] for k, name in enumerate(names)}


def test_every_stage_has_an_example() -> None:
    assert set(EXAMPLES) == set(STAGES)


@pytest.mark.parametrize("kinds", [(kind,) for kind in STAGES] + [tuple(STAGES)],
                         ids=[kind.__name__ for kind in STAGES] + ["all"])
def test_numpy_c_and_onnx_forms_agree(kinds: tuple[type[Stage], ...], tmp_path: Path) -> None:
    rng = np.random.default_rng(sum(STAGES.index(kind) + 1 for kind in kinds))
    steps = _observations(rng)
    mlp = random_mlp(rng, hidden=(16,))
    mlp.schedule = ActionSchedule(tuple(EXAMPLES[kind] for kind in kinds))
    names = mlp.schedule.state_names
    want, want_state = _numpy(mlp, steps)
    c_action, c_state = _c(export_policy(mlp, "c", tmp_path / "c", radio=RADIO), names, steps)
    onnx_action, onnx_state = _onnx(export_policy(mlp, "onnx", tmp_path / "onnx", radio=RADIO), names, steps)
    np.testing.assert_allclose(c_action, want, rtol=0, atol=C_TOLERANCE)
    np.testing.assert_allclose(onnx_action, want, rtol=0, atol=ONNX_TOLERANCE)
    for name in names:
        np.testing.assert_allclose(c_state[name], want_state[name], rtol=0, atol=C_TOLERANCE)
        np.testing.assert_allclose(onnx_state[name], want_state[name], rtol=0, atol=ONNX_TOLERANCE)
        assert np.abs(want_state[name]).max() > 1e-3, f"the state {name!r} should move"
    # the stages act on these inputs: without them the same network commands otherwise
    for kind in kinds:
        mlp.schedule = ActionSchedule(tuple(EXAMPLES[k] for k in kinds if k is not kind))
        assert np.abs(_numpy(mlp, steps)[0] - want).max() > 1e-3, f"{kind.__name__} should change actions"
