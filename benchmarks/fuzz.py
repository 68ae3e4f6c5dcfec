"""Fuzz uchain's command line with hostile input (uchain_marl.robust.fuzz) and report, per
class, the cases tried, the exit codes seen and the slowest case.

    .venv/bin/python benchmarks/fuzz.py [--examples 1000] [--classes scenario,policy,config,flags]
                                        [--seed 0]

Exits 1, with the failing case shrunk by hypothesis, when a case ends with a traceback, an
exit code other than 0 and 2, an exit 2 without exactly one error line, or takes longer than
--deadline-s.
"""

import argparse
import collections
import os
import sys
import tempfile
import time
from datetime import timedelta

from hypothesis import HealthCheck, given, seed, settings

from uchain_marl.robust.fuzz import CLASSES, STRATEGIES, CaseRunner, Outcome


def fuzz_class(runner: CaseRunner, kind: str, examples: int, deadline_s: float, rng_seed: int) -> list:
    outcomes: list[Outcome] = []

    @seed(rng_seed)
    @settings(max_examples=examples, deadline=timedelta(seconds=deadline_s), database=None,
              suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
    @given(STRATEGIES[kind])
    def case(value):
        outcomes.append(getattr(runner, kind)(value))

    case()
    return outcomes


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--examples", type=int, default=1000, help="cases per class")
    parser.add_argument("--classes", default=",".join(CLASSES))
    parser.add_argument("--deadline-s", type=float, default=10.0, help="the most one case may take")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    failed = False
    print("| class | cases | exit codes seen | slowest case (s) | slowest command line |")
    print("|---|---|---|---|---|")
    with tempfile.TemporaryDirectory(prefix="uchain-fuzz-") as folder:
        os.chdir(folder)  # a relative path in a case lands in the temporary folder
        runner = CaseRunner(folder)
        for kind in args.classes.split(","):
            started = time.perf_counter()
            try:
                outcomes = fuzz_class(runner, kind, args.examples, args.deadline_s, args.seed)
            except Exception as exc:  # hypothesis re-raises the shrunk failing case
                print(f"| {kind} | FAILED | {type(exc).__name__}: {str(exc).splitlines()[0][:200]} | | |")
                print(f"{kind}: {type(exc).__name__}: {exc}", file=sys.stderr)
                failed = True
                continue
            codes = collections.Counter(o.code for o in outcomes)
            slowest = max(outcomes, key=lambda o: o.seconds)
            line = " ".join(a if len(a) < 40 else a[:37] + "..." for a in slowest.argv)
            print(f"| {kind} | {len(outcomes)} | "
                  f"{', '.join(f'{code}: {n}' for code, n in sorted(codes.items()))} | "
                  f"{slowest.seconds:.2f} | `{line}` |", flush=True)
            print(f"  ({kind}: {time.perf_counter() - started:.0f} s)", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
