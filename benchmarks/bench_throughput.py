"""Agent-steps per second: the batched core and the PettingZoo environment,
side by side with VMAS's and MPE2's simple_spread when they are installed
(``pip install -e '.[bench]'``).

One agent-step is one relay (or one simple_spread agent) advancing one control
step, observations included. Actions are drawn before the timed loop, the same
way for every simulator. The uchain core runs on both backends (numpy; numba)
and both dynamics, single-threaded and, for batches of at least
fastpath.PARALLEL_MIN_BATCH, numba on ``--threads`` threads; VMAS runs at torch
threads 1 and ``--threads``, and the ratios print against both. Run::

    .venv/bin/python benchmarks/bench_throughput.py [--seconds 3] [--scenario paper-explore]

Figures depend on the machine and its load (the header prints the load average):
compare the ratios, printed from runs made in the same process one after the other.
Each figure is the best of ``--rounds`` timed windows, and for each batch size the
windows of every simulator alternate (uchain, VMAS, uchain, ...), so that a burst
of load on a shared machine does not land on one side of a ratio only.
"""

from __future__ import annotations

import argparse
import importlib
import os
import time
from functools import partial

import numpy as np

#: batch sizes of the batched-core comparison (the issue's 1, 64, 1,024, 4,096)
BATCH_SIZES = (1, 64, 1024, 4096)
#: simple_spread's default agent count
SPREAD_AGENTS = 3
#: pre-drawn action sets cycled through in the timed loops
ACTION_SETS = 16


def _timed(step, seconds: float, agents_per_call: int, min_calls: int = 3) -> float:
    """Agent-steps per second of repeated step() calls for about ``seconds``."""
    step()  # warm-up (allocations, caches)
    calls = 0
    start = time.perf_counter()
    while True:
        step()
        calls += 1
        elapsed = time.perf_counter() - start
        if elapsed >= seconds and calls >= min_calls:
            return calls * agents_per_call / elapsed


def bench_core(scenario: str, batch: int, seconds: float, dynamics: str, backend: str,
               threads: int = 1) -> float:
    from uchain_marl.sim import fastpath
    from uchain_marl.sim.core import ChainSim
    from uchain_marl.sim.scenario import load_scenario

    scn = load_scenario(scenario)
    os.environ[fastpath.THREADS_ENV] = str(threads)
    sim = ChainSim(scn, batch, dynamics=dynamics, backend=backend)
    os.environ.pop(fastpath.THREADS_ENV)
    sim.reset(0)
    actions = np.random.default_rng(0).uniform(-1, 1, (ACTION_SETS, batch, scn.relays))
    k = [0]

    def step():
        sim.step(actions[k[0] % ACTION_SETS])
        sim.observations()
        k[0] += 1

    return _timed(step, seconds, batch * scn.relays)


def bench_vmas(batch: int, seconds: float, threads: int) -> float | None:
    try:
        import torch
        import vmas
    except ImportError:
        return None
    torch.set_num_threads(threads)
    env = vmas.make_env("simple_spread", num_envs=batch, device="cpu", continuous_actions=True,
                        n_agents=SPREAD_AGENTS, seed=0)
    env.reset()
    g = torch.Generator().manual_seed(0)
    actions = [[torch.rand(batch, 2, generator=g) * 2 - 1 for _ in range(SPREAD_AGENTS)]
               for _ in range(ACTION_SETS)]
    k = [0]

    def step():
        env.step(actions[k[0] % ACTION_SETS])
        k[0] += 1

    return _timed(step, seconds, batch * SPREAD_AGENTS)


def bench_pettingzoo(scenario: str, seconds: float, dynamics: str, backend: str) -> float:
    from uchain_marl.envs import uchain_v0

    env = uchain_v0.parallel_env(scenario=scenario, dynamics=dynamics, record_trace=False, backend=backend)
    return _time_parallel_env(env, -1.0, seconds)


def mpe2_simple_spread():
    """MPE2's simple_spread module, or None without MPE2: ``simple_spread_v3`` (mpe2 before
    1.2, which the bench extra pins), else ``simple_spread_v4`` (mpe2 1.2 on: the same world,
    its new options off by default, but 4-9 % fewer steps per second here, since its
    observations go through a partial-observability helper even when that is off)."""
    try:
        import mpe2
    except ImportError:
        return None
    for name in ("simple_spread_v3", "simple_spread_v4"):
        try:
            return importlib.import_module(f"mpe2.{name}")
        except ImportError:
            continue
    raise ImportError(f"mpe2 {getattr(mpe2, '__version__', '?')} has neither simple_spread_v3 nor _v4")


def bench_mpe2(seconds: float) -> float | None:
    spread = mpe2_simple_spread()
    if spread is None:
        return None
    env = spread.parallel_env(N=SPREAD_AGENTS, continuous_actions=True)
    return _time_parallel_env(env, 0.0, seconds)


def _time_parallel_env(env, action_low: float, seconds: float) -> float:
    """Agent-steps/s of a PettingZoo parallel env under pre-drawn uniform actions in [low, 1]."""
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    actions = [{a: rng.uniform(action_low, 1, env.action_space(a).shape).astype(np.float32)
                for a in env.possible_agents} for _ in range(ACTION_SETS)]
    k = [0]

    def step():
        if not env.agents:
            env.reset()
        env.step(actions[k[0] % ACTION_SETS])
        k[0] += 1

    return _timed(step, seconds, len(env.possible_agents), min_calls=50)


def _best_of(rows: dict, rounds: int) -> dict:
    """The best figure of each row over ``rounds`` passes, each pass timing every row once
    in turn (None where a simulator is not installed)."""
    best: dict = {}
    for _ in range(rounds):
        for key, run in rows.items():
            rate = run()
            best[key] = rate if rate is None or best.get(key) is None else max(best[key], rate)
    return best


def _fmt(x: float | None) -> str:
    return "n/a" if x is None else f"{x:,.0f}"


def _ratio(ours: float, theirs: float | None) -> str:
    return f"{ours / theirs:6.1f}x" if theirs else "    -"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=3.0, help="timed seconds per figure")
    parser.add_argument("--scenario", default="paper-explore", help="uchain scenario (default paper-explore)")
    parser.add_argument("--batches", default=",".join(map(str, BATCH_SIZES)),
                        help="comma-separated batch sizes")
    parser.add_argument("--threads", type=int, default=2,
                        help="threads of the multi-threaded rows (default 2)")
    parser.add_argument("--dynamics", default="centerline,2d",
                        help="comma-separated dynamics of the batched-core rows (default centerline,2d)")
    parser.add_argument("--backends", default="numpy,numba",
                        help="comma-separated backends of the 1-thread core rows (default numpy,numba)")
    parser.add_argument("--no-env", action="store_true", help="skip the PettingZoo rows")
    parser.add_argument("--rounds", type=int, default=3,
                        help="timed windows per figure, alternating between simulators; the best counts "
                        "(default 3)")
    args = parser.parse_args(argv)
    if args.rounds < 1 or args.seconds <= 0:
        parser.error("--rounds must be >= 1 and --seconds > 0")
    batches = [int(b) for b in args.batches.split(",")]
    dynamics_modes = args.dynamics.split(",")
    backends = args.backends.split(",")
    if not set(dynamics_modes) <= {"centerline", "2d"} or not set(backends) <= {"numpy", "numba"}:
        parser.error("--dynamics takes centerline and 2d, --backends numpy and numba")
    from uchain_marl.sim.fastpath import PARALLEL_MIN_BATCH

    load = ", ".join(f"{x:.2f}" for x in os.getloadavg())
    spread = mpe2_simple_spread()
    which = f" (MPE2's {spread.__name__.removeprefix('mpe2.')})" if spread is not None else ""
    print(f"# agent-steps per second, CPU ({os.cpu_count()} cores, load average {load}); "
          f"uchain scenario {args.scenario}; VMAS/MPE2 simple_spread with {SPREAD_AGENTS} agents{which}")
    t = args.threads
    print(f"{'batched core':18s} {'envs':>5s} {'backend':>7s} {'threads':>7s} {'uchain':>11s} "
          f"{'VMAS t1':>11s} {'ratio':>7s} {f'VMAS t{t}':>11s} {'ratio':>7s}")
    vmas_missing = False
    for batch in batches:
        rows = {("vmas", 1): partial(bench_vmas, batch, args.seconds, 1),
                ("vmas", t): partial(bench_vmas, batch, args.seconds, t)}
        for dynamics in dynamics_modes:
            for backend, threads in [(backend, 1) for backend in backends] + (
                    [("numba", t)] if t > 1 and batch >= PARALLEL_MIN_BATCH else []):
                rows[(dynamics, backend, threads)] = partial(bench_core, args.scenario, batch, args.seconds,
                                                             dynamics, backend, threads)
        best = _best_of(rows, args.rounds)
        vmas = best[("vmas", 1)], best[("vmas", t)]
        vmas_missing |= vmas[0] is None
        for (dynamics, *rest), ours in best.items():
            if dynamics == "vmas":
                continue
            backend, threads = rest
            print(f"{'core ' + dynamics:18s} {batch:5d} {backend:>7s} {threads:7d} {_fmt(ours):>11s} "
                  f"{_fmt(vmas[0]):>11s} {_ratio(ours, vmas[0]):>7s} "
                  f"{_fmt(vmas[1]):>11s} {_ratio(ours, vmas[1]):>7s}")
    if vmas_missing:
        print("VMAS is not installed (pip install -e '.[bench]'): uchain figures only")
    if not args.no_env:
        _bench_envs(args.scenario, args.seconds, args.rounds)


def _bench_envs(scenario: str, seconds: float, rounds: int) -> None:
    """The PettingZoo rows: uchain_v0 against MPE2's simple_spread, one environment."""
    print(f"{'PettingZoo env':18s} {'':5s} {'backend':>7s} {'threads':>7s} {'uchain_v0':>11s} "
          f"{'MPE2':>11s} {'ratio':>7s}")
    rows = {("mpe2",): partial(bench_mpe2, seconds)}
    for dynamics, backend in (("centerline", "numpy"), ("centerline", "numba"), ("2d", "numpy"),
                              ("2d", "numba")):
        rows[(dynamics, backend)] = partial(bench_pettingzoo, scenario, seconds, dynamics, backend)
    best = _best_of(rows, rounds)
    mpe = best.pop(("mpe2",))
    for (dynamics, backend), ours in best.items():
        print(f"{'uchain_v0 ' + dynamics:18s} {1:5d} {backend:>7s} {1:7d} {_fmt(ours):>11s} "
              f"{_fmt(mpe):>11s} {_ratio(ours, mpe):>7s}")
    if mpe is None:
        print("MPE2 is not installed (pip install -e '.[bench]'): uchain figures only")


if __name__ == "__main__":
    main()
