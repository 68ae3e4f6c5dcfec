"""Replicated comparisons: scenarios x policies x seeds, in parallel, resumable.

Every policy flies the same seeds on every scenario (paired comparison: seed
``first_seed + i`` for replicate ``i``). The seeds of one (scenario, policy)
cell fly together, in chunks of at most ``MAX_BATCH``, in one batched rollout
(:func:`uchain_marl.rollout.rollout`; each seed's trace is the one it flies
alone); a chunk is one task for a worker process, which computes each run's
metrics with :func:`uchain_marl.eval.metrics.compute_metrics` and writes
``OUT/runs/<run id>.json`` atomically (metrics plus a 1 s series of the
bottleneck, the oracle and the relays in flight, for the figures). A re-run
with the same configuration skips the runs already written (a run file that
does not hold a well-formed record of its run is redone), so a killed
evaluation loses only the chunks in flight; ``runs.csv`` and the summaries are
rebuilt from the run files at the end, in plan order. The oracle's levels are
a function of the map, the radio and the problem alone (see
:mod:`uchain_marl.eval.oracle`), so the results do not depend on the number of
workers, the chunks or the order runs finished. Workers exit when the
evaluating process dies, however it dies.

``OUT/config.json`` records the configuration: the resolved scenarios (map,
radio preset values) and the SHA-256 of every scenario and policy file read.
An output folder holding results of a different configuration, or of files
whose contents changed since, is refused, and nothing in it is touched.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from ..errors import UChainError
from ..io import write_json_atomic
from ..sim.common import FLYING
from .metrics import ALL_METRIC_KEYS, METRICS_VERSION, compute_metrics, convergence_time_s
from .oracle import oracle_bottleneck_series_db
from .report import write_summaries

#: the reference of the paired differences when it is among the policies
DEFAULT_REFERENCE = "uchain-k"
#: sampling period of the per-run series kept for the figures, seconds
SERIES_PERIOD_S = 1.0
#: decimals kept of the series' values
SERIES_DIGITS = 4
#: the series every run record keeps
SERIES_KEYS = ("time_s", "bottleneck_db", "oracle_db", "relays_flying")
CONFIG_FILE = "config.json"
RUNS_DIR = "runs"
CONFIG_VERSION = 2
#: most seeds of one cell flown in one batch (one worker task): bigger batches share the
#: per-step Python work among more episodes; a killed evaluation loses the batches in flight.
#: Under fastpath.SPECIALIZE_MIN_BATCH, from which the core compiles kernels of its own.
MAX_BATCH = 128
#: how often a worker checks that the evaluating process is alive, seconds
PARENT_POLL_S = 0.5
#: exit status of a worker whose parent died
ORPHAN_EXIT_CODE = 1
#: digits of a label's hash suffix (policy and scenario paths)
LABEL_HASH_DIGITS = 8
#: metric keys holding text, and the one holding a flag; the others hold numbers (or null)
TEXT_METRICS = ("scenario", "policy")
FLAG_METRICS = ("converged",)

Task = TypeVar("Task")
Result = TypeVar("Result")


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
            label = run_label(scn.name)
            if label in labels:
                raise EvalError(f"scenarios: {spec!r} and {labels[label]!r} share the name {scn.name!r}")
            labels[label] = spec
            out[spec] = {"name": scn.name, "raw": scn.raw, "radio": scn.radio.to_json(),
                         "dynamics": self.dynamics or scn.dynamics}
        return out

    def check_policies(self) -> None:
        """Raise on unknown policy names, and on two specs naming one file (before any run)."""
        from ..policies.registry import make_policy

        files: dict[tuple[str, ...], str] = {}
        for name in self.policies:
            make_policy(name)
            sources = tuple(str(path.resolve()) for path in policy_sources(name))
            if sources and sources in files:
                raise EvalError(f"policies: {files[sources]!r} and {name!r} are the same policy file")
            files[sources] = name

    def plan(self) -> list[RunSpec]:
        scenarios = self.resolved_scenarios()
        runs = []
        for spec in self.scenarios:
            name = scenarios[spec]["name"]
            for policy in self.policies:
                for seed in self.seeds:
                    run_id = f"{run_label(name)}--{run_label(policy)}--s{seed}"
                    runs.append(RunSpec(run_id, spec, policy, seed))
        ids = [r.run_id for r in runs]
        if len(set(ids)) != len(ids):  # run_label is injective up to a hash collision
            raise EvalError("policies: two of them get the same run ids; rename one of the files")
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
            "files": {
                "scenarios": {spec: _digests(scenario_sources(spec)) for spec in self.scenarios},
                "policies": {spec: _digests(policy_sources(spec)) for spec in self.policies},
            },
        }
        digest = hashlib.sha256(json.dumps(content, sort_keys=True).encode()).hexdigest()[:16]
        return {"hash": digest, **content}


_SAFE = re.compile(r"[A-Za-z0-9_.-]+")


def run_label(text: str) -> str:
    """A file-name-safe label, distinct for distinct texts: a safe text is its own label;
    any other (a path, odd characters) is its safe stem and a hash of the whole text."""
    if _SAFE.fullmatch(text) and not text.startswith("."):
        return text
    stem = re.sub(r"[^A-Za-z0-9_.-]+", "_", Path(text).stem).lstrip(".") or "x"
    return f"{stem}-{hashlib.sha256(text.encode()).hexdigest()[:LABEL_HASH_DIGITS]}"


def scenario_sources(spec: str) -> list[Path]:
    """The files a scenario spec reads (a preset's own file in the package; a suite family's
    suite file, and the file of the preset it names)."""
    from importlib import resources

    from ..sim.scenario import preset_names
    from ..sim.suite import is_family_reference, parse_reference

    if is_family_reference(spec):
        suite, family = parse_reference(spec)
        named = suite.family(family)
        return [suite.path] + (scenario_sources(named) if isinstance(named, str) else [])
    if spec in preset_names():
        return [Path(str(resources.files("uchain_marl") / "scenarios" / f"{spec}.json"))]
    return [Path(spec)]


def policy_sources(spec: str) -> list[Path]:
    """The files a policy spec reads (none for the analytic policies)."""
    from ..policies.learned import SHIPPED_NAME, policy_files, shipped_policy_path
    from ..policies.registry import policy_names

    if spec == SHIPPED_NAME:
        return list(policy_files(shipped_policy_path()))
    if spec in policy_names():
        return []
    return list(policy_files(spec))


def _digests(paths: Iterable[Path]) -> dict[str, str]:
    """File name -> SHA-256 of its contents."""
    out = {}
    for path in paths:
        try:
            out[path.name] = hashlib.sha256(path.read_bytes()).hexdigest()
        except OSError as exc:
            raise EvalError(f"{path}: cannot read: {exc}") from None
    return out


# ------------------------------------------------------------------ workers
def run_chunk(task: dict) -> list[dict]:
    """Fly the seeds of one chunk in one batch and write one record per run (spawn-safe)."""
    from ..rollout import rollout
    from ..sim.scenario import parse_scenario

    if _digests(policy_sources(task["policy"])) != task["policy_files"]:
        raise EvalError(f"{task['policy']}: the policy's files changed during the evaluation")
    scenario = parse_scenario(task["scenario_raw"], task["scenario"])
    try:
        flown = rollout(scenario, task["policy"], [run["seed"] for run in task["runs"]],
                        dynamics=task["dynamics"])
        records = [run_record(trace, run["run_id"], task["policy"], task["config_hash"])
                   for run, trace in zip(task["runs"], flown.traces, strict=True)]
    except UChainError:
        raise
    except Exception as exc:  # a bug, not bad input: name the runs it hit
        ids = [run["run_id"] for run in task["runs"]]
        raise EvalError(f"runs {ids[0]} .. {ids[-1]} failed: {type(exc).__name__}: {exc}") from None
    for run, record in zip(task["runs"], records, strict=True):
        # one line, not synced: load_finished checks every record and redoes a damaged one
        write_json_atomic(Path(run["path"]), record, indent=None, durable=False)
    return records


def run_record(trace, run_id: str, policy: str, config_hash: str) -> dict:
    """The record of one run: metrics, launches, final positions and the figures' series."""
    oracle_db = oracle_bottleneck_series_db(trace)
    metrics = compute_metrics(trace, oracle_series_db=oracle_db)
    metrics["policy"] = policy  # the name the user asked for (paths stay paths)
    t = trace["time_s"]
    step = max(int(round(SERIES_PERIOD_S / float(np.median(np.diff(t))))), 1)
    series = {
        "time_s": t[::step],
        "bottleneck_db": np.nanmax(trace["link_true_db"], axis=1)[::step],
        "oracle_db": oracle_db[::step],
        "relays_flying": np.sum(trace["status"] == FLYING, axis=1)[::step],
    }
    flying_final = trace["status"][-1] == FLYING
    return {
        "run_id": run_id,
        "config_hash": config_hash,
        "metrics": metrics,
        "launch_times_s": trace.launch_times_s(),
        "final_relay_positions_m": trace["position_m"][-1, 1:-1][flying_final].tolist(),
        # the convergence rule without the moving average, for comparison (reproduction report)
        "convergence_time_instant_s": convergence_time_s(trace, window_s=0.0),
        "series": {k: np.round(arr.astype(float), SERIES_DIGITS).tolist() for k, arr in series.items()},
    }


def _watch_parent(parent_pid: int) -> None:
    """Exit this process as soon as ``parent_pid`` is no longer its parent (it died)."""
    while os.getppid() == parent_pid:
        time.sleep(PARENT_POLL_S)
    os._exit(ORPHAN_EXIT_CODE)


def _worker_init(parent_pid: int) -> None:
    """Worker start: a daemon thread ends the worker when the evaluating process dies."""
    threading.Thread(target=_watch_parent, args=(parent_pid,), name="parent-watch", daemon=True).start()


# ------------------------------------------------------------------- driver
def prepare_output(out: Path, fingerprint: dict) -> None:
    """Claim ``out`` for this configuration, or refuse (nothing is touched)."""
    config_path = out / CONFIG_FILE
    if out.exists() and not out.is_dir():
        raise EvalError(f"{out}: not a folder; use another --out")
    if config_path.exists():
        try:
            existing = json.loads(config_path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise EvalError(f"{config_path}: unreadable ({exc}); use another --out") from None
        if not isinstance(existing, dict):
            raise EvalError(f"{config_path}: not a uchain eval configuration; use another --out")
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


def valid_record(record: Any, spec: RunSpec, config_hash: str) -> bool:
    """Whether ``record`` is a well-formed record of run ``spec`` under this configuration."""
    if not isinstance(record, dict) or record.get("config_hash") != config_hash \
            or record.get("run_id") != spec.run_id:
        return False
    metrics = record.get("metrics")
    if not isinstance(metrics, dict) or set(metrics) != set(ALL_METRIC_KEYS):
        return False
    for key, value in metrics.items():
        if value is None:
            continue
        if key in TEXT_METRICS:
            ok = isinstance(value, str)
        elif key in FLAG_METRICS:
            ok = isinstance(value, bool)
        else:
            ok = _is_number(value)
        if not ok:
            return False
    if metrics["seed"] != spec.seed or metrics["policy"] != spec.policy or metrics["converged"] is None:
        return False
    series = record.get("series")
    if not isinstance(series, dict) or set(series) != set(SERIES_KEYS):
        return False
    lengths = {len(v) if isinstance(v, list) else -1 for v in series.values()}
    if len(lengths) != 1 or -1 in lengths \
            or not all(_is_number(x, finite=False) for v in series.values() for x in v):
        return False
    instant = record.get("convergence_time_instant_s")
    return (_number_list(record.get("launch_times_s")) and _number_list(record.get("final_relay_positions_m"))
            and (instant is None or _is_number(instant)))


def _is_number(value: Any, finite: bool = True) -> bool:
    """A JSON number (a bool is not one), finite unless ``finite`` is false."""
    return isinstance(value, int | float) and not isinstance(value, bool) \
        and (not finite or math.isfinite(value))


def _number_list(value: Any) -> bool:
    return isinstance(value, list) and all(_is_number(x) for x in value)


def load_finished(out: Path, plan: Sequence[RunSpec], config_hash: str) -> dict[str, dict]:
    """Records already written for this plan (unreadable, malformed or foreign ones are redone)."""
    done = {}
    for spec in plan:
        path = out / RUNS_DIR / f"{spec.run_id}.json"
        try:
            record = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError):
            continue
        if valid_record(record, spec, config_hash):
            done[spec.run_id] = record
    return done


def default_workers() -> int:
    try:
        return max(len(os.sched_getaffinity(0)), 1)
    except AttributeError:  # platforms without affinity
        return max(os.cpu_count() or 1, 1)


def plan_chunks(pending: Sequence[RunSpec], workers: int) -> list[list[RunSpec]]:
    """The pending runs as batches of one (scenario, policy) cell each: at most MAX_BATCH
    seeds, and small enough that every worker gets a share."""
    cells: dict[tuple[str, str], list[RunSpec]] = {}
    for spec in pending:
        cells.setdefault((spec.scenario, spec.policy), []).append(spec)
    size = max(1, min(MAX_BATCH, math.ceil(len(pending) / workers)))
    chunks = []
    for runs in cells.values():
        parts = math.ceil(len(runs) / size)
        base, extra = divmod(len(runs), parts)  # near-equal parts, the first ones one longer
        start = 0
        for part in range(parts):
            stop = start + base + (part < extra)
            chunks.append(runs[start:stop])
            start = stop
    return chunks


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

    ``ray_address``: run the chunks as Ray tasks there (eval/ray_exec.py; ``"local"``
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
    pending = [s for s in plan if s.run_id not in records]
    tasks = [
        {"scenario": chunk[0].scenario, "scenario_raw": resolved[chunk[0].scenario]["raw"],
         "policy": chunk[0].policy, "policy_files": fingerprint["files"]["policies"][chunk[0].policy],
         "dynamics": config.dynamics, "config_hash": fingerprint["hash"],
         "runs": [{"run_id": s.run_id, "seed": s.seed, "path": str(out / RUNS_DIR / f"{s.run_id}.json")}
                  for s in chunk]}
        for chunk in plan_chunks(pending, workers)
    ]
    bar = _progress(len(plan), len(records), progress)
    try:
        for chunk_records in _execute(run_chunk, tasks, workers, ray_address):
            for record in chunk_records:
                records[record["run_id"]] = record
                if on_record is not None:
                    on_record(record)
                bar.update(1)
    finally:
        bar.close()
    ordered = [records[s.run_id] for s in plan]
    return write_summaries(out, config, ordered, reference, figures=figures)


def _progress(total: int, initial: int, enabled: bool):
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, desc="uchain eval", unit="run",
                disable=not enabled, dynamic_ncols=True, smoothing=0.1)


def _chunk_label(task: dict) -> str:
    """How a failed chunk is named: its first and last runs."""
    return f"runs {task['runs'][0]['run_id']}..{task['runs'][-1]['run_id']}"


def _execute(fn: Callable[[Task], Result], tasks: Sequence[Task], workers: int,
             ray_address: str | None = None) -> Iterator[Result]:
    """``fn`` over ``tasks``, results yielded in completion order: in this process with one
    worker (or one task), else in ``workers`` spawned processes that exit if this one dies,
    or as Ray tasks with ``ray_address`` (eval/ray_exec.py).
    A task's exception is raised here; the remaining tasks are cancelled."""
    if not tasks:
        return
    if ray_address is not None:
        from .ray_exec import ray_map

        yield from ray_map(fn, tasks, ray_address, num_cpus=workers, label=_chunk_label)
        return
    if workers == 1 or len(tasks) == 1:
        for task in tasks:
            yield fn(task)
        return
    pool = ProcessPoolExecutor(min(workers, len(tasks)), mp_context=get_context("spawn"),
                               initializer=_worker_init, initargs=(os.getpid(),))
    try:
        futures: set[Future] = {pool.submit(fn, task) for task in tasks}
        while futures:
            finished, futures = wait(futures, return_when=FIRST_COMPLETED)
            for fut in finished:
                try:
                    yield fut.result()
                except BrokenProcessPool:
                    raise EvalError("a worker process died (out of memory or killed); "
                                    "run the same command again to resume") from None
    finally:
        pool.shutdown(wait=True, cancel_futures=True)

