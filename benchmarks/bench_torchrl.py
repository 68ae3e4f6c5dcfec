"""Agent-steps per second of the batched TorchRL environment against VMAS's TorchRL environment.

``UChainTorchRLEnv`` (uchain scenario, default paper-explore, in the training
dynamics ``centerline`` unless ``--dynamics 2d``) and TorchRL's
``VmasEnv`` (simple_spread, 3 agents, continuous actions) at the same number
of environments (default 1,024), both on CPU, torch and the uchain core on one
thread each. One agent-step is one relay (one simple_spread agent) advancing
one step. Both run the same loop, the one of TorchRL's collectors:
``env.step(td)`` then ``env.step_mdp(td)``, with pre-drawn random actions
cycled through, for fewer steps than an episode lasts, so no auto-reset lands
in a timed window (VMAS's simple_spread never ends by default; the uchain
episodes last ``max_cycles``, set above the timed steps). The uchain outputs
include the per-relay infos and the global state at every step. Each figure
is the best of ``--rounds`` windows, alternating between the two, so that a
burst of load on a shared machine does not land on one side only. Run::

    python benchmarks/bench_torchrl.py [--envs 1024] [--seconds 3] [--rounds 3]

Needs torchrl and vmas (``pip install -e '.[test,bench]'``).
"""

from __future__ import annotations

import argparse
import os
import platform
from functools import partial

import torch
from bench_throughput import SPREAD_AGENTS, _best_of, _fmt, _ratio, _timed  # this folder is on sys.path

#: pre-drawn action tensordicts cycled through in the timed loops
ACTION_SETS = 16
#: episode length of the uchain chains: longer than any timed window's steps
EPISODE_STEPS = 1_000_000


def _stepper(env, seed: int):
    """One collector step of ``env`` (step + step_mdp) under pre-drawn random actions."""
    env.set_seed(seed)
    td = env.reset()
    actions = [env.full_action_spec.rand() for _ in range(ACTION_SETS)]
    state = {"td": td, "k": 0}

    def step() -> None:
        td = state["td"].update(actions[state["k"] % ACTION_SETS])
        state["td"] = env.step_mdp(env.step(td))
        state["k"] += 1

    return step


def bench_uchain(scenario: str, dynamics: str, n_envs: int, seconds: float) -> float:
    from uchain_marl.envs.torchrl_env import UChainTorchRLEnv

    env = UChainTorchRLEnv(scenario=scenario, num_envs=n_envs, max_cycles=EPISODE_STEPS, dynamics=dynamics)
    return _timed(_stepper(env, 0), seconds, n_envs * env.n_relays)


def bench_vmas(n_envs: int, seconds: float) -> float:
    from torchrl.envs.libs.vmas import VmasEnv

    env = VmasEnv("simple_spread", num_envs=n_envs, device="cpu", continuous_actions=True,
                  n_agents=SPREAD_AGENTS)
    return _timed(_stepper(env, 0), seconds, n_envs * SPREAD_AGENTS)


def cpu_model() -> str:
    """The CPU's model name (lscpu's), or the platform's processor string."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--envs", type=int, default=1024, help="environments of each batch (default 1024)")
    parser.add_argument("--seconds", type=float, default=3.0, help="timed seconds per window (default 3)")
    parser.add_argument("--rounds", type=int, default=3,
                        help="windows per figure; the best counts (default 3)")
    parser.add_argument("--dynamics", choices=("centerline", "2d"), default="centerline",
                        help="uchain dynamics (default centerline, the training mode)")
    parser.add_argument("--scenario", default="paper-explore", help="uchain scenario (default paper-explore)")
    args = parser.parse_args()
    if args.rounds < 1 or args.seconds <= 0 or args.envs < 1:
        parser.error("--rounds and --envs must be >= 1 and --seconds > 0")
    torch.set_num_threads(1)
    load = ", ".join(f"{x:.2f}" for x in os.getloadavg())
    print(f"# TorchRL agent-steps per second, {cpu_model()} ({os.cpu_count()} cores, load average {load}), "
          f"torch threads 1, {args.envs} environments")
    rows = {"uchain": partial(bench_uchain, args.scenario, args.dynamics, args.envs, args.seconds),
            "vmas": partial(bench_vmas, args.envs, args.seconds)}
    best = _best_of(rows, args.rounds)
    print(f"{f'UChainTorchRLEnv {args.scenario} {args.dynamics}':34s} {_fmt(best['uchain']):>12s}")
    print(f"{'VmasEnv simple_spread':34s} {_fmt(best['vmas']):>12s}")
    print(f"{'ratio':34s} {_ratio(best['uchain'], best['vmas']):>12s}")


if __name__ == "__main__":
    main()
