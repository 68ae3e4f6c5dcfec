"""``uchain reproduce``: the paper's Fig. 4 experiment, its real flights, and a report on its claims.

Two evaluations (each resumable in its own folder):

- ``OUT/static``: uchain-k, ``replicates`` random starts on each of paper-a, -b, -c
  (paper Fig. 4A-C: 100 % converge to equal links; relays settle at the turns);
- ``OUT/explore``: uchain-t0, -t5 and -k, ``replicates`` seeds of paper-explore
  (Fig. 4D-F: T0 launches an unneeded relay on a noise spike; K converges faster
  than T5 and oscillates less than T0);
- ``OUT/flight``: uchain-k, -t0 and ``ppo``, ``replicates`` seeds of ``real-flight`` (its
  radio, ``firmware-flight``, calibrated on the authors' real flights);

and the real flights (Fig. 6B): the authors' firmware law on ``real-flight``, ``replicates``
seeds under each radio preset, its links measured as the authors' logs measured theirs
(eval/flights.py).

The report (``OUT/reproduction.md``) sets each claim of the paper
(docs/model.md#what-the-paper-reports) beside the measured figure and says whether it holds.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..io import write_text_atomic
from .flights import PING_PERIOD_S, REAL_FLIGHTS, WINDOW_S, LinkStatistics, simulated_statistics
from .harness import EvalConfig, run_evaluation

STATIC_SCENARIOS = ("paper-a", "paper-b", "paper-c")
EXPLORE_SCENARIO = "paper-explore"
EXPLORE_POLICIES = ("uchain-t0", "uchain-t5", "uchain-k")
#: a relay "settles at a turn" when its final abscissa is within this of the turn's vertex, metres
TURN_RADIUS_M = 1.5
#: the project's goal for uchain-k's settled gap to the oracle on the static maps, dB
GAP_GOAL_DB = 0.5
#: the real flights in simulation: the map, the law the authors' drones flew, the presets compared
FLIGHT_SCENARIO = "real-flight"
FLIGHT_POLICY = "uchain-firmware"
FLIGHT_PRESETS = ("paper", "firmware", "firmware-flight")
#: the relay laws compared on the real-flight map (its radio: the calibrated firmware-flight)
FLIGHT_POLICIES = ("uchain-k", "uchain-t0", "ppo")


def reproduce(out: Path, replicates: int = 30, workers: int | None = None, progress: bool = True,
              report_path: Path | None = None) -> Path:
    """Run the evaluations and write the report; returns the report's path."""
    out = Path(out)
    static = run_evaluation(EvalConfig(STATIC_SCENARIOS, ("uchain-k",), replicates), out / "static",
                            workers=workers, progress=progress)
    explore = run_evaluation(EvalConfig((EXPLORE_SCENARIO,), EXPLORE_POLICIES, replicates),
                             out / "explore", workers=workers, reference="uchain-k",
                             progress=progress)
    from .harness import load_finished

    static_records = _records(out / "static", EvalConfig(STATIC_SCENARIOS, ("uchain-k",), replicates),
                              load_finished)
    explore_records = _records(out / "explore",
                               EvalConfig((EXPLORE_SCENARIO,), EXPLORE_POLICIES, replicates),
                               load_finished)
    flights = flight_statistics(replicates)
    flight_eval = run_evaluation(EvalConfig((FLIGHT_SCENARIO,), FLIGHT_POLICIES, replicates), out / "flight",
                                 workers=workers, reference="uchain-k", progress=progress)
    text = report_markdown(static, explore, static_records, explore_records, replicates, flights,
                           flight_eval)
    path = Path(report_path) if report_path else out / "reproduction.md"
    write_text_atomic(path, text)
    return path


def flight_statistics(replicates: int) -> dict[str, list[LinkStatistics]]:
    """Each preset's simulated real flights, seeds 0..replicates-1."""
    from ..sim.scenario import load_scenario

    scenario = load_scenario(FLIGHT_SCENARIO)
    return {preset: simulated_statistics(scenario.with_overrides(radio=preset), FLIGHT_POLICY,
                                         range(replicates))
            for preset in FLIGHT_PRESETS}


def _records(folder: Path, config: EvalConfig, load_finished) -> list[dict]:
    fingerprint = config.fingerprint()
    plan = config.plan()
    done = load_finished(folder, plan, fingerprint["hash"])
    return [done[s.run_id] for s in plan]


def _stat(summary: dict, scenario: str, policy: str, key: str) -> dict:
    return summary["scenarios"][scenario]["policies"][policy]["metrics"][key]


def _paired(summary: dict, scenario: str, policy: str, key: str) -> dict:
    return summary["scenarios"][scenario][f"paired_vs_{summary['reference']}"][policy][key]


def _ci(stat: dict, digits: int = 2, unit: str = "") -> str:
    if stat.get("mean") is None:
        return "undefined"
    ci = stat.get("ci95")
    return f"{stat['mean']:.{digits}f}{unit}" + (f" ± {ci:.{digits}f}" if ci is not None else "")


def _holds(ok: bool | None) -> str:
    return {True: "**holds**", False: "**does not hold**", None: "**not measurable**"}[ok]


def _turns(records: list[dict], scenario: str) -> tuple[list[float], float]:
    """Turn abscissae of a map and the fraction of (run, turn) with a relay near the turn."""
    from ..sim.scenario import load_scenario

    tunnel = load_scenario(scenario).tunnel
    cum = tunnel.cum_s_m[1:-1]
    seg = np.diff(tunnel.points_m, axis=0)
    heading = np.arctan2(seg[:, 1], seg[:, 0])
    turn = np.abs(np.angle(np.exp(1j * np.diff(heading)))) > np.deg2rad(1.0)
    turns = [float(c) for c, t in zip(cum, turn, strict=True) if t]
    hits = []
    for r in records:
        if r["metrics"]["scenario"] != scenario:
            continue
        final = np.asarray(r.get("final_relay_positions_m", []), dtype=float)
        for c in turns:
            hits.append(bool(len(final) and np.min(np.abs(final - c)) <= TURN_RADIUS_M))
    return turns, (float(np.mean(hits)) if hits else math.nan)


def report_markdown(static: dict, explore: dict, static_records: list[dict],
                    explore_records: list[dict], replicates: int,
                    flights: dict[str, list[LinkStatistics]], flight_eval: dict) -> str:
    from ..sim.scenario import load_scenario
    from .oracle import exact_below_db

    lines = ["# Reproduction of the paper's simulation results (Fig. 4)", "",
             "Produced by `uchain reproduce` (uchain_marl/eval/reproduce.py); every figure below "
             f"is measured over {replicates} seeded runs per map and policy (seeds 0.."
             f"{replicates - 1}, the same for every policy), 2-D dynamics with ToF centering, "
             "the `paper` radio preset. Detailed tables: `static/summary.md`, "
             "`explore/summary.md`; figures next to them. Intervals are 95 % (Student t for "
             "means, Wilson for percentages).", ""]
    # ---------------------------------------------------------------- Fig 4A-C
    lines += ["## Fig. 4A-C: static head, relays from random starts", ""]
    lines += ["| map | converged % | same, instantaneous spread | convergence time median "
              "[min, max] s | settled gap to oracle dB | whole-episode gap dB | relays near each "
              "turn | oracle exact below |", "|---|---|---|---|---|---|---|---|"]
    all_converged = True
    gaps_ok = True
    turn_fracs = []
    for scenario in STATIC_SCENARIOS:
        conv = _stat(static, scenario, "uchain-k", "converged")
        ct = _stat(static, scenario, "uchain-k", "convergence_time_s")
        settled = _stat(static, scenario, "uchain-k", "settled_bottleneck_gap_db")
        gap = _stat(static, scenario, "uchain-k", "bottleneck_gap_db")
        scn = load_scenario(scenario)
        exact, _, _ = exact_below_db(scn.tunnel, scn.radio)
        turns, frac = _turns(static_records, scenario)
        turn_fracs.append(frac)
        all_converged &= conv["mean"] == 1.0
        gaps_ok &= settled["mean"] is not None and settled["mean"] <= GAP_GOAL_DB
        instant = _instant_fraction(static_records, scenario, "uchain-k")
        ct_text = (f"{ct['median']:.1f} [{ct['min']:.1f}, {ct['max']:.1f}]" if ct["n"] else "-")
        lines.append(
            f"| {scenario} | {100 * conv['mean']:.0f} [{100 * conv['low']:.0f}, "
            f"{100 * conv['high']:.0f}] | {100 * instant:.0f} | "
            f"{ct_text} | {_ci(settled)} | {_ci(gap)} | "
            f"{100 * frac:.0f} % of (run, turn) for turns at "
            f"{', '.join(f'{c:.1f}' for c in turns)} m | "
            + ("all levels" if math.isinf(exact) else f"{exact:.1f} dB") + " |")
    lines += ["",
              f"- Claim: 100 % of the runs converge to equal links. Measured with the "
              f"convergence rule of `uchain_marl/eval/metrics.py` (spread of the true links, "
              f"moving average over its window, under 3 dB until the end): "
              f"{_holds(all_converged)}.",
              "- Claim: the relays settle at the turns (\"strategic\" positions). Measured: "
              f"a relay within {TURN_RADIUS_M} m of the turn's vertex at the end in "
              + ", ".join(f"{100 * f:.0f} %" for f in turn_fracs)
              + " of (run, turn) pairs on paper-a, -b, -c "
              + _holds(bool(np.all(np.asarray(turn_fracs) >= 0.9))) + " (90 % taken as 'settle at').",
              f"- Goal: uchain-k's settled bottleneck gap to the oracle at most "
              f"{GAP_GOAL_DB} dB on the static maps: {_holds(gaps_ok)}.", ""]
    # ------------------------------------------------------------- Fig 4D-F
    sc = EXPLORE_SCENARIO
    lines += ["## Fig. 4D-F: exploration (head at 0.2 m/s for 50 s, then still)", "",
              "| policy | converged % (instantaneous) | convergence time median (mean ± CI) s | "
              "position std m | "
              "reversals /min | relays launched | unneeded take-offs (runs with any) | "
              "excess relays over oracle | settled gap dB |", "|---|---|---|---|---|---|---|---|---|"]
    for policy in EXPLORE_POLICIES:
        conv = _stat(explore, sc, policy, "converged")
        ct = _stat(explore, sc, policy, "convergence_time_s")
        runs = [r["metrics"] for r in explore_records if r["metrics"]["policy"] == policy]
        with_unneeded = sum(1 for m in runs if (m["unneeded_takeoffs"] or 0) > 0)
        lines.append(
            f"| {policy} | {100 * conv['mean']:.0f} "
            f"({100 * _instant_fraction(explore_records, sc, policy):.0f}) | "
            + (f"{ct['median']:.1f} ({_ci(ct, 1)})" if ct["n"] else "-") + " | "
            f"{_ci(_stat(explore, sc, policy, 'position_std_m'), 3)} | "
            f"{_ci(_stat(explore, sc, policy, 'direction_reversals_per_min'), 1)} | "
            f"{_ci(_stat(explore, sc, policy, 'relays_launched'))} | "
            f"{_ci(_stat(explore, sc, policy, 'unneeded_takeoffs'))} ({with_unneeded}/{len(runs)}) | "
            f"{_ci(_stat(explore, sc, policy, 'excess_relays'))} | "
            f"{_ci(_stat(explore, sc, policy, 'settled_bottleneck_gap_db'))} |")
    t5_ct = _paired(explore, sc, "uchain-t5", "convergence_time_s")
    t0_std = _paired(explore, sc, "uchain-t0", "position_std_m")
    t0_unneeded = _stat(explore, sc, "uchain-t0", "unneeded_takeoffs")
    k_unneeded = _stat(explore, sc, "uchain-k", "unneeded_takeoffs")
    late = []
    for r in explore_records:
        if r["metrics"]["policy"] == "uchain-t0" and (r["metrics"]["unneeded_takeoffs"] or 0) > 0:
            late += [t for t in r.get("launch_times_s", [])]
    t0_speed = _paired(explore, sc, "uchain-t0", "mean_speed_mps")
    t0_rev = _paired(explore, sc, "uchain-t0", "direction_reversals_per_min")
    k_ct = _stat(explore, sc, "uchain-k", "convergence_time_s")
    t5_median = _stat(explore, sc, "uchain-t5", "convergence_time_s")["median"]
    faster = _significant_positive(t5_ct)
    calmer = _significant_positive(t0_std)
    lines += ["",
              f"- Claim: K converges faster than T5. Paired difference T5 - K of the convergence "
              f"time: {_ci(t5_ct, 1, ' s')} over {t5_ct['n']} seeds where both converged: "
              f"{_holds(faster)} on the mean; the medians are T5 "
              + (f"{t5_median:.1f}" if t5_median is not None else "-")
              + f" s and K {k_ct['median']:.1f} s (K's times are tight, T5's have a long tail).",
              f"- Claim: K oscillates less than T0 (Fig. 4F: position variance). Paired "
              f"difference T0 - K of the position std after convergence: {_ci(t0_std, 3, ' m')} "
              f"over {t0_std['n']} seeds: {_holds(calmer)}. Other oscillation measures: mean "
              f"speed T0 - K {_ci(t0_speed, 3, ' m/s')} "
              f"({_holds(_significant_positive(t0_speed))}), direction reversals T0 - K "
              f"{_ci(t0_rev, 1, ' /min')} ({_holds(_significant_positive(t0_rev))}).",
              f"- Claim: T0 launches an extra relay on a noise spike that the true signal did not "
              f"need (near t = 80 s in the paper). Measured: unneeded take-offs per run T0 "
              f"{_ci(t0_unneeded)}, K {_ci(k_unneeded)}; all launch times in the T0 runs "
              f"with an unneeded one: "
              + (", ".join(f"{t:.0f}" for t in sorted(late)[:40]) or "none") + " s: "
              + _holds(bool(t0_unneeded["mean"] and t0_unneeded["mean"] > (k_unneeded["mean"] or 0)))
              + ".", ""]
    lines += flights_markdown(flights, replicates) + flight_policies_markdown(flight_eval)
    return "\n".join(lines) + "\n"


def _span(values: list[float], digits: int = 2) -> str:
    return f"{min(values):.{digits}f}-{max(values):.{digits}f}"


def _range_of(stats: list[LinkStatistics], key: str) -> list[float]:
    return [v for s in stats for v in np.atleast_1d(getattr(s, key))]


def flights_markdown(flights: dict[str, list[LinkStatistics]], replicates: int) -> list[str]:
    """The real-flight section: the logs' statistics beside each preset's, computed alike."""
    real = list(REAL_FLIGHTS.values())
    lines = ["## Fig. 6B: the real flights (4 drones, 3 links)", "",
             f"The authors' two logged flights against `{FLIGHT_POLICY}` (their firmware's law) on "
             f"`{FLIGHT_SCENARIO}`, {replicates} seeds per radio preset (0..{replicates - 1}, as above). "
             "Both are measured the same "
             f"way (`uchain_marl/eval/flights.py`): each link's RSSI as its back drone's Kalman "
             f"filter holds it, one sample every {PING_PERIOD_S:g} s (the logs' ping interval), "
             f"truncated to an integer (the firmware sends a `uint8`), over the last {WINDOW_S:g} s "
             "(ending at the last sample with every link), samples with every link only. Std: "
             "each link's standard deviation; step: that of its change from one sample to the "
             "next; ranges are over flights (or seeds) and links, means in brackets.", "",
             "| source | worst link mean dB | link means dB | link std dB | step std dB | step / std |",
             "|---|---|---|---|---|---|"]

    def row(name: str, stats: list[LinkStatistics]) -> str:
        std, step = _range_of(stats, "link_std_db"), _range_of(stats, "step_std_db")
        ratio = [b / a for a, b in zip(std, step, strict=True) if a > 0]
        return (f"| {name} | {_span(_range_of(stats, 'worst_mean_db'))} | "
                f"{_span(_range_of(stats, 'link_mean_db'), 1)} | {_span(std)} ({np.mean(std):.2f}) | "
                f"{_span(step)} ({np.mean(step):.2f}) | "
                + (f"{np.mean(ratio):.2f}" if ratio else "-") + " |")

    lines.append(row("real flights (" + ", ".join(REAL_FLIGHTS) + ")", real))
    for preset, stats in flights.items():
        lines.append(row(f"`{preset}` preset", stats))
    real_std, real_step = _range_of(real, "link_std_db"), _range_of(real, "step_std_db")
    lines.append("")
    for preset, stats in flights.items():
        std = float(np.mean(_range_of(stats, "link_std_db")))
        step = float(np.mean(_range_of(stats, "step_std_db")))
        inside = min(real_std) <= std <= max(real_std) and min(real_step) <= step <= max(real_step)
        lines.append(f"- `{preset}`: mean link std {std:.2f} dB and step std {step:.2f} dB against the "
                     f"real {min(real_std):.2f}-{max(real_std):.2f} and {min(real_step):.2f}-"
                     f"{max(real_step):.2f}: in the real ranges {_holds(inside)}.")
    lines.append("")
    return lines


def flight_policies_markdown(summary: dict) -> list[str]:
    """The relay laws on the calibrated preset: ``uchain eval``'s summary of FLIGHT_SCENARIO."""
    sc, ref = FLIGHT_SCENARIO, summary["reference"]
    lines = [f"### The relay laws under `firmware-flight` (`{sc}`)", "",
             f"Whole-episode bottleneck gap to the oracle, and its paired difference to {ref} on the "
             "same seeds; converged: runs whose true spread stays under 3 dB; relays launched "
             "(the oracle's count); unneeded take-offs; connected fraction "
             "(docs/research/real-flights.md).", "",
             f"| policy | gap dB | gap - {ref} dB | converged % | relays (oracle) | unneeded take-offs | "
             "connected |", "|---|---|---|---|---|---|---|"]
    for policy in summary["scenarios"][sc]["policies"]:
        paired = "-" if policy == ref else _ci(_paired(summary, sc, policy, "bottleneck_gap_db"))
        conv = _stat(summary, sc, policy, "converged")
        lines.append(f"| {policy} | {_ci(_stat(summary, sc, policy, 'bottleneck_gap_db'))} | {paired} | "
                     f"{100 * conv['mean']:.0f} | {_ci(_stat(summary, sc, policy, 'relays_launched'), 1)} "
                     f"({_ci(_stat(summary, sc, policy, 'oracle_relays'), 1)}) | "
                     f"{_ci(_stat(summary, sc, policy, 'unneeded_takeoffs'), 1)} | "
                     f"{_ci(_stat(summary, sc, policy, 'connected_fraction'), 3)} |")
    lines.append("")
    return lines


def _instant_fraction(records: list[dict], scenario: str, policy: str) -> float:
    """Fraction of runs converged under the rule without the moving average."""
    sel = [r for r in records if r["metrics"]["scenario"] == scenario and r["metrics"]["policy"] == policy]
    return float(np.mean([r.get("convergence_time_instant_s") is not None for r in sel])) if sel else math.nan


def _significant_positive(diff: dict) -> bool | None:
    if diff.get("mean") is None or diff.get("ci95") is None:
        return None
    return diff["mean"] - diff["ci95"] > 0
