"""PPO training of shared relay policies with stable-baselines3, top to bottom.

``train(config, out)``:

1. builds the batched :class:`~uchain_marl.envs.vec_env.UChainVecEnv` from the
   config's scenario groups, wrapped in VecNormalize (observations always,
   rewards optionally);
2. makes a PPO with an MLP policy (tanh), or resumes the latest checkpoint
   of ``out/checkpoints`` (see below); with a ``teacher``, clones the teacher policy into
   the new actor first (:func:`clone_teacher`, DAgger) and keeps the actor
   frozen while the critic warms up;
3. learns, logging TensorBoard scalars under ``out/tb`` (SB3's own, plus
   ``chain/*``: episode bottleneck, relays launched, connected fraction;
   ``eval/*``: the harness's metrics on held-out seeds; ``time/steps_per_second``),
   with a progress bar, a checkpoint every ``checkpoint_every`` timesteps,
   a periodic evaluation that keeps the best policy in ``out/best`` (its score in
   ``out/best/evaluation.json``, which a resumed run reads to keep the best of the whole run);
4. writes the final policy to ``out/final`` and ``out/summary.json``
   (timesteps, wall time, evaluation figures); with a teacher, the cloned
   actor before any PPO update is ``out/cloned``.

Policies are written as :mod:`uchain_marl.policies.learned` files (JSON +
npz, no pickle) beside SB3's zip. A timestep is one relay's step (one VecEnv
slot), so ``total_timesteps`` counts relay decisions. PPO learns in whole
rollouts of ``n_steps`` x slots timesteps, so a total that is not a whole
number of rollouts is rounded up to the next one (:func:`planned_timesteps`);
the run says so when it rounds, and ``summary.json`` records both figures.

Checkpoints hold no pickle: ``checkpoints/model_N.pt`` is the policy's and the
optimiser's torch state dicts (tensors and numbers, read back with
``torch.load(weights_only=True)``, which refuses any other object),
``model_N.norm.npz`` the VecNormalize statistics (read with ``allow_pickle=False``)
and ``model_N.json``, written last, the counters (each file written atomically).
``resume`` builds the PPO from the config and loads those into it. An SB3 zip is
unpickled when SB3 loads it (that runs code from the file): a checkpoint folder whose
latest checkpoint is only an SB3 zip is resumed from only with ``trust_file=True``
(``--i-trust-this-file``).
"""

from __future__ import annotations

import json
import os
import pickle
import time
import warnings
import zipfile
from pathlib import Path

import numpy as np

from .. import limits
from ..envs.vec_env import ChainGroup, UChainVecEnv
from ..errors import UChainError, UnsafeLoadWarning
from ..io import open_atomic, write_json_atomic
from ..policies.learned import MLPPolicy, ignoring_inputs
from ..schedule import ActionSchedule
from ..sim.observation import OBS_FIELDS, OBS_SIZE
from .config import TrainConfig

#: the evaluation score of a chain that loses its link: dB added per missing fraction
DISCONNECTION_PENALTY_DB = 20.0
#: dB added per excess relay in the evaluation score
EXCESS_RELAY_PENALTY_DB = 5.0
#: an observation field counts as constant in training, and the saved network ignores it
#: (policy_from_model), when VecNormalize's running variance times its sample count stays
#: under this times (1 + mean^2): the mass of the running statistics' prior (variance 1
#: over a count of 1e-4) is all such a field's variance is made of, while a field that
#: varies by sigma has a variance times count of sigma^2 times the samples
CONSTANT_FIELD_MASS = 1e-3


def make_vec_env(config: TrainConfig, seed: int | None = None) -> UChainVecEnv:
    """The training VecEnv of a config (no normalisation wrapper)."""
    groups = [ChainGroup(g.scenario, g.n_envs,
                         tuple(g.noise_var_db2) if g.noise_var_db2 is not None else None,
                         tuple(g.packet_loss) if g.packet_loss is not None else None,
                         dict(g.overrides))
              for g in config.groups]
    return UChainVecEnv(groups, dynamics=config.dynamics, reward=config.reward,
                        seed=config.seed if seed is None else seed)


def clone_teacher(model, venv, base_env: UChainVecEnv, teacher_config, log=print) -> dict:
    """DAgger from ``teacher_config.policy`` into ``model``'s actor mean, in place.

    ``venv`` is the VecNormalize around ``base_env``: the teacher acts on the raw
    observations (each scenario group's slots with a copy bound to its radio),
    the actor is fitted on the normalised ones it will see, and the normaliser's
    statistics follow the flown states. Returns the per-round losses.
    """
    import torch

    from ..policies.registry import make_policy

    tc = teacher_config
    policy = model.policy
    offsets = base_env.slot_offsets
    teachers = [make_policy(tc.policy).bind(group.sim.params) for group in base_env.groups]
    actor = [*policy.mlp_extractor.policy_net.parameters(), *policy.action_net.parameters()]
    optimiser = torch.optim.Adam(actor, lr=tc.learning_rate)
    generator = torch.Generator().manual_seed(int(model.seed or 0))

    def actor_mean(obs: torch.Tensor) -> torch.Tensor:
        features = policy.extract_features(obs, policy.pi_features_extractor)
        return policy.action_net(policy.mlp_extractor.forward_actor(features))

    n_slots = base_env.num_envs
    inputs = np.empty((tc.rounds * tc.steps_per_round, n_slots, venv.observation_space.shape[0]), np.float32)
    labels = np.empty((tc.rounds * tc.steps_per_round, n_slots, 1), np.float32)
    obs = venv.reset()
    for teacher in teachers:
        teacher.reset()
    losses = []
    row = 0
    for round_ in range(tc.rounds):
        t0 = time.time()
        for _ in range(tc.steps_per_round):
            raw = venv.get_original_obs()
            label = np.empty((n_slots, 1), np.float32)
            for g, teacher in enumerate(teachers):
                lo, hi = offsets[g], offsets[g + 1]
                label[lo:hi, 0] = teacher.act(raw[lo:hi])
            inputs[row], labels[row] = obs, label
            row += 1
            if round_ == 0:
                action = label
            else:
                with torch.no_grad():
                    action = np.clip(actor_mean(torch.as_tensor(obs)).numpy(), -1.0, 1.0)
            obs, _, dones, _ = venv.step(action)
            for g, teacher in enumerate(teachers):
                teacher.reset(mask=dones[offsets[g]:offsets[g + 1]])
        x = torch.as_tensor(inputs[:row].reshape(-1, inputs.shape[-1]))
        y = torch.as_tensor(labels[:row].reshape(-1, 1))
        for _ in range(tc.epochs):
            total = 0.0
            order = torch.randperm(len(x), generator=generator)
            for k in range(0, len(x), tc.batch_size):
                idx = order[k:k + tc.batch_size]
                loss = torch.mean((actor_mean(x[idx]) - y[idx]) ** 2)
                optimiser.zero_grad()
                loss.backward()
                optimiser.step()
                total += loss.item() * len(idx)
        losses.append(total / len(x))
        log(f"teacher {tc.policy}: round {round_ + 1}/{tc.rounds}, {len(x)} labels, "
            f"mean squared error {losses[-1]:.2e} ({time.time() - t0:.0f} s)")
    with torch.no_grad():
        policy.log_std.fill_(tc.log_std)
    return {"policy": tc.policy, "rounds": tc.rounds, "labels": int(row * n_slots), "mse": losses}


def start_from_policy(model, venv, policy: MLPPolicy) -> None:
    """``model``'s actor mean and ``venv``'s observation statistics set to ``policy``'s network
    and normalisation (the config's ``init``; its check matched the layer shapes; ``venv``
    normalises with the policy's epsilon and clip): the deterministic actor then acts as the
    policy's network does. The statistics weigh as one rollout's samples."""
    import torch

    linears = [m for m in model.policy.mlp_extractor.policy_net if isinstance(m, torch.nn.Linear)]
    with torch.no_grad():
        for module, (weight, bias, _) in zip([*linears, model.policy.action_net], policy.layers, strict=True):
            module.weight.copy_(torch.as_tensor(weight))
            module.bias.copy_(torch.as_tensor(bias))
    venv.obs_rms.mean = policy.obs_mean.astype(float)
    venv.obs_rms.var = policy.obs_var.astype(float)
    venv.obs_rms.count = float(model.n_steps * venv.num_envs)


def set_actor_trainable(model, trainable: bool) -> None:
    """Freeze or free the actor (mean network and log std); the critic always learns."""
    policy = model.policy
    for p in [*policy.mlp_extractor.policy_net.parameters(), *policy.action_net.parameters(),
              policy.log_std]:
        p.requires_grad_(trainable)


def policy_from_model(model, obs_rms, clip_obs: float, epsilon: float, name: str,
                      training: dict | None = None, schedule: ActionSchedule | None = None) -> MLPPolicy:
    """The deterministic MLP of an SB3 PPO model and its observation statistics (and the
    action schedule it was trained with, if any)."""
    import torch

    layers = []
    modules = [m for m in model.policy.mlp_extractor.policy_net if isinstance(m, torch.nn.Linear)]
    for linear in modules:
        layers.append((linear.weight.detach().cpu().numpy(), linear.bias.detach().cpu().numpy(), "tanh"))
    head = model.policy.action_net
    layers.append((head.weight.detach().cpu().numpy(), head.bias.detach().cpu().numpy(), "linear"))
    mean, var = obs_rms.mean.astype(np.float32), obs_rms.var.astype(np.float32)
    # a field that never varied in training (sway in centerline flight) read 0 after
    # VecNormalize all along, and its weights never learned anything: with its variance
    # near 0, any other value at flight time would reach the network multiplied by up to
    # 1 / sqrt(var + epsilon). The saved network ignores it instead, as in training.
    count = getattr(obs_rms, "count", None)  # statistics without a count (an imported zip's): none
    mass = var.astype(float) * (np.inf if count is None else float(count))
    constant = mass < CONSTANT_FIELD_MASS * (1.0 + mean.astype(float) ** 2)
    if constant.any():
        layers, var = ignoring_inputs(layers, var, constant)
        training = {**(training or {}),
                    "constant_fields": [OBS_FIELDS[k][0] for k in np.flatnonzero(constant)]}
    return MLPPolicy(layers, mean, var, epsilon, clip_obs, name=name, training=training, schedule=schedule)


def schedule_wrapper(base_env: UChainVecEnv, schedule: ActionSchedule):
    """A VecEnvWrapper that flies the network's actions through ``schedule`` (its
    :meth:`~uchain_marl.schedule.ActionSchedule.action`), reading each slot's last
    observation (settled time, last command) and its group's radio preset, and hands up the
    observations through the schedule's observation stages (terminal ones included): the
    closed loop PPO learns in is the one the saved policy (MLPPolicy with that schedule)
    flies. Goes under VecNormalize, which hands it the raw observations. The schedule's
    per-relay state is kept per slot and cleared when the slot's episode ends."""
    from stable_baselines3.common.vec_env import VecEnvWrapper

    offsets = base_env.slot_offsets
    #: each group's slots and radio preset, and each slot's group
    spans = [(offsets[g], offsets[g + 1], group.sim.params) for g, group in enumerate(base_env.groups)]
    slot_group = np.repeat(np.arange(len(spans)), np.diff(offsets))

    class ScheduleWrapper(VecEnvWrapper):
        def __init__(self) -> None:
            super().__init__(base_env)
            self.last_obs: np.ndarray | None = None
            #: the schedule's state per slot (ActionSchedule.initial_state)
            self.state = schedule.initial_state((base_env.num_envs,))

        def _observed(self, obs: np.ndarray) -> np.ndarray:
            out = np.empty_like(obs)
            for lo, hi, params in spans:
                out[lo:hi] = schedule.observe(obs[lo:hi], params)
            return out

        def reset(self) -> np.ndarray:
            self.last_obs = self._observed(self.venv.reset())
            for values in self.state.values():
                values[:] = 0.0
            return self.last_obs

        def step_async(self, actions: np.ndarray) -> None:
            obs = self.last_obs
            action = np.clip(np.asarray(actions, dtype=float).reshape(-1), -1.0, 1.0)
            out = np.empty_like(action)
            for lo, hi, params in spans:
                # views of the slots' state: updated in place
                state = {name: values[lo:hi] for name, values in self.state.items()}
                out[lo:hi] = schedule.action(action[lo:hi], obs[lo:hi], params, state)
            self.venv.step_async(out.reshape(np.shape(actions)).astype(np.float32))

        def step_wait(self):
            obs, rewards, dones, infos = self.venv.step_wait()
            obs = self._observed(obs)
            for slot in np.flatnonzero(dones):
                terminal = infos[slot].get("terminal_observation")
                if terminal is not None:
                    params = spans[slot_group[slot]][2]
                    infos[slot]["terminal_observation"] = schedule.observe(terminal, params)
            self.last_obs = obs  # a finished chain's slots hold its reset observation
            for values in self.state.values():
                values[np.asarray(dones, dtype=bool)] = 0.0
            return obs, rewards, dones, infos

    return ScheduleWrapper()


def evaluate_policy(policy, config: TrainConfig) -> dict:
    """Mean harness metrics per scenario over held-out seeds, and a score (lower is better)."""
    from ..eval.metrics import compute_metrics
    from ..rollout import rollout

    per_scenario = {}
    scores = []
    seeds = [config.eval.seed_offset + k for k in range(config.eval.episodes)]
    for scenario in config.eval.scenarios:
        traces = rollout(scenario, policy, seeds, dynamics=config.eval.dynamics).traces if seeds else []
        rows = [compute_metrics(trace, oracle=config.eval.oracle) for trace in traces]
        summary = {}
        for key in ("bottleneck_rssi_mean", "bottleneck_gap_db", "excess_relays", "relays_launched",
                    "position_std_m", "connected_fraction", "convergence_time_s"):
            values = [r[key] for r in rows if r[key] is not None]
            summary[key] = float(np.mean(values)) if values else None
        per_scenario[scenario] = summary
        level = summary["bottleneck_gap_db"]
        if level is None:
            level = summary["bottleneck_rssi_mean"]
        score = level + DISCONNECTION_PENALTY_DB * (1.0 - summary["connected_fraction"])
        if summary["excess_relays"] is not None:
            score += EXCESS_RELAY_PENALTY_DB * summary["excess_relays"]
        scores.append(score)
    return {"scenarios": per_scenario, "score": float(np.mean(scores)) if scores else None}


#: ``format`` of a checkpoint's JSON description
CHECKPOINT_FORMAT = "uchain-marl-ppo-checkpoint"
CHECKPOINT_VERSION = 1
#: what a checkpoint's files are named after: model_<timesteps>
CHECKPOINT_PREFIX = "model_"
#: what makes a checkpoint unreadable: a missing, truncated or foreign file, a network of other
#: shapes (load_state_dict's RuntimeError), a pickle weights_only refuses
_CHECKPOINT_ERRORS = (OSError, ValueError, KeyError, TypeError, RuntimeError, EOFError,
                      pickle.UnpicklingError, zipfile.BadZipFile)


def _checkpoint_steps(path: Path) -> int | None:
    """N of ``model_N.<suffix>``; None for any other name."""
    digits = path.name.split(".")[0].removeprefix(CHECKPOINT_PREFIX)
    return int(digits) if path.name.startswith(CHECKPOINT_PREFIX) and digits.isdigit() else None


def _latest_checkpoint(folder: Path) -> Path | None:
    """The latest checkpoint: its ``.json`` (the safe form), else a bare SB3 ``.zip``."""
    found: dict[int, Path] = {}
    for path in [*folder.glob(f"{CHECKPOINT_PREFIX}*.zip"), *folder.glob(f"{CHECKPOINT_PREFIX}*.json")]:
        steps = _checkpoint_steps(path)
        if steps is not None and (steps not in found or path.suffix == ".json"):
            found[steps] = path
    return found[max(found)] if found else None


def _normaliser_path(path: Path) -> Path:
    return path.with_suffix(".norm.npz")


def _save_checkpoint(model, venv, folder: Path) -> Path:
    """``model_N.pt``, ``model_N.norm.npz``, then ``model_N.json`` (N: the model's timesteps)."""
    import torch

    description = folder / f"{CHECKPOINT_PREFIX}{model.num_timesteps}.json"
    with open_atomic(description.with_suffix(".pt"), "wb") as fh:
        torch.save({"policy": model.policy.state_dict(), "optimizer": model.policy.optimizer.state_dict()},
                   fh)
    obs, ret = venv.obs_rms, venv.ret_rms
    with open_atomic(_normaliser_path(description), "wb") as fh:
        np.savez(fh, obs_mean=obs.mean, obs_var=obs.var, obs_count=obs.count,
                 ret_mean=ret.mean, ret_var=ret.var, ret_count=ret.count)
    write_json_atomic(description, {"format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION,
                                    "num_timesteps": int(model.num_timesteps),
                                    "n_updates": int(model._n_updates)})
    return description


def _counter(description: dict, key: str) -> int:
    value = description.get(key)
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise ValueError(f"{key}: expected a non-negative integer, got {value!r}")
    return value


def _load_checkpoint(model, venv, description_path: Path) -> None:
    """Load a checkpoint's safe files into ``model`` (built from the config) and ``venv``."""
    import torch

    path = description_path
    try:
        description = json.loads(path.read_text())
        if not isinstance(description, dict) or description.get("format") != CHECKPOINT_FORMAT:
            raise ValueError(f"format: not a {CHECKPOINT_FORMAT} description")
        if description.get("version") != CHECKPOINT_VERSION:
            raise ValueError(f"version: {description.get('version')!r}, this build reads "
                             f"{CHECKPOINT_VERSION}")
        steps, n_updates = _counter(description, "num_timesteps"), _counter(description, "n_updates")
        path = description_path.with_suffix(".pt")
        state = torch.load(path, map_location="cpu", weights_only=True)
        model.policy.load_state_dict(state["policy"])
        model.policy.optimizer.load_state_dict(state["optimizer"])
        path = _normaliser_path(description_path)
        _load_normaliser(venv, path)
    except _CHECKPOINT_ERRORS as exc:
        text = " ".join(str(exc).split())  # one line: torch's messages span several
        raise UChainError(f"{path}: not a readable checkpoint ({type(exc).__name__}: {text})") from None
    model.num_timesteps, model._n_updates = steps, n_updates


def _load_normaliser(venv, path: Path) -> None:
    with np.load(path, allow_pickle=False) as data:
        obs_mean, obs_var = np.asarray(data["obs_mean"], float), np.asarray(data["obs_var"], float)
        if obs_mean.shape != (OBS_SIZE,) or obs_var.shape != (OBS_SIZE,):
            raise ValueError(f"obs_mean, obs_var: expected shape ({OBS_SIZE},), got {obs_mean.shape}, "
                             f"{obs_var.shape}")
        venv.obs_rms.mean, venv.obs_rms.var = obs_mean, obs_var
        venv.obs_rms.count = float(data["obs_count"])
        venv.ret_rms.mean, venv.ret_rms.var = data["ret_mean"], data["ret_var"]
        venv.ret_rms.count = float(data["ret_count"])


def planned_timesteps(requested: int, done_before: int, rollout: int) -> int:
    """The timesteps a run reaches for ``requested`` in all: SB3's PPO collects whole
    rollouts of ``rollout`` timesteps until it has at least ``requested``."""
    remaining = requested - done_before
    return done_before + -(-remaining // rollout) * rollout


def rounding_note(requested: int, planned: int, n_steps: int, slots: int) -> str | None:
    """What a run says when it trains more than ``requested`` timesteps (None when it does not)."""
    if planned == requested:
        return None
    return (f"uchain train: PPO learns in whole rollouts of {n_steps} steps x {slots} relay slots = "
            f"{n_steps * slots:,} timesteps: {requested:,} requested, training to {planned:,}")


#: what ``out/best`` records of its policy's evaluation (score, timesteps, figures), so that
#: a resumed run keeps the best policy of the whole run rather than of its own part
BEST_FILE = "evaluation.json"


def _best_so_far(path: Path | None) -> dict:
    """The best evaluation recorded in ``path`` (None or none recorded: no best yet)."""
    if path is None or not path.exists():
        return {"score": None, "evaluation": None, "timesteps": None}
    best = limits.read_json(path, UChainError, "not a best-policy record: ")
    score = best.get("score") if isinstance(best, dict) else None
    if isinstance(score, bool) or not isinstance(score, int | float) or not np.isfinite(score):
        raise UChainError(f"{path}: score: not a best-policy record (expected a finite number, "
                          f"got {limits.shown(score)})")
    return {"score": float(score), "evaluation": best.get("evaluation"), "timesteps": best.get("timesteps")}


def _load_sb3_checkpoint(path: Path, venv, trust_file: bool):
    """A bare SB3 zip checkpoint, unpickled only on the user's say-so."""
    from stable_baselines3 import PPO

    if not trust_file:
        raise UChainError(
            f"{path}: an SB3 zip is unpickled when loaded, which can run code from the file; resume "
            "from it only if you trust its source, with --i-trust-this-file (trust_file=True)")
    warnings.warn(f"unpickling {path} on explicit request", UnsafeLoadWarning, stacklevel=3)
    try:
        model = PPO.load(path, env=venv, device="cpu")
        _load_normaliser(venv, _normaliser_path(path))
    except Exception as exc:  # SB3 raises many kinds for a bad zip
        raise UChainError(f"{path}: not a loadable SB3 checkpoint ({type(exc).__name__}: {exc})") from None
    return model


def train(config: TrainConfig, out: str | Path, resume: bool = False, progress: bool = True,
          verbose: bool = True, trust_file: bool = False) -> dict:
    """Train (or resume) and write policies, checkpoints, TensorBoard logs and a summary.

    ``trust_file``: resume from a checkpoint that is only an SB3 zip (it is unpickled).
    """
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import VecNormalize

    out = Path(out)
    ckpt_dir = out / "checkpoints"
    ckpt_dir.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out / "config.json", config.to_json())
    if config.torch_threads > 0:
        torch.set_num_threads(config.torch_threads)
    ppo = config.ppo

    base_env = make_vec_env(config)
    flown = schedule_wrapper(base_env, config.action_schedule) if config.action_schedule else base_env
    init_policy = None
    normalisation = {}
    if config.init.policy:
        from ..policies.registry import make_policy

        init_policy = make_policy(config.init.policy)
        normalisation = {"clip_obs": init_policy.obs_clip, "epsilon": init_policy.obs_epsilon}
    venv = VecNormalize(flown, norm_obs=True, norm_reward=ppo.norm_reward, gamma=ppo.gamma, **normalisation)
    latest = _latest_checkpoint(ckpt_dir) if resume else None
    if resume and latest is None:
        raise UChainError(f"--resume: no checkpoint in {ckpt_dir}")
    if latest is not None and latest.suffix == ".zip":
        model = _load_sb3_checkpoint(latest, venv, trust_file)
    else:
        model = PPO(
            "MlpPolicy", venv, learning_rate=ppo.learning_rate, n_steps=ppo.n_steps,
            batch_size=ppo.batch_size, n_epochs=ppo.n_epochs, gamma=ppo.gamma,
            gae_lambda=ppo.gae_lambda, clip_range=ppo.clip_range, ent_coef=ppo.ent_coef,
            vf_coef=ppo.vf_coef, max_grad_norm=ppo.max_grad_norm, seed=config.seed, device="cpu",
            policy_kwargs={"net_arch": {"pi": list(ppo.net_arch), "vf": list(ppo.net_arch)},
                           "activation_fn": torch.nn.Tanh, "log_std_init": ppo.log_std_init},
            tensorboard_log=str(out / "tb"), verbose=0,
        )
        if latest is not None:
            _load_checkpoint(model, venv, latest)
    done_before = model.num_timesteps
    teacher_summary = None
    if config.teacher.policy and latest is None:
        teacher_summary = clone_teacher(model, venv, base_env, config.teacher,
                                        log=print if verbose else (lambda _msg: None))
        # the cloned actor as a policy of its own, before PPO moves it
        policy_from_model(model, venv.obs_rms, venv.clip_obs, venv.epsilon, "cloned",
                          training={"timesteps": 0, "seed": config.seed, "teacher": config.teacher.policy}
                          ).save(out / "cloned" / "policy")
    if init_policy is not None and latest is None:
        start_from_policy(model, venv, init_policy)
    warmup_end = (config.teacher.critic_warmup_timesteps if config.teacher.policy
                  else config.init.critic_warmup_timesteps if config.init.policy else 0)
    remaining = config.total_timesteps - done_before
    if remaining <= 0:
        raise UChainError(f"nothing to do: the checkpoint has {done_before} timesteps, "
                          f"the config asks for {config.total_timesteps}")
    planned = planned_timesteps(config.total_timesteps, done_before, ppo.n_steps * venv.num_envs)
    note = rounding_note(config.total_timesteps, planned, ppo.n_steps, venv.num_envs)
    if note is not None and verbose:
        print(note)

    def current_policy(name: str) -> MLPPolicy:
        return policy_from_model(model, venv.obs_rms, venv.clip_obs, venv.epsilon, name,
                                 training={"timesteps": int(model.num_timesteps), "seed": config.seed,
                                           "teacher": config.teacher.policy or None,
                                           "init": config.init.policy or None},
                                 schedule=config.action_schedule)

    best = _best_so_far(out / "best" / BEST_FILE if latest is not None else None)
    history: list[dict] = []

    def run_evaluation() -> dict:
        policy = current_policy("ppo")
        result = evaluate_policy(policy, config)
        result["timesteps"] = int(model.num_timesteps)
        history.append(result)
        for scenario, summary in result["scenarios"].items():
            for key, value in summary.items():
                if value is not None:
                    model.logger.record(f"eval/{scenario}/{key}", value)
        model.logger.record("eval/score", result["score"])
        if best["score"] is None or result["score"] < best["score"]:
            best.update(score=result["score"], evaluation=result, timesteps=int(model.num_timesteps))
            policy.save(out / "best" / "policy")
            model.save(out / "best" / "sb3_model.zip")
            write_json_atomic(out / "best" / BEST_FILE, best)
        return result

    class TrainingCallback(BaseCallback):
        """TensorBoard chain scalars, steps per second, checkpoints, evaluation, progress bar."""

        def _on_training_start(self) -> None:
            # the cloned actor stays frozen until the critic has warmed up (also on resume)
            set_actor_trainable(self.model, self.model.num_timesteps >= warmup_end)
            self.t0 = time.time()
            self.steps0 = self.model.num_timesteps
            every_ckpt = config.checkpoint_every
            self.next_ckpt = (self.model.num_timesteps // every_ckpt + 1) * every_ckpt
            every = config.eval.every_timesteps
            self.next_eval = (self.model.num_timesteps // every + 1) * every if every else None
            self.chain_stats: dict[str, list[float]] = {}
            self.bar = None
            if progress:
                from tqdm import tqdm

                self.bar = tqdm(total=planned, initial=self.model.num_timesteps,
                                unit="step", unit_scale=True, smoothing=0.1)

        def _on_step(self) -> bool:
            for info in self.locals["infos"]:
                chain = info.get("chain")
                if chain is not None:
                    for key in ("bottleneck_db", "relays_launched", "connected_fraction"):
                        self.chain_stats.setdefault(key, []).append(chain[key])
            if self.bar is not None:
                self.bar.update(self.training_env.num_envs)
            return True

        def _on_rollout_end(self) -> None:
            elapsed = max(time.time() - self.t0, 1e-9)
            self.logger.record("time/steps_per_second", (self.model.num_timesteps - self.steps0) / elapsed)
            for key, values in self.chain_stats.items():
                self.logger.record(f"chain/{key}", float(np.mean(values)))
            self.chain_stats = {}
            steps = self.model.num_timesteps
            if steps >= warmup_end:
                set_actor_trainable(self.model, True)
            if steps >= self.next_ckpt:
                _save_checkpoint(self.model, venv, ckpt_dir)
                self.next_ckpt += config.checkpoint_every
            if self.next_eval is not None and steps >= self.next_eval and config.eval.episodes > 0:
                result = run_evaluation()
                if self.bar is not None:
                    self.bar.set_postfix(score=f"{result['score']:.2f}")
                self.next_eval += config.eval.every_timesteps

        def _on_training_end(self) -> None:
            if self.bar is not None:
                self.bar.close()

    t_start = time.time()
    model.learn(total_timesteps=remaining, callback=TrainingCallback(), reset_num_timesteps=latest is None,
                tb_log_name="ppo")
    wall_s = time.time() - t_start
    _save_checkpoint(model, venv, ckpt_dir)
    final = current_policy("ppo")
    final.save(out / "final" / "policy")
    model.save(out / "final" / "sb3_model.zip")
    final_eval = run_evaluation() if config.eval.episodes > 0 else None
    summary = {
        "timesteps": int(model.num_timesteps),
        "timesteps_requested": int(config.total_timesteps),
        "rollout_timesteps": int(ppo.n_steps * venv.num_envs),
        "timesteps_this_run": int(model.num_timesteps - done_before),
        "wall_time_s": wall_s,
        "steps_per_second": (model.num_timesteps - done_before) / max(wall_s, 1e-9),
        "seed": config.seed,
        "resumed_from": str(latest) if latest is not None else None,
        "teacher": teacher_summary,
        "best": best,
        "final_evaluation": final_eval,
        "history": history,
        "torch_threads": torch.get_num_threads(),
        "cpu_count": os.cpu_count(),
    }
    write_json_atomic(out / "summary.json", summary)
    if verbose:
        written = [f"{out}/{name}/policy.json" for name in ("cloned", "best", "final")
                   if (out / name / "policy.json").exists()]
        best_text = (f"best score {best['score']:.2f} at {best['timesteps']} timesteps; "
                     if best["score"] is not None else "no evaluation, so no best policy; ")
        print(f"trained {summary['timesteps_this_run']} timesteps in {wall_s:.0f} s "
              f"({summary['steps_per_second']:.0f} steps/s); {best_text}wrote {', '.join(written)}")
    return summary
