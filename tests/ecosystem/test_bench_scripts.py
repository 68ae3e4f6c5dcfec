"""The ecosystem benchmarks run end to end on tiny budgets (their figures come from full runs)."""

from __future__ import annotations

import sys

import pytest

pytest.importorskip("torchrl", reason="torchrl is not installed (pip install -e '.[test]')")

from tests.bench.scripts import BENCHMARKS, load_benchmark  # noqa: E402


def _run(monkeypatch, capsys, name: str, *args: str) -> str:
    monkeypatch.syspath_prepend(str(BENCHMARKS))  # bench_torchrl imports bench_throughput
    monkeypatch.setattr(sys, "argv", [name, *args])
    load_benchmark(name).main()
    return capsys.readouterr().out


def test_bench_torchrl_prints_both_rates_and_their_ratio(monkeypatch, capsys):
    pytest.importorskip("vmas", reason="vmas is not installed (pip install -e '.[bench]')")
    out = _run(monkeypatch, capsys, "bench_torchrl", "--envs", "4", "--seconds", "0.05", "--rounds", "1")
    lines = {line.split()[0]: line for line in out.splitlines()[1:]}
    assert set(lines) == {"UChainTorchRLEnv", "VmasEnv", "ratio"} and lines["ratio"].endswith("x")


def test_bench_mappo_trains_evaluates_and_reports(monkeypatch, capsys):
    out = _run(monkeypatch, capsys, "bench_mappo", "--scenario", "paper-a", "--envs", "4",
               "--steps-per-batch", "4", "--minibatch", "8", "--epochs", "1", "--eval-every", "1",
               "--eval-seeds", "1", "--max-batches", "1")
    assert "target: uchain-k's mean bottleneck gap" in out
    assert "batch     1" in out
    assert out.splitlines()[-1].startswith(("reached uchain-k's gap", "not reached in"))
