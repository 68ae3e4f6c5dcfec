"""The benchmarks find their peers: MPE2's simple_spread under the name its release uses."""

from __future__ import annotations

import importlib.util
import sys

import pytest

from tests.bench.scripts import load_benchmark


def _load():
    return load_benchmark("bench_throughput")


def test_mpe2_spread_is_found_when_installed():
    spread = _load().mpe2_simple_spread()
    if importlib.util.find_spec("mpe2") is None:
        assert spread is None
        pytest.skip("mpe2 is not installed (the bench extra)")
    # mpe2 1.2 renamed simple_spread_v3 to _v4: a silent None here hid the MPE2 column
    assert spread is not None and spread.__name__ in ("mpe2.simple_spread_v3", "mpe2.simple_spread_v4")
    env = spread.parallel_env(N=3, continuous_actions=True)
    env.reset(seed=0)
    assert len(env.agents) == 3


def test_mpe2_spread_is_none_without_mpe2(monkeypatch):
    monkeypatch.setitem(sys.modules, "mpe2", None)  # import mpe2 raises ImportError
    assert _load().mpe2_simple_spread() is None


def test_throughput_refuses_unknown_dynamics_and_backends():
    for args in (["--dynamics", "3d"], ["--backends", "cupy"]):
        with pytest.raises(SystemExit) as exc:
            _load().main(args)
        assert exc.value.code == 2
