"""`uchain eval --ray`: the same runs as Ray tasks give byte-identical results; failures name the run."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

ray = pytest.importorskip("ray", reason="ray is not installed (pip install -e '.[ray]')")

from uchain_marl.cli import main  # noqa: E402
from uchain_marl.eval.ray_exec import RayTaskFailed, init_local, ray_map  # noqa: E402

from ..eval.test_harness import POLICIES, TINY  # noqa: E402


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


def _fails_on_two(x: int) -> int:
    if x == 2:
        raise ValueError("two is not allowed")
    return x * 10


def test_ray_map_yields_every_result_and_names_a_failed_task(local_ray):
    assert sorted(ray_map(_fails_on_two, [0, 1, 3], "local")) == [0, 10, 30]
    with pytest.raises(RayTaskFailed, match="task 2 failed: ValueError: two is not allowed"):
        list(ray_map(_fails_on_two, [0, 1, 2], "local", label=lambda x: f"task {x}"))
