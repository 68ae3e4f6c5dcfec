"""Wall time for MAPPO on the batched TorchRL environment to reach uchain-k's bottleneck gap.

MAPPO from TorchRL's own multi-agent pieces: a shared-parameter actor
(``MultiAgentMLP``, decentralised: each relay sees its own observation;
TanhNormal actions in [-1, 1]), a centralised critic on the environment's
global state (``"state"``: true links, positions, statuses) giving one value
per relay, ``ClipPPOLoss`` with GAE and a step size annealed linearly to a
tenth over ``--anneal-batches``, a ``Collector`` over
``UChainTorchRLEnv`` (``--envs`` chains of the scenario, ``centerline``
dynamics, the training mode). Every ``--eval-every`` batches the actor's
deterministic action (tanh of its mean) flies ``--eval-seeds`` episodes
through the project's runner and harness metrics (``compute_metrics``,
with the oracle), and the run stops when its mean ``bottleneck_gap_db`` is at
most uchain-k's on the same seeds and dynamics, or after ``--max-minutes``.
Prints the wall time of the training (evaluations excluded and included),
or says that the target was not reached and the best gap seen. Run::

    python benchmarks/bench_mappo.py [--scenario paper-explore] [--max-minutes 10]

Needs torchrl (``pip install -e '.[test]'``).
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
import torch

from uchain_marl.policies.base import Policy

#: evaluation seeds start here (far from the training chains' seeds)
EVAL_SEED = 1_000_000
#: dynamics of training and evaluation
DYNAMICS = "centerline"
#: the step size after --anneal-batches, as a fraction of --lr
LR_END_FRACTION = 0.1


def build(scenario: str, n_envs: int, hidden: int, device: str = "cpu"):
    """The environment, actor (ProbabilisticActor), critic and the actor's mean network.

    The reward is the one ``uchain train`` trains on (TrainConfig's weights: the team
    reward with the per-relay balance term and small motion costs)."""
    from tensordict.nn import NormalParamExtractor, TensorDictModule
    from torch import nn
    from torchrl.modules import MLP, MultiAgentMLP, ProbabilisticActor, TanhNormal

    from uchain_marl.envs.torchrl_env import GROUP, UChainTorchRLEnv
    from uchain_marl.train.config import TrainConfig

    env = UChainTorchRLEnv(scenario=scenario, num_envs=n_envs, dynamics=DYNAMICS, device=device,
                           reward=TrainConfig().reward)
    r = env.n_relays
    obs_size = env.full_observation_spec[GROUP, "observation"].shape[-1]
    state_size = env.full_observation_spec["state"].shape[-1]
    mean_net = MultiAgentMLP(n_agent_inputs=obs_size, n_agent_outputs=2, n_agents=r, centralised=False,
                             share_params=True, depth=2, num_cells=hidden, activation_class=nn.Tanh)
    actor_module = TensorDictModule(nn.Sequential(mean_net, NormalParamExtractor()),
                                    in_keys=[(GROUP, "observation")],
                                    out_keys=[(GROUP, "loc"), (GROUP, "scale")])
    actor = ProbabilisticActor(actor_module, spec=env.full_action_spec[GROUP, "action"],
                               in_keys=[(GROUP, "loc"), (GROUP, "scale")], out_keys=[(GROUP, "action")],
                               distribution_class=TanhNormal, distribution_kwargs={"low": -1.0, "high": 1.0},
                               return_log_prob=True)
    critic_net = nn.Sequential(MLP(in_features=state_size, out_features=r, depth=2, num_cells=hidden,
                                   activation_class=nn.Tanh), nn.Unflatten(-1, (r, 1)))
    critic = TensorDictModule(critic_net, in_keys=["state"], out_keys=[(GROUP, "state_value")])
    return env, actor, critic, mean_net


class ActorPolicy(Policy):
    """The actor's deterministic action (tanh of its mean) as a project Policy, for the runner."""

    name = "mappo"

    def __init__(self, mean_net: torch.nn.Module, n_relays: int):
        self.mean_net = mean_net
        self.n_relays = n_relays

    def act(self, obs: np.ndarray) -> np.ndarray:
        x = torch.as_tensor(np.asarray(obs, dtype=np.float32)).reshape(-1, self.n_relays, obs.shape[-1])
        with torch.no_grad():
            mean = self.mean_net(x)[..., 0]
        return torch.tanh(mean).numpy().reshape(obs.shape[:-1])


def mean_gap_db(scenario: str, policy, seeds: list[int]) -> float:
    """Mean bottleneck gap (harness metric, with the oracle) of ``policy`` over ``seeds``."""
    from uchain_marl.eval.metrics import compute_metrics
    from uchain_marl.runner import run_episode

    return float(np.mean([compute_metrics(run_episode(scenario, policy, seed=s, dynamics=DYNAMICS))
                          ["bottleneck_gap_db"] for s in seeds]))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenario", default="paper-explore")
    parser.add_argument("--envs", type=int, default=256, help="chains in the batched env (default 256)")
    parser.add_argument("--steps-per-batch", type=int, default=64, help="env steps per collected batch")
    parser.add_argument("--epochs", type=int, default=4, help="PPO epochs per batch")
    parser.add_argument("--minibatch", type=int, default=4096, help="PPO minibatch (env steps)")
    parser.add_argument("--lr", type=float, default=3e-4, help="Adam step size of the first batch")
    parser.add_argument("--anneal-batches", type=int, default=300,
                        help="batches over which the step size falls linearly to a tenth (default 300)")
    parser.add_argument("--hidden", type=int, default=64)
    parser.add_argument("--gamma", type=float, default=0.98)
    parser.add_argument("--eval-every", type=int, default=5, help="batches between evaluations")
    parser.add_argument("--eval-seeds", type=int, default=2)
    parser.add_argument("--max-minutes", type=float, default=10.0, help="training budget (default 10)")
    parser.add_argument("--max-batches", type=int, default=None, help="stop after this many batches")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    from torchrl.collectors import Collector
    from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
    from torchrl.data.replay_buffers.samplers import SamplerWithoutReplacement
    from torchrl.objectives import ClipPPOLoss, ValueEstimators

    from uchain_marl.envs.torchrl_env import GROUP

    torch.manual_seed(args.seed)
    torch.set_num_threads(1)
    env, actor, critic, mean_net = build(args.scenario, args.envs, args.hidden)
    env.set_seed(args.seed)
    seeds = [EVAL_SEED + i for i in range(args.eval_seeds)]
    target = mean_gap_db(args.scenario, "uchain-k", seeds)
    print(f"# MAPPO on UChainTorchRLEnv({args.scenario}, {args.envs} envs, {DYNAMICS}); "
          f"{os.cpu_count()} cores, load average {', '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print(f"target: uchain-k's mean bottleneck gap on seeds {seeds[0]}..{seeds[-1]}: {target:.3f} dB")
    frames = args.envs * args.steps_per_batch
    collector = Collector(env, actor, frames_per_batch=frames, total_frames=-1, device="cpu",
                          auto_register_policy_transforms=False)
    loss = ClipPPOLoss(actor_network=actor, critic_network=critic, clip_epsilon=0.2, entropy_coeff=1e-3,
                       normalize_advantage=True)
    loss.set_keys(reward=(GROUP, "reward"), action=(GROUP, "action"), value=(GROUP, "state_value"),
                  done=(GROUP, "done"), terminated=(GROUP, "terminated"),
                  sample_log_prob=(GROUP, "action_log_prob"))
    loss.make_value_estimator(ValueEstimators.GAE, gamma=args.gamma, lmbda=0.95)
    optimiser = torch.optim.Adam(loss.parameters(), lr=args.lr)
    schedule = torch.optim.lr_scheduler.LinearLR(optimiser, 1.0, LR_END_FRACTION,
                                                 total_iters=max(args.anneal_batches, 1))
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(frames), sampler=SamplerWithoutReplacement(),
                                    batch_size=args.minibatch)
    policy = ActorPolicy(mean_net, env.n_relays)
    started = time.perf_counter()
    eval_s = 0.0
    best = np.inf
    reached = None
    for batch, data in enumerate(collector, start=1):
        with torch.no_grad():
            loss.value_estimator(data, params=loss.critic_network_params,
                                 target_params=loss.target_critic_network_params)
        buffer.extend(data.reshape(-1))
        for _ in range(args.epochs * (frames // args.minibatch)):
            sample = buffer.sample()
            terms = loss(sample)
            total = terms["loss_objective"] + terms["loss_critic"] + terms["loss_entropy"]
            optimiser.zero_grad()
            total.backward()
            torch.nn.utils.clip_grad_norm_(loss.parameters(), 1.0)
            optimiser.step()
        schedule.step()
        collector.update_policy_weights_()
        train_s = time.perf_counter() - started - eval_s
        if batch % args.eval_every == 0:
            t0 = time.perf_counter()
            gap = mean_gap_db(args.scenario, policy, seeds)
            eval_s += time.perf_counter() - t0
            best = min(best, gap)
            reward = data["next", GROUP, "reward"].mean().item()
            print(f"batch {batch:5d}  agent-steps {batch * frames * env.n_relays:>11,}  "
                  f"mean reward {reward:7.3f}  gap {gap:6.3f} dB  train {train_s:7.1f} s")
            if gap <= target:
                reached = (train_s, time.perf_counter() - started, batch)
                break
        out_of_time = time.perf_counter() - started > args.max_minutes * 60
        if out_of_time or (args.max_batches is not None and batch >= args.max_batches):
            break
    collector.shutdown()
    if reached is not None:
        print(f"reached uchain-k's gap ({target:.3f} dB) after {reached[2]} batches: "
              f"{reached[0]:.1f} s of training, {reached[1]:.1f} s with evaluations")
    else:
        best_text = f"{best:.3f} dB" if np.isfinite(best) else "none evaluated"
        print(f"not reached in {time.perf_counter() - started:.1f} s ({batch} batches): best gap {best_text} "
              f"against uchain-k's {target:.3f} dB")


if __name__ == "__main__":
    main()
