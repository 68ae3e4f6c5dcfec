"""benchmarks/eval_corner_drift.py: a relay at a turn of paper-b holds still in 2-D, and nothing
moves sideways in centerline flight."""

from __future__ import annotations

from tests.bench.scripts import load_benchmark


def _rows(capsys, *args):
    assert load_benchmark("eval_corner_drift").main(["--laws", "uchain-k", "--seeds", "1", *args]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[1].split()[:3] == ["law", "seed", "slot"]
    return {int(line.split()[2]): [float(x) for x in line.split()[3:]] for line in lines[2:]}


def test_the_relay_past_the_first_turn_holds_still_in_2d(capsys):
    rows = _rows(capsys)  # paper-b, 2-D, seed 1e9: four relays flying
    assert sorted(rows) == [1, 2, 3, 4]
    s, vx, along, drift, vy_sd, _, imbalance, _, switches = rows[3]
    assert 8.0 < s < 10.0  # just past the turn at s = 8 m
    # one valid wall keeps its distance (no pull in to D): no lateral limit cycle, no drift,
    # so no command holding it off balance against one
    assert abs(drift) < 1e-3 and vy_sd < 0.05 and switches < 0.05
    assert abs(vx) < 0.005 and abs(imbalance) < 0.3
    assert abs(along - (vx + drift)) < 0.005  # along = vx cos(offset) + drift, the cos near 1
    straight = rows[2]  # the relay on the straight leg: no drift, both walls, one mode
    assert abs(straight[3]) < 1e-3 and straight[4] < 0.05 and straight[7] == 1.0 and straight[8] == 0.0


def test_no_drift_in_centerline_flight(capsys):
    rows = _rows(capsys, "--dynamics", "centerline")
    assert rows and all(abs(r[3]) < 1e-9 and r[4] == 0.0 for r in rows.values())


def test_an_unknown_law_is_refused(capsys):
    assert load_benchmark("eval_corner_drift").main(["--laws", "nope", "--seeds", "1"]) == 2
    assert "unknown law 'nope'" in capsys.readouterr().err
