"""Replicated comparisons: scenarios x policies x seeds, in parallel, resumable.

Every policy flies the same seeds on every scenario (paired comparison: seed
``first_seed + i`` for replicate ``i``). Each run is one task for a worker
process: it flies the episode through :func:`uchain_marl.runner.run_episode`,
computes the metrics with :func:`uchain_marl.eval.metrics.compute_metrics`,
and writes ``OUT/runs/<run id>.json`` atomically (metrics plus a 1 s series of
the bottleneck, the oracle and the relays in flight, for the figures). A
re-run with the same configuration skips the runs already written, so a
killed evaluation loses only the runs in flight; ``runs.csv`` and the
summaries are rebuilt from the run files at the end, in plan order, so they
do not depend on the number of workers or on the order runs finished.

``OUT/config.json`` records the configuration, including the resolved
scenarios (map, radio preset values): an output folder holding results of a
different configuration is refused, and nothing in it is touched.
"""

from __future__ import annotations

import csv
import hashlib
import json
import os
import re
import tempfile
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path

import numpy as np

from ..errors import UChainError
from .metrics import ALL_METRIC_KEYS, METRICS_VERSION

#: the reference of the paired differences when it is among the policies
DEFAULT_REFERENCE = "uchain-k"
#: sampling period of the per-run series kept for the figures, seconds
SERIES_PERIOD_S = 1.0
CONFIG_FILE = "config.json"
RUNS_DIR = "runs"
CONFIG_VERSION = 1


class EvalError(UChainError):
    """A bad evaluation request (exit 2 on the command line)."""


@dataclass(frozen=True)
class RunSpec:
    """One episode of the plan."""

    run_id: str
    scenario: str
    policy: str
    seed: int


@dataclass(frozen=True)
class EvalConfig:
    """What an evaluation runs; ``fingerprint`` identifies its results."""

    scenarios: tuple[str, ...]
    policies: tuple[str, ...]
    replicates: int
    first_seed: int = 0
    dynamics: str | None = None

    def __post_init__(self) -> None:
        if isinstance(self.replicates, bool) or not isinstance(self.replicates, int) \
                or self.replicates <= 0:
            raise EvalError(f"replicates: must be a positive integer, got {self.replicates!r}")
        if isinstance(self.first_seed, bool) or not isinstance(self.first_seed, int) \
                or self.first_seed < 0:
            raise EvalError(f"first seed: must be a non-negative integer, got {self.first_seed!r}")
        for what, names in (("scenarios", self.scenarios), ("policies", self.policies)):
            if not names:
                raise EvalError(f"{what}: give at least one")
            dupes = sorted({n for n in names if names.count(n) > 1})
            if dupes:
                raise EvalError(f"{what}: listed twice: {', '.join(dupes)}")
        if self.dynamics not in (None, "2d", "centerline"):
            raise EvalError(f"dynamics: must be '2d' or 'centerline', got {self.dynamics!r}")

    @property
    def seeds(self) -> list[int]:
        return [self.first_seed + i for i in range(self.replicates)]

    def resolved_scenarios(self) -> dict[str, dict]:
        """Scenario spec -> its validated content (raises on unknown names)."""
        from ..sim.scenario import load_scenario

        out = {}
        labels: dict[str, str] = {}
        for spec in self.scenarios:
            scn = load_scenario(spec)
            label = _safe_label(scn.name)
            if label in labels:
                raise EvalError(f"scenarios: {spec!r} and {labels[label]!r} share the name {scn.name!r}")
            labels[label] = spec
            out[spec] = {"name": scn.name, "raw": scn.raw, "radio": scn.radio.to_json(),
                         "dynamics": self.dynamics or scn.dynamics}
        return out

    def check_policies(self) -> None:
        """Raise on unknown policy names (before any run starts)."""
        from ..policies.registry import make_policy

        for name in self.policies:
            make_policy(name)

    def plan(self) -> list[RunSpec]:
        scenarios = self.resolved_scenarios()
        runs = []
        for spec in self.scenarios:
            name = scenarios[spec]["name"]
            for policy in self.policies:
                for seed in self.seeds:
                    run_id = f"{_safe_label(name)}--{_safe_label(policy)}--s{seed}"
                    runs.append(RunSpec(run_id, spec, policy, seed))
        return runs

    def fingerprint(self) -> dict:
        content = {
            "version": CONFIG_VERSION,
            "metrics_version": METRICS_VERSION,
            "scenarios": list(self.scenarios),
            "policies": list(self.policies),
            "replicates": self.replicates,
            "first_seed": self.first_seed,
            "dynamics": self.dynamics,
            "resolved": self.resolved_scenarios(),
        }
        digest = hashlib.sha256(json.dumps(content, sort_keys=True).encode()).hexdigest()[:16]
        return {"hash": digest, **content}


def _safe_label(text: str) -> str:
    """A file-name-safe label (policy paths become their stem)."""
    stem = Path(text).stem if ("/" in text or os.sep in text) else text
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", stem) or "x"


# ------------------------------------------------------------------ workers
def run_one(task: dict) -> dict:
    """Fly one run and write its record atomically (top level: spawn-safe)."""
    from ..runner import run_episode
    from ..sim.core import FLYING
    from ..sim.scenario import parse_scenario
    from .metrics import compute_metrics
    from .oracle import oracle_bottleneck_series_db

    scenario = parse_scenario(task["scenario_raw"], task["scenario"])
    trace = run_episode(scenario, task["policy"], seed=task["seed"], dynamics=task["dynamics"])
    metrics = compute_metrics(trace)
    metrics["policy"] = task["policy"]  # the name the user asked for (paths stay paths)
    t = trace["time_s"]
    step = max(int(round(SERIES_PERIOD_S / float(np.median(np.diff(t))))), 1)
    links = trace["link_true_db"]
    series = {
        "time_s": t[::step],
        "bottleneck_db": np.nanmax(links, axis=1)[::step],
        "oracle_db": oracle_bottleneck_series_db(trace)[::step],
        "relays_flying": np.sum(trace["status"] == FLYING, axis=1)[::step],
    }
    flying_final = trace["status"][-1] == FLYING
    instant = compute_metrics(trace, oracle=None, window_s=0.0)
    record = {
        "run_id": task["run_id"],
        "config_hash": task["config_hash"],
        "metrics": metrics,
        "launch_times_s": trace.launch_times_s(),
        "final_relay_positions_m": trace["position_m"][-1, 1:-1][flying_final].tolist(),
        # the convergence rule without the moving average, for comparison (reproduction report)
        "convergence_time_instant_s": instant["convergence_time_s"],
        "series": {k: [round(float(v), 4) for v in arr] for k, arr in series.items()},
    }
    write_json_atomic(Path(task["path"]), record)
    return record


def write_json_atomic(path: Path, data: dict) -> None:
    """Write JSON via a temp file renamed into place: never half-written."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as fh:
            json.dump(data, fh, indent=1)
            fh.write("\n")
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def write_text_atomic(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", newline="") as fh:
            fh.write(text)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


# ------------------------------------------------------------------- driver
def prepare_output(out: Path, fingerprint: dict) -> None:
    """Claim ``out`` for this configuration, or refuse (nothing is touched)."""
    config_path = out / CONFIG_FILE
    if config_path.exists():
        try:
            existing = json.loads(config_path.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise EvalError(f"{config_path}: unreadable ({exc}); use another --out") from None
        if existing.get("hash") != fingerprint["hash"]:
            differs = [k for k in fingerprint if k != "hash" and existing.get(k) != fingerprint[k]]
            raise EvalError(
                f"{out}: holds results of a different configuration (differs in: "
                f"{', '.join(differs) or 'version'}); use another --out or remove that folder"
            )
        return
    if out.exists() and any(out.iterdir()):
        raise EvalError(f"{out}: not empty and not a uchain eval folder (no {CONFIG_FILE}); "
                        f"use another --out")
    write_json_atomic(config_path, fingerprint)


def load_finished(out: Path, plan: Sequence[RunSpec], config_hash: str) -> dict[str, dict]:
    """Records already written for this plan (unreadable or foreign ones are redone)."""
    done = {}
    for spec in plan:
        path = out / RUNS_DIR / f"{spec.run_id}.json"
        if not path.exists():
            continue
        try:
            record = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError):
            continue
        if record.get("config_hash") == config_hash:
            done[spec.run_id] = record
    return done


def default_workers() -> int:
    try:
        return max(len(os.sched_getaffinity(0)), 1)
    except AttributeError:  # platforms without affinity
        return max(os.cpu_count() or 1, 1)


def run_evaluation(
    config: EvalConfig,
    out: str | Path,
    workers: int | None = None,
    reference: str | None = None,
    progress: bool = True,
    figures: bool = True,
    on_record: Callable[[dict], None] | None = None,
    ray_address: str | None = None,
) -> dict:
    """Run (or finish) an evaluation in ``out``; returns the summary dict.

    ``ray_address``: run the runs as Ray tasks there (eval/ray_exec.py; ``"local"``
    starts Ray on this machine with ``workers`` CPUs) instead of worker processes.
    """
    out = Path(out)
    workers = default_workers() if workers is None else workers
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise EvalError(f"workers: must be a positive integer, got {workers!r}")
    reference = reference or (DEFAULT_REFERENCE if DEFAULT_REFERENCE in config.policies
                              else config.policies[0])
    if reference not in config.policies:
        raise EvalError(f"reference: {reference!r} is not among the policies "
                        f"({', '.join(config.policies)})")
    config.check_policies()
    fingerprint = config.fingerprint()
    plan = config.plan()
    prepare_output(out, fingerprint)
    records = load_finished(out, plan, fingerprint["hash"])
    resolved = fingerprint["resolved"]
    pending = [
        {"run_id": s.run_id, "scenario": s.scenario, "scenario_raw": resolved[s.scenario]["raw"],
         "policy": s.policy, "seed": s.seed, "dynamics": config.dynamics,
         "config_hash": fingerprint["hash"], "path": str(out / RUNS_DIR / f"{s.run_id}.json")}
        for s in plan if s.run_id not in records
    ]
    bar = _progress(len(plan), len(records), progress)
    try:
        for record in _execute(pending, workers, ray_address):
            records[record["run_id"]] = record
            if on_record is not None:
                on_record(record)
            bar.update(1)
    finally:
        bar.close()
    ordered = [records[s.run_id] for s in plan]
    from .report import write_summaries

    return write_summaries(out, config, ordered, reference, figures=figures)


def _progress(total: int, initial: int, enabled: bool):
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, desc="uchain eval", unit="run",
                disable=not enabled, dynamic_ncols=True, smoothing=0.1)


def _execute(tasks: list[dict], workers: int, ray_address: str | None = None):
    """Yield records as runs finish (in-process with one worker, as Ray tasks with an address)."""
    if not tasks:
        return
    if ray_address is not None:
        from .ray_exec import ray_map

        yield from ray_map(run_one, tasks, ray_address, num_cpus=workers,
                           label=lambda task: f"run {task['run_id']}")
        return
    if workers == 1 or len(tasks) == 1:
        for task in tasks:
            yield run_one(task)
        return
    pool = ProcessPoolExecutor(min(workers, len(tasks)), mp_context=get_context("spawn"))
    try:
        futures: dict[Future, dict] = {pool.submit(run_one, task): task for task in tasks}
        remaining = set(futures)
        while remaining:
            finished, remaining = wait(remaining, return_when=FIRST_COMPLETED)
            for fut in finished:
                exc = fut.exception()
                if exc is not None:
                    task = futures[fut]
                    raise EvalError(f"run {task['run_id']} failed: {type(exc).__name__}: {exc}")
                yield fut.result()
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def write_runs_csv(path: Path, records: Sequence[dict]) -> None:
    """One row per run, the metric keys as columns (empty cell = null)."""
    import io

    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(ALL_METRIC_KEYS)
    for record in records:
        m = record["metrics"]
        writer.writerow(["" if m.get(k) is None else _csv_value(m[k]) for k in ALL_METRIC_KEYS])
    write_text_atomic(path, buf.getvalue())


def _csv_value(value) -> str:
    if isinstance(value, float):
        return repr(round(value, 9))
    return str(value)
