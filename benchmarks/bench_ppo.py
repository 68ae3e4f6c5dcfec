"""PPO training speed, and the wall time for PPO to reach uchain-k's bottleneck gap.

1. PPO timesteps per second (collection + updates, stable-baselines3, one torch
   thread) on the batched VecEnv, side by side with MPE2's simple_spread through
   SuperSuit when MPE2 is installed (``pip install -e '.[bench]'``).
2. Time to uchain-k: PPO on paper-explore (fresh, the training defaults'
   hyper-parameters and reward) evaluated every ``--eval-every`` timesteps with
   the harness's metrics and oracle on held-out seeds; stops when the mean
   bottleneck gap is at or under uchain-k's on the same seeds, or after
   ``--max-minutes``. The goal: at most 10 minutes on 2 cores.

Run::

    .venv/bin/python benchmarks/bench_ppo.py [--seconds 20] [--max-minutes 10]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

#: held-out seeds of the time-to-uchain-k evaluation
EVAL_SEED_OFFSET = 1_000_000_000
#: chains of the time-to-uchain-k run (paper-explore has 3 relays: 3 slots each)
EXPLORE_CHAINS = 128
#: copies of simple_spread in the MPE2 comparison (3 agents each)
MPE_COPIES = 16


def _ppo(venv, config):
    import torch
    from stable_baselines3 import PPO

    ppo = config.ppo
    return PPO("MlpPolicy", venv, learning_rate=ppo.learning_rate, n_steps=ppo.n_steps,
               batch_size=min(ppo.batch_size, ppo.n_steps * venv.num_envs), n_epochs=ppo.n_epochs,
               gamma=ppo.gamma, gae_lambda=ppo.gae_lambda, clip_range=ppo.clip_range, seed=0,
               policy_kwargs={"net_arch": {"pi": list(ppo.net_arch), "vf": list(ppo.net_arch)},
                              "activation_fn": torch.nn.Tanh, "log_std_init": ppo.log_std_init},
               device="cpu", verbose=0)


def ppo_steps_per_second(venv, config, seconds: float) -> float:
    model = _ppo(venv, config)
    chunk = config.ppo.n_steps * venv.num_envs
    model.learn(chunk)  # warm-up
    start, done = time.perf_counter(), 0
    while time.perf_counter() - start < seconds:
        model.learn(chunk, reset_num_timesteps=False)
        done += chunk
    return done / (time.perf_counter() - start)


def mean_gap(policy, episodes: int) -> float:
    from uchain_marl.eval.metrics import compute_metrics
    from uchain_marl.runner import run_episode

    gaps = [compute_metrics(run_episode("paper-explore", policy, seed=EVAL_SEED_OFFSET + k,
                                        dynamics="centerline"))
            ["bottleneck_gap_db"] for k in range(episodes)]
    return float(np.mean(gaps))


def time_to_uchain_k(config, episodes: int, eval_every: int, max_minutes: float) -> None:
    from stable_baselines3.common.vec_env import VecNormalize

    from uchain_marl.envs.vec_env import UChainVecEnv
    from uchain_marl.train.ppo import policy_from_model

    target = mean_gap("uchain-k", episodes)
    print(f"uchain-k bottleneck gap on paper-explore ({episodes} held-out seeds, centerline): "
          f"{target:.2f} dB")
    venv = VecNormalize(UChainVecEnv("paper-explore", n_envs=EXPLORE_CHAINS, reward=config.reward),
                        gamma=config.ppo.gamma)
    model = _ppo(venv, config)
    start = time.perf_counter()
    while True:
        model.learn(eval_every, reset_num_timesteps=False)
        train_s = time.perf_counter() - start
        policy = policy_from_model(model, venv.obs_rms, venv.clip_obs, venv.epsilon, "ppo")
        gap = mean_gap(policy, episodes)
        wall_s = time.perf_counter() - start
        print(f"  {model.num_timesteps:>10,d} timesteps  {wall_s / 60:5.1f} min "
              f"(training {train_s / 60:4.1f})  PPO gap {gap:.2f} dB")
        if gap <= target:
            print(f"PPO reached uchain-k's gap after {wall_s / 60:.1f} min "
                  f"({model.num_timesteps:,d} timesteps); goal: at most 10 min on 2 cores")
            return
        if wall_s > max_minutes * 60:
            print(f"PPO did not reach uchain-k's gap within {max_minutes:.0f} min "
                  f"(last gap {gap:.2f} dB vs {target:.2f} dB)")
            return


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=20.0, help="timed seconds per PPO speed figure")
    parser.add_argument("--max-minutes", type=float, default=10.0, help="cap of the time-to-uchain-k run")
    parser.add_argument("--eval-every", type=int, default=500_000, help="timesteps between evaluations")
    parser.add_argument("--episodes", type=int, default=4, help="held-out episodes per evaluation")
    parser.add_argument("--skip-time-to-k", action="store_true", help="only the speed figures")
    args = parser.parse_args()
    import torch

    from uchain_marl.train.config import TrainConfig
    from uchain_marl.train.ppo import make_vec_env

    torch.set_num_threads(1)
    config = TrainConfig()
    print(f"# PPO timesteps per second (SB3, CPU, {os.cpu_count()} cores, torch threads 1)")
    ours = ppo_steps_per_second(make_vec_env(config), config, args.seconds)
    print(f"uchain VecEnv (training groups, {make_vec_env(config).num_envs} slots): {ours:,.0f}")
    from bench_throughput import mpe2_simple_spread  # this folder is on sys.path when run as a script

    from uchain_marl.envs.vec_env import supersuit_vec_env

    spread = mpe2_simple_spread()
    if spread is None:
        print("MPE2 is not installed (pip install -e '.[bench]'): uchain figure only")
    else:
        mpe = supersuit_vec_env(spread.parallel_env(continuous_actions=True), MPE_COPIES)
        theirs = ppo_steps_per_second(mpe, config, args.seconds)
        print(f"MPE2 simple_spread via SuperSuit ({mpe.num_envs} slots): {theirs:,.0f}  "
              f"ratio {ours / theirs:.1f}x")
    if not args.skip_time_to_k:
        time_to_uchain_k(config, args.episodes, args.eval_every, args.max_minutes)


if __name__ == "__main__":
    main()
