"""Why do chains on paper-a/b/c rarely meet "spread under 3 dB"? (docs/research/convergence.md)

Flies uchain-k on the static maps under variants of the metric (the moving
average window of the spread), the tuning (Lipschitz k, Kalman Q/R/A) and the
model (alpha per metre of rock, 2-D vs centerline dynamics), and prints per
variant: convergence percentage and median time for several windows, the
relays' position std over the last 60 s (independent of any convergence
rule), the settled bottleneck gap to the oracle, and the fraction of the last
60 s with the instantaneous spread under 3 dB.

    .venv/bin/python benchmarks/eval_convergence_study.py [--seeds 10] [--workers 2]
"""

from __future__ import annotations

import argparse
import json
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context

import numpy as np

TAIL_S = 60.0
WINDOWS_S = (0.0, 1.0, 2.0, 5.0)
VARIANTS = {
    "preset": {},
    "k=40": {"radio": {"lipschitz_k_db_per_m": 40.0}},
    "k=80": {"radio": {"lipschitz_k_db_per_m": 80.0}},
    "Q=0.05": {"radio": {"kalman_q_db2": 0.05}},
    "rock=0.25": {"radio": {"alpha_per_rock_m": 0.25}},
    "walls": {"radio": {"shadowing": "walls"}},
    "centerline": {"dynamics": "centerline"},
}

def one(job: tuple[str, str, dict, int]) -> dict:
    from uchain_marl.eval.metrics import compute_metrics, link_spread_db
    from uchain_marl.runner import run_episode
    from uchain_marl.sim.scenario import load_scenario

    variant, scenario, change, seed = job
    scn = load_scenario(scenario)
    if "radio" in change:
        scn = scn.with_overrides(radio=change["radio"])
    trace = run_episode(scn, "uchain-k", seed=seed, dynamics=change.get("dynamics"))
    t = trace["time_s"]
    tail = t >= t[-1] - TAIL_S
    spread = link_spread_db(trace["link_true_db"])
    row = {"variant": variant, "scenario": scenario, "seed": seed,
           "tail_std_m": float(np.mean(np.std(trace["position_m"][tail, 1:-1], axis=0))),
           "tail_under_3db": float(np.mean(spread[tail] < 3.0))}
    for w in WINDOWS_S:
        m = compute_metrics(trace, oracle=not w, window_s=w)
        row[f"conv_{w:g}s"] = m["convergence_time_s"]
        if not w:
            row["settled_gap_db"] = m["settled_bottleneck_gap_db"]
    return row


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--scenarios", default="paper-a,paper-b,paper-c")
    args = ap.parse_args()
    jobs = [(v, s, VARIANTS[v], seed) for v in args.variants.split(",")
            for s in args.scenarios.split(",") for seed in range(args.seeds)]
    with ProcessPoolExecutor(args.workers, mp_context=get_context("spawn")) as pool:
        rows = list(pool.map(one, jobs))
    print(f"{'variant':12s} {'map':8s} " + " ".join(f"conv%{w:g}s/med" for w in WINDOWS_S)
          + "  tail_std_m  under3dB  settled_gap_db")
    for v in args.variants.split(","):
        for s in args.scenarios.split(","):
            sel = [r for r in rows if r["variant"] == v and r["scenario"] == s]
            cells = []
            for w in WINDOWS_S:
                times = [r[f"conv_{w:g}s"] for r in sel if r[f"conv_{w:g}s"] is not None]
                med = f"{np.median(times):5.1f}" if times else "  -  "
                cells.append(f"{100 * len(times) / len(sel):4.0f}/{med}")
            print(f"{v:12s} {s:8s} " + "  ".join(cells)
                  + f"  {np.mean([r['tail_std_m'] for r in sel]):8.3f}"
                  + f"  {np.mean([r['tail_under_3db'] for r in sel]):8.2f}"
                  + f"  {np.mean([r['settled_gap_db'] for r in sel]):8.2f}")
    print(json.dumps({"seeds": args.seeds}))


if __name__ == "__main__":
    main()
