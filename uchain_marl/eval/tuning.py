"""Kalman tuning (docs/research/kalman.md): choose A, Q, R (and P0) of the link filter.

Method. Record simulated episodes (by default uchain-k on the paper's four
scenarios, seeds from ``TUNING_FIRST_SEED`` so that they are not the
evaluation seeds): at every step and for every filter (each member's front
and back link) the raw measurement, whether it arrived, the separation speed
the filter is given (own optic flow and the neighbour's reported speed), the
true link RSSI, and when the core resets the filter (a new neighbour). Then
replay :func:`uchain_marl.sim.kalman.kalman_step` offline over a grid of
candidate (A, Q, R, P0) on exactly those inputs, and score each candidate by
the root-mean-square error of its estimate against the true RSSI over every
step where the filter is initialised and the link can be heard (true RSSI at
or under ``rssi_lost_db``: past it no packet arrives, every candidate only
predicts, and those stale estimates would swamp the score). The error folds in both faults the
paper tuned against: the noise left in the estimate and its lag behind the
true signal when the drones move.

R is held at the model's measurement noise variance (the estimate depends on
Q/R and P0/R only). The replay is open loop: the trajectories were flown with the preset's own
filter, and a different filter would move the relays slightly differently.
The command prints the closed-loop check to run afterwards (``uchain eval``).
"""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np

from ..io import write_json_atomic, write_text_atomic
from ..sim.kalman import kalman_step
from .harness import _execute, default_workers

#: seeds of the recorded runs start here (the evaluation uses 0, 1, ...)
TUNING_FIRST_SEED = 1000
#: candidate grids: A in dB per metre of separation, Q and R in dB^2
A_GRID_DB_PER_M = (0.0, 0.5, 1.0, 1.5, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 10.0, 12.0)
Q_GRID_DB2 = (0.02, 0.05, 0.1, 0.15, 0.2, 0.3, 0.5, 0.8, 1.2)
#: R is the measurement noise variance, which the model states (3 dB^2). Scaling Q, R and
#: P0 together leaves every estimate unchanged, so only Q/R and P0/R are tuned.
R_GRID_DB2 = (3.0,)
#: P0 choices: "Q" (the paper initialises P with Q) or "R" (the first measurement's variance)
P0_CHOICES = ("Q", "R")


def record_runs(task: tuple) -> list[dict]:
    """Fly the seeds of one scenario in one batch and record every filter's inputs and the
    true RSSI, one dict per seed (spawn-safe)."""
    from ..rollout import rollout
    from ..sim.common import BACK, FRONT

    scenario, policy, seeds = task
    rows: dict[str, list] = {"raw": [], "received": [], "separation": [], "true": [],
                             "reset": [], "member": []}
    state = {"neighbours": None}

    def on_step(sim, result) -> None:
        true_link = result.link_true_db  # by front-end slot 0..R, (B, R + 1)
        n = sim.n_slots
        nb = sim.neighbours
        true_side = np.full(nb.shape, np.nan)
        true_side[:, :-1, BACK] = true_link
        true_side[..., FRONT] = np.take_along_axis(true_link, np.minimum(nb[..., FRONT], n - 2), axis=1)
        true_side[:, 0, FRONT] = np.nan
        member = np.stack([sim.members, sim.members], -1)
        member[:, 0, FRONT] = False
        member[:, -1, BACK] = False
        own = sim.flow
        separation = np.stack([sim.neigh_speed[..., FRONT] - own, own - sim.neigh_speed[..., BACK]], -1)
        previous = state["neighbours"]
        reset = np.ones(nb.shape, bool) if previous is None else nb != previous
        state["neighbours"] = nb.copy()
        rows["raw"].append(np.where(sim.received, sim.raw, 0.0))
        rows["received"].append(sim.received.copy())
        rows["separation"].append(separation)
        rows["true"].append(np.where(member, true_side, np.nan))
        rows["reset"].append(reset)
        rows["member"].append(member)

    traces = rollout(scenario, policy, seeds, on_step=on_step).traces
    stacked = {k: np.stack(v) for k, v in rows.items()}  # (T, B, ...)
    runs = []
    for k, trace in enumerate(traces):
        out = {name: np.ascontiguousarray(arr[:, k]) for name, arr in stacked.items()}
        out["dt_s"] = float(trace.meta["radio"]["control_dt_s"])
        out["lost_db"] = float(trace.meta["radio"]["rssi_lost_db"])
        out["time_s"] = trace["time_s"][1:]
        out["preset"] = {key: trace.meta["radio"][key] for key in
                         ("kalman_a_db_per_m", "kalman_q_db2", "kalman_r_db2", "kalman_p0_db2")}
        runs.append(out)
    return runs


def _indexed(task: tuple) -> tuple[int, list[dict]]:
    """(index, record_runs(task)) for an indexed task, so results can be put back in order."""
    index, inner = task
    return index, record_runs(inner)


def replay_errors(run: dict, a: np.ndarray, q: np.ndarray, r: np.ndarray, p0: np.ndarray) -> tuple:
    """Sum of squared errors and count per candidate (C,) for one recorded run."""
    c = len(a)
    shape = (c,) + run["raw"].shape[1:]
    est = np.zeros(shape)
    var = np.broadcast_to(p0[:, None, None], shape).copy()
    init = np.zeros(shape, bool)
    sse = np.zeros(c)
    count = 0
    a_b, q_b, r_b, p0_b = (x[:, None, None] for x in (a, q, r, p0))
    for k in range(len(run["raw"])):
        reset = run["reset"][k][None]
        init &= ~reset
        est, var, init = kalman_step(est, var, init, run["raw"][k][None], run["received"][k][None],
                                     run["separation"][k][None], a_b, run["dt_s"], q_b, r_b, p0_b)
        valid = init & (run["true"][k] <= run["lost_db"])[None]
        err = np.where(valid, est - np.nan_to_num(run["true"][k])[None], 0.0)
        sse += np.sum(err * err, axis=(1, 2))
        count += int(valid[0].sum())  # every candidate initialises on the same packets
    return sse, count


def raw_errors(run: dict) -> tuple[float, int]:
    """Squared error of the raw measurements themselves (the unfiltered baseline)."""
    valid = run["received"] & (run["true"] <= run["lost_db"])
    err = np.where(valid, run["raw"] - np.nan_to_num(run["true"]), 0.0)
    return float(np.sum(err * err)), int(valid.sum())


def candidate_grid() -> list[dict]:
    out = []
    for a, q, r, p0 in itertools.product(A_GRID_DB_PER_M, Q_GRID_DB2, R_GRID_DB2, P0_CHOICES):
        out.append({"kalman_a_db_per_m": a, "kalman_q_db2": q, "kalman_r_db2": r,
                    "kalman_p0_db2": q if p0 == "Q" else r, "p0_from": p0})
    return out


def tune_kalman(scenarios, seeds: int = 8, policy: str = "uchain-k", out: str | Path | None = None,
                workers: int | None = None, progress: bool = True) -> dict:
    """Record, replay the candidate grid, and rank; writes tuning.json and tuning.md."""
    from tqdm import tqdm

    from ..policies.registry import make_policy
    from ..sim.scenario import load_scenario

    for name in scenarios:
        load_scenario(name)
    make_policy(policy)
    seed_list = tuple(TUNING_FIRST_SEED + i for i in range(seeds))
    tasks = [(index, (name, policy, seed_list)) for index, name in enumerate(scenarios)]
    by_scenario: dict[int, list[dict]] = {}
    for index, recorded in tqdm(_execute(_indexed, tasks, workers or default_workers()), total=len(tasks),
                                desc="record", disable=not progress):
        by_scenario[index] = recorded
    runs = [run for index in range(len(tasks)) for run in by_scenario[index]]
    grid = candidate_grid()
    preset = runs[0]["preset"]
    grid.append({**preset, "p0_from": "preset"})
    arrays = {k: np.asarray([g[k] for g in grid], dtype=float)
              for k in ("kalman_a_db_per_m", "kalman_q_db2", "kalman_r_db2", "kalman_p0_db2")}
    sse = np.zeros(len(grid))
    count = 0
    raw_sse, raw_count = 0.0, 0
    for run in tqdm(runs, desc="replay", disable=not progress):
        s, n = replay_errors(run, arrays["kalman_a_db_per_m"], arrays["kalman_q_db2"],
                             arrays["kalman_r_db2"], arrays["kalman_p0_db2"])
        sse += s
        count += n
        rs, rn = raw_errors(run)
        raw_sse += rs
        raw_count += rn
    rmse = np.sqrt(sse / max(count, 1))
    for g, e in zip(grid, rmse, strict=True):
        g["rmse_db"] = float(e)
    ranked = sorted(grid[:-1], key=lambda g: g["rmse_db"])
    result = {
        "method": "open-loop replay of kalman_step on recorded filter inputs; RMSE of the "
                  "estimate against the true RSSI over initialised filter-steps",
        "scenarios": list(scenarios), "policy": policy, "seeds": list(seed_list),
        "links_steps": count, "raw_rmse_db": float(np.sqrt(raw_sse / max(raw_count, 1))),
        "preset": grid[-1], "best": ranked[0], "top": ranked[:15],
        "by_a": _best_per(grid[:-1], "kalman_a_db_per_m"),
    }
    if out is not None:
        out = Path(out)
        write_json_atomic(out / "tuning.json", result)
        write_text_atomic(out / "tuning.md", tuning_markdown(result))
    return result


def _best_per(grid: list[dict], key: str) -> list[dict]:
    best: dict[float, dict] = {}
    for g in grid:
        if g[key] not in best or g["rmse_db"] < best[g[key]]["rmse_db"]:
            best[g[key]] = g
    return [best[k] for k in sorted(best)]


def tuning_markdown(result: dict) -> str:
    lines = ["# Kalman tuning", "", result["method"] + ".", "",
             f"Recorded: {', '.join(result['scenarios'])} with {result['policy']}, seeds "
             f"{result['seeds'][0]}..{result['seeds'][-1]}; {result['links_steps']} filter-steps.",
             f"Raw RSSI RMSE: {result['raw_rmse_db']:.3f} dB. Preset: A = "
             f"{result['preset']['kalman_a_db_per_m']}, Q = {result['preset']['kalman_q_db2']}, "
             f"R = {result['preset']['kalman_r_db2']}, P0 = {result['preset']['kalman_p0_db2']}: "
             f"RMSE {result['preset']['rmse_db']:.3f} dB.", "",
             "| A dB/m | Q dB² | R dB² | P0 dB² | RMSE dB |", "|---|---|---|---|---|"]
    for g in result["top"]:
        lines.append(f"| {g['kalman_a_db_per_m']} | {g['kalman_q_db2']} | {g['kalman_r_db2']} | "
                     f"{g['kalman_p0_db2']} | {g['rmse_db']:.4f} |")
    lines += ["", "Best per A (Q, R, P0 free):", "", "| A dB/m | Q dB² | R dB² | P0 dB² | RMSE dB |",
              "|---|---|---|---|---|"]
    for g in result["by_a"]:
        lines.append(f"| {g['kalman_a_db_per_m']} | {g['kalman_q_db2']} | {g['kalman_r_db2']} | "
                     f"{g['kalman_p0_db2']} | {g['rmse_db']:.4f} |")
    return "\n".join(lines) + "\n"
