"""``uchain eval``, ``uchain reproduce`` and ``uchain tune-kalman``."""

from __future__ import annotations

import argparse
import signal
import time
from pathlib import Path

from .. import limits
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


#: replicates and first seed of ``uchain eval --scenarios`` unless given
DEFAULT_REPLICATES = 30
DEFAULT_FIRST_SEED = 0


def _run_suite(args: argparse.Namespace) -> tuple[dict, Path, str]:
    """``uchain eval --suite``: the suite's split; returns the summary, the folder and what
    was written besides the harness's files."""
    from ..errors import UChainError
    from ..sim.suite import EVAL_SPLITS, SUITE_POLICIES
    from .suites import SUITE_TABLE, run_suite

    split = args.split or EVAL_SPLITS[0]
    for flag, value in (("--first-seed", args.first_seed), ("--reference", args.reference)):
        if value is not None:
            raise UChainError(f"{flag}: not used with --suite (the split sets the seeds, "
                              f"and the reference is uchain-k)")
    out = Path(args.out) if args.out else Path("out") / "suite" / limits.path_component(
        f"{Path(args.suite).stem}-{split}-{args.dynamics or 'own'}")
    summary, _ = run_suite(args.suite, out, split=split, replicates=args.replicates,
                           policies=args.policies or SUITE_POLICIES, dynamics=args.dynamics,
                           workers=args.workers, progress=not args.no_progress,
                           figures=not args.no_figures, ray_address=args.ray)
    return summary, out, f", {SUITE_TABLE}"


def cmd_eval(args: argparse.Namespace) -> int:
    from ..errors import UChainError
    from .harness import EvalConfig, run_evaluation

    _interrupt_on_sigterm()
    started = time.perf_counter()
    if args.suite is not None:
        summary, out, extra = _run_suite(args)
    else:
        if args.policies is None:
            raise UChainError("--policies: required with --scenarios")
        if args.split is not None:
            raise UChainError("--split: only with --suite (--first-seed sets the seeds of --scenarios)")
        replicates = args.replicates or DEFAULT_REPLICATES
        first_seed = DEFAULT_FIRST_SEED if args.first_seed is None else args.first_seed
        check_seed_span(first_seed, replicates, "--first-seed")
        config = EvalConfig(args.scenarios, args.policies, replicates, first_seed, args.dynamics)
        out = Path(args.out) if args.out else Path("out") / "eval"
        summary = run_evaluation(config, out, workers=args.workers, reference=args.reference,
                                 progress=not args.no_progress, figures=not args.no_figures,
                                 ray_address=args.ray)
        extra = ""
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
    print(f"wrote {out}/runs.csv, summary.json, summary.md{extra}"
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
    from ..sim.suite import EVAL_SPLITS, SUITE_POLICIES

    p = sub.add_parser("eval", help="scenarios x policies x seeds: metrics, summaries, figures")
    what = p.add_mutually_exclusive_group(required=True)
    what.add_argument("--scenarios", type=_names, help="comma-separated names or files")
    what.add_argument("--suite", help="a benchmark suite's name or file: its families on a split's "
                      "seeds, and a per-family table against uchain-k (docs/suites.md)")
    p.add_argument("--split", choices=EVAL_SPLITS, default=None,
                   help=f"with --suite: the seed split (default {EVAL_SPLITS[0]})")
    p.add_argument("--policies", type=_names, default=None,
                   help="comma-separated policy names (with --suite default: "
                   + ",".join(SUITE_POLICIES) + ")")
    p.add_argument("--replicates", type=positive_int, default=None,
                   help=f"seeds per pair (default {DEFAULT_REPLICATES}; with --suite, its test_seeds)")
    p.add_argument("--first-seed", type=seed, default=None,
                   help=f"seed of replicate 0 (default {DEFAULT_FIRST_SEED}; not with --suite)")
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
