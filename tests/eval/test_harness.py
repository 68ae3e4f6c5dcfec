"""uchain eval: paired seeds, resumability, worker-count independence, bad input;
and the same metrics through run_episode and the PettingZoo environment."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from uchain_marl.cli import main
from uchain_marl.eval.harness import EvalConfig, EvalError, run_evaluation
from uchain_marl.eval.metrics import compute_metrics

TINY = {
    "name": "tiny",
    "tunnel": {"centerline": [[0, 0], [12, 0]], "width_m": 1.5},
    "head": {"mode": "explore", "speed_mps": 0.3, "travel_s": 12.0},
    "relays": 2,
    "start": "base",
    "duration_s": 16,
    "dynamics": "centerline",
    "radio": {"preset": "paper", "rssi_takeoff_db": 52.0},
    "seed": 0,
}
POLICIES = "uchain-k,uchain-t0"


@pytest.fixture()
def tiny_file(tmp_path: Path) -> Path:
    path = tmp_path / "tiny.json"
    path.write_text(json.dumps(TINY))
    return path


def _eval(tiny_file: Path, out: Path, *extra: str) -> int:
    return main(["eval", "--scenarios", str(tiny_file), "--policies", POLICIES, "--replicates", "2",
                 "--workers", "1", "--out", str(out), "--no-progress", "--no-figures", *extra])


def _rows(out: Path) -> list[str]:
    return (out / "runs.csv").read_text().splitlines()


def test_every_policy_flies_the_same_seeds_and_the_summary_pairs_them(tiny_file, tmp_path):
    out = tmp_path / "ev"
    assert _eval(tiny_file, out) == 0
    rows = _rows(out)
    header = rows[0].split(",")
    seeds = [(r.split(",")[header.index("policy")], r.split(",")[header.index("seed")]) for r in rows[1:]]
    assert seeds == [("uchain-k", "0"), ("uchain-k", "1"), ("uchain-t0", "0"), ("uchain-t0", "1")]
    summary = json.loads((out / "summary.json").read_text())
    paired = summary["scenarios"]["tiny"]["paired_vs_uchain-k"]["uchain-t0"]
    assert paired["relays_launched"]["n"] == 2
    assert (out / "summary.md").read_text().startswith("# uchain eval")


def test_one_and_two_workers_give_identical_results(tiny_file, tmp_path):
    config = EvalConfig((str(tiny_file),), ("uchain-k", "uchain-t0"), 2)
    one = run_evaluation(config, tmp_path / "w1", workers=1, progress=False, figures=False)
    two = run_evaluation(config, tmp_path / "w2", workers=2, progress=False, figures=False)
    assert _rows(tmp_path / "w1") == _rows(tmp_path / "w2")
    assert one["scenarios"] == two["scenarios"]


def test_a_killed_evaluation_resumes_without_redoing_or_duplicating_runs(tiny_file, tmp_path):
    complete = tmp_path / "complete"
    assert _eval(tiny_file, complete) == 0
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "uchain_marl.cli", "eval", "--scenarios", str(tiny_file),
           "--policies", POLICIES, "--replicates", "2", "--workers", "1", "--out", str(out),
           "--no-progress", "--no-figures"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    runs = out / "runs"
    try:
        # poll for the first finished run, then kill the evaluation mid-way
        for _ in range(6000):
            if runs.exists() and any(p.suffix == ".json" for p in runs.iterdir()):
                break
            if proc.poll() is not None:
                break
            time.sleep(0.05)
    finally:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    finished = {p.name: p.stat().st_mtime_ns for p in runs.iterdir() if p.suffix == ".json"}
    assert finished, "the evaluation was killed before finishing any run"
    redone = []
    config = EvalConfig((str(tiny_file),), ("uchain-k", "uchain-t0"), 2)
    run_evaluation(config, out, workers=1, progress=False, figures=False,
                   on_record=lambda r: redone.append(r["run_id"] + ".json"))
    assert not set(redone) & set(finished)
    assert {p.name: p.stat().st_mtime_ns for p in runs.iterdir() if p.name in finished} == finished
    assert _rows(out) == _rows(complete)
    assert len(_rows(out)) == 1 + 4
    # a third run redoes nothing
    again = []
    run_evaluation(config, out, workers=1, progress=False, figures=False,
                   on_record=lambda r: again.append(r))
    assert again == [] and _rows(out) == _rows(complete)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--scenarios", "paper-zz", "--policies", "uchain-k"], "paper-zz"),
        (["--scenarios", "paper-a", "--policies", "uchain-q"], "uchain-q"),
        (["--scenarios", "paper-a", "--policies", "uchain-k,uchain-k"], "listed twice"),
        (["--scenarios", "paper-a", "--policies", "uchain-k", "--reference", "uchain-t5"], "reference"),
    ],
)
def test_bad_names_exit_2_with_a_clear_message(args, message, tmp_path, capsys):
    out = tmp_path / "bad"
    assert main(["eval", *args, "--replicates", "1", "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert not out.exists()


@pytest.mark.parametrize("replicates", ["0", "-3", "x"])
def test_replicates_must_be_positive(replicates, tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["eval", "--scenarios", "paper-a", "--policies", "uchain-k", "--replicates", replicates,
              "--out", str(tmp_path / "bad")])
    assert exc.value.code == 2
    assert "--replicates" in capsys.readouterr().err
    with pytest.raises(EvalError, match="replicates"):
        EvalConfig(("paper-a",), ("uchain-k",), 0)


def test_a_folder_of_another_configuration_is_refused_and_left_untouched(tiny_file, tmp_path, capsys):
    out = tmp_path / "ev"
    assert _eval(tiny_file, out) == 0
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    assert main(["eval", "--scenarios", str(tiny_file), "--policies", "uchain-k", "--replicates", "2",
                 "--out", str(out), "--no-progress"]) == 2
    assert "different configuration" in capsys.readouterr().err
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    assert _eval(tiny_file, foreign) == 2
    assert "not a uchain eval folder" in capsys.readouterr().err
    assert [p.name for p in foreign.iterdir()] == ["notes.txt"]


def test_run_episode_and_the_environment_give_identical_metrics():
    from uchain_marl.envs import uchain_v0
    from uchain_marl.policies.registry import make_policy
    from uchain_marl.runner import run_episode
    from uchain_marl.sim.scenario import load_scenario

    scenario = load_scenario(TINY)
    seed = 3
    via_runner = compute_metrics(run_episode(scenario, "uchain-t0", seed=seed))
    policy = make_policy("uchain-t0").bind(scenario.radio)
    # T0's base launches on the raw signal: the environment is told so, as run_episode does
    env = uchain_v0.parallel_env(scenario=scenario, base_signal=policy.base_signal)
    policy.reset()
    obs, _ = env.reset(seed=seed)
    while env.agents:
        stacked = np.stack([obs[a] for a in env.possible_agents])
        actions = policy.act(stacked)
        obs, *_ = env.step({a: actions[i : i + 1] for i, a in enumerate(env.possible_agents)})
    trace = env.trace()
    trace.meta["policy"] = "uchain-t0"
    assert compute_metrics(trace) == via_runner
