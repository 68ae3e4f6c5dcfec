"""Cost of the exported onboard step (``uchain export --format c``) on a host.

For each policy: the object size of the step and the policy compiled with
``gcc -std=c99 -Os -c`` (``size``: text, data, bss; host x86_64, not the
Crazyflie's Cortex-M4) and the instructions one ``uchain_step`` call executes,
counted by valgrind's callgrind over every relay of a recorded episode
(``--toggle-collect=uchain_step``: only instructions inside the step and what
it calls, not the harness's parsing and printing), divided by the steps.

Usage: python benchmarks/export_step_cost.py [--scenario paper-b] [--steps 600]
"""

from __future__ import annotations

import argparse
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from uchain_marl.deploy.export import export_policy
from uchain_marl.deploy.onboard import INPUT_INDEX, record_episode
from uchain_marl.sim.core import ChainSim
from uchain_marl.sim.scenario import load_scenario

CFLAGS = ["-std=c99", "-Os", "-Wall", "-Wextra", "-Werror"]
STEP_SOURCES = ("uchain_step.c", "uchain_policy.c")


def object_size(export_dir: Path, work: Path) -> dict[str, int]:
    """text/data/bss bytes of the step's and the policy's objects together."""
    total = {"text": 0, "data": 0, "bss": 0}
    for source in STEP_SOURCES:
        obj = work / (source + ".o")
        subprocess.run(["gcc", *CFLAGS, "-c", str(export_dir / source), "-o", str(obj)], check=True)
        lines = subprocess.run(["size", str(obj)], check=True, capture_output=True, text=True).stdout
        text, data, bss = (int(v) for v in lines.splitlines()[1].split()[:3])
        total["text"] += text
        total["data"] += data
        total["bss"] += bss
    return total


def instructions_per_step(export_dir: Path, inputs_file: Path, n_steps: int, work: Path) -> float:
    harness = work / "uchain_harness"
    subprocess.run(["gcc", *CFLAGS, "-g", "-o", str(harness), str(export_dir / "uchain_host_harness.c"),
                    *(str(export_dir / s) for s in STEP_SOURCES)], check=True)
    out = work / "callgrind.out"
    subprocess.run(["valgrind", "--tool=callgrind", f"--callgrind-out-file={out}",
                    "--toggle-collect=uchain_step", str(harness), str(inputs_file)],
                   check=True, capture_output=True, text=True)
    summary = re.search(r"^summary:\s+(\d+)", out.read_text(), re.MULTILINE)
    if summary is None:
        raise RuntimeError(f"no summary line in {out}")
    return int(summary.group(1)) / n_steps


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="paper-b")
    parser.add_argument("--steps", type=int, default=600, help="control steps of the recorded episode")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    for tool in ("gcc", "size", "valgrind"):
        if shutil.which(tool) is None:
            print(f"export_step_cost: {tool} not found", file=sys.stderr)
            return 2
    scenario = load_scenario(args.scenario).with_overrides(dynamics="centerline")
    episode = record_episode(ChainSim(scenario), "uchain-k", seed=args.seed, steps=args.steps)
    relays = episode.inputs.shape[1]
    n_steps = episode.inputs.shape[0] * relays
    active = float(np.mean(episode.inputs[..., INPUT_INDEX["active"]]))
    policies = {"uchain-k": "uchain-k", "uchain-t0": "uchain-t0", "uchain-t5": "uchain-t5",
                "uchain-firmware": "uchain-firmware",
                "ppo (shipped MLP)": "ppo"}
    print(f"scenario {scenario.name}, seed {args.seed}: {relays} relays x {episode.inputs.shape[0]} "
          f"steps = {n_steps} step calls, {100 * active:.0f} % of them flying")
    print(f"gcc {' '.join(CFLAGS)}, host x86_64; size of {' + '.join(STEP_SOURCES)}")
    print(f"{'policy':22s} {'text B':>8s} {'data B':>7s} {'bss B':>6s} {'instr/step':>11s}")
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        lines = []
        for r in range(relays):
            lines.append("reset")
            lines += [" ".join(repr(float(v)) for v in row) for row in episode.inputs[:, r]]
        inputs_file = work / "inputs.txt"
        inputs_file.write_text("\n".join(lines) + "\n")
        for k, (label, policy) in enumerate(policies.items()):
            export_dir = export_policy(policy, "c", work / f"export-{k}", radio="paper")
            size = object_size(export_dir, work)
            per_step = instructions_per_step(export_dir, inputs_file, n_steps, work)
            print(f"{label:22s} {size['text']:8d} {size['data']:7d} {size['bss']:6d} {per_step:11.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
