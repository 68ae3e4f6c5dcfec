"""Robustness measurements: batched episodes, the fault table and the noise sweeps.

Episodes of one scenario and policy fly together in one batched
:class:`~uchain_marl.sim.core.ChainSim` (one environment per seed); environment
``k`` of a batch gives the same trace as ``run_episode`` with its seed (tested),
so batching changes only the speed.

Per fault (docs/model.md#measures, on the true noiseless links), from the
fault's onset ``at_s`` to the end of the episode:

- a step is **usable** when every link is under the lost threshold and no
  chain member is blacked out (a blackout cuts the chain however good the
  true links are);
- **time to reconnect**: 0 when the chain stays usable; otherwise the time
  from the onset until the chain is usable again and stays so for
  ``RECONNECT_HOLD_S`` (or to the end); ``None`` when it never does;
- **worst bottleneck**: the worst link while the fault is active (to the end
  for faults that last);
- **relays lost**: relays that flew and ended gone (the fault) or stranded
  (flying, their back link past the lost threshold at the end); relays the
  pool lost on the ground do not count;
- **spares launched**: relays that joined the chain after the onset;
- **connected fraction**: the share of usable steps after the onset;
- **delivery while active**: the share of steps, while the fault is active,
  in which a packet from the head would have reached the base (packet loss
  and blackouts cut it even when the true links are good).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..errors import UChainError
from ..eval.oracle import oracle_bottleneck_series_db
from ..policies.base import Policy
from ..policies.registry import make_policy, policy_names
from ..rollout import rollout
from ..sim.common import FLYING, GONE
from ..sim.core import ChainSim
from ..sim.faults import FAULT_KINDS, FaultSpec, first_step_at
from ..sim.scenario import Scenario, load_scenario
from ..trace import Trace, relays_flown

#: a reconnection counts once the chain stays usable this long, seconds
RECONNECT_HOLD_S = 5.0
#: the policies of the fault table and the sweeps; missing ones are reported as such
ROBUST_POLICIES = ("uchain-k", "uchain-t0", "uchain-t5", "ppo")
#: sweep grids: packet-loss probability and measurement-noise variance (dB^2)
PACKET_LOSS_GRID = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6)
NOISE_VAR_GRID_DB2 = (0.0, 2.0, 4.0, 6.0, 8.0, 10.0, 12.0)


@dataclass
class BatchEpisodes:
    """Traces of a batch, and per step whether a chain member was blacked out (B, T)."""

    traces: list[Trace]
    member_blackout: np.ndarray


def run_batch(
    scenario: str | Scenario | dict,
    policy: str | Policy,
    seeds: Sequence[int],
    dynamics: str | None = None,
    packet_loss: Sequence[float] | None = None,
    noise_var_db2: Sequence[float] | None = None,
) -> BatchEpisodes:
    """Fly one episode per seed in one batch (:func:`~uchain_marl.rollout.rollout`);
    optional per-episode loss and noise."""
    blackout_rows: list[np.ndarray] = []

    def member_blackout(sim: ChainSim, _result) -> None:
        blackout_rows.append(np.any(sim.blackout & sim.members, axis=1))

    flown = rollout(scenario, policy, seeds, dynamics=dynamics, packet_loss=packet_loss,
                    noise_var_db2=noise_var_db2, on_step=member_blackout)
    # nobody is blacked out before the first step
    blackout = np.stack([np.zeros(len(flown.traces), dtype=bool), *blackout_rows], axis=1)
    return BatchEpisodes(flown.traces, blackout)


def fault_metrics(trace: Trace, member_blackout: np.ndarray, fault: FaultSpec) -> dict:
    """The fault measures of one episode (see the module docstring)."""
    t = trace["time_s"]
    links = trace["link_true_db"]
    lost_db = trace.meta["radio"]["rssi_lost_db"]
    usable = trace["connected"] & ~member_blackout
    dt = float(trace.meta["radio"]["control_dt_s"])
    # trace row k is the state at the start of step k
    onset = int(first_step_at(fault.at_s, dt))
    active_end = int(min(first_step_at(fault.end_s, dt), len(t)))
    after = usable[onset:]
    hold = max(1, int(round(RECONNECT_HOLD_S / dt)))
    reconnect: float | None
    if after.all():
        reconnect = 0.0
    else:
        reconnect = None
        first_break = int(np.argmin(after))
        for i in np.flatnonzero(after[first_break:]) + first_break:
            window = after[i: i + hold]
            if window.all() and (len(window) == hold or i + len(window) == len(after)):
                reconnect = float(t[onset + i] - t[onset])
                break
    bottleneck = np.nanmax(links, axis=1)
    window = slice(onset, max(active_end, onset + 1))
    status = trace["status"]
    final_links = links[-1, 1:]
    stranded = (status[-1] == FLYING) & (final_links > lost_db)
    flew = np.any(status == FLYING, axis=0)
    joined_after = relays_flown(status[onset:]) & ~relays_flown(status[: onset + 1])
    return {
        "reconnect_time_s": reconnect,
        "worst_bottleneck_db": float(np.max(bottleneck[window])),
        "delivery_while_active": float(np.mean(trace["delivered"][window])),
        "relays_lost": int(np.sum(flew & (status[-1] == GONE)) + np.sum(stranded)),
        "spares_launched": int(np.sum(joined_after)),
        "connected_fraction": float(np.mean(after)),
    }


def fault_scenario_names() -> list[str]:
    """The ``faults-<kind>`` scenario presets, in FAULT_KINDS order."""
    return [f"faults-{kind}" for kind in FAULT_KINDS]


def available_policies(wanted: Sequence[str] = ROBUST_POLICIES) -> tuple[list[str], dict[str, str]]:
    """(present, missing -> why) among the wanted policy names or policy files.

    A policy is present when it loads: a listed name (a listed ``ppo`` whose
    weights are not shipped yet is missing, with the loader's reason) or a
    policy file, as wherever else a policy is named.
    """
    names = policy_names()
    present, missing = [], {}
    for name in wanted:
        try:
            make_policy(name)
        except UChainError as exc:
            missing[name] = (f"listed but does not load ({exc})" if name in names
                             else "`uchain policies` does not list it, and it is not a policy file")
            continue
        present.append(name)
    return present, missing


def fault_table_rows(policies: Sequence[str], seeds: Sequence[int]) -> list[dict]:
    """One row per (fault kind, policy): the measures averaged over the seeds."""
    rows = []
    # load each policy once: a policy file replaced mid-table must not mix versions
    loaded = {policy: make_policy(policy) for policy in policies}
    for name in fault_scenario_names():
        scn = load_scenario(name)
        for policy in policies:
            batch = run_batch(scn, loaded[policy], seeds)
            runs = [fault_metrics(tr, batch.member_blackout[k], scn.faults[0])
                    for k, tr in enumerate(batch.traces)]
            reconnects = [r["reconnect_time_s"] for r in runs if r["reconnect_time_s"] is not None]
            rows.append({
                "fault": scn.faults[0].kind,
                "policy": policy,
                "runs": len(runs),
                "reconnect_time_s": float(np.mean(reconnects)) if reconnects else None,
                "never_reconnected": len(runs) - len(reconnects),
                "worst_bottleneck_db": float(np.mean([r["worst_bottleneck_db"] for r in runs])),
                "relays_lost": float(np.mean([r["relays_lost"] for r in runs])),
                "spares_launched": float(np.mean([r["spares_launched"] for r in runs])),
                "connected_fraction": float(np.mean([r["connected_fraction"] for r in runs])),
                "delivery_while_active": float(np.mean([r["delivery_while_active"] for r in runs])),
            })
    return rows


def _fmt(value, spec: str) -> str:
    return "n/a" if value is None else format(value, spec)


def fault_table_markdown(rows: list[dict], missing: dict[str, str]) -> str:
    """The fault table as markdown (means over the runs of each row)."""
    lines = [
        "| fault | policy | runs | time to reconnect (s) | never reconnected | worst bottleneck (dB) "
        "| relays lost | spares launched | connected fraction | delivery while active |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['fault']} | {r['policy']} | {r['runs']} | {_fmt(r['reconnect_time_s'], '.1f')} "
            f"| {r['never_reconnected']} | {r['worst_bottleneck_db']:.1f} | {r['relays_lost']:.2f} "
            f"| {r['spares_launched']:.2f} | {r['connected_fraction']:.3f} "
            f"| {r['delivery_while_active']:.3f} |"
        )
    for policy, why in missing.items():
        lines.append(f"| (all) | {policy} | 0 | missing: {why} | | | | | | |")
    return "\n".join(lines) + "\n"


def sweep_rows(scenario: str | Scenario, policies: Sequence[str], seeds: Sequence[int],
               parameter: str, grid: Sequence[float]) -> list[dict]:
    """Connected fraction, bottleneck and its gap to the oracle vs one parameter.

    ``parameter`` is ``packet_loss`` or ``noise_var_db2``; each grid value
    flies every seed, all in one batch per policy.
    """
    if parameter not in ("packet_loss", "noise_var_db2"):
        raise ValueError(f"parameter: must be 'packet_loss' or 'noise_var_db2', got {parameter!r}")
    scn = load_scenario(scenario)
    values = np.repeat(np.asarray(grid, dtype=float), len(seeds))
    all_seeds = np.tile(np.asarray(seeds, dtype=np.int64), len(grid))
    rows = []
    for policy in policies:
        batch = run_batch(scn, policy, all_seeds, **{parameter: values})
        for g, level in enumerate(grid):
            traces = batch.traces[g * len(seeds):(g + 1) * len(seeds)]
            bottleneck = [float(np.mean(np.nanmax(tr["link_true_db"], axis=1))) for tr in traces]
            gap = float(np.mean([np.mean(np.nanmax(tr["link_true_db"], axis=1)
                                         - oracle_bottleneck_series_db(tr)) for tr in traces]))
            rows.append({
                "policy": policy, parameter: float(level), "runs": len(traces),
                "connected_fraction": float(np.mean([np.mean(tr["connected"]) for tr in traces])),
                "bottleneck_rssi_mean": float(np.mean(bottleneck)),
                "bottleneck_gap_db": gap,
                "relays_launched": float(np.mean([np.sum(relays_flown(tr["status"]))
                                                  for tr in traces])),
            })
    return rows

