"""Where U-Chain's assumptions fail on non-monotone maps: the final chains against the oracle.

Flies relay laws on the multi-wall maps (``serpentine``, ``rooms``) and, for each run,
compares the chain at the episode's end with the oracle's for the same head position and
relay count (uchain_marl/eval/oracle.py, the dynamic programme on these maps):

- ``head``, ``relays``: the head's abscissa and the flying relays', m;
- ``worst``: the chain's worst true link at the end, dB; ``oracle``: the oracle's level for
  that head and count, and ``bound``: its stated error (``dp_error_bound_db``), dB;
- ``oracle at``: the oracle's relay abscissae, m;
- per relay, base side first, its links swept along the centerline between its two
  neighbours, SWEEP_MARGIN_M clear of each (the others held at their abscissae):
  ``balances`` counts the abscissae where its back and front links read equal (U-Chain's
  equilibria; one on a monotone map), ``jump`` is the largest
  change of either link between sweep points TABLE_GRID_M apart, dB (the Eq. 12 law assumes
  at most ``lipschitz_k_db_per_m * TABLE_GRID_M``, 1 dB), and ``best`` is the abscissa
  where its worse link is lowest.

With ``--grid-check FACTOR`` it measures the oracle's error instead: on each map, for
heads every GRID_CHECK_HEAD_STEP_M and every relay count up to the pool, the grid optimum
on the oracle's table against the one on a table FACTOR times finer (at most the true
optimum's distance from it), next to the stated bound ``dp_error_bound_db``.

With ``--figure PATH`` it draws, for the first run: the map with the chain and the
oracle's, the RSSI from the base along the centerline, and the sweep of the relay with the
most balances.

    .venv/bin/python benchmarks/eval_non_monotone.py [--scenarios serpentine,rooms]
        [--laws uchain-k,ppo] [--seeds 3] [--first-seed 0] [--dynamics 2d]
        [--figure docs/research/non-monotone-profile.png] [--grid-check 4]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from uchain_marl.eval.oracle import TABLE_GRID_M, MapOracle
from uchain_marl.runner import run_episode
from uchain_marl.sim.core import FLYING
from uchain_marl.sim.scenario import load_scenario

#: the sweep keeps this far from both neighbours, m: closer, a link reads under the
#: too-close threshold (40 dB at 1 m in line of sight) and the relay is pushed away
SWEEP_MARGIN_M = 1.0
#: spacing of the heads of the grid check, m
GRID_CHECK_HEAD_STEP_M = 2.0


def relay_sweep(oracle: MapOracle, chain_m: np.ndarray, j: int) -> dict:
    """Relay ``j`` of ``chain_m`` (base first, head last) swept between its neighbours."""
    low, high = sorted((chain_m[j - 1], chain_m[j + 1]))
    s = np.arange(low + SWEEP_MARGIN_M, max(high - SWEEP_MARGIN_M, low + SWEEP_MARGIN_M) + TABLE_GRID_M,
                  TABLE_GRID_M)
    back = oracle.link_db(np.full_like(s, chain_m[j - 1]), s)
    front = oracle.link_db(s, np.full_like(s, chain_m[j + 1]))
    sign = np.sign(front - back)
    jumps = np.abs(np.diff(np.stack([back, front]), axis=1))
    return {"s": s, "back": back, "front": front,
            "balances": int(np.count_nonzero(sign[1:] != sign[:-1])),
            "jump": float(jumps.max(initial=0.0)), "best": float(s[np.argmin(np.maximum(back, front))])}


def final_chain(scenario_name: str, law: str, seed: int, dynamics: str | None) -> dict:
    """The chain at the end of one run, and the oracle's for the same head and count."""
    scenario = load_scenario(scenario_name)
    trace = run_episode(scenario, law, seed=seed, dynamics=dynamics)
    oracle = MapOracle(scenario.tunnel, scenario.radio)
    flying = trace["status"][-1] == FLYING
    head = float(trace["position_m"][-1, 0])
    # chain order from the base: the flying slots, last relay first
    relays = trace["position_m"][-1, 1:-1][flying][::-1]
    level, positions = oracle.solve(head, len(relays))
    chain = np.concatenate([[0.0], relays, [head]])
    sweeps = [relay_sweep(oracle, chain, j) for j in range(1, len(chain) - 1)]
    return {"scenario": scenario, "trace": trace, "oracle": oracle, "head": head, "relays": relays,
            "worst": float(np.nanmax(trace["link_true_db"][-1])), "level": float(level[0]),
            "bound": oracle.dp_error_bound_db(float(level[0])),
            "oracle_at": positions[0][np.isfinite(positions[0])], "sweeps": sweeps}


def grid_check(name: str, factor: int) -> str:
    """One row: the grid optimum's excess over a finer grid's (median, largest), the stated
    bound's median, and how many problems exceed their bound."""
    scenario = load_scenario(name)
    coarse = MapOracle(scenario.tunnel, scenario.radio)
    fine = MapOracle(scenario.tunnel, scenario.radio, table_grid_m=TABLE_GRID_M / factor)
    heads = np.arange(GRID_CHECK_HEAD_STEP_M, scenario.tunnel.length_m, GRID_CHECK_HEAD_STEP_M)
    excess, bounds = [], []
    for n in range(1, scenario.relays + 1):
        level, _ = coarse.solve_dp(heads, n)
        finer, _ = fine.solve_dp(heads, n)
        excess.extend(level - finer)
        bounds.extend(coarse.dp_error_bound_db(v) for v in finer)
    excess, bounds = np.asarray(excess), np.asarray(bounds)
    return (f"| {name} | {len(excess)} | {TABLE_GRID_M:g} | {TABLE_GRID_M / factor:g} "
            f"| {np.median(excess):.3f} | {excess.max():.3f} | {np.median(bounds):.3f} "
            f"| {int(np.sum(excess > bounds + 1e-9))} |")


def draw(run: dict, path: Path) -> None:
    from uchain_marl.plots import _pyplot, draw_map

    plt = _pyplot()
    scenario, oracle, trace = run["scenario"], run["oracle"], run["trace"]
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.5), constrained_layout=True)
    xy = trace["xy_m"][-1]
    members = np.concatenate([[True], trace["status"][-1] == FLYING, [True]])
    draw_map(axes[0], scenario.tunnel, xy, trace["link_true_db"][-1], members,
             lost_db=scenario.radio.rssi_lost_db)
    chain = np.concatenate([[0.0], run["oracle_at"], [run["head"]]])
    points, _ = oracle.batch.point_at(chain[None])
    axes[0].plot(*points[0].T, "o--", color="#7d3c98", ms=5, lw=1, label="oracle chain")
    axes[0].legend(loc="upper right", fontsize=7)
    axes[0].set_title(f"{scenario.name}: the chain at {trace['time_s'][-1]:.0f} s and the oracle's")
    s = np.arange(TABLE_GRID_M, scenario.tunnel.length_m, TABLE_GRID_M)
    axes[1].plot(s, oracle.link_db(np.zeros_like(s), s), color="#333")
    axes[1].axhline(scenario.radio.rssi_takeoff_db, color="#999", ls=":", lw=1)
    axes[1].set_xlabel("abscissa of the far end along the centerline (m)")
    axes[1].set_ylabel("RSSI from the base (dB)")
    axes[1].set_title("the link from the base along the path")
    j = int(np.argmax([sw["balances"] for sw in run["sweeps"]]))
    sweep = run["sweeps"][j]
    axes[2].plot(sweep["s"], sweep["back"], label="back link")
    axes[2].plot(sweep["s"], sweep["front"], label="front link")
    axes[2].axvline(run["relays"][j], color="#1f4e9c", ls="--", lw=1, label="where it flies")
    axes[2].axvline(sweep["best"], color="#7d3c98", ls=":", lw=1.5, label="best, neighbours held")
    axes[2].set_xlabel(f"abscissa of relay {j + 1} from the base (m)")
    axes[2].set_ylabel("true RSSI (dB)")
    axes[2].set_title(f"relay {j + 1} swept between its neighbours: {sweep['balances']} balances")
    axes[2].legend(fontsize=7)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", default="serpentine,rooms")
    parser.add_argument("--laws", default="uchain-k,ppo")
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--first-seed", type=int, default=0)
    parser.add_argument("--dynamics", choices=("2d", "centerline"), default=None)
    parser.add_argument("--figure", type=Path, default=None)
    parser.add_argument("--grid-check", type=int, default=0, metavar="FACTOR")
    args = parser.parse_args(argv)
    if args.grid_check:
        print("| map | problems | grid m | finer grid m | excess median dB | excess max dB "
              "| bound median dB | over the bound |")
        print("|---|---|---|---|---|---|---|---|")
        for name in args.scenarios.split(","):
            print(grid_check(name, args.grid_check))
        return 0
    print("| map | law | seed | head m | relays m | worst dB | oracle dB | bound dB | oracle at m "
          "| balances | jump dB | best m |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    first = None
    for name in args.scenarios.split(","):
        for law in args.laws.split(","):
            for seed in range(args.first_seed, args.first_seed + args.seeds):
                run = final_chain(name, law, seed, args.dynamics)
                first = first or run

                def fmt(values, digits=1):
                    return ", ".join(f"{v:.{digits}f}" for v in values)

                print(f"| {name} | {law} | {seed} | {run['head']:.1f} | {fmt(run['relays'])} "
                      f"| {run['worst']:.1f} | {run['level']:.1f} | {run['bound']:.2f} "
                      f"| {fmt(run['oracle_at'])} | {fmt([sw['balances'] for sw in run['sweeps']], 0)} "
                      f"| {fmt([sw['jump'] for sw in run['sweeps']])} "
                      f"| {fmt([sw['best'] for sw in run['sweeps']])} |")
    if args.figure and first is not None:
        draw(first, args.figure)
        print(f"wrote {args.figure}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
