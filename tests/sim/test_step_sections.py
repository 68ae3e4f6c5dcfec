"""benchmarks/step_sections.py runs and reports every section of a fast-path step."""

from __future__ import annotations

import pytest

from tests.bench.scripts import load_benchmark


def _load():
    return load_benchmark("step_sections")


def test_step_sections_prints_each_section(capsys):
    assert _load().main(["--scenario", "paper-a", "--batch", "3", "--steps", "520"]) == 0
    out = capsys.readouterr().out
    assert "paper-a, centerline, 3 envs, 5 slots, 1 thread, kernels slot count read from the arrays" in out
    assert "(state checked against FastPath.step)" in out
    rows = {line.split()[0]: line.split() for line in out.splitlines()[1:]}
    assert set(rows) == {"advance", "log10", "normals", "radio", "observations", "total"}
    assert all(float(row[2]) > 0 and float(row[4]) > 0 for row in rows.values())


def test_step_sections_refuses_too_few_steps():
    with pytest.raises(SystemExit) as exc:
        _load().main(["--steps", "100"])
    assert exc.value.code == 2


def test_step_sections_in_2d_adds_the_tof_noise_and_the_flights_parts(capsys):
    assert _load().main(["--scenario", "paper-a", "--dynamics", "2d", "--batch", "3", "--steps", "520"]) == 0
    out = capsys.readouterr().out
    assert "paper-a, 2d, 3 envs, 5 slots" in out and "(state checked against FastPath.step)" in out
    sections, parts = out.split("# the flight's parts")
    rows = {line.split()[0]: line.split() for line in sections.splitlines()[1:]}
    assert set(rows) == {"tof", "advance", "log10", "normals", "radio", "observations", "total"}
    for label in ("ray cast, 4 rays", "projection", "inside test", "heading cos+sin", "centering"):
        line = next(line for line in parts.splitlines() if line.startswith(label))
        assert float(line[len(label):].split()[0]) > 0
