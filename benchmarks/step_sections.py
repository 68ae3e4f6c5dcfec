"""Where a fast-path step spends its time: each section of FastPath.step timed in the step loop.

Runs the numba core on one thread (centerline dynamics) under random actions and times,
step after step, the same calls that FastPath.step makes: the advance kernel, the log10
pass (log10_into), the normals' pass (their logarithm and Box-Muller, normals_into), the
radio kernel and the observations. The sections are timed in the running loop, not one
at a time on a frozen state: a kernel called again and again on the same arrays drifts
to other branches (timers and filters run on) and can read several times faster or
slower than it does inside a step.

    .venv/bin/python benchmarks/step_sections.py [--scenario paper-explore] [--batch 1024] [--steps 3000]

Prints the median and the 10th percentile of each section in microseconds (the first
500 steps are left out). A twin sim stepped through ChainSim.step with the same actions
(outside the timed sections) must end with the same state, bit for bit: if FastPath.step
changes and this copy of its calls does not, the script says so and exits 1. Figures
from a shared or busy machine move by 10 % or more: compare two versions by alternating
runs.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="paper-explore")
    parser.add_argument("--batch", type=int, default=1024)
    parser.add_argument("--steps", type=int, default=3000)
    args = parser.parse_args(argv)
    if args.batch < 1 or args.steps <= 500:
        parser.error("--batch must be >= 1 and --steps > 500")
    os.environ["UCHAIN_SIM_THREADS"] = "1"

    from uchain_marl.sim import fastpath as fp
    from uchain_marl.sim.core import ChainSim
    from uchain_marl.sim.scenario import load_scenario

    scenario = load_scenario(args.scenario)
    b = args.batch
    sim = ChainSim(scenario, b, dynamics="centerline", backend="numba")
    if sim.backend != "numba":
        print(f"{args.scenario}: the fast path does not apply to this scenario", file=sys.stderr)
        return 2
    twin = ChainSim(scenario, b, dynamics="centerline", backend="numba")
    sim.reset(0)
    twin.reset(0)
    actions = np.random.default_rng(0).uniform(-1, 1, (16, b, scenario.relays))
    for k in range(200):
        for chain in (sim, twin):
            chain.step(actions[k % 16])
            chain.observations()
    f, n = sim._fast, sim.n_slots
    names = ("advance", "log10", "normals", "radio", "observations", "total")
    times: dict[str, list[float]] = {name: [] for name in names}
    clock = time.perf_counter
    for k in range(args.steps):
        action = actions[k % 16]
        t0 = clock()
        geometry = f._geometry(sim.tunnels)
        ratio, ten_alpha, wall_db, one_minus_u1, phase = f._scratch
        joined = np.empty((b, n - 2), dtype=bool)
        fp._advance_range_centerline(0, b, f.slots, action, f._advance_state(sim), geometry, f.prm, f.config,
                                     ratio, ten_alpha, wall_db, one_minus_u1, phase, f._tof_noise, joined,
                                     f._link_scratch)
        t1 = clock()
        fp.log10_into(ratio.reshape(-1), f._exponents[:ratio.size])
        t2 = clock()
        fp.normals_into(one_minus_u1.reshape(-1), phase.reshape(-1), f._exponents[:phase.size])
        t3 = clock()
        link_true, bottleneck, connected = np.empty((b, n - 1)), np.empty(b), np.empty(b, dtype=bool)
        fp._radio_range(0, b, f.slots, f._radio_state(sim), sim.settled_s, sim.sway_ms2, sim.fading_db, f.prm,
                        ten_alpha, wall_db, ratio, phase, f.fading_normals(sim), link_true, bottleneck,
                        connected)
        sim._link_true = link_true
        t4 = clock()
        sim.observations()
        t5 = clock()
        spans = (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4, t5 - t0)
        for name, dt in zip(names, spans, strict=True):
            times[name].append(dt)
        twin.step(action)
        twin.observations()
    differ = [name for name in fp.STATE_ARRAYS
              if not np.array_equal(getattr(sim, name), getattr(twin, name), equal_nan=True)]
    if differ:
        print(f"the timed calls no longer step like FastPath.step: {', '.join(differ)} differ",
              file=sys.stderr)
        return 1
    specialised = "compiled for the slot count" if f.slots else "slot count read from the arrays"
    print(f"# {args.scenario}, centerline, {b} envs, {n} slots, 1 thread, kernels {specialised}; us per step"
          " (state checked against FastPath.step)")
    for name, values in times.items():
        v = np.array(values[500:]) * 1e6
        print(f"{name:13s} median {np.median(v):7.1f}  p10 {np.percentile(v, 10):7.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
