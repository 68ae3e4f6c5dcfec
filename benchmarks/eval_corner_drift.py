"""Why an annealed gain costs paper-b in 2-D: the drift a relay's own centering gives it at a corner.

Flies relay laws (eval_gain_schedule_study's names: ``uchain-k``, ``anneal-3``,
``momentum-0.5+anneal-3``, ``ppo``, ...) on one map and, for each relay flying through
the last 40 % of the episode, prints:

- ``s``: its mean abscissa along the centerline, m;
- ``vx``: its mean ground speed along its own heading (body x, what the optic flow reads),
  which follows its command, m/s;
- ``along``: its mean speed along the centerline, m/s;
- ``drift``: ``-mean(vy sin(yaw - heading of the tunnel))``, the part of ``along`` that the
  lateral speed vy gives through the yaw offset (``along = mean(vx cos) + drift``, and the
  cos is near 1);
- ``vy sd`` and ``yaw sd``: the lateral speed's and the yaw offset's standard deviations;
- ``imbalance``: the mean of its front link minus its back link (true RSSI, dB);
- ``2 walls``: the share of steps its centering saw both walls valid (Eq. 20), and
  ``switches``: the share of steps whose centering mode (both walls, left, right, none; read
  from the step's last ToF readings) differs from the step before.

A relay whose ``vx`` is not near zero while ``along`` is stands where its command cancels
the drift: a proportional law holds it there at an imbalance that grows as its gain is
annealed. In centerline flight there is no lateral speed and no drift.

    .venv/bin/python benchmarks/eval_corner_drift.py [--scenario paper-b] [--laws uchain-k,anneal-3]
        [--seeds 4] [--first-seed 1000000000] [--dynamics 2d]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

#: the share of the episode, at its end, over which the means are taken
LATE_SHARE = 0.4


def relay_rows(scenario: str, law: str, seed: int, dynamics: str) -> list[dict]:
    """One dict per relay flying through the whole late window of one episode."""
    here = str(Path(__file__).resolve().parent)
    if here not in sys.path:
        sys.path.insert(0, here)  # eval_gain_schedule_study, beside this script
    from eval_gain_schedule_study import make_law

    from uchain_marl.runner import run_episode
    from uchain_marl.sim.common import FLYING, NE, NW, SE, SW
    from uchain_marl.sim.core import _side_valid

    steps: list[tuple] = []

    def record(sim, _result) -> None:  # after each step: environment 0's slots
        heading = sim.tunnels.point_at(sim.s)[1][0]  # the centerline's heading at each slot
        tof, ratio = sim.tof[0], sim.params.wall_invalid_ratio
        mode = 2 * _side_valid(tof[:, NW], tof[:, SW], ratio) + _side_valid(tof[:, NE], tof[:, SE], ratio)
        steps.append((sim.t[0], sim.status[0].copy(), sim.s[0].copy(), sim.v_body[0, :, 0].copy(),
                      sim.v_body[0, :, 1].copy(), sim.yaw[0] - heading, sim.v_along[0].copy(), mode))

    trace = run_episode(scenario, make_law(law), seed=seed, dynamics=dynamics, on_step=record)
    links = trace.arrays["link_true_db"][1:]  # the trace's first row is the state before step 1
    t, status, s, vx, vy, offset, along, mode = (np.array(column) for column in zip(*steps, strict=True))
    late = t >= t[-1] * (1.0 - LATE_SHARE)
    rows = []
    for j in range(1, s.shape[1] - 1):  # the relays' slots (slot j: relay j - 1)
        if (status[late, j - 1] != FLYING).any():
            continue
        rows.append({"law": law, "seed": seed, "slot": j, "s": s[late, j].mean(), "vx": vx[late, j].mean(),
                     "along": along[late, j].mean(), "drift": -np.mean(vy[late, j] * np.sin(offset[late, j])),
                     "vy_sd": vy[late, j].std(), "yaw_sd": offset[late, j].std(),
                     "imbalance": float(np.mean(links[late, j - 1] - links[late, j])),
                     "two_walls": np.mean(mode[late, j] == 3),
                     "switches": np.mean(np.diff(mode[late, j]) != 0)})
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="paper-b")
    parser.add_argument("--laws", default="uchain-k,anneal-3")
    parser.add_argument("--seeds", type=int, default=4)
    parser.add_argument("--first-seed", type=int, default=1_000_000_000)
    parser.add_argument("--dynamics", default="2d", choices=("2d", "centerline"))
    args = parser.parse_args(argv)
    if args.seeds < 1:
        parser.error("--seeds must be >= 1")
    laws = [law for law in args.laws.split(",") if law]
    try:
        rows = [row for law in laws for seed in range(args.first_seed, args.first_seed + args.seeds)
                for row in relay_rows(args.scenario, law, seed, args.dynamics)]
    except (ValueError, KeyError) as exc:
        print(f"eval_corner_drift: {exc}", file=sys.stderr)
        return 2
    print(f"# {args.scenario}, {args.dynamics}, seeds {args.first_seed}..{args.first_seed + args.seeds - 1}; "
          f"means over the last {LATE_SHARE:.0%} of each episode")
    print(f"{'law':24s} {'seed':>4s} {'slot':>4s} {'s m':>6s} {'vx':>8s} {'along':>8s} {'drift':>8s} "
          f"{'vy sd':>6s} {'yaw sd':>6s} {'imbalance dB':>12s} {'2 walls':>7s} {'switches':>8s}")
    for r in rows:
        print(f"{r['law']:24s} {r['seed'] - args.first_seed:4d} {r['slot']:4d} {r['s']:6.1f} {r['vx']:+8.4f} "
              f"{r['along']:+8.4f} {r['drift']:+8.4f} {r['vy_sd']:6.3f} {r['yaw_sd']:6.3f} "
              f"{r['imbalance']:+12.2f} {r['two_walls']:7.2f} {r['switches']:8.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
