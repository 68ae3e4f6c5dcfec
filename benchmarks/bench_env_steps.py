"""Steps per second of the PettingZoo environment for a chosen relay count.

    python benchmarks/bench_env_steps.py --scenario paper-a --relays 5 --seconds 5

Zero actions, trace recording off (as in training); both dynamics modes on both
backends of the core.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from uchain_marl.envs import uchain_v0

#: (dynamics, backend) rows
ROWS = (("2d", "numpy"), ("2d", "numba"), ("centerline", "numpy"), ("centerline", "numba"))


def steps_per_second(scenario: str, relays: int, dynamics: str, backend: str, seconds: float) -> float:
    env = uchain_v0.parallel_env(scenario=scenario, relays=relays, dynamics=dynamics, record_trace=False,
                                 backend=backend)
    env.reset(seed=0)
    actions = {agent: np.zeros(1, np.float32) for agent in env.possible_agents}
    env.step(actions)  # warm-up (the numba kernels load from their cache)
    steps, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        if not env.agents:
            env.reset()
        env.step(actions)
        steps += 1
    return steps / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="paper-a")
    parser.add_argument("--relays", type=int, default=5)
    parser.add_argument("--seconds", type=float, default=5.0)
    args = parser.parse_args()
    load = ", ".join(f"{x:.2f}" for x in os.getloadavg())
    print(f"# one process, one thread; load average {load}")
    for dynamics, backend in ROWS:
        rate = steps_per_second(args.scenario, args.relays, dynamics, backend, args.seconds)
        print(f"uchain_v0 {args.scenario} relays={args.relays} {dynamics:10s} {backend:5s} "
              f"{rate:8,.0f} steps/s {rate * args.relays:10,.0f} agent-steps/s")


if __name__ == "__main__":
    main()
