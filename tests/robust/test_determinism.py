"""Same seed, same numbers: bit-identical traces across runs and across every path
that flies an episode (run_episode, `uchain simulate`, the PettingZoo env, a batch)."""

import csv
import io
import json

import numpy as np
import pytest

from uchain_marl.cli import main
from uchain_marl.envs import uchain_v0
from uchain_marl.eval.metrics import compute_metrics
from uchain_marl.policies.registry import make_policy
from uchain_marl.robust.harness import run_batch
from uchain_marl.runner import run_episode
from uchain_marl.sim.scenario import load_scenario
from uchain_marl.trace import TRACE_ARRAYS, Trace

#: short versions of scenarios that exercise every random stream: a random start
#: (paper-a), procedural maps (random), take-offs with a fault (faults-link_blackout)
SHORT = {
    "paper-a": {"duration_s": 12},
    "random": {"duration_s": 90, "dynamics": "centerline"},
    "faults-link_blackout": {"duration_s": 150, "faults": [
        {"kind": "link_blackout", "relay": 1, "at_s": 60, "duration_s": 5}]},
}


def short(name):
    return load_scenario(name).with_overrides(**SHORT[name])


def assert_same_arrays(a: Trace, b: Trace):
    assert set(a.arrays) == set(b.arrays) == set(TRACE_ARRAYS)
    for key in TRACE_ARRAYS:
        x, y = a[key], b[key]
        assert x.dtype == y.dtype and x.shape == y.shape, key
        # bit-identical, NaN where NaN
        assert np.array_equal(x.view(np.uint8), y.view(np.uint8)), key


@pytest.mark.parametrize("name", sorted(SHORT))
def test_same_seed_same_trace_across_runs(name):
    scn = short(name)
    first, second = run_episode(scn, "uchain-k", seed=3), run_episode(scn, "uchain-k", seed=3)
    assert_same_arrays(first, second)
    assert first.meta == second.meta
    # the oracle is a function of the trace alone; leaving it out keeps the test fast
    assert compute_metrics(first, oracle=False) == compute_metrics(second, oracle=False)


def test_another_seed_gives_another_trace():
    scn = short("paper-a")
    a, b = run_episode(scn, "uchain-t0", seed=3), run_episode(scn, "uchain-t0", seed=4)
    assert not np.array_equal(a["link_raw_db"], b["link_raw_db"], equal_nan=True)


def test_uchain_simulate_writes_the_run_episode_trace(tmp_path, capsys):
    scenario_file = tmp_path / "short.json"
    scenario_file.write_text(json.dumps(short("paper-a").raw))
    out = tmp_path / "out"
    assert main(["simulate", "--scenario", str(scenario_file), "--policy", "uchain-t5",
                 "--seed", "5", "--out", str(out)]) == 0
    capsys.readouterr()
    saved = Trace.load(out / "trace.npz")
    assert_same_arrays(saved, run_episode(load_scenario(scenario_file), "uchain-t5", seed=5))
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["seed"] == 5 and metrics["policy"] == "uchain-t5"


@pytest.mark.parametrize("name", ["paper-a", "faults-link_blackout"])
def test_pettingzoo_env_gives_the_run_episode_trace(name):
    scn = short(name)
    policy = make_policy("uchain-k").bind(scn.radio)
    env = uchain_v0.parallel_env(scenario=scn)
    obs, _ = env.reset(seed=7)
    policy.reset()
    while env.agents:
        stacked = np.stack([obs[a] for a in env.possible_agents])
        action = policy.act(stacked)
        obs, *_ = env.step({a: np.array([action[i]], dtype=np.float32)
                            for i, a in enumerate(env.possible_agents)})
    assert_same_arrays(env.trace(), run_episode(scn, "uchain-k", seed=7))


@pytest.mark.parametrize("name", sorted(SHORT))
def test_a_batch_gives_each_seed_its_run_episode_trace(name):
    scn = short(name)
    batch = run_batch(scn, "uchain-t0", [2, 9, 4])
    for seed, trace in zip([2, 9, 4], batch.traces, strict=True):
        reference = run_episode(scn, "uchain-t0", seed=seed)
        assert_same_arrays(trace, reference)
        assert trace.meta == reference.meta


def test_uchain_eval_same_numbers_for_any_worker_count_and_as_run_episode(tmp_path, capsys):
    scenario_file = tmp_path / "short.json"
    scenario_file.write_text(json.dumps(short("paper-a").raw | {"name": "short"}))
    outputs = {}
    for workers in (1, 2):
        out = tmp_path / f"eval-{workers}"
        assert main(["eval", "--scenarios", str(scenario_file), "--policies", "uchain-k,uchain-t0",
                     "--replicates", "2", "--workers", str(workers), "--out", str(out),
                     "--no-figures", "--no-progress"]) == 0
        outputs[workers] = (out / "runs.csv").read_text()
    capsys.readouterr()
    assert outputs[1] == outputs[2]
    rows = list(csv.DictReader(io.StringIO(outputs[1])))
    assert len(rows) == 4
    row = next(r for r in rows if r["policy"] == "uchain-t0" and r["seed"] == "1")
    reference = compute_metrics(run_episode(load_scenario(scenario_file), "uchain-t0", seed=1))
    for key in ("bottleneck_rssi_mean", "connected_fraction", "delivery_ratio", "relays_launched"):
        assert float(row[key]) == pytest.approx(reference[key], rel=1e-9, abs=1e-12), key
