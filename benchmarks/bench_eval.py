"""Marginal ``uchain eval`` throughput: episodes per second per worker, this tree against
another commit, in the same run.

For each tree, a fresh Python process warms up (compiles the fast path, builds the
oracle's table of the map) with a one-replicate evaluation, then times whole
evaluations (``run_evaluation``, one worker, no figures) of ``--small`` and
``--large`` replicates of one scenario and policy, alternating, best of
``--rounds``. The marginal throughput ``(large - small) / (t_large - t_small)``
leaves out what does not grow with the episodes (start-up, summaries). The other
commit is exported once with ``git archive`` into ``--base-dir`` (kept, so that its
numba cache survives between runs). Run::

    .venv/bin/python benchmarks/bench_eval.py [--base 60d2bcf] [--small 8 --large 72]

Figures depend on the machine and its load (the header prints the load average);
the ratio is the figure to compare.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
#: the commit before the batched rollout
DEFAULT_BASE = "60d2bcf"

#: run in a subprocess with the tree under test first on sys.path; prints one JSON line
MEASURE = r"""
import json, sys, tempfile, time
from pathlib import Path
from uchain_marl.eval.harness import EvalConfig, run_evaluation

args = json.loads(sys.argv[1])
root = Path(tempfile.mkdtemp(prefix="bench-eval-"))

def timed(replicates, tag):
    config = EvalConfig((args["scenario"],), (args["policy"],), replicates, dynamics=args["dynamics"])
    start = time.perf_counter()
    run_evaluation(config, root / tag, workers=1, progress=False, figures=False)
    return time.perf_counter() - start

timed(1, "warm-up")
best = {"small": float("inf"), "large": float("inf")}
for r in range(args["rounds"]):
    for size in ("small", "large"):
        best[size] = min(best[size], timed(args[size], f"{size}-{r}"))
import uchain_marl
print(json.dumps({"module": uchain_marl.__file__, **best}))
"""


def export_tree(commit: str, folder: Path) -> Path:
    """``git archive`` of ``commit`` into ``folder`` (reused when already there)."""
    if (folder / "uchain_marl").is_dir():
        return folder
    folder.mkdir(parents=True, exist_ok=True)
    archive = subprocess.run(["git", "-C", str(REPO), "archive", commit], check=True, capture_output=True)
    subprocess.run(["tar", "-x", "-C", str(folder)], input=archive.stdout, check=True)
    return folder


def measure(tree: Path, args: argparse.Namespace) -> dict:
    """Best times of the small and large evaluations flown by the code in ``tree``."""
    env = {**os.environ, "PYTHONPATH": str(tree)}
    payload = json.dumps({"scenario": args.scenario, "policy": args.policy, "dynamics": args.dynamics,
                          "small": args.small, "large": args.large, "rounds": args.rounds})
    done = subprocess.run([sys.executable, "-c", MEASURE, payload], env=env, cwd=tree, check=True,
                          capture_output=True, text=True)
    result = json.loads(done.stdout.strip().splitlines()[-1])
    if not result["module"].startswith(str(tree)):
        raise RuntimeError(f"{tree}: the subprocess imported {result['module']} instead")
    result["marginal_eps"] = (args.large - args.small) / (result["large"] - result["small"])
    return result


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="paper-explore")
    parser.add_argument("--policy", default="uchain-k")
    parser.add_argument("--dynamics", default="2d", choices=("2d", "centerline"))
    parser.add_argument("--small", type=int, default=8, help="replicates of the small evaluation")
    parser.add_argument("--large", type=int, default=72, help="replicates of the large evaluation")
    parser.add_argument("--rounds", type=int, default=2, help="timed rounds per size (best kept)")
    parser.add_argument("--base", default=DEFAULT_BASE, help="the commit to compare against")
    parser.add_argument("--base-dir", type=Path, default=None,
                        help="where the base commit is exported (default: a folder in the temp dir)")
    args = parser.parse_args()
    if not 0 < args.small < args.large:
        parser.error("--small and --large: need 0 < small < large")
    base_dir = args.base_dir or Path(tempfile.gettempdir()) / f"uchain-bench-eval-{args.base}"
    trees = {"this tree": REPO, f"base {args.base}": export_tree(args.base, base_dir)}
    print(f"uchain eval, {args.scenario} ({args.dynamics}), {args.policy}: {args.small} vs {args.large} "
          f"replicates, 1 worker, best of {args.rounds}; load average {os.getloadavg()[0]:.2f}")
    results = {name: measure(tree, args) for name, tree in trees.items()}
    print(f"{'tree':>16s} {'t small s':>10s} {'t large s':>10s} {'marginal episodes/s':>20s}")
    for name, r in results.items():
        print(f"{name:>16s} {r['small']:10.2f} {r['large']:10.2f} {r['marginal_eps']:20.1f}")
    this, base = results["this tree"], results[f"base {args.base}"]
    print(f"speed-up: {this['marginal_eps'] / base['marginal_eps']:.1f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
