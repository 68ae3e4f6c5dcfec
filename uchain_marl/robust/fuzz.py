"""Fuzzing the command line with hostile input (needs hypothesis, the ``test`` extra).

Four classes of cases, each run through :func:`uchain_marl.cli.main` in-process:

``scenario``
    a preset (with or without faults) with one field replaced by a hostile value or
    removed, or with hostile faults added, written to a file: ``uchain validate --scenario``;
``policy``
    the shipped policy's description with one field replaced or removed, or its weights
    with one array of another shape or dtype: ``uchain validate --policy``;
``config``
    the default training config with one field replaced or removed: ``uchain validate
    --config``;
``flags``
    ``uchain simulate`` and ``uchain eval`` on a two-second scenario with each flag drawn
    from valid and hostile values, and ``uchain sim-crazyflie`` / ``uchain fly`` with at
    least one value every flag refuses (those commands serve or fly until stopped when
    every value is valid).

Every case must end with exit code 0, or 2 and exactly one line on stderr holding
"error:"; an exception out of main() (a traceback) fails it. ``tests/robust/test_fuzz_cli.py``
runs a bounded number of cases per class, ``benchmarks/fuzz.py --examples N`` a larger run.
"""

from __future__ import annotations

import contextlib
import io
import itertools
import json
import math
import signal
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from hypothesis import strategies as st

from ..cli import main
from ..limits import MAX_SEED
from ..policies.learned import shipped_policy_path
from ..sim.faults import FAULT_FIELDS, FAULT_KINDS
from ..sim.scenario import load_scenario, preset_names
from ..train.config import TrainConfig

CLASSES = ("scenario", "policy", "config", "flags")
#: a case still running after this long is a hang (the fuzz's per-case deadline is shorter)
CASE_TIMEOUT_S = 60.0
#: the scenario the flag cases fly: two seconds, two relays, the fast dynamics
TINY_SCENARIO = {
    "name": "fuzz-tiny",
    "tunnel": {"centerline": [[0, 0], [12, 0]], "width_m": 1.2},
    "head": {"mode": "static", "position_m": 6.0},
    "relays": 2,
    "duration_s": 2,
    "dynamics": "centerline",
}
#: values that no field should take without a one-line refusal (or a clean load)
HOSTILE_SCALARS = (
    None, True, False, 0, -1, 1, 2**63, -(2**63) - 1, 10**400, 1e308, -1e308, 1e-300, math.nan,
    math.inf, -math.inf, "", "1.5", "true", "../../escape", "/abs", "a\nb", "a\0b", "*/ x /*",
    "x" * 5000, "\u00e9\u202e", [], {}, [[]], [True, False], {"preset": {"preset": "paper"}},
)
#: command-line values every number flag refuses
REFUSED_FLAG_VALUES = (
    "-1", "9" * 5000, "nan", "inf", "-inf", "1e999", "", " ", "0x10", "1e-400", "\n", "../x", "a" * 300,
)
#: command-line values at the edges: refused by some flags, taken by others ("-0" and Arabic
#: digits read as integers, 2**63 as a float)
HOSTILE_FLAG_VALUES = (*REFUSED_FLAG_VALUES, str(2**63), "-0", "\u0661\u0662", "1.5")

json_scalars = st.one_of(
    st.sampled_from(HOSTILE_SCALARS), st.integers(), st.floats(), st.text(max_size=12),
)
json_values = st.recursive(
    json_scalars,
    lambda inner: st.one_of(st.lists(inner, max_size=4),
                            st.dictionaries(st.text(max_size=8), inner, max_size=4)),
    max_leaves=12,
)


@dataclass
class Outcome:
    """What one case did: its class, the command line, exit code, stderr lines, seconds."""

    kind: str
    argv: list[str]
    code: int
    stderr: list[str]
    seconds: float


def run_cli(kind: str, argv: list[str]) -> Outcome:
    """Run ``uchain ARGV`` in-process and check its ending (AssertionError if it is wrong, or
    if it has not ended after CASE_TIMEOUT_S: a hang); an exception out of main() propagates,
    as a traceback would end the command. Needs the main thread (SIGALRM)."""
    out, err = io.StringIO(), io.StringIO()
    started = time.perf_counter()

    def hung(signum: int, frame: Any) -> None:
        raise AssertionError(f"no end within {CASE_TIMEOUT_S:g} s for {_shown(argv)}")

    previous = signal.signal(signal.SIGALRM, hung)
    signal.setitimer(signal.ITIMER_REAL, CASE_TIMEOUT_S)
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                code = main(argv)
            except SystemExit as exc:  # argparse's usage errors
                code = exc.code if isinstance(exc.code, int) else 2
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)
    outcome = Outcome(kind, argv, code, err.getvalue().splitlines(), time.perf_counter() - started)
    if code not in (0, 2):
        raise AssertionError(f"exit code {code} for {_shown(argv)}: {outcome.stderr[-3:]}")
    if code == 2 and (len(outcome.stderr) != 1 or "error:" not in outcome.stderr[0]):
        raise AssertionError(f"exit 2 without one error line for {_shown(argv)}: {outcome.stderr[:5]}")
    if any("Traceback" in line for line in outcome.stderr):
        raise AssertionError(f"a traceback for {_shown(argv)}")
    return outcome


def _shown(argv: list[str]) -> str:
    return " ".join(a if len(a) < 80 else a[:77] + "..." for a in argv)


# ------------------------------------------------------------ JSON documents
def paths(node: Any, prefix: tuple = ()) -> list[tuple]:
    """Every path into a JSON tree, the root excluded."""
    items = node.items() if isinstance(node, dict) else enumerate(node) if isinstance(node, list) else ()
    found = []
    for key, child in items:
        found.append(prefix + (key,))
        found.extend(paths(child, prefix + (key,)))
    return found


@st.composite
def mutated(draw: st.DrawFn, document: Any) -> Any:
    """``document`` with one path replaced by a hostile or arbitrary value, or removed."""
    data = json.loads(json.dumps(document))
    where = draw(st.sampled_from(paths(data)))
    node = data
    for key in where[:-1]:
        node = node[key]
    if draw(st.integers(0, 3)):
        node[where[-1]] = draw(st.one_of(st.sampled_from(HOSTILE_SCALARS), json_values))
    else:
        del node[where[-1]]
    return data


def presets() -> dict[str, dict]:
    """The raw JSON of every scenario preset, by name."""
    return {name: load_scenario(name).raw for name in preset_names()}


@st.composite
def hostile_fault(draw: st.DrawFn) -> dict:
    """A fault whose kind and fields are each valid, hostile or arbitrary."""
    kind = draw(st.one_of(st.sampled_from(FAULT_KINDS), json_scalars))
    fields = ("relay", "at_s", "duration_s", "probability", "speed_mps")
    if isinstance(kind, str) and kind in FAULT_FIELDS:
        fields = tuple(itertools.chain(*FAULT_FIELDS[kind]))
    fault = {"kind": kind}
    for key in fields:
        fault[key] = draw(st.one_of(st.integers(0, 5), st.floats(0, 300), st.sampled_from(HOSTILE_SCALARS)))
    return fault


@st.composite
def scenario_documents(draw: st.DrawFn) -> Any:
    documents = presets()
    base = documents[draw(st.sampled_from(sorted(documents)))]
    if draw(st.booleans()):
        return draw(mutated(base))
    return base | {"faults": draw(st.lists(hostile_fault(), min_size=1, max_size=3))}


def config_documents() -> st.SearchStrategy:
    return mutated(TrainConfig().to_json())


@st.composite
def policy_files(draw: st.DrawFn) -> tuple[Any, dict[str, np.ndarray]]:
    """(description, arrays) of the shipped policy with one of them made hostile."""
    description = json.loads(shipped_policy_path().read_text())
    with np.load(shipped_policy_path().with_suffix(".npz")) as data:
        arrays = {key: data[key] for key in data.files}
    if draw(st.booleans()):
        return draw(mutated(description)), arrays
    key = draw(st.sampled_from(sorted(arrays) + ["extra"]))
    shape = draw(st.lists(st.integers(0, 70), max_size=3).map(tuple))
    dtype = draw(st.sampled_from(["float32", "float64", "int32", "float16", "complex64", "bool"]))
    fill = draw(st.sampled_from([0.0, 1.0, math.nan, math.inf]))
    with np.errstate(invalid="ignore"):  # NaN and infinity cast to integers and bools
        arrays[key] = np.full(shape, fill).astype(dtype)
    return description, arrays


# -------------------------------------------------------------------- flags
def _flag_values(valid: list[str]) -> st.SearchStrategy:
    drawn = [st.sampled_from(valid)] if valid else []
    return st.one_of(*drawn, st.sampled_from(HOSTILE_FLAG_VALUES), st.text(max_size=6))


#: flag -> valid values of the commands run to the end ("{tiny}" and "{out}" filled in per case)
RUN_FLAGS = {
    "simulate": {"--scenario": ["{tiny}", "paper-x", "{file}"], "--seed": ["0", "7", str(MAX_SEED)],
                 "--dynamics": ["centerline"], "--policy": ["uchain-k", "ppo", "{file}"],
                 "--out": ["{out}", "{file}", "{file}/sub"]},
    "eval": {"--scenarios": ["{tiny}"], "--policies": ["uchain-k", "uchain-k,ppo"],
             "--replicates": ["1"], "--first-seed": ["0", str(MAX_SEED)], "--workers": ["1"],
             "--dynamics": ["centerline"], "--out": ["{out}", "{file}"]},
}
#: flags of the commands that serve or fly until stopped: the first drawn gets a refused value
SERVE_FLAGS = {
    "sim-crazyflie": ("--seed", "--base-port", "--time-scale"),
    "fly": ("--seed", "--duration", "--connect-timeout", "--log-period-ms"),
}
#: flags every run of a command carries (no progress bars or figures in a fuzz run)
FIXED_FLAGS = {"simulate": [], "eval": ["--no-figures", "--no-progress"],
               "sim-crazyflie": ["--scenario", "{tiny}"],
               "fly": ["--uris", "udp://127.0.0.1:1", "--policy", "uchain-k", "--scenario", "{tiny}"]}


@st.composite
def flag_lines(draw: st.DrawFn) -> list[str]:
    """A command line of simulate, eval, sim-crazyflie or fly with drawn flag values."""
    command = draw(st.sampled_from(sorted(RUN_FLAGS) + sorted(SERVE_FLAGS)))
    argv = [command, *FIXED_FLAGS[command]]
    if command in RUN_FLAGS:
        flags = RUN_FLAGS[command]
        for flag in sorted(flags):
            if flag == "--out":  # always under the case's folder: a run writes nowhere else
                value = draw(st.one_of(st.sampled_from(flags[flag]),
                                       _flag_values([]).map(lambda text: "{out}/" + text)))
            else:
                value = draw(_flag_values(flags[flag]))
            argv += [flag, value]
    else:
        chosen = draw(st.lists(st.sampled_from(SERVE_FLAGS[command]), min_size=1, unique=True))
        argv += [chosen[0], draw(st.sampled_from(REFUSED_FLAG_VALUES))]
        for flag in chosen[1:]:
            argv += [flag, draw(st.one_of(st.sampled_from(["0", "1", "10"]),
                                          st.sampled_from(HOSTILE_FLAG_VALUES)))]
    return argv


# -------------------------------------------------------------------- cases
class CaseRunner:
    """Writes each case's files under ``folder`` (a fresh sub-folder per case) and runs it."""

    def __init__(self, folder: Path):
        self.folder = Path(folder)
        self.count = 0
        self.tiny = self.folder / "tiny.json"
        self.tiny.write_text(json.dumps(TINY_SCENARIO))
        self.file = self.folder / "a-file.txt"
        self.file.write_text("not a folder\n")

    def _case_folder(self) -> Path:
        self.count += 1
        case = self.folder / f"case-{self.count}"
        case.mkdir()
        return case

    def scenario(self, data: Any) -> Outcome:
        path = self._case_folder() / "scenario.json"
        path.write_text(json.dumps(data))
        return run_cli("scenario", ["validate", "--scenario", str(path)])

    def config(self, data: Any) -> Outcome:
        path = self._case_folder() / "config.json"
        path.write_text(json.dumps(data))
        return run_cli("config", ["validate", "--config", str(path)])

    def policy(self, files: tuple[Any, dict[str, np.ndarray]]) -> Outcome:
        description, arrays = files
        folder = self._case_folder()
        np.savez(folder / "ppo.npz", **arrays)
        path = folder / "ppo.json"
        path.write_text(json.dumps(description))
        return run_cli("policy", ["validate", "--policy", str(path)])

    def flags(self, argv: list[str]) -> Outcome:
        out = self._case_folder() / "out"
        fill = {"{tiny}": str(self.tiny), "{out}": str(out), "{file}": str(self.file)}
        line = []
        for arg in argv:
            for key, value in fill.items():
                arg = arg.replace(key, value)
            line.append(arg)
        return run_cli("flags", line)


#: the strategy and the runner method of each class
STRATEGIES = {"scenario": scenario_documents(), "policy": policy_files(), "config": config_documents(),
              "flags": flag_lines()}
