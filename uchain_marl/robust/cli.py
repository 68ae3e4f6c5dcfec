"""``uchain faults``: the fault table (every fault kind x policy, averaged over seeds)."""

from __future__ import annotations

import argparse
import sys

from ..cliargs import output_folder, positive_int
from ..errors import UChainError
from ..io import write_json_atomic, write_text_atomic
from .harness import ROBUST_POLICIES, available_policies, fault_table_markdown, fault_table_rows

#: seeds per (fault, policy) unless --seeds says otherwise
DEFAULT_SEEDS = 10


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("faults", help="fly the faults-* scenarios and write the fault table")
    p.add_argument("--out", type=output_folder, required=True, help="output folder (faults.md, faults.json)")
    p.add_argument("--seeds", type=positive_int, default=DEFAULT_SEEDS,
                   help=f"episodes per fault and policy, seeds 0..N-1 (default {DEFAULT_SEEDS})")
    p.add_argument("--policies", default=",".join(ROBUST_POLICIES),
                   help="comma-separated policy names; missing ones are reported in the table")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    wanted = [name.strip() for name in args.policies.split(",") if name.strip()]
    if not wanted:
        raise UChainError("--policies: expected at least one policy name")
    present, missing = available_policies(wanted)
    if not present:
        raise UChainError(f"--policies: none of {', '.join(wanted)} is available "
                          "(see `uchain policies`)")
    out = args.out
    rows = fault_table_rows(present, list(range(args.seeds)))
    table = fault_table_markdown(rows, missing)
    write_text_atomic(out / "faults.md", table)
    write_json_atomic(out / "faults.json", {"seeds": args.seeds, "missing_policies": missing, "rows": rows},
                      indent=2)
    sys.stdout.write(table)
    print(f"wrote {out}/faults.md, faults.json")
    return 0
