"""Where an exploring chain loses its link, and how often: connected fraction per scenario and policy.

Flies each (scenario, policy) pair on a batch of seeds (``uchain_marl.rollout``) and, per
step whose chain is not connected (some true link above ``rssi_lost_db``), takes the worst
link and says:

- ``link``: which one broke: ``head`` (the head's back link), ``relay`` (between two
  relays) or ``base`` (the last relay's link to the base);
- ``takeoff``: a relay was arming, or joined within ``TAKEOFF_WINDOW_S``;
- ``advancing``: the head's command was forward;
- ``shadowed``: the link reads more than ``SHADOW_EXCESS_DB`` over line of sight at its
  length (it passes through rock: a corner);
- ``pool_out``: no relay was left on the ground;
- ``oscillating``: a drone of the broken link reversed its command at least
  ``OSCILLATION_REVERSALS`` times within ``OSCILLATION_WINDOW_S``;
- ``head_rolling``: the head was rolling back (its back link lost).

It prints, per pair, the connected fraction, the relays launched, the head's final
abscissa (exploration distance reached) and the share of lost steps with each flag;
``--gap`` adds the evaluation's ``bottleneck_gap_db`` and ``excess_relays`` (the oracle's
metrics, slower). ``--out`` also writes the rows as JSON.

The scenarios are names or files; ``long-l`` is this study's long L exploration with a
6-relay pool (``link_holding_long_l.json``, beside this script).

    .venv/bin/python benchmarks/link_holding_study.py [--scenarios random,paper-explore,long-l]
        [--policies uchain-k,ppo] [--seeds 30] [--first-seed 1000000000] [--dynamics 2d]
        [--radio JSON] [--gap] [--out FILE]
"""

from __future__ import annotations

import argparse
import json
from importlib import resources
from pathlib import Path

import numpy as np

from uchain_marl.sim.scenario import preset_names

#: a take-off counts as in progress while a relay arms and this long after it joins, s
TAKEOFF_WINDOW_S = 10.0
#: a link reading this much over line of sight at its length passes through rock, dB
SHADOW_EXCESS_DB = 3.0
#: command reversals within the window that make a drone oscillating
OSCILLATION_REVERSALS = 3
OSCILLATION_WINDOW_S = 5.0
#: commands under this are no direction (a hover), m/s
STILL_MPS = 1e-3
FLAGS = ("takeoff", "advancing", "shadowed", "pool_out", "oscillating", "head_rolling")
LINKS = ("head", "relay", "base")
HERE = Path(__file__).resolve().parent
LOCAL_SCENARIOS = {"long-l": HERE / "link_holding_long_l.json"}


def _back_slot(member: np.ndarray) -> np.ndarray:
    """(T, N - 1): the back neighbour slot of every slot (the next member), from (T, N) membership."""
    t, n = member.shape
    nxt = np.where(member, np.arange(n), n)
    after = np.minimum.accumulate(nxt[:, ::-1], axis=1)[:, ::-1]
    return np.concatenate([after[:, 1:], np.full((t, 1), n - 1)], axis=1)[:, :-1]


def _reversals(cmd: np.ndarray, window: int) -> np.ndarray:
    """(T, K): direction reversals of each command column within the last ``window`` steps."""
    sign = np.sign(np.where(np.abs(cmd) < STILL_MPS, 0.0, cmd))
    held = sign.copy()
    for k in range(1, len(held)):  # a hover keeps the last direction
        held[k] = np.where(held[k] == 0, held[k - 1], held[k])
    flips = np.zeros_like(held)
    flips[1:] = (held[1:] * held[:-1] < 0).astype(float)
    csum = np.cumsum(flips, axis=0)
    before = np.concatenate([np.zeros((window, csum.shape[1])), csum[:-window]]) if window < len(csum) \
        else np.zeros_like(csum)
    return csum - before


def lost_step_flags(trace, params) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """For every step: lost (bool), the broken link's kind (index in LINKS) and each flag."""
    from uchain_marl.sim.common import ARMING, FLYING, GROUND

    true = trace["link_true_db"]
    t = trace["time_s"]
    status = trace["status"]
    dt = params.control_dt_s
    n = true.shape[1] + 1
    member = np.ones((len(t), n), dtype=bool)
    member[:, 1:-1] = status == FLYING
    back = _back_slot(member)
    worst = np.argmax(np.where(np.isnan(true), -np.inf, true), axis=1)
    lost = ~trace["connected"].astype(bool)
    rows = np.arange(len(t))
    back_of_worst = back[rows, worst]
    kind = np.where(worst == 0, 0, np.where(back_of_worst == n - 1, 2, 1))
    xy = trace["xy_m"]
    dist = np.linalg.norm(xy[rows, worst] - xy[rows, back_of_worst], axis=-1)
    los_db = 10 * params.alpha_los * np.log10(np.maximum(dist, params.d0_m) / params.d0_m)
    joined_at = np.full(status.shape[1], np.inf)
    recent = np.zeros(len(t), dtype=bool)
    for r in range(status.shape[1]):
        flying = np.flatnonzero(status[:, r] == FLYING)
        if len(flying):
            joined_at[r] = t[flying[0]]
            recent |= (t >= joined_at[r]) & (t < joined_at[r] + TAKEOFF_WINDOW_S)
    commands = np.concatenate([trace["head_command_mps"][:, None], trace["relay_command_mps"]], axis=1)
    reversals = _reversals(commands, int(round(OSCILLATION_WINDOW_S / dt)))
    rev_front = reversals[rows, worst]
    rev_back = np.where(back_of_worst < n - 1, reversals[rows, np.minimum(back_of_worst, n - 2)], 0.0)
    flags = {
        "takeoff": (status == ARMING).any(axis=1) | recent,
        "advancing": trace["head_command_mps"] > STILL_MPS,
        "shadowed": true[rows, worst] - los_db > SHADOW_EXCESS_DB,
        "pool_out": ~(status == GROUND).any(axis=1),
        "oscillating": np.maximum(rev_front, rev_back) >= OSCILLATION_REVERSALS,
        "head_rolling": np.isclose(trace["head_command_mps"], -params.rollback_speed_mps),
    }
    return lost, kind, flags


def load(scenario: str, radio: dict):
    """The scenario by name or file (this study's ``long-l`` too), with ``radio`` overrides on its radio."""
    from uchain_marl.sim.scenario import load_scenario

    if not radio:
        return load_scenario(str(LOCAL_SCENARIOS.get(scenario, scenario)))
    spec = LOCAL_SCENARIOS.get(scenario)
    if spec is None and scenario in preset_names():
        spec = resources.files("uchain_marl") / "scenarios" / f"{scenario}.json"
    data = json.loads(Path(str(spec or scenario)).read_text())
    base = data.get("radio", "paper")
    data["radio"] = {**({"preset": base} if isinstance(base, str) else base), **radio}
    return load_scenario(data)


def study(scenario: str, policy: str, seeds: np.ndarray, dynamics: str, radio: dict | None = None,
          gap: bool = False) -> dict:
    """One row: the pair's connected fraction, costs and where its lost steps are."""
    from uchain_marl.eval.metrics import compute_metrics
    from uchain_marl.rollout import rollout

    scn = load(scenario, radio or {})
    traces = rollout(scn, policy, seeds, dynamics=dynamics).traces
    steps = lost_total = 0
    by_link = dict.fromkeys(LINKS, 0)
    by_flag = dict.fromkeys(FLAGS, 0)
    launched, reach, worst_seed = [], [], (1.0, None)
    for seed, trace in zip(seeds, traces, strict=True):
        lost, kind, flags = lost_step_flags(trace, scn.radio)
        steps += len(lost)
        lost_total += int(lost.sum())
        for k, name in enumerate(LINKS):
            by_link[name] += int((lost & (kind == k)).sum())
        for name in FLAGS:
            by_flag[name] += int((lost & flags[name]).sum())
        launched.append(int(np.any(trace["status"] >= 1, axis=0).sum()))
        reach.append(float(trace["position_m"][-1, 0]))
        fraction = 1.0 - lost.mean()
        if fraction < worst_seed[0]:
            worst_seed = (float(fraction), int(seed))
    oracle = {}
    if gap:
        metrics = [compute_metrics(trace) for trace in traces]
        oracle = {key: float(np.mean([m[key] for m in metrics]))
                  for key in ("bottleneck_gap_db", "excess_relays")}
    counts = {**by_link, **by_flag}
    share = {name: count / lost_total if lost_total else 0.0 for name, count in counts.items()}
    return {
        "scenario": scenario, "policy": policy, "dynamics": dynamics, "seeds": len(seeds),
        "connected_fraction": 1.0 - lost_total / steps,
        "runs_fully_connected": int(sum(1 for tr in traces if tr["connected"].all())),
        "worst_run": {"connected_fraction": worst_seed[0], "seed": worst_seed[1]},
        "relays_launched_mean": float(np.mean(launched)),
        "head_reach_m_mean": float(np.mean(reach)),
        **oracle,
        "lost_steps": lost_total,
        "lost_share": share,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", default="random,paper-explore,long-l")
    parser.add_argument("--policies", default="uchain-k,ppo")
    parser.add_argument("--seeds", type=int, default=30)
    parser.add_argument("--first-seed", type=int, default=1_000_000_000)
    parser.add_argument("--dynamics", choices=("2d", "centerline"), default="2d")
    parser.add_argument("--radio", type=json.loads, default={},
                        help="radio overrides on every scenario, as JSON: '{\"head_stop_margin_db\": 6}'")
    parser.add_argument("--gap", action="store_true", help="also the oracle's gap and excess relays")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    seeds = np.arange(args.first_seed, args.first_seed + args.seeds)
    rows = []
    header = "scenario        policy      connected  full runs  relays  reach m  lost: " + \
        " ".join(f"{k:>6}" for k in LINKS + FLAGS)
    print(header)
    for scenario in args.scenarios.split(","):
        for policy in args.policies.split(","):
            row = study(scenario, policy, seeds, args.dynamics, args.radio, args.gap)
            rows.append(row)
            share = " ".join(f"{row['lost_share'][k]:6.2f}" for k in LINKS + FLAGS)
            if args.gap:
                share += f"  gap {row['bottleneck_gap_db']:.3f} dB  excess {row['excess_relays']:.2f}"
            print(f"{scenario:15s} {policy:11s} {row['connected_fraction']:9.5f}  "
                  f"{row['runs_fully_connected']:4d}/{len(seeds):<4d}  {row['relays_launched_mean']:6.2f}  "
                  f"{row['head_reach_m_mean']:7.2f}  {row['lost_steps']:5d} {share}", flush=True)
    if args.out is not None:
        args.out.write_text(json.dumps(rows, indent=1) + "\n")


if __name__ == "__main__":
    main()
