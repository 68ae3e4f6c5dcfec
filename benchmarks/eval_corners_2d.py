"""Why the 2-D gap grows at turns: the chain's gap split into what its abscissae cost and
what its drones' places off the centerline cost, on a map of turns.

For every law, dynamics and seed (validation seeds, from 1e9), from the episode's trace:

- ``gap``: the harness's ``bottleneck_gap_db`` (the flown chain against the oracle, which
  places the relays on the centerline);
- ``place``: the same chain's abscissae with every drone put on the centerline (its
  centred twin), against the oracle: what the positioning law costs;
- ``lateral``: the flown chain's bottleneck minus its centred twin's: what the drones'
  places off the centerline cost (the part the oracle assumes away); ``gap = place +
  lateral``;
- ``conv`` / ``conv c``: converged by the harness's rule on the true links, and by the same
  rule on the centred twin's links;
- ``std s``: the abscissa std over the last 40 % of the episode, averaged over the relays;
  ``std xy``: the same relays' std in the plane; ``lat sd``: their offset from the
  centerline's std; ``jumps``: steps, per relay and minute, whose abscissa moves more than
  a drone can fly in a step (the projection on the nearest leg jumping across a turn's
  bisector); ``link sd``: the true links' std over the same window, averaged over the links.

Then, on the same map:

- ``radio``: at the oracle's placement, each relay's worse link with the relay moved
  ``LATERAL_PROBE_M`` to either side of the centerline, and moved as far along it;
- ``servo``: a chain whose relays know their true abscissa and are driven to the oracle's
  placement, flown in both dynamics: what a chain at the optimum reaches once it flies,
  over the last 40 % of the episode.

    .venv/bin/python benchmarks/eval_corners_2d.py [--scenario benchmarks/scenarios/four-turns.json]
        [--laws uchain-k,ppo] [--seeds 10] [--first-seed 1000000000]
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from uchain_marl.eval.metrics import centred_links_db, compute_metrics, settled_index
from uchain_marl.eval.oracle import oracle_for, trace_oracle
from uchain_marl.rollout import rollout
from uchain_marl.sim.common import FLYING
from uchain_marl.sim.core import ChainSim
from uchain_marl.sim.scenario import load_scenario
from uchain_marl.trace import Trace

#: the share of the episode, at its end, over which the late means are taken
LATE_SHARE = 0.4
#: how far the radio probe moves a relay off the centerline and along it, m
LATERAL_PROBE_M = (0.1, 0.2)
#: a step's abscissa change past this many top-speed steps counts as a jump
JUMP_FACTOR = 2.0
#: the servo's gain: commanded speed per metre from its target, 1/s
SERVO_GAIN_PER_S = 1.0
DEFAULT_SCENARIO = str(Path(__file__).resolve().parent / "scenarios" / "four-turns.json")
SECONDS_PER_MINUTE = 60.0


def centred_twin(trace: Trace) -> Trace:
    """The trace with every link read between the drones' abscissae on the centerline."""
    links = centred_links_db(trace, trace_oracle(trace))
    return replace(trace, arrays={**trace.arrays, "link_true_db": links})


def late_motion(trace: Trace) -> dict:
    """Std of the abscissa, in the plane and off the centerline, and abscissa jumps, over the
    late window, averaged over the relays flying through it."""
    t = trace["time_s"]
    late = t >= t[-1] * (1.0 - LATE_SHARE)
    flying = np.all(trace["status"][late] == FLYING, axis=0)
    s = trace["position_m"][late][:, 1:-1][:, flying]
    xy = trace["xy_m"][late][:, 1:-1][:, flying]
    oracle = trace_oracle(trace)
    _, lateral, _ = oracle.batch.project(xy.reshape(1, -1, 2))
    lateral = lateral.reshape(s.shape)
    dt = float(np.median(np.diff(t)))
    step_m = JUMP_FACTOR * oracle.params.max_speed_mps * dt
    minutes = (t[late][-1] - t[late][0]) / SECONDS_PER_MINUTE
    return {"std_s": float(np.mean(s.std(axis=0))),
            "std_xy": float(np.mean(np.sqrt(xy.var(axis=0).sum(-1)))),
            "lat_sd": float(np.mean(lateral.std(axis=0))),
            "jumps": float(np.mean(np.sum(np.abs(np.diff(s, axis=0)) > step_m, axis=0)) / minutes),
            "link_sd": float(np.nanmean(np.nanstd(trace["link_true_db"][late], axis=0)))}


def run_rows(scenario: str, law: str, seeds: list[int], dynamics: str) -> list[dict]:
    """One row per seed: the gap's split, the two convergences and the late motion."""
    rows = []
    for trace in rollout(scenario, law, seeds, dynamics=dynamics).traces:
        metrics = compute_metrics(trace)
        rows.append({"law": law, "dynamics": dynamics, "seed": trace.meta["seed"],
                     "gap": metrics["bottleneck_gap_db"], "place": metrics["placement_gap_db"],
                     "lateral": metrics["bottleneck_gap_db"] - metrics["placement_gap_db"],
                     "conv": metrics["converged"], "conv_c": settled_index(centred_twin(trace)) is not None,
                     **late_motion(trace)})
    return rows


def radio_probe(scenario: str) -> list[dict]:
    """Each relay's worse link at the oracle's placement, moved off and along the centerline."""
    scn = load_scenario(scenario)
    head_m = scn.head.initial_position_m()
    oracle = oracle_for(scn.tunnel, scn.radio)
    level, placement = oracle.solve(head_m, scn.relays)
    chain = np.concatenate([[0.0], placement[0], [head_m]])
    xy, heading = oracle.batch.point_at(chain[None])
    normal = np.stack([-np.sin(heading[0]), np.cos(heading[0])], -1)
    rows = []
    for j in range(1, len(chain) - 1):
        def worse(point: np.ndarray, j: int = j) -> float:
            ends = np.stack([xy[0, j - 1], xy[0, j + 1]])
            return float(oracle.radio.true_rssi(np.repeat(point[None, None], 2, 1), ends[None])[0].max())

        row = {"s": chain[j], "level": worse(xy[0, j])}
        for probe in LATERAL_PROBE_M:
            row[f"off {probe:g}"] = max(worse(xy[0, j] + side * probe * normal[j]) for side in (-1, 1))
            along, _ = oracle.batch.point_at(np.array([[chain[j] - probe, chain[j] + probe]]))
            row[f"along {probe:g}"] = max(worse(along[0, k]) for k in range(2))
        rows.append(row)
    print(f"# oracle level {level[0]:.2f} dB at the placement {np.round(placement[0], 2).tolist()} m")
    return rows


def servo_rows(scenario: str, seeds: list[int], dynamics: str) -> list[dict]:
    """Relays driven by their true abscissa to the oracle's placement: the late gap, its
    lateral part and the late motion, one row per seed."""
    scn = load_scenario(scenario)
    oracle = oracle_for(scn.tunnel, scn.radio)
    level, placement = oracle.solve(scn.head.initial_position_m(), scn.relays)
    target = placement[0][::-1]  # slot order: the relay nearest the head first
    rows = []
    for seed in seeds:
        sim = ChainSim(scn, 1, dynamics=dynamics)
        sim.reset(seed)
        flown, centred = [], []
        for _ in range(scn.n_steps):
            speed = SERVO_GAIN_PER_S * (target - sim.s[0, 1:-1])
            step = sim.step(np.clip(speed / scn.radio.max_speed_mps, -1.0, 1.0)[None])
            chain = np.sort(sim.s[0, 1:-1][sim.status[0] == FLYING])
            flown.append(float(step.bottleneck_db[0]))
            centred.append(float(oracle.chain_bottleneck_db(sim.s[0, :1], chain[None])[0]))
        late = slice(int(len(flown) * (1.0 - LATE_SHARE)), None)
        rows.append({"dynamics": dynamics, "seed": seed, "gap": float(np.mean(flown[late]) - level[0]),
                     "place": float(np.mean(centred[late]) - level[0]),
                     "lateral": float(np.mean(np.subtract(flown, centred)[late]))})
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default=DEFAULT_SCENARIO)
    parser.add_argument("--laws", default="uchain-k,ppo")
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--first-seed", type=int, default=1_000_000_000)
    parser.add_argument("--dynamics", default="2d,centerline")
    parser.add_argument("--no-servo", action="store_true", help="skip the servo flights")
    args = parser.parse_args(argv)
    if args.seeds < 1:
        parser.error("--seeds must be >= 1")
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    laws = [law for law in args.laws.split(",") if law]
    dynamics = [d for d in args.dynamics.split(",") if d]
    try:
        print(f"# {args.scenario}, seeds {seeds[0]}..{seeds[-1]}; motion over the last {LATE_SHARE:.0%}")
        print(f"{'law':10s} {'dyn':10s} {'gap':>6s} {'place':>6s} {'lateral':>7s} {'conv':>5s} "
              f"{'conv c':>6s} {'std s':>6s} {'std xy':>6s} {'lat sd':>6s} {'jumps':>6s} {'link sd':>7s}")
        for law in laws:
            for dyn in dynamics:
                rows = run_rows(args.scenario, law, seeds, dyn)
                for r in rows:
                    print(f"{law:10s} {dyn:10s} {r['gap']:6.2f} {r['place']:6.2f} {r['lateral']:+7.2f} "
                          f"{int(r['conv']):5d} {int(r['conv_c']):6d} {r['std_s']:6.3f} {r['std_xy']:6.3f} "
                          f"{r['lat_sd']:6.3f} {r['jumps']:6.1f} {r['link_sd']:7.2f}")
                mean = {k: np.mean([r[k] for r in rows]) for k in rows[0]
                        if k not in ("law", "dynamics", "seed")}
                print(f"{law:10s} {dyn:10s} {mean['gap']:6.2f} {mean['place']:6.2f} {mean['lateral']:+7.2f} "
                      f"{mean['conv']:5.0%} {mean['conv_c']:6.0%} {mean['std_s']:6.3f} {mean['std_xy']:6.3f} "
                      f"{mean['lat_sd']:6.3f} {mean['jumps']:6.1f} {mean['link_sd']:7.2f}  mean")
        print("# radio: each relay's worse link (dB) at the oracle's placement, moved off / along")
        for r in radio_probe(args.scenario):
            print("  " + "  ".join(f"{k} {v:.2f}" for k, v in r.items()))
        if not args.no_servo:
            print("# servo to the oracle's placement: late gap = place + lateral (dB)")
            for dyn in dynamics:
                rows = servo_rows(args.scenario, seeds, dyn)
                print(f"  {dyn:10s} gap {np.mean([r['gap'] for r in rows]):.2f} "
                      f"(seeds {min(r['gap'] for r in rows):.2f}..{max(r['gap'] for r in rows):.2f})  "
                      f"place {np.mean([r['place'] for r in rows]):.2f}  "
                      f"lateral {np.mean([r['lateral'] for r in rows]):+.2f}")
    except (ValueError, KeyError, OSError) as exc:
        print(f"eval_corners_2d: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
