"""Figures of an evaluation (paper Fig. 4E/F and more), drawn from the run records.

- ``convergence_time.png``: boxplots of the convergence time per policy (Fig. 4E);
- ``position_std.png``: boxplots of the relays' position std after convergence (Fig. 4F);
- ``bottleneck.png``: median bottleneck over time per policy (interquartile band)
  with the oracle's (dashed);
- ``relays_launched.png``: how many runs launched each number of relays, per policy.

One panel per scenario. Matplotlib is imported only here (headless Agg backend).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ..plots import _pyplot


def _grouped(records: Sequence[dict]) -> tuple[list[str], list[str]]:
    scenarios = list(dict.fromkeys(r["metrics"]["scenario"] for r in records))
    policies = list(dict.fromkeys(r["metrics"]["policy"] for r in records))
    return scenarios, policies


def _panels(plt, n: int, height: float = 3.6):
    fig, axes = plt.subplots(1, n, figsize=(max(4.2 * n, 5.0), height), squeeze=False,
                             constrained_layout=True)
    return fig, axes[0]


def _boxplot(path: Path, records: Sequence[dict], key: str, ylabel: str, title: str) -> Path:
    plt = _pyplot()
    scenarios, policies = _grouped(records)
    fig, axes = _panels(plt, len(scenarios))
    for ax, scenario in zip(axes, scenarios, strict=True):
        data, labels = [], []
        for policy in policies:
            values = [r["metrics"][key] for r in records
                      if r["metrics"]["scenario"] == scenario and r["metrics"]["policy"] == policy
                      and r["metrics"][key] is not None]
            runs = sum(1 for r in records if r["metrics"]["scenario"] == scenario
                       and r["metrics"]["policy"] == policy)
            data.append(values)
            labels.append(f"{policy}\n({len(values)}/{runs})")
        ax.boxplot([d if d else [np.nan] for d in data], showfliers=True)
        ax.set_xticks(range(1, len(labels) + 1), labels, fontsize=8)
        ax.set_title(scenario)
        ax.set_ylabel(ylabel)
        ax.grid(axis="y", alpha=0.3)
    fig.suptitle(title + " (runs where defined / runs)")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _bottleneck(path: Path, records: Sequence[dict]) -> Path:
    plt = _pyplot()
    scenarios, policies = _grouped(records)
    colors = plt.get_cmap("tab10")
    fig, axes = _panels(plt, len(scenarios))
    for ax, scenario in zip(axes, scenarios, strict=True):
        for p, policy in enumerate(policies):
            rows = [r["series"] for r in records
                    if r["metrics"]["scenario"] == scenario and r["metrics"]["policy"] == policy]
            if not rows:
                continue
            n = min(len(s["time_s"]) for s in rows)
            t = np.asarray(rows[0]["time_s"][:n])
            b = np.asarray([s["bottleneck_db"][:n] for s in rows])
            o = np.asarray([s["oracle_db"][:n] for s in rows])
            c = colors(p % 10)
            ax.plot(t, np.median(b, axis=0), color=c, lw=1.5, label=policy)
            ax.fill_between(t, *np.percentile(b, [25, 75], axis=0), color=c, alpha=0.2, lw=0)
            ax.plot(t, np.median(o, axis=0), color=c, lw=1.0, ls="--")
        ax.set_title(f"{scenario}: bottleneck (solid), oracle (dashed)", fontsize=9)
        ax.set_xlabel("time (s)")
        ax.set_ylabel("worst true link RSSI (dB)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _relays(path: Path, records: Sequence[dict]) -> Path:
    plt = _pyplot()
    scenarios, policies = _grouped(records)
    fig, axes = _panels(plt, len(scenarios))
    for ax, scenario in zip(axes, scenarios, strict=True):
        rows = [r["metrics"] for r in records if r["metrics"]["scenario"] == scenario]
        counts = sorted({m["relays_launched"] for m in rows})
        width = 0.8 / max(len(policies), 1)
        for p, policy in enumerate(policies):
            launched = [m["relays_launched"] for m in rows if m["policy"] == policy]
            heights = [launched.count(c) for c in counts]
            ax.bar(np.arange(len(counts)) + p * width, heights, width, label=policy)
        oracle = sorted({m["oracle_relays"] for m in rows if m["oracle_relays"] is not None})
        ax.set_xticks(np.arange(len(counts)) + 0.4 - width / 2, [str(c) for c in counts])
        ax.set_xlabel("relays launched" + (f" (oracle: {', '.join(map(str, oracle))})"
                                           if oracle else ""))
        ax.set_ylabel("runs")
        ax.set_title(scenario)
        ax.legend(fontsize=8)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def evaluation_figures(out: Path, records: Sequence[dict]) -> list[Path]:
    """Write the four figures into ``out``; returns their paths."""
    out = Path(out)
    return [
        _boxplot(out / "convergence_time.png", records, "convergence_time_s",
                 "convergence time (s)", "Convergence time (paper Fig. 4E)"),
        _boxplot(out / "position_std.png", records, "position_std_m",
                 "position std after convergence (m)", "Relay position spread (paper Fig. 4F)"),
        _bottleneck(out / "bottleneck.png", records),
        _relays(out / "relays_launched.png", records),
    ]
