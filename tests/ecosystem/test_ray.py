"""Ray: `uchain eval --ray` gives byte-identical results, failures name the task, `uchain sweep --ray`
trains every grid point; one local Ray (loopback only) for the whole module."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

ray = pytest.importorskip("ray", reason="ray is not installed (pip install -e '.[ray]')")

from uchain_marl.cli import main  # noqa: E402
from uchain_marl.eval.ray_exec import RayTaskFailed, init_local, ray_map  # noqa: E402

from ..eval.test_harness import POLICIES, TINY  # noqa: E402
from ..train.test_train import TINY as TINY_TRAINING  # noqa: E402


@pytest.fixture(scope="module")
def local_ray():
    """One local Ray (loopback only) for the module; ray_map uses it and leaves it running."""
    init_local(num_cpus=2)
    yield ray
    ray.shutdown()


def _eval(scenario: Path, out: Path, *extra: str) -> int:
    return main(["eval", "--scenarios", str(scenario), "--policies", POLICIES, "--replicates", "2",
                 "--workers", "1", "--out", str(out), "--no-progress", "--no-figures", *extra])


def test_ray_evaluation_is_byte_identical_to_a_local_one(local_ray, tmp_path):
    scenario = tmp_path / "tiny.json"
    scenario.write_text(json.dumps(TINY))
    assert _eval(scenario, tmp_path / "local") == 0
    assert _eval(scenario, tmp_path / "ray", "--ray") == 0
    assert local_ray.is_initialized()  # the module's instance served the runs
    local, remote = tmp_path / "local", tmp_path / "ray"
    assert (remote / "runs.csv").read_bytes() == (local / "runs.csv").read_bytes()
    runs = sorted(p.name for p in (local / "runs").iterdir())
    assert len(runs) == 4 and runs == sorted(p.name for p in (remote / "runs").iterdir())
    for name in runs:
        assert (remote / "runs" / name).read_bytes() == (local / "runs" / name).read_bytes()


def test_ray_map_yields_every_result_and_names_a_failed_task(local_ray):
    def _fails_on_two(x: int) -> int:  # local: shipped by value, the workers import nothing
        if x == 2:
            raise ValueError("two is not allowed")
        return x * 10

    assert sorted(ray_map(_fails_on_two, [0, 1, 3], "local")) == [0, 10, 30]
    with pytest.raises(RayTaskFailed, match="task 2 failed: ValueError: two is not allowed"):
        list(ray_map(_fails_on_two, [0, 1, 2], "local", label=lambda x: f"task {x}"))


def test_sweep_trains_every_grid_point_as_ray_tasks(local_ray, tmp_path):
    base = tmp_path / "base.json"
    base.write_text(json.dumps(dict(TINY_TRAINING, groups=[dict(TINY_TRAINING["groups"][0], n_envs=4)])))
    out = tmp_path / "sweep"
    assert main(["sweep", "--config", str(base), "--set", "ppo.learning_rate=1e-4,3e-4", "--timesteps", "1",
                 "--ray", "--out", str(out)]) == 0
    trials = json.loads((out / "sweep.json").read_text())["trials"]
    assert [t["settings"] for t in trials] == [{"ppo.learning_rate": 1e-4}, {"ppo.learning_rate": 3e-4}]
    for i, trial in enumerate(trials):
        folder = out / f"trial_{i:03d}"
        assert json.loads((folder / "config.json").read_text())["ppo"]["learning_rate"] == trial["settings"][
            "ppo.learning_rate"]
        summary = json.loads((folder / "summary.json").read_text())
        assert trial["timesteps"] == summary["timesteps"] == summary["rollout_timesteps"]  # one rollout
        assert (folder / "final" / "policy.json").exists()


def test_sweep_refuses_an_unknown_key_before_training(tmp_path, capsys):
    out = tmp_path / "sweep"
    assert main(["sweep", "--set", "ppo.learnig_rate=1e-4", "--out", str(out)]) == 2
    assert "learnig_rate" in capsys.readouterr().err and not out.exists()
