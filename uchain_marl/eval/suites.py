"""``uchain eval --suite``: a suite's split through the harness, and its per-family table.

The families of the suite (:mod:`uchain_marl.sim.suite`) are the evaluation's
scenarios, ``suite:SUITE/FAMILY``, flown on the split's seeds from its start, so
runs.csv, summary.json, summary.md, resuming and workers are the harness's.
Next to them ``suite.md`` and ``suite.json`` hold, per family and policy
against the reference (uchain-k): the bottleneck gap, the connected fraction,
the position std and the excess relays, each with the paired difference and its
95 % interval (:func:`uchain_marl.eval.report.paired_difference`, the same
seeds), and whether each target holds.

The targets, for a policy against the reference on a family: gap no worse,
connected fraction no lower, position std at most ``STD_RATIO_TARGET`` times
the reference's (the paired difference policy - 0.7 x reference), and no excess
relays (none in any run). A paired target is ``yes`` when the whole interval
lies on the target's side, ``no`` when it lies wholly past it, and ``open`` when
it straddles the bound (the seeds cannot tell).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from ..io import write_json_atomic, write_text_atomic
from ..sim.suite import SPLITS, SUITE_POLICIES, load_suite, split_seeds
from .harness import DEFAULT_REFERENCE, EvalConfig, load_finished, run_evaluation
from .report import CONFIDENCE, paired_difference

#: the largest position std a policy may keep, as a multiple of the reference's
STD_RATIO_TARGET = 0.7
SUITE_TABLE = "suite.md"
SUITE_JSON = "suite.json"
#: the verdicts of a target
YES, NO, OPEN, UNDEFINED = "yes", "no", "open", "n/a"


@dataclass(frozen=True)
class PairedTarget:
    """A target judged on the paired difference ``policy - reference_scale x reference``
    of ``key``: it holds when the difference is at most 0 (``lower``) or at least 0."""

    key: str
    label: str
    lower: bool
    reference_scale: float = 1.0


TARGETS = (
    PairedTarget("bottleneck_gap_db", "gap dB", lower=True),
    PairedTarget("connected_fraction", "connected", lower=False),
    PairedTarget("position_std_m", "pos. std m", lower=True, reference_scale=STD_RATIO_TARGET),
)
EXCESS_KEY = "excess_relays"


def verdict(diff: dict, lower: bool) -> str:
    """``yes``, ``no`` or ``open`` for a paired difference (``describe``'s dict) whose target
    is <= 0 (``lower``) or >= 0; ``n/a`` where no seed defines it."""
    if diff["mean"] is None:
        return UNDEFINED
    half = diff["ci95"]
    if half is None:
        return OPEN
    low, high = diff["mean"] - half, diff["mean"] + half
    good, bad = (high <= 0.0, low > 0.0) if lower else (low >= 0.0, high < 0.0)
    return YES if good else NO if bad else OPEN


def _mean(values: Sequence[float | None]) -> float | None:
    defined = [float(v) for v in values if v is not None]
    return sum(defined) / len(defined) if defined else None


def family_rows(records: Sequence[dict], reference: str) -> list[dict]:
    """Per family and policy (the reference excepted), the targets' values and verdicts."""
    by_cell: dict[tuple[str, str], dict[int, dict]] = {}
    for record in records:
        m = record["metrics"]
        by_cell.setdefault((m["scenario"], m["policy"]), {})[m["seed"]] = m
    families = list(dict.fromkeys(family for family, _ in by_cell))
    policies = list(dict.fromkeys(policy for _, policy in by_cell))
    rows = []
    for family in families:
        ref_rows = by_cell.get((family, reference), {})
        for policy in policies:
            if policy == reference or (family, policy) not in by_cell:
                continue
            runs = by_cell[(family, policy)]
            row: dict = {"family": family, "policy": policy, "runs": len(runs), "targets": {}}
            for target in TARGETS:
                diff = paired_difference(runs, ref_rows, target.key, target.reference_scale)
                row["targets"][target.key] = {
                    "policy_mean": _mean([m.get(target.key) for m in runs.values()]),
                    "reference_mean": _mean([m.get(target.key) for m in ref_rows.values()]),
                    "reference_scale": target.reference_scale,
                    "paired": diff, "holds": verdict(diff, target.lower)}
            excess = [m.get(EXCESS_KEY) for m in runs.values() if m.get(EXCESS_KEY) is not None]
            row["targets"][EXCESS_KEY] = {
                "policy_mean": _mean(excess),
                "reference_mean": _mean([m.get(EXCESS_KEY) for m in ref_rows.values()]),
                "runs_with_excess": sum(1 for v in excess if v > 0),
                "paired": paired_difference(runs, ref_rows, EXCESS_KEY),
                "holds": UNDEFINED if not excess else YES if max(excess) <= 0 else NO}
            row["all_hold"] = all(t["holds"] == YES for t in row["targets"].values())
            rows.append(row)
    return rows


def _number(value: float | None, digits: int) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def _interval(diff: dict, digits: int) -> str:
    if diff["mean"] is None:
        return "-"
    if diff["ci95"] is None:
        return f"{diff['mean']:+.{digits}f}"
    return (f"{diff['mean']:+.{digits}f} [{diff['mean'] - diff['ci95']:+.{digits}f}, "
            f"{diff['mean'] + diff['ci95']:+.{digits}f}]")


#: decimals shown per target
DIGITS = {"bottleneck_gap_db": 2, "connected_fraction": 3, "position_std_m": 3, EXCESS_KEY: 2}


def suite_markdown(rows: Sequence[dict], suite_name: str, split: str, seeds: Sequence[int],
                   dynamics: str | None, reference: str) -> str:
    """suite.md: one table row per family and policy, then each policy's count of families
    where every target holds."""
    flight = dynamics or "each family's own"
    lines = [f"## Suite `{suite_name}`, {split} split, {flight} dynamics", "",
             f"Seeds {seeds[0]} .. {seeds[-1]} ({len(seeds)} per family, the same for every policy). "
             f"Cells: policy / {reference} means, then the paired difference policy - {reference} "
             f"(position std: policy - {STD_RATIO_TARGET:g} x {reference}) with its "
             f"{100 * CONFIDENCE:.0f} % interval over the seeds both define, and whether the "
             f"target holds: yes (the whole interval on the target's side), no (wholly past it), "
             f"open (it straddles the bound). Excess relays: the policy's mean ({reference}'s) and "
             f"the runs with any; the target is none.", "",
             "| family | policy | gap dB | gap diff | connected | connected diff | pos. std m | "
             f"std - {STD_RATIO_TARGET:g} x ref | excess relays | all targets |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for row in rows:
        cells = [row["family"], row["policy"]]
        for target in TARGETS:
            t = row["targets"][target.key]
            digits = DIGITS[target.key]
            cells += [f"{_number(t['policy_mean'], digits)} / {_number(t['reference_mean'], digits)}",
                      f"{_interval(t['paired'], digits)} {t['holds']}"]
        excess = row["targets"][EXCESS_KEY]
        cells += [f"{_number(excess['policy_mean'], 2)} ({_number(excess['reference_mean'], 2)}), "
                  f"{excess['runs_with_excess']}/{row['runs']} runs {excess['holds']}",
                  YES if row["all_hold"] else NO]
        lines.append("| " + " | ".join(cells) + " |")
    lines.append("")
    families = list(dict.fromkeys(row["family"] for row in rows))
    for policy in dict.fromkeys(row["policy"] for row in rows):
        held = [row["family"] for row in rows if row["policy"] == policy and row["all_hold"]]
        lines.append(f"- {policy}: every target holds on {len(held)} of {len(families)} families"
                     + (f" ({', '.join(held)})" if held else "") + ".")
    return "\n".join(lines) + "\n"


def run_suite(suite_spec: str, out: Path, split: str = "test", replicates: int | None = None,
              policies: Sequence[str] = SUITE_POLICIES, dynamics: str | None = None,
              workers: int | None = None, progress: bool = True, figures: bool = True,
              ray_address: str | None = None) -> tuple[dict, list[dict]]:
    """Evaluate a suite's split (its families as the scenarios, ``replicates`` seeds from the
    split's start, default the suite's ``test_seeds``) and write suite.md and suite.json next
    to the harness's files; returns the harness's summary and the table's rows."""
    suite = load_suite(suite_spec)
    count = suite.test_seeds if replicates is None else replicates
    seeds = split_seeds(split, count)
    config = EvalConfig(suite.references(), tuple(policies), count, seeds[0], dynamics)
    reference = DEFAULT_REFERENCE if DEFAULT_REFERENCE in config.policies else config.policies[0]
    summary = run_evaluation(config, out, workers=workers, reference=reference, progress=progress,
                             figures=figures, ray_address=ray_address)
    done = load_finished(out, config.plan(), config.fingerprint()["hash"])
    rows = family_rows([done[spec.run_id] for spec in config.plan()], reference)
    write_json_atomic(out / SUITE_JSON, {"suite": suite.name, "split": split,
                                         "split_range": list(SPLITS[split]), "seeds": [seeds[0], seeds[-1]],
                                         "dynamics": dynamics, "reference": reference,
                                         "std_ratio_target": STD_RATIO_TARGET, "rows": rows})
    write_text_atomic(out / SUITE_TABLE, suite_markdown(rows, suite.name, split, seeds, dynamics, reference))
    return summary, rows
