"""uchain eval never loses, mixes or half-writes runs: distinct run ids for policies that
share a file stem, refused resumes when a file changed, byte-identical results whatever the
workers and the oracle's cache, malformed run files redone, workers that die with their
parent, the usual file mode; and the one atomic writer."""

from __future__ import annotations

import ast
import csv
import io
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from uchain_marl.cli import main
from uchain_marl.eval import oracle as oracle_module
from uchain_marl.eval.harness import RUNS_DIR, EvalConfig, run_evaluation, run_label
from uchain_marl.io import open_atomic, write_json_atomic
from uchain_marl.policies.learned import policy_files, shipped_policy_path
from uchain_marl.runner import run_episode
from uchain_marl.sim.scenario import load_scenario

from .test_harness import TINY

#: a bend: the oracle's levels there come from its search, not from a straight line
BENT = load_scenario("paper-explore").raw | {"name": "bent", "duration_s": 30, "dynamics": "centerline"}
#: seconds a test waits for processes to start or to end
WAIT_S = 60.0
POLL_S = 0.05


@pytest.fixture()
def tiny_file(tmp_path: Path) -> Path:
    path = tmp_path / "tiny.json"
    path.write_text(json.dumps(TINY))
    return path


def copy_policy(folder: Path, stem: str) -> Path:
    """A copy of the shipped policy's two files as folder/stem.json (+ .npz)."""
    folder.mkdir(parents=True, exist_ok=True)
    description, weights = policy_files(shipped_policy_path())
    data = json.loads(description.read_text())
    data["weights"] = f"{stem}.npz"
    (folder / f"{stem}.json").write_text(json.dumps(data))
    shutil.copy(weights, folder / f"{stem}.npz")
    return folder / f"{stem}.json"


def eval_args(scenario: Path, out: Path, policies: str, replicates: int = 2, workers: int = 1) -> list[str]:
    return ["eval", "--scenarios", str(scenario), "--policies", policies, "--replicates", str(replicates),
            "--workers", str(workers), "--out", str(out), "--no-progress", "--no-figures"]


def csv_rows(out: Path) -> list[dict]:
    return list(csv.DictReader(io.StringIO((out / "runs.csv").read_text())))


def test_policies_sharing_a_file_stem_keep_every_run(tiny_file, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    a, b = copy_policy(tmp_path / "a", "policy"), copy_policy(tmp_path / "b", "policy")
    x = copy_policy(tmp_path / "x", "ppo")
    policies = ["a/policy.json", "b/policy.json", "ppo", "x/ppo.json"]
    assert a.exists() and b.exists() and x.exists()
    out = tmp_path / "ev"
    assert main(eval_args(tiny_file, out, ",".join(policies))) == 0
    capsys.readouterr()
    rows = csv_rows(out)
    assert sorted((r["policy"], r["seed"]) for r in rows) == sorted((p, s) for p in policies for s in "01")
    assert len(list((out / RUNS_DIR).glob("*.json"))) == len(policies) * 2
    labels = {run_label(p) for p in policies}
    assert len(labels) == len(policies) and all("/" not in label for label in labels)


def test_naming_one_policy_file_twice_is_refused(tiny_file, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    copy_policy(tmp_path / "a", "policy")
    assert main(eval_args(tiny_file, tmp_path / "ev", "a/policy.json,./a/policy.json")) == 2
    err = capsys.readouterr().err
    assert "same policy file" in err and len(err.strip().splitlines()) == 1


def test_a_changed_policy_or_scenario_file_is_refused_on_resume(tiny_file, tmp_path, capsys):
    policy = copy_policy(tmp_path / "mine", "policy")
    out = tmp_path / "ev"
    assert main(eval_args(tiny_file, out, f"uchain-k,{policy}")) == 0
    capsys.readouterr()
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    weights = policy.with_suffix(".npz")
    with np.load(weights) as data:
        arrays = {k: data[k] for k in data.files}
    arrays[next(k for k in arrays if arrays[k].ndim == 2)] *= 1.01  # other weights, same name
    np.savez(weights, **arrays)
    assert main(eval_args(tiny_file, out, f"uchain-k,{policy}")) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "different configuration" in err[0] and "files" in err[0]
    # the same scenario content, written differently, is another file
    tiny_file.write_text(json.dumps(TINY, indent=4))
    assert main(eval_args(tiny_file, out, "uchain-k")) == 2
    assert "files" in capsys.readouterr().err
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before


def test_an_oracle_level_is_the_same_solved_alone_or_beside_others():
    # the cause of worker-dependent results: a level search that refines every problem
    # of a batch until the slowest converges makes each level depend on its batch-mates
    scn = load_scenario("paper-explore")
    oracle = oracle_module.MapOracle(scn.tunnel, scn.radio)
    heads, counts = np.linspace(0.5, 15.0, 60), np.arange(60) % 4
    together, _ = oracle.solve(heads, counts)
    alone = [oracle.solve(heads[i:i + 1], counts[i:i + 1])[0][0] for i in range(len(heads))]
    assert np.array_equal(together, alone)


def test_the_oracle_does_not_depend_on_what_it_solved_before():
    scn = load_scenario(BENT)
    first, second = (run_episode(scn, "uchain-t0", seed=s) for s in (0, 5))
    oracle_module._oracle_from_key.cache_clear()
    alone = oracle_module.oracle_bottleneck_series_db(second)
    oracle_module._oracle_from_key.cache_clear()
    oracle_module.oracle_bottleneck_series_db(first)  # fills the cache with other head positions
    after = oracle_module.oracle_bottleneck_series_db(second)
    assert np.array_equal(alone, after)


def test_the_oracle_table_does_not_depend_on_how_far_it_was_filled_before():
    scn = load_scenario(BENT)
    stepwise, at_once = (oracle_module.MapOracle(scn.tunnel, scn.radio) for _ in range(2))
    stepwise.solve([2.0, 4.5], [0, 1])
    heads, counts = np.array([3.0, 9.5, 14.0]), np.array([1, 2, 2])
    assert np.array_equal(stepwise.solve(heads, counts)[0], at_once.solve(heads, counts)[0])
    filled = at_once._table_points
    assert np.array_equal(stepwise._table()[1][:filled, :filled], at_once._table()[1][:filled, :filled])


def test_runs_csv_is_byte_identical_for_any_workers_and_plan_state(tmp_path, capsys):
    scenario = tmp_path / "bent.json"
    scenario.write_text(json.dumps(BENT))
    outputs = {}
    for workers in (1, 2):
        oracle_module._oracle_from_key.cache_clear()
        out = tmp_path / f"w{workers}"
        assert main(eval_args(scenario, out, "uchain-k,uchain-t0", replicates=3, workers=workers)) == 0
        outputs[workers] = (out / "runs.csv").read_bytes()
    # a resumed evaluation (half its runs redone in another batch, warm cache) gives the same bytes
    resumed = tmp_path / "w1"
    for path in sorted((resumed / RUNS_DIR).glob("*.json"))[::2]:
        path.unlink()
    assert main(eval_args(scenario, resumed, "uchain-k,uchain-t0", replicates=3)) == 0
    capsys.readouterr()
    assert outputs[1] == outputs[2] == (resumed / "runs.csv").read_bytes()


@pytest.mark.parametrize("content", [
    "null", "[]", '"x"', "{}", '{"metrics": null}',
])
def test_malformed_run_files_are_redone(content, tiny_file, tmp_path, capsys):
    out = tmp_path / "ev"
    assert main(eval_args(tiny_file, out, "uchain-k")) == 0
    complete = (out / "runs.csv").read_bytes()
    victim = sorted((out / RUNS_DIR).glob("*.json"))[0]
    victim.write_text(content)
    redone = []
    config = EvalConfig((str(tiny_file),), ("uchain-k",), 2)
    run_evaluation(config, out, workers=1, progress=False, figures=False,
                   on_record=lambda r: redone.append(r["run_id"]))
    assert redone == [victim.stem] and (out / "runs.csv").read_bytes() == complete


@pytest.mark.parametrize("damage", [
    lambda r: r["metrics"].pop("converged"),
    lambda r: r["metrics"].update(converged="yes"),
    lambda r: r["metrics"].update(bottleneck_rssi_mean="51.0"),
    lambda r: r["metrics"].update(seed=99),
    lambda r: r.update(series=None),
    lambda r: r["series"].update(time_s=[0.0]),
    lambda r: r.update(launch_times_s="soon"),
    lambda r: r.update(run_id="other"),
])
def test_run_files_of_the_wrong_shape_are_redone(damage, tiny_file, tmp_path, capsys):
    out = tmp_path / "ev"
    assert main(eval_args(tiny_file, out, "uchain-k")) == 0
    complete = (out / "runs.csv").read_bytes()
    victim = sorted((out / RUNS_DIR).glob("*.json"))[-1]
    record = json.loads(victim.read_text())
    damage(record)
    victim.write_text(json.dumps(record))
    assert main(eval_args(tiny_file, out, "uchain-k")) == 0
    capsys.readouterr()
    assert (out / "runs.csv").read_bytes() == complete
    assert json.loads(victim.read_text())["metrics"]["converged"] in (True, False)


def _children(pid: int) -> list[int]:
    """Processes whose parent is ``pid`` (from /proc)."""
    out = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(entry.name))
    return out


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads processes from /proc")
def test_workers_exit_when_the_evaluation_is_killed(tiny_file, tmp_path):
    out = tmp_path / "ev"
    cmd = [sys.executable, "-m", "uchain_marl.cli",
           *eval_args(tiny_file, out, "uchain-k,uchain-t0", replicates=400, workers=2)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    workers: list[int] = []
    try:
        deadline = time.monotonic() + WAIT_S
        while time.monotonic() < deadline and proc.poll() is None:
            workers = _children(proc.pid)
            # both workers started and one chunk done: the pool is up and busy
            if len(workers) >= 2 and (out / RUNS_DIR).exists() and any((out / RUNS_DIR).iterdir()):
                break
            time.sleep(POLL_S)
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    assert len(workers) >= 2 and not (out / "runs.csv").exists(), "killed too late to test"
    deadline = time.monotonic() + WAIT_S
    while time.monotonic() < deadline and any(_alive(pid) for pid in workers):
        time.sleep(POLL_S)
    left = [pid for pid in workers if _alive(pid)]
    for pid in left:
        os.kill(pid, signal.SIGKILL)
    assert not left, "workers outlived their parent"


def test_outputs_get_the_usual_file_mode(tiny_file, tmp_path, capsys):
    old = os.umask(0o022)
    try:
        out = tmp_path / "ev"
        assert main(eval_args(tiny_file, out, "uchain-k")) == 0
    finally:
        os.umask(old)
    capsys.readouterr()
    files = [out / "runs.csv", out / "summary.json", out / "summary.md", out / "config.json",
             *(out / RUNS_DIR).glob("*.json")]
    assert {f.stat().st_mode & 0o777 for f in files} == {0o644}
    assert not [p for p in out.rglob("*.tmp")]


def test_an_output_that_is_a_file_is_refused(tiny_file, tmp_path, capsys):
    out = tmp_path / "taken"
    out.write_text("mine")
    assert main(eval_args(tiny_file, out, "uchain-k")) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not a folder" in err[0] and out.read_text() == "mine"


def test_the_atomic_writer_leaves_the_old_file_on_error(tmp_path):
    path = write_json_atomic(tmp_path / "sub" / "x.json", {"a": 1})
    with pytest.raises(RuntimeError), open_atomic(path) as fh:
        fh.write("half")
        raise RuntimeError("interrupted")
    assert json.loads(path.read_text()) == {"a": 1}
    assert sorted(p.name for p in path.parent.iterdir()) == ["x.json"]
    with pytest.raises(ValueError, match="mode"), open_atomic(path, "a"):
        pass


def test_no_library_module_imports_the_cli():
    package = Path(__file__).resolve().parents[2] / "uchain_marl"
    offenders = []
    for path in package.rglob("*.py"):
        if path.name == "cli.py":  # the command modules themselves
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and "cli" in (node.module or "").split("."):
                offenders.append(f"{path.relative_to(package)}: from {'.' * node.level}{node.module}")
    assert offenders == []


def test_eval_batches_stay_under_the_size_that_compiles_kernels_of_its_own():
    from uchain_marl.eval.harness import MAX_BATCH
    from uchain_marl.sim.fastpath import SPECIALIZE_MIN_BATCH

    assert MAX_BATCH < SPECIALIZE_MIN_BATCH
