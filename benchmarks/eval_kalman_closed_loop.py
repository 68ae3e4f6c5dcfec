"""Closed-loop check of the Kalman tuning (docs/research/kalman.md).

``uchain tune-kalman`` ranks filters open loop (replayed on recorded inputs).
This flies uchain-k with the tuned preset and with the hand-set values
(A 1.5 dB/m, Q 0.1, P0 0.1) on the same seeds and prints the paired
differences (hand-set - tuned) of the metrics that the filter drives.

    .venv/bin/python benchmarks/eval_kalman_closed_loop.py [--replicates 10] [--workers 2]
        [--scenarios paper-explore,paper-b] [--out out/kalman-closed-loop]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from uchain_marl.eval.harness import EvalConfig, run_evaluation
from uchain_marl.eval.report import describe
from uchain_marl.sim.scenario import load_scenario

HAND_SET = {"kalman_a_db_per_m": 1.5, "kalman_q_db2": 0.1, "kalman_p0_db2": 0.1}
KEYS = ("convergence_time_s", "position_std_m", "direction_reversals_per_min",
        "bottleneck_gap_db", "settled_bottleneck_gap_db", "unneeded_takeoffs", "relays_launched")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--replicates", type=int, default=10)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--scenarios", default="paper-explore,paper-b")
    ap.add_argument("--out", default="out/kalman-closed-loop")
    args = ap.parse_args()
    out = Path(args.out)
    files = []
    for name in args.scenarios.split(","):
        for label, radio in (("tuned", {}), ("hand-set", HAND_SET)):
            raw = dict(load_scenario(name).raw)
            raw["name"] = f"{name}-{label}"
            raw["radio"] = {"preset": "paper", **radio}
            path = out / "scenarios" / f"{name}-{label}.json"
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(json.dumps(raw))
            files.append(str(path))
    run_evaluation(EvalConfig(tuple(files), ("uchain-k",), args.replicates), out / "eval",
                   workers=args.workers, figures=False)
    runs = [json.loads(p.read_text())["metrics"] for p in sorted((out / "eval" / "runs").glob("*.json"))]
    for name in args.scenarios.split(","):
        tuned = {m["seed"]: m for m in runs if m["scenario"] == f"{name}-tuned"}
        hand_set = {m["seed"]: m for m in runs if m["scenario"] == f"{name}-hand-set"}
        print(f"{name}: hand-set - tuned, paired over seeds (mean ± 95 % CI, n)")
        for key in KEYS:
            diffs = [hand_set[s][key] - tuned[s][key] for s in tuned
                     if s in hand_set and hand_set[s][key] is not None and tuned[s][key] is not None]
            d = describe(diffs)
            mean_t = np.mean([m[key] for m in tuned.values() if m[key] is not None] or [np.nan])
            ci = f" ± {d['ci95']:.3f}" if d["ci95"] is not None else ""
            mean = f"{d['mean']:+.3f}" if d["mean"] is not None else "-"
            print(f"  {key:30s} tuned mean {mean_t:8.3f}   hand-set - tuned {mean}{ci} (n={d['n']})")
        conv = [sum(m["converged"] for m in group.values()) for group in (tuned, hand_set)]
        print(f"  converged runs: tuned {conv[0]}/{len(tuned)}, hand-set {conv[1]}/{len(hand_set)}")


if __name__ == "__main__":
    main()
