"""``uchain eval``, ``uchain reproduce`` and ``uchain tune-kalman``."""

from __future__ import annotations

import argparse
import signal
import time
from pathlib import Path

from ..cliargs import check_seed_span, output_folder, positive_int, seed, workers


def _interrupt_on_sigterm() -> None:
    """Turn SIGTERM into KeyboardInterrupt, so the worker pool is shut down, not orphaned."""

    def handler(signum, frame):
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, handler)


def _names(text: str) -> tuple[str, ...]:
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    if not names:
        raise argparse.ArgumentTypeError("expected a comma-separated list of names")
    return names


def cmd_eval(args: argparse.Namespace) -> int:
    from .harness import EvalConfig, run_evaluation

    _interrupt_on_sigterm()
    check_seed_span(args.first_seed, args.replicates, "--first-seed")
    config = EvalConfig(args.scenarios, args.policies, args.replicates, args.first_seed, args.dynamics)
    out = Path(args.out) if args.out else Path("out") / "eval"
    started = time.perf_counter()
    summary = run_evaluation(config, out, workers=args.workers, reference=args.reference,
                             progress=not args.no_progress, figures=not args.no_figures,
                             ray_address=args.ray)
    wall = time.perf_counter() - started
    for scenario, block in summary["scenarios"].items():
        for policy, stats in block["policies"].items():
            m = stats["metrics"]
            conv = m["converged"]["mean"]
            ct = m["convergence_time_s"]
            gap = m["bottleneck_gap_db"]
            print(f"{scenario:15s} {policy:16s} runs {stats['runs']:3d}  converged "
                  f"{100 * conv:5.1f} %  conv. time median "
                  + (f"{ct['median']:6.1f} s" if ct["median"] is not None else "     - ")
                  + "  gap " + (f"{gap['mean']:5.2f} dB" if gap["mean"] is not None else "-"))
    print(f"wrote {out}/runs.csv, summary.json, summary.md"
          + (", figures" if not args.no_figures else "") + f" ({wall:.0f} s)")
    return 0


def cmd_reproduce(args: argparse.Namespace) -> int:
    from .reproduce import reproduce

    _interrupt_on_sigterm()
    out = Path(args.out) if args.out else Path("out") / "reproduce"
    report = reproduce(out, replicates=args.replicates, workers=args.workers,
                       progress=not args.no_progress,
                       report_path=Path(args.report) if args.report else None)
    print(f"wrote {report}")
    return 0


def cmd_tune_kalman(args: argparse.Namespace) -> int:
    from .tuning import tune_kalman

    out = Path(args.out) if args.out else Path("out") / "tune-kalman"
    result = tune_kalman(args.scenarios, seeds=args.seeds, policy=args.policy, out=out,
                         workers=args.workers, progress=not args.no_progress)
    best = result["best"]
    print(f"best over {result['links_steps']} link-steps: A = {best['kalman_a_db_per_m']} dB/m, "
          f"Q = {best['kalman_q_db2']} dB^2, R = {best['kalman_r_db2']} dB^2, "
          f"P0 = {best['kalman_p0_db2']} dB^2: RMSE {best['rmse_db']:.3f} dB "
          f"(preset: {result['preset']['rmse_db']:.3f} dB; raw RSSI: {result['raw_rmse_db']:.3f} dB)")
    print(f"wrote {out}/tuning.json, tuning.md")
    return 0


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("eval", help="scenarios x policies x seeds: metrics, summaries, figures")
    p.add_argument("--scenarios", type=_names, required=True, help="comma-separated names or files")
    p.add_argument("--policies", type=_names, required=True, help="comma-separated policy names")
    p.add_argument("--replicates", type=positive_int, default=30, help="seeds per pair (default 30)")
    p.add_argument("--first-seed", type=seed, default=0, help="seed of replicate 0 (default 0)")
    p.add_argument("--workers", type=workers, default=None,
                   help="parallel processes (default: all cores); with --ray, the CPUs of a local Ray")
    p.add_argument("--ray", nargs="?", const="local", default=None, metavar="ADDRESS",
                   help="run the runs as Ray tasks: alone, on a Ray started here for the call; with "
                   "an address (auto, HOST:PORT, ray://HOST:PORT), on that cluster (pip install -e '.[ray]')")
    p.add_argument("--out", type=output_folder, help="output folder (default out/eval); a re-run resumes it")
    p.add_argument("--reference", default=None,
                   help="policy of the paired differences (default uchain-k when listed)")
    p.add_argument("--dynamics", choices=("2d", "centerline"), default=None,
                   help="override the scenarios' dynamics")
    p.add_argument("--no-figures", action="store_true", help="skip the figures")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_eval)

    p = sub.add_parser("reproduce", help="the paper's Fig. 4 experiment, its real flights (Fig. 6B) "
                                          "against each radio preset, and a report on its claims")
    p.add_argument("--replicates", type=positive_int, default=30, help="runs per map and policy")
    p.add_argument("--workers", type=workers, default=None, help="parallel processes")
    p.add_argument("--out", type=output_folder,
                   help="output folder (default out/reproduce); a re-run resumes it")
    p.add_argument("--report", help="where to write the report (default OUT/reproduction.md)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_reproduce)

    p = sub.add_parser("tune-kalman", help="choose the Kalman A, Q, R by replaying simulated runs")
    p.add_argument("--scenarios", type=_names, default=("paper-explore", "paper-a", "paper-b", "paper-c"),
                   help="scenarios to record (default the paper's four)")
    p.add_argument("--seeds", type=positive_int, default=8, help="recorded runs per scenario")
    p.add_argument("--policy", default="uchain-k", help="policy flown while recording")
    p.add_argument("--workers", type=workers, default=None, help="parallel processes")
    p.add_argument("--out", type=output_folder, help="output folder (default out/tune-kalman)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_tune_kalman)


def run(args: argparse.Namespace) -> int:
    return args.func(args)
