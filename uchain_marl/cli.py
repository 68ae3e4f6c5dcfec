"""The ``uchain`` command (README.md: a short tour).

Each subcommand lives in its own module exposing ``add_parser(subparsers)`` and
``run(args) -> int``; this file only dispatches. Expected problems (bad
scenario, unknown policy, unusable file) exit with code 2 and one line naming
the problem, never a traceback.
"""

from __future__ import annotations

import argparse
import csv
import importlib
import os
import sys
from pathlib import Path

import numpy as np

from . import limits
from .cliargs import OneLineParser, output_folder, seed
from .errors import UChainError
from .io import open_atomic, write_json_atomic

#: subcommand modules, in help order; each exposes add_parser() and run()
COMMAND_MODULES = (
    "uchain_marl.cli",  # simulate, scenarios, policies (below)
    "uchain_marl.eval.cli",
    "uchain_marl.train.cli",
    "uchain_marl.deploy.cli",
    "uchain_marl.robust.cli",
)


# ------------------------------------------------------------------ simulate
def _trace_csv(trace, path: Path) -> None:
    """A wide CSV of the trace for spreadsheets (the .npz is the full record)."""
    t = trace["time_s"]
    n_links = trace["link_true_db"].shape[1]
    header = ["time_s"] + [f"position_{i}_m" for i in range(trace["position_m"].shape[1])]
    for kind in ("true", "raw", "filtered"):
        header += [f"link_{i}_{kind}_db" for i in range(n_links)]
    header += [f"relay_{r + 1}_status" for r in range(trace["status"].shape[1])]
    with open_atomic(path, "w") as fh:
        writer = csv.writer(fh)
        writer.writerow(header)
        for k in range(len(t)):
            row = [f"{t[k]:.3f}"] + [f"{v:.4f}" for v in trace["position_m"][k]]
            for kind in ("link_true_db", "link_raw_db", "link_filtered_db"):
                row += ["" if np.isnan(v) else f"{v:.3f}" for v in trace[kind][k]]
            row += [str(int(v)) for v in trace["status"][k]]
            writer.writerow(row)


def cmd_simulate(args: argparse.Namespace) -> int:
    from .eval.metrics import compute_metrics
    from .plots import episode_figure
    from .runner import run_episode
    from .sim.scenario import load_scenario

    scenario = load_scenario(args.tunnel or args.scenario)
    trace = run_episode(scenario, args.policy, seed=args.seed, dynamics=args.dynamics)
    metrics = compute_metrics(trace)
    launches = trace.launch_times_s()
    out = args.out or Path("out") / limits.path_component(
        f"{scenario.name}-{metrics['policy']}-{trace.meta['seed']}")
    out.mkdir(parents=True, exist_ok=True)
    trace.meta["launch_times_s"] = launches
    trace.save(out / "trace.npz")
    _trace_csv(trace, out / "trace.csv")
    write_json_atomic(out / "metrics.json", metrics, indent=2)
    episode_figure(trace, out / "figure.png", scenario.tunnel_for_seed(trace.meta["seed"]))
    final = trace["link_true_db"][-1]
    final = final[~np.isnan(final)]
    conv = metrics["convergence_time_s"]
    spread = metrics["position_std_m"]
    print(f"{scenario.name} / {metrics['policy']} / seed {metrics['seed']}: "
          f"{metrics['duration_s']:.0f} s, {metrics['relays_launched']} relays launched "
          f"(at {', '.join(f'{x:.1f}' for x in launches) or 'none'} s)")
    print(f"  final links (true RSSI): {', '.join(f'{v:.1f}' for v in final)} dB; "
          f"bottleneck mean {metrics['bottleneck_rssi_mean']:.1f} dB")
    print(f"  converged: {'yes' if metrics['converged'] else 'no'}"
          + (f" after {conv:.1f} s" if conv is not None else "")
          + (f", position std {spread:.3f} m" if spread is not None else "")
          + f"; connected {100 * metrics['connected_fraction']:.1f} % of steps")
    if metrics.get("bottleneck_gap_db") is not None:
        print(f"  bottleneck gap to the oracle: {metrics['bottleneck_gap_db']:.2f} dB; "
              f"oracle relays {metrics['oracle_relays']}")
    print(f"  wrote {out}/metrics.json, trace.npz, trace.csv, figure.png")
    return 0


def cmd_scenarios(args: argparse.Namespace) -> int:
    from .sim.scenario import load_scenario, preset_names

    for name in preset_names():
        scn = load_scenario(name)
        print(f"{name:15s} {scn.description}")
    return 0


def cmd_policies(args: argparse.Namespace) -> int:
    from .policies.registry import policy_names

    for name, desc in policy_names().items():
        print(f"{name:17s} {desc}")
    return 0


def cmd_validate(args: argparse.Namespace) -> int:
    """Load every file named, as the commands that use it would, and say what it holds."""
    from .policies.registry import make_policy
    from .sim.scenario import load_scenario
    from .train.config import load_config

    if not (args.scenario or args.policy or args.config):
        raise UChainError("validate: name at least one --scenario, --policy or --config")
    for spec in args.scenario:
        scn = load_scenario(spec)
        print(f"{spec}: scenario {scn.name}: {scn.relays} relays, {scn.duration_s:g} s, "
              f"{len(scn.faults)} faults")
    for spec in args.policy:
        pol = make_policy(spec)
        print(f"{spec}: policy {pol.name}")
    for spec in args.config:
        config = load_config(spec)
        print(f"{spec}: training config: {len(config.groups)} groups, {config.total_timesteps} timesteps")
    return 0


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("simulate", help="fly one episode and write metrics, a trace and a figure")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--scenario", help="preset name or scenario JSON file")
    src.add_argument("--tunnel", help="scenario JSON file (same as --scenario FILE)")
    p.add_argument("--policy", default="uchain-k", help="policy name or learned-policy path")
    p.add_argument("--seed", type=seed, default=None, help="episode seed (default: the scenario's)")
    p.add_argument("--dynamics", choices=("2d", "centerline"), default=None,
                   help="2-D with ToF centering (default) or the fast centerline mode")
    p.add_argument("--out", type=output_folder, help="output folder (default out/SCENARIO-POLICY-SEED)")
    p.set_defaults(func=cmd_simulate)
    p = sub.add_parser("validate", help="check scenario, policy and training-config files without "
                                         "running them (exit 2 names the file and the field)")
    p.add_argument("--scenario", action="append", default=[], help="a preset or scenario file (repeatable)")
    p.add_argument("--policy", action="append", default=[], help="a policy name or file (repeatable)")
    p.add_argument("--config", action="append", default=[], help="a training config file (repeatable)")
    p.set_defaults(func=cmd_validate)
    p = sub.add_parser("scenarios", help="list the scenario presets")
    p.set_defaults(func=cmd_scenarios)
    p = sub.add_parser("policies", help="list the policies")
    p.set_defaults(func=cmd_policies)


def run(args: argparse.Namespace) -> int:
    return args.func(args)


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(
        prog="uchain", description="Simulate, train, evaluate and deploy U-Chain relay chains."
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMAND_MODULES:
        module = sys.modules[__name__] if name == __name__ else importlib.import_module(name)
        module.add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("uchain: interrupted", file=sys.stderr)
        return 130
    except UChainError as exc:
        _error_line(str(exc))
        return 2
    except OSError as exc:  # a file or folder the user named cannot be read or written
        where = exc.filename if exc.filename is not None else "file system"
        _error_line(f"{where}: {exc.strerror or exc}")
        return 2
    except ValueError as exc:
        # a bad parameter reported by the library (e.g. RadioParams validation)
        if os.environ.get("UCHAIN_DEBUG"):
            raise
        _error_line(f"{exc} (set UCHAIN_DEBUG=1 for a traceback)")
        return 2


def _error_line(message: str) -> None:
    """Print ``uchain: error: MESSAGE`` as one line (line breaks in names shown escaped)."""
    print(f"uchain: error: {limits.one_line(message)}", file=sys.stderr)


if __name__ == "__main__":
    sys.exit(main())
