"""A sweep of training configurations: one ``uchain train`` per grid point, as Ray tasks.

``uchain sweep --set ppo.learning_rate=1e-4,3e-4 --set seed=0,1 [--config BASE]
[--timesteps N] [--ray [ADDRESS]] --out DIR`` trains every combination of the
``--set`` values (dotted TrainConfig keys; each value is read as JSON, else
taken as a string) over the base config. Trial ``i`` (in grid order, the
last ``--set`` varying fastest) trains into ``DIR/trial_<i>`` exactly as
``uchain train --out DIR/trial_<i>`` would, with its config in that folder's
``config.json``; ``DIR/sweep.json`` lists every trial's settings, timesteps,
wall time and final evaluation score, in grid order whatever order the
trials finished in. With ``--ray`` the trials are Ray tasks
(``uchain_marl.eval.ray_exec.ray_map``: alone, a Ray started on this machine
for the sweep; with an address, that cluster), else they run one after
another in this process. Every trial's configuration is validated before
any trial starts.
"""

from __future__ import annotations

import copy
import itertools
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ..io import write_json_atomic
from .config import ConfigError, TrainConfig, config_from_dict

SWEEP_FILE = "sweep.json"


def parse_setting(text: str) -> tuple[str, list[Any]]:
    """``KEY=V1,V2,...`` -> (KEY, [values]); each value JSON if it parses, else the string."""
    key, sep, values = text.partition("=")
    if not sep or not key.strip() or not values.strip():
        raise ConfigError(f"--set {text!r}: expected KEY=VALUE[,VALUE...]")

    def value(item: str) -> Any:
        try:
            return json.loads(item)
        except json.JSONDecodeError:
            return item

    return key.strip(), [value(item.strip()) for item in values.split(",")]


def _with_setting(data: dict, key: str, value: Any) -> dict:
    """``data`` with the dotted ``key`` set to ``value`` (nested objects created as needed)."""
    out = copy.deepcopy(data)
    node = out
    *parents, leaf = key.split(".")
    for part in parents:
        child = node.get(part)
        if not isinstance(child, dict):
            raise ConfigError(f"{key}: {part!r} is not an object of the training config")
        node = child
    node[leaf] = value
    return out


def trial_configs(base: TrainConfig, settings: Sequence[tuple[str, list[Any]]],
                  timesteps: int | None = None) -> list[tuple[dict[str, Any], TrainConfig]]:
    """Every grid point: (its settings, its validated config)."""
    base_data = base.to_json()
    if timesteps is not None:
        base_data["total_timesteps"] = timesteps
    keys = [key for key, _ in settings]
    trials = []
    for values in itertools.product(*(vals for _, vals in settings)):
        data = base_data
        point = dict(zip(keys, values, strict=True))
        for key, value in point.items():
            data = _with_setting(data, key, value)
        try:
            trials.append((point, config_from_dict(data)))
        except ConfigError as exc:
            raise ConfigError(f"--set {point}: {exc}") from None
    return trials


def run_trial(task: dict) -> dict:
    """Train one trial into its folder (top level, so that Ray workers can import it)."""
    from .ppo import train

    summary = train(config_from_dict(task["config"]), task["out"], progress=False, verbose=False)
    final = summary["final_evaluation"]
    return {"trial": task["trial"], "settings": task["settings"], "out": task["out"],
            "timesteps": summary["timesteps"], "wall_time_s": summary["wall_time_s"],
            "final_score": final["score"] if final is not None else None}


def sweep(base: TrainConfig, settings: Sequence[tuple[str, list[Any]]], out: str | Path,
          timesteps: int | None = None, ray_address: str | None = None,
          num_cpus: int | None = None) -> list[dict]:
    """Train every grid point (see the module docstring); returns the trials' results in grid order."""
    out = Path(out)
    trials = trial_configs(base, settings, timesteps)
    tasks = [{"trial": i, "settings": point, "config": config.to_json(), "out": str(out / f"trial_{i:03d}")}
             for i, (point, config) in enumerate(trials)]
    out.mkdir(parents=True, exist_ok=True)
    if ray_address is None:
        results = [run_trial(task) for task in tasks]
    else:
        from ..eval.ray_exec import ray_map

        results = list(ray_map(run_trial, tasks, ray_address, num_cpus=num_cpus,
                               label=lambda task: f"trial {task['trial']} {task['settings']}"))
    results.sort(key=lambda result: result["trial"])
    write_json_atomic(out / SWEEP_FILE, {"trials": results})
    return results
