"""benchmarks/eval_corners_2d.py: the gap's split, which has no lateral part in centerline flight."""

from __future__ import annotations

import pytest

from tests.bench.scripts import load_benchmark


def test_centerline_flight_has_no_lateral_part(capsys):
    args = ["--seeds", "1", "--laws", "uchain-k", "--dynamics", "centerline", "--no-servo"]
    assert load_benchmark("eval_corners_2d").main(args) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[1].split()[:5] == ["law", "dyn", "gap", "place", "lateral"]
    gap, place, lateral = (float(x) for x in lines[2].split()[2:5])
    assert gap > 0 and place == gap and lateral == 0.0
    assert float(lines[2].split()[9]) == 0.0  # no offset from the centerline
    # the radio probe: off the centerline and along it, never better than the optimum
    probes = [line.split() for line in lines if line.startswith("  s ")]
    assert len(probes) == 4
    for row in probes:
        level = float(row[3])
        assert all(float(v) >= level - 0.01 for v in row[6::3])  # printed to 0.01 dB


def test_a_missing_scenario_is_one_line_and_exit_2(capsys, tmp_path):
    missing = str(tmp_path / "none.json")
    assert load_benchmark("eval_corners_2d").main(["--scenario", missing, "--seeds", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("eval_corners_2d:")


def test_no_seeds_is_refused():
    with pytest.raises(SystemExit) as exc:
        load_benchmark("eval_corners_2d").main(["--seeds", "0"])
    assert exc.value.code == 2
