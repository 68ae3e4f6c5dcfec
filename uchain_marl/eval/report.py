"""Summaries of an evaluation: runs.csv, summary.json, summary.md and figures.

Per policy x scenario and metric: the number of runs where it is defined, the
mean with a 95 % confidence interval (Student t; Wilson for proportions such
as ``converged``), the median and the range. Paired differences against a
reference policy use the runs of the same seed (mean difference, its 95 % CI
and the number of pairs where both are defined).
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ..io import write_json_atomic, write_text_atomic
from .metrics import ALL_METRIC_KEYS

#: confidence level of every interval
CONFIDENCE = 0.95
#: keys that are labels, not measures
LABEL_KEYS = ("scenario", "policy", "seed")
#: keys summarised as proportions
PROPORTION_KEYS = ("converged",)
#: the columns of summary.md, in order, with their headings
TABLE_COLUMNS = (
    ("converged", "converged %"),
    ("convergence_time_s", "conv. time s"),
    ("position_std_m", "pos. std m"),
    ("mean_speed_mps", "speed m/s"),
    ("direction_reversals_per_min", "reversals /min"),
    ("bottleneck_gap_db", "gap dB"),
    ("settled_bottleneck_gap_db", "settled gap dB"),
    ("placement_gap_db", "placement gap dB"),
    ("relays_launched", "relays"),
    ("oracle_relays", "oracle relays"),
    ("unneeded_takeoffs", "unneeded take-offs"),
    ("noise_triggered_takeoffs", "noise-triggered take-offs"),
    ("connected_fraction", "connected"),
)


def t_quantile(n: int) -> float:
    """Two-sided Student t quantile at CONFIDENCE for n samples (n - 1 dof)."""
    from scipy import stats

    return float(stats.t.ppf(0.5 + CONFIDENCE / 2, n - 1))


def describe(values: Sequence[float]) -> dict:
    """n, mean, 95 % CI half-width, median, min, max of the defined values."""
    arr = np.asarray([v for v in values if v is not None], dtype=float)
    n = int(len(arr))
    if n == 0:
        return {"n": 0, "mean": None, "ci95": None, "median": None, "min": None, "max": None}
    half = float(t_quantile(n) * arr.std(ddof=1) / math.sqrt(n)) if n > 1 else None
    return {"n": n, "mean": float(arr.mean()), "ci95": half, "median": float(np.median(arr)),
            "min": float(arr.min()), "max": float(arr.max())}


def describe_proportion(values: Sequence[bool | None]) -> dict:
    """Proportion of true values with its Wilson 95 % interval."""
    from scipy import stats

    arr = [bool(v) for v in values if v is not None]
    n = len(arr)
    if n == 0:
        return {"n": 0, "mean": None, "low": None, "high": None}
    p = sum(arr) / n
    z = float(stats.norm.ppf(0.5 + CONFIDENCE / 2))
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return {"n": n, "mean": p, "low": max(centre - half, 0.0), "high": min(centre + half, 1.0)}


def summarise(records: Sequence[dict], reference: str) -> dict:
    """summary.json's content: per scenario, per policy, per metric; paired differences."""
    metrics = [r["metrics"] for r in records]
    scenarios = list(dict.fromkeys(m["scenario"] for m in metrics))
    policies = list(dict.fromkeys(m["policy"] for m in metrics))
    measure_keys = [k for k in ALL_METRIC_KEYS if k not in LABEL_KEYS]
    out: dict = {"reference": reference, "confidence": CONFIDENCE, "scenarios": {}}
    for scenario in scenarios:
        per_policy = {}
        by_seed: dict[str, dict[int, dict]] = {}
        for policy in policies:
            rows = [m for m in metrics if m["scenario"] == scenario and m["policy"] == policy]
            by_seed[policy] = {m["seed"]: m for m in rows}
            stats = {}
            for key in measure_keys:
                values = [m.get(key) for m in rows]
                stats[key] = (describe_proportion(values) if key in PROPORTION_KEYS
                              else describe([_num(v) for v in values]))
            per_policy[policy] = {"runs": len(rows), "metrics": stats}
        paired = {}
        ref_rows = by_seed.get(reference, {})
        for policy in policies:
            if policy == reference:
                continue
            paired[policy] = {key: paired_difference(by_seed[policy], ref_rows, key)
                              for key in measure_keys}
        out["scenarios"][scenario] = {"policies": per_policy, f"paired_vs_{reference}": paired}
    return out


def paired_difference(rows: dict[int, dict], reference_rows: dict[int, dict], key: str,
                      reference_scale: float = 1.0) -> dict:
    """:func:`describe` of ``rows[seed][key] - reference_scale * reference_rows[seed][key]`` over
    the seeds where both define the metric (the paired comparison of the same seeds).

    ``rows`` and ``reference_rows`` map a seed to its run's metrics; a scale other than 1
    compares against a multiple of the reference (e.g. 0.7 of its position std).
    """
    pairs = [(_num(m.get(key)), _num(reference_rows[seed].get(key)))
             for seed, m in rows.items() if seed in reference_rows]
    return describe([a - reference_scale * b for a, b in pairs if a is not None and b is not None])


def _num(value):
    if value is None:
        return None
    return float(value)


def _fmt(stat: dict, key: str, digits: int = 2) -> str:
    if stat.get("mean") is None:
        return "-"
    if key in PROPORTION_KEYS:
        return f"{100 * stat['mean']:.0f} [{100 * stat['low']:.0f}, {100 * stat['high']:.0f}]"
    ci = stat.get("ci95")
    text = f"{stat['mean']:.{digits}f}" + (f" ± {ci:.{digits}f}" if ci is not None else "")
    if stat["n"] and key == "convergence_time_s":
        text += f" (med {stat['median']:.1f}, n={stat['n']})"
    return text


def summary_markdown(summary: dict, title: str = "uchain eval") -> str:
    ref = summary["reference"]
    lines = [f"# {title}", "",
             f"Mean ± 95 % CI half-width (Student t) per policy; `converged %` with its Wilson "
             f"95 % interval. Paired differences: policy minus {ref}, same seeds.", ""]
    for scenario, block in summary["scenarios"].items():
        lines += [f"## {scenario}", ""]
        header = "| policy | runs | " + " | ".join(h for _, h in TABLE_COLUMNS) + " |"
        lines += [header, "|" + "---|" * (len(TABLE_COLUMNS) + 2)]
        for policy, stats in block["policies"].items():
            cells = [_fmt(stats["metrics"][k], k) for k, _ in TABLE_COLUMNS]
            lines.append(f"| {policy} | {stats['runs']} | " + " | ".join(cells) + " |")
        paired = block[f"paired_vs_{ref}"]
        if paired:
            lines += ["", f"Paired differences vs {ref} (policy - {ref}):", "",
                      "| policy | " + " | ".join(h for k, h in TABLE_COLUMNS) + " |",
                      "|" + "---|" * (len(TABLE_COLUMNS) + 1)]
            for policy, diffs in paired.items():
                cells = [_fmt(diffs[k], "diff") + (f" (n={diffs[k]['n']})" if diffs[k]["n"] else "")
                         for k, _ in TABLE_COLUMNS]
                lines.append(f"| {policy} | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def write_summaries(out: Path, config, records: Sequence[dict], reference: str,
                    figures: bool = True) -> dict:
    """runs.csv, summary.json, summary.md and (optionally) the figures."""
    write_runs_csv(out / "runs.csv", records)
    summary = summarise(records, reference)
    summary["config"] = {"scenarios": list(config.scenarios), "policies": list(config.policies),
                         "replicates": config.replicates, "first_seed": config.first_seed,
                         "dynamics": config.dynamics}
    write_json_atomic(out / "summary.json", summary)
    write_text_atomic(out / "summary.md", summary_markdown(summary))
    if figures:
        from .figures import evaluation_figures

        summary["figures"] = [str(p) for p in evaluation_figures(out, records)]
    return summary


def write_runs_csv(path: Path, records: Sequence[dict]) -> None:
    """One row per run, the metric keys as columns (empty cell = null)."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(ALL_METRIC_KEYS)
    for record in records:
        m = record["metrics"]
        writer.writerow(["" if m.get(k) is None else _csv_value(m[k]) for k in ALL_METRIC_KEYS])
    write_text_atomic(path, buf.getvalue())


def _csv_value(value) -> str:
    if isinstance(value, float):
        return repr(round(value, 9))
    return str(value)
