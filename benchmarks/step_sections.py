"""Where a fast-path step spends its time: each section of FastPath.step timed in the step loop.

Runs the numba core on one thread under random actions and times, step after step, the
same calls that FastPath.step makes: in 2-D first the ToF noise (tof_normals: the
uniforms and their normals), then the advance kernel, the log10 pass (log10_into), the
normals' pass (their logarithm and Box-Muller, normals_into), the radio kernel and the
observations. The sections are timed in the running loop, not one at a time on a frozen
state: a kernel called again and again on the same arrays drifts to other branches
(timers and filters run on) and can read several times faster or slower than it does
inside a step.

    .venv/bin/python benchmarks/step_sections.py [--dynamics 2d] [--scenario paper-explore] [--batch 1024]

Prints the median and the 10th percentile of each section in microseconds (the first
500 steps are left out). A twin sim stepped through ChainSim.step with the same actions
(outside the timed sections) must end with the same state, bit for bit: if FastPath.step
changes and this copy of its calls does not, the script says so and exits 1. Figures
from a shared or busy machine move by 10 % or more: compare two versions by alternating
runs.

In 2-D the advance kernel's flight cannot be timed from outside; ``--dynamics 2d`` then
also times its parts on the last step's drones, one compiled loop per part over every
slot: the four-ray cast, the projection on the centerline, the inside test of a move's
target, the heading's cos/sin and the centering law, in nanoseconds per call, with the
calls per step (moving drones times sub-steps, plus one per drone that does not move).
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

#: timed repetitions of each flight part's loop (the best counts)
PART_REPEATS = 20


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="paper-explore")
    parser.add_argument("--dynamics", choices=("centerline", "2d"), default="centerline")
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
    b, two_d = args.batch, args.dynamics == "2d"
    sim = ChainSim(scenario, b, dynamics=args.dynamics, backend="numba")
    if sim.backend != "numba":
        print(f"{args.scenario}: the fast path does not apply to this scenario", file=sys.stderr)
        return 2
    twin = ChainSim(scenario, b, dynamics=args.dynamics, backend="numba")
    sim.reset(0)
    twin.reset(0)
    actions = np.random.default_rng(0).uniform(-1, 1, (16, b, scenario.relays))
    for k in range(200):
        for chain in (sim, twin):
            chain.step(actions[k % 16])
            chain.observations()
    f, n = sim._fast, sim.n_slots
    advance = fp._advance_range_2d if two_d else fp._advance_range_centerline
    tof_noise = f._tof_noise
    names = (("tof noise",) if two_d else ()) + (
        "advance", "log10", "normals", "radio", "observations", "total")
    times: dict[str, list[float]] = {name: [] for name in names}
    clock = time.perf_counter
    for k in range(args.steps):
        action = actions[k % 16]
        t0 = clock()
        if two_d:
            fp.tof_normals(sim.keys, sim.step_count, f.substeps, sim.status, tof_noise[0], tof_noise[1],
                           f._exponents)
        t1 = clock()
        geometry = f._geometry(sim.tunnels)
        ratio, ten_alpha, wall_db, one_minus_u1, phase = f._scratch
        joined = np.empty((b, n - 2), dtype=bool)
        advance(0, b, f.slots, action, f._advance_state(sim), geometry, f.prm, f.config, ratio, ten_alpha,
                wall_db, one_minus_u1, phase, tof_noise[1], joined, f._link_scratch)
        t2 = clock()
        fp.log10_into(ratio.reshape(-1), f._exponents[:ratio.size])
        t3 = clock()
        fp.normals_into(one_minus_u1.reshape(-1), phase.reshape(-1), f._exponents[:phase.size])
        t4 = clock()
        link_true, bottleneck, connected = np.empty((b, n - 1)), np.empty(b), np.empty(b, dtype=bool)
        fp._radio_range(0, b, f.slots, f._radio_state(sim), sim.settled_s, sim.sway_ms2, sim.fading_db, f.prm,
                        ten_alpha, wall_db, ratio, phase, f.fading_normals(sim), link_true, bottleneck,
                        connected)
        sim._link_true = link_true
        t5 = clock()
        sim.observations()
        t6 = clock()
        spans = ([t1 - t0] if two_d else []) + [t2 - t1, t3 - t2, t4 - t3, t5 - t4, t6 - t5, t6 - t0]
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
    print(f"# {args.scenario}, {args.dynamics}, {b} envs, {n} slots, 1 thread, kernels {specialised}; "
          "us per step (state checked against FastPath.step)")
    for name, values in times.items():
        v = np.array(values[500:]) * 1e6
        print(f"{name:13s} median {np.median(v):7.1f}  p10 {np.percentile(v, 10):7.1f}")
    if two_d:
        _flight_parts(sim, fp)
    return 0


def _flight_parts(sim, fp) -> None:
    """The 2-D flight's parts on the sim's drones, each timed as one compiled loop over every slot."""
    import math

    from numba import njit

    from uchain_marl.sim.common import FLYING

    geometry = sim._fast._geometry(sim.tunnels)
    seg_start, seg_tangent, cum_s, nseg, edges, seg_length, seg_mask = (
        geometry[i] for i in (0, 1, 2, 3, 5, 7, 8))
    prm, xy, yaw, tof = sim._fast.prm, sim.xy, sim.yaw, sim.tof
    g_of = np.arange(sim.batch_size) if sim.tunnels.size > 1 else np.zeros(sim.batch_size, dtype=np.int64)

    @njit(error_model="numpy")
    def parts(which):
        acc = 0.0
        for b in range(xy.shape[0]):
            g = g_of[b]
            for j in range(xy.shape[1]):
                x, y, h = xy[b, j, 0], xy[b, j, 1], yaw[b, j]
                if which == 0:
                    acc += fp._tof_rays(edges, g, x, y, math.cos(h), math.sin(h), prm[fp.P_TOF_RANGE])[0]
                elif which == 1:
                    acc += fp._project(seg_start, seg_tangent, seg_length, seg_mask, cum_s, nseg, g, x, y)[1]
                elif which == 2:
                    acc += fp._inside(edges, g, x, y)
                elif which == 3:
                    acc += math.cos(h) + math.sin(h)
                else:
                    acc += fp._centering(tof[b, j, 0], tof[b, j, 1], tof[b, j, 2], tof[b, j, 3], True, prm)[2]
        return acc

    labels = ("ray cast, 4 rays", "projection", "inside test", "heading cos+sin", "centering")
    moving = 1 + (sim.status == FLYING).sum(axis=1)  # the head and the flying relays
    calls = int((moving * sim._fast.substeps + (sim.n_slots - moving)).sum())
    slots = sim.batch_size * sim.n_slots
    print(f"# the flight's parts on the last step's drones: ns per call (one loop over all {slots} slots,"
          f" best of {PART_REPEATS}), and the calls a step makes ({calls} ray casts and projections)")
    for which, label in enumerate(labels):
        parts(which)  # compile
        best = np.inf
        for _ in range(PART_REPEATS):
            start = time.perf_counter()
            parts(which)
            best = min(best, time.perf_counter() - start)
        ns = best * 1e9 / slots
        print(f"{label:17s} {ns:7.1f} ns per call, {ns * calls / 1e3:7.1f} us per step")


if __name__ == "__main__":
    sys.exit(main())
