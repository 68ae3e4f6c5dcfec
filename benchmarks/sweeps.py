"""Robustness sweeps: connected fraction and bottleneck gap to the oracle against
packet loss (0-60 %) and measurement-noise variance (0-12 dB^2), per policy.

Every grid value flies ``--seeds`` episodes of ``--scenario`` (one batch per
policy and parameter); the other parameter stays at the preset's value, and the
onboard filters keep their preset tuning (the noise is not told to them).
Writes DIR/sweeps.md (tables), DIR/sweeps.json and DIR/sweeps.png.

    .venv/bin/python benchmarks/sweeps.py --out out/sweeps [--seeds 5] [--scenario paper-explore]
"""

import argparse
import json
from pathlib import Path

from uchain_marl.plots import _pyplot
from uchain_marl.robust.harness import (
    NOISE_VAR_GRID_DB2,
    PACKET_LOSS_GRID,
    ROBUST_POLICIES,
    available_policies,
    sweep_rows,
)
from uchain_marl.sim.scenario import load_scenario

SWEEPS = (("packet_loss", PACKET_LOSS_GRID, "packet loss probability"),
          ("noise_var_db2", NOISE_VAR_GRID_DB2, "noise variance (dB^2)"))


def table(rows: list[dict], parameter: str) -> str:
    gap_known = any(r["bottleneck_gap_db"] is not None for r in rows)
    second = "bottleneck gap (dB)" if gap_known else "bottleneck mean (dB; oracle missing)"
    lines = [f"| policy | {parameter} | runs | connected fraction | {second} | relays launched |",
             "|---|---|---|---|---|---|"]
    for r in rows:
        value = r["bottleneck_gap_db"] if gap_known else r["bottleneck_rssi_mean"]
        lines.append(f"| {r['policy']} | {r[parameter]:g} | {r['runs']} | {r['connected_fraction']:.3f} "
                     f"| {value:.2f} | {r['relays_launched']:.2f} |")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True)
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--scenario", default="paper-explore")
    parser.add_argument("--dynamics", choices=("centerline", "2d"), default="centerline")
    args = parser.parse_args()
    if args.seeds < 1:
        parser.error("--seeds: expected a positive integer")
    scn = load_scenario(args.scenario).with_overrides(dynamics=args.dynamics)
    policies, missing = available_policies(ROBUST_POLICIES)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    seeds = list(range(args.seeds))
    results = {p: sweep_rows(scn, policies, seeds, p, grid) for p, grid, _ in SWEEPS}
    text = [f"# Sweeps on {scn.name} ({args.dynamics}), {args.seeds} seeds per point\n"]
    for policy, why in missing.items():
        text.append(f"- {policy}: missing ({why})\n")
    for parameter, _, label in SWEEPS:
        text.append(f"\n## {label}\n\n" + table(results[parameter], parameter))
    (out / "sweeps.md").write_text("".join(text))
    (out / "sweeps.json").write_text(json.dumps({"scenario": scn.name, "seeds": args.seeds,
                                                 "missing_policies": missing, **results}, indent=2))
    plt = _pyplot()
    fig, axes = plt.subplots(2, 2, figsize=(10, 7), sharex="col")
    for col, (parameter, _, label) in enumerate(SWEEPS):
        rows = results[parameter]
        gap_known = any(r["bottleneck_gap_db"] is not None for r in rows)
        for policy in policies:
            mine = [r for r in rows if r["policy"] == policy]
            x = [r[parameter] for r in mine]
            axes[0, col].plot(x, [r["connected_fraction"] for r in mine], "o-", label=policy)
            key = "bottleneck_gap_db" if gap_known else "bottleneck_rssi_mean"
            axes[1, col].plot(x, [r[key] for r in mine], "o-", label=policy)
        axes[0, col].set_ylabel("connected fraction")
        axes[1, col].set_ylabel("bottleneck gap to oracle (dB)" if gap_known else "bottleneck mean (dB)")
        axes[1, col].set_xlabel(label)
        axes[0, col].grid(alpha=0.3)
        axes[1, col].grid(alpha=0.3)
    axes[0, 0].legend()
    fig.suptitle(f"{scn.name} ({args.dynamics}): {args.seeds} seeds per point")
    fig.tight_layout()
    fig.savefig(out / "sweeps.png", dpi=110)
    print("".join(text))
    print(f"wrote {out}/sweeps.md, sweeps.json, sweeps.png")


if __name__ == "__main__":
    main()
