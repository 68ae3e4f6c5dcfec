"""Training settings: one dataclass, loadable from a JSON file.

``uchain train --config FILE`` reads a JSON object whose keys are the fields
of :class:`TrainConfig` (nested ``ppo``, ``reward``, ``groups``, ``eval`` and
``teacher`` and ``init`` objects, and ``action_schedule``, an object or null); missing keys keep their
defaults, unknown keys are an error naming the closest valid key.
``TrainConfig().to_json()`` is a complete example; ``configs/ppo-train.json`` holds the
shipped ``ppo``'s settings (docs/training.md#the-shipped-ppo: its network was trained with
the schedule's momentum, annealing and reset, and flies with the drift integral and the
base-margin lean added after training).

The default scenario distribution (domain randomisation): procedural tunnels
(the ``random`` preset's recipe: 3-6 runs, turns up to 90 degrees, widths
1.0-2.0 m, rooms) with an exploring head and relays waiting at the base
(pools of 3, 4 and 6 relays), and with a static head and relays at random
starts (the paper's Fig. 4A-C situation), on the paper radio preset and, for
one group, the firmware preset (10 Hz); noise variance drawn in 1-6 dB^2 and
packet loss in 0.05-0.35 per chain and episode. Training seeds start at
``seed``; evaluation uses held-out seeds from ``eval.seed_offset`` up, far
beyond the training seeds, so evaluation tunnels are never trained on.
"""

from __future__ import annotations

import dataclasses
import difflib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .. import limits
from ..envs.reward import RewardWeights, reward_weights
from ..errors import UChainError
from ..schedule import ActionSchedule, ScheduleError


class ConfigError(UChainError):
    """A training config that cannot be used; the message names the key."""


#: bounds of a config's counts (docs/limits.md)
MAX_BATCH = 2**20
MAX_GROUPS = 64
MAX_GROUP_ENVS = 4096
MAX_EVAL_EPISODES = 10_000
MAX_TORCH_THREADS = 1024
#: the range of a log standard deviation of the Gaussian actions
LOG_STD_RANGE = (-20.0, 2.0)
DYNAMICS = ("2d", "centerline")

#: the procedural recipe of the ``random`` preset
_PROCEDURAL = {"n_segments": [3, 6], "segment_m": [4.0, 10.0], "width_m": [1.0, 2.0],
               "max_turn_deg": 90.0, "room_probability": 0.2}


def _explore(relays: int, travel_s: float, radio: str = "paper") -> dict:
    return {"name": f"train-explore-{relays}-{radio}", "tunnel": {"procedural": dict(_PROCEDURAL)},
            "head": {"mode": "explore", "speed_mps": 0.2, "travel_s": travel_s},
            "relays": relays, "start": "base", "duration_s": travel_s + 60.0, "radio": radio}


def _static(relays: int, head_m: float) -> dict:
    return {"name": f"train-static-{relays}", "tunnel": {"procedural": dict(_PROCEDURAL)},
            "head": {"mode": "static", "position_m": head_m},
            "relays": relays, "start": "random", "duration_s": 90.0, "radio": "paper"}


@dataclass
class GroupConfig:
    """One group of training chains: a scenario, how many chains, randomisation ranges."""

    scenario: str | dict = "random"
    n_envs: int = 64
    noise_var_db2: list[float] | None = field(default_factory=lambda: [1.0, 6.0])
    packet_loss: list[float] | None = field(default_factory=lambda: [0.05, 0.35])
    #: scenario keys to override (e.g. ``{"relays": 6, "duration_s": 60}``)
    overrides: dict = field(default_factory=dict)


def _default_groups() -> list[GroupConfig]:
    return [
        GroupConfig(_explore(3, 60.0), 48),
        GroupConfig(_explore(4, 80.0), 48),
        GroupConfig(_explore(6, 100.0), 32),
        GroupConfig(_explore(4, 80.0, "firmware"), 24),
        GroupConfig(_static(3, 17.0), 32),
        GroupConfig(_static(4, 22.0), 32),
    ]


@dataclass
class PPOConfig:
    """stable-baselines3 PPO hyper-parameters (see its documentation)."""

    learning_rate: float = 3e-4
    n_steps: int = 64
    batch_size: int = 8192
    n_epochs: int = 5
    gamma: float = 0.98
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    ent_coef: float = 0.0
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    #: hidden layer widths of the policy and of the value network (tanh)
    net_arch: list[int] = field(default_factory=lambda: [64, 64])
    #: initial log standard deviation of the Gaussian actions
    log_std_init: float = -1.0
    #: normalise rewards by the running return std (observations are always normalised)
    norm_reward: bool = True


@dataclass
class EvalConfig:
    """Periodic evaluation with the harness's metrics on held-out seeds."""

    scenarios: list[str] = field(default_factory=lambda: ["random", "paper-explore", "paper-b"])
    #: episodes per scenario
    episodes: int = 2
    #: evaluate every this many timesteps (relay steps); 0 = only at the end
    every_timesteps: int = 3_000_000
    #: held-out seeds start here
    seed_offset: int = 1_000_000_000
    #: dynamics of the evaluation episodes
    dynamics: str = "centerline"
    #: fill the oracle keys (bottleneck gap, excess relays): exact but slow on
    #: exploring heads, so off for the periodic evaluation by default
    oracle: bool = False


@dataclass
class TeacherConfig:
    """Warm start of the actor from a teacher policy before PPO (off with ``policy`` "").

    DAgger: the first round flies the teacher, the later ones the cloned
    student, and the teacher labels every step; after each round the actor's
    mean is fitted to all labels so far (mean squared error on the normalised
    observations the actor sees). PPO then starts with the cloned actor frozen
    for ``critic_warmup_timesteps``, so that a value function fitted from
    scratch does not pull the actor away before it can judge it.
    """

    #: the teacher: a policy name (``uchain policies``) or a policy file; "" = no warm start
    policy: str = ""
    #: DAgger rounds (the first flies the teacher)
    rounds: int = 4
    #: VecEnv steps (every slot at once) per round
    steps_per_round: int = 1000
    #: passes over the labels gathered so far, after each round
    epochs: int = 6
    #: Adam step size and minibatch size of the cloning
    learning_rate: float = 1e-3
    batch_size: int = 4096
    #: the first timesteps of PPO during which only the critic learns
    critic_warmup_timesteps: int = 2_000_000
    #: the actor's log standard deviation when PPO starts (its exploration)
    log_std: float = -1.75


@dataclass
class InitConfig:
    """Start PPO's actor from a saved policy's network (off with ``policy`` "").

    The actor's layers take the saved network's weights and VecNormalize's observation
    statistics its normalisation (weighing as one rollout's samples, so the flown states
    update them from the first rollout on): PPO starts from exactly the policy the file
    flies, before the action schedule. The network's hidden widths must be ``ppo.net_arch``
    (tanh, then a linear output). The critic starts untrained, so the actor stays frozen
    for ``critic_warmup_timesteps`` while it fits the returns of the policy it starts from.
    The config's ``action_schedule`` is the one trained and saved, not the file's.
    """

    #: a policy name (``uchain policies``) or a policy file; "" = a freshly drawn network
    policy: str = ""
    #: the first timesteps of PPO during which only the critic learns
    critic_warmup_timesteps: int = 1_000_000


@dataclass
class TrainConfig:
    """Everything ``uchain train`` needs (see the module docstring)."""

    total_timesteps: int = 20_000_000
    seed: int = 0
    groups: list[GroupConfig] = field(default_factory=_default_groups)
    ppo: PPOConfig = field(default_factory=PPOConfig)
    #: the environment's team reward, with a small motion cost (relays hold still
    #: once equalised) and the per-relay balance term (each relay feels its own
    #: link imbalance: precise equalisation under parameter sharing)
    reward: RewardWeights = field(
        default_factory=lambda: RewardWeights(oscillation=0.3, motion=0.05, balance=1.0))
    eval: EvalConfig = field(default_factory=EvalConfig)
    #: the actor's warm start from a teacher policy (off by default)
    teacher: TeacherConfig = field(default_factory=TeacherConfig)
    #: the actor's start from a saved policy's network (off by default)
    init: InitConfig = field(default_factory=InitConfig)
    #: the action schedule around the network, in the training loop and in the saved policy
    #: (uchain_marl.schedule; in JSON the flat object of its stages' keys, e.g.
    #: {"momentum": 0.5, "anneal_s": 3.0}; null = none, the default)
    action_schedule: ActionSchedule = field(default_factory=ActionSchedule)
    #: save a checkpoint every this many timesteps
    checkpoint_every: int = 5_000_000
    #: dynamics of the training chains ("centerline" is the fast mode)
    dynamics: str = "centerline"
    #: torch CPU threads (0: torch's default). One by default: the networks are small,
    #: and extra threads spin against the simulation on a loaded CPU (tanh can run
    #: 50x slower on 2 busy cores)
    torch_threads: int = 1

    def to_json(self) -> dict:
        return {**dataclasses.asdict(self),
                "action_schedule": self.action_schedule.to_json() if self.action_schedule else None}


def _build(cls: type, data: Any, where: str) -> Any:
    if not isinstance(data, dict):
        raise ConfigError(f"{where or 'config'}: must be a JSON object, got {type(data).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    for key in data:
        if key not in fields:
            close = difflib.get_close_matches(key, sorted(fields), n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ConfigError(f"{where}{limits.key_text(key)}: unknown key{hint}")
    kwargs = {}
    nested = {"groups": GroupConfig, "ppo": PPOConfig, "reward": RewardWeights, "eval": EvalConfig,
              "teacher": TeacherConfig, "init": InitConfig}
    for key, value in data.items():
        if cls is TrainConfig and key == "groups":
            if not isinstance(value, list) or not value:
                raise ConfigError("groups: must be a non-empty list of objects")
            kwargs[key] = [_build(GroupConfig, g, f"groups[{i}].") for i, g in enumerate(value)]
        elif cls is TrainConfig and key in nested:
            kwargs[key] = _build(nested[key], value, f"{key}.")
        elif cls is TrainConfig and key == "action_schedule":
            try:
                kwargs[key] = ActionSchedule.from_json(value, key)
            except ScheduleError as exc:
                raise ConfigError(str(exc)) from None
        else:
            kwargs[key] = value
    try:
        return cls(**kwargs)
    except TypeError as exc:
        raise ConfigError(f"{where or 'config'}: {exc}") from None


def _integer(value: Any, name: str, minimum: int, maximum: int) -> int:
    return limits.integer(value, name, ConfigError, minimum, maximum)


def _number(value: Any, name: str, minimum: float | None = None, maximum: float | None = None,
            above: bool = False) -> float:
    return limits.number(value, name, ConfigError, minimum, maximum, above)


def _flag(value: Any, name: str) -> bool:
    if not isinstance(value, bool):
        raise ConfigError(f"{name}: must be true or false, got {limits.shown(value)}")
    return value


def _choice(value: Any, name: str, choices: tuple[str, ...]) -> str:
    if not isinstance(value, str) or value not in choices:
        raise ConfigError(f"{name}: must be one of {', '.join(choices)}, got {limits.shown(value)}")
    return value


def _span(value: Any, name: str, maximum: float | None) -> None:
    """None, or a [low, high] pair of numbers with 0 <= low <= high (<= maximum)."""
    if value is None:
        return
    if not isinstance(value, list) or len(value) != 2:
        raise ConfigError(f"{name}: must be a [low, high] pair or null, got {limits.shown(value)}")
    low, high = (_number(v, name, 0.0, maximum) for v in value)
    if low > high:
        raise ConfigError(f"{name}: low {low:g} is above high {high:g}")


def _scenario(spec: Any, overrides: Any, name: str):
    """A training or evaluation scenario that loads (with its overrides); returns it."""
    from ..sim.scenario import ScenarioError, load_scenario

    if not isinstance(spec, str | dict):
        raise ConfigError(f"{name}: must be a preset name, a file or an object, got {limits.shown(spec)}")
    if not isinstance(overrides, dict):
        raise ConfigError(f"{name}: overrides: must be an object, got {limits.shown(overrides)}")
    try:
        scenario = load_scenario(spec)
        return scenario.with_overrides(**overrides) if overrides else scenario
    except ScenarioError as exc:
        raise ConfigError(f"{name}: {exc}") from None


def _check_seed_splits(config: TrainConfig, scenarios: list) -> None:
    """Training chains draw their episodes' seeds (and so their procedural tunnels) from the
    train split only, and the periodic evaluation from the validation split
    (uchain_marl.sim.suite.SPLITS). Chain j's episode e has seed ``seed + j + e * chains``
    (envs/vec_env.py); a bound on the episodes a chain begins: the vector steps of PPO's
    rollouts (whole rollouts of ``ppo.n_steps``) and of the teacher's rounds, over the
    shortest episode, plus the one in progress."""
    from ..sim.suite import check_in_split

    check_in_split(config.eval.seed_offset, config.eval.episodes, "validation", "eval.seed_offset",
                   ConfigError)
    chains = sum(group.n_envs for group in config.groups)
    slots = max(sum(group.n_envs * scn.relays
                    for group, scn in zip(config.groups, scenarios, strict=True)), 1)
    rollout_steps = config.ppo.n_steps
    steps = -(-config.total_timesteps // (slots * rollout_steps)) * rollout_steps
    if config.teacher.policy:
        steps += config.teacher.rounds * config.teacher.steps_per_round
    episodes = -(-steps // max(min(scn.n_steps for scn in scenarios), 1)) + 1
    check_in_split(config.seed, chains * episodes, "train", "seed", ConfigError)


def _check_ppo(ppo: PPOConfig) -> None:
    for name in ("n_steps", "batch_size", "n_epochs"):
        _integer(getattr(ppo, name), f"ppo.{name}", 1, MAX_BATCH)
    arch = ppo.net_arch
    if not isinstance(arch, list) or not 1 <= len(arch) <= limits.MAX_POLICY_LAYERS - 1:
        raise ConfigError(f"ppo.net_arch: must be a list of 1 to {limits.MAX_POLICY_LAYERS - 1} "
                          f"positive widths, got {limits.shown(arch)}")
    for k, width in enumerate(arch):
        _integer(width, f"ppo.net_arch[{k}]", 1, limits.MAX_POLICY_WIDTH)
    for name, minimum, maximum, above in (
        ("learning_rate", 0.0, 1.0, True),
        ("gamma", 0.0, 1.0, True),
        ("gae_lambda", 0.0, 1.0, False),
        ("clip_range", 0.0, None, True),
        ("ent_coef", 0.0, None, False),
        ("vf_coef", 0.0, None, False),
        ("max_grad_norm", 0.0, None, True),
    ):
        _number(getattr(ppo, name), f"ppo.{name}", minimum, maximum, above)
    _number(ppo.log_std_init, "ppo.log_std_init", *LOG_STD_RANGE)
    _flag(ppo.norm_reward, "ppo.norm_reward")


def _check_eval(config: EvalConfig) -> None:
    if not isinstance(config.scenarios, list) or len(config.scenarios) > MAX_GROUPS:
        raise ConfigError(f"eval.scenarios: must be a list of at most {MAX_GROUPS} scenarios, "
                          f"got {limits.shown(config.scenarios)}")
    for k, spec in enumerate(config.scenarios):
        if not isinstance(spec, str):
            raise ConfigError(f"eval.scenarios[{k}]: must be a preset name or a file, "
                              f"got {limits.shown(spec)}")
        _scenario(spec, {}, f"eval.scenarios[{k}]")
    _integer(config.episodes, "eval.episodes", 0, MAX_EVAL_EPISODES)
    _integer(config.every_timesteps, "eval.every_timesteps", 0, limits.MAX_TIMESTEPS)
    limits.seed(config.seed_offset, "eval.seed_offset", ConfigError)
    _choice(config.dynamics, "eval.dynamics", DYNAMICS)
    _flag(config.oracle, "eval.oracle")


def _check_teacher(teacher: TeacherConfig) -> None:
    if not isinstance(teacher.policy, str):
        raise ConfigError(f"teacher.policy: must be a policy name or path, "
                          f"got {limits.shown(teacher.policy)}")
    if not teacher.policy:
        return
    for name in ("rounds", "steps_per_round", "epochs", "batch_size"):
        _integer(getattr(teacher, name), f"teacher.{name}", 1, MAX_BATCH)
    _integer(teacher.critic_warmup_timesteps, "teacher.critic_warmup_timesteps", 0, limits.MAX_TIMESTEPS)
    _number(teacher.learning_rate, "teacher.learning_rate", 0.0, 1.0, above=True)
    _number(teacher.log_std, "teacher.log_std", *LOG_STD_RANGE)
    from ..policies.registry import PolicyError, make_policy
    try:
        make_policy(teacher.policy)
    except PolicyError as exc:
        raise ConfigError(f"teacher.policy: {exc}") from None


def _check_init(init: InitConfig, ppo: PPOConfig) -> None:
    if not isinstance(init.policy, str):
        raise ConfigError(f"init.policy: must be a policy name or path, got {limits.shown(init.policy)}")
    _integer(init.critic_warmup_timesteps, "init.critic_warmup_timesteps", 0, limits.MAX_TIMESTEPS)
    if not init.policy:
        return
    from ..policies.learned import MLPPolicy
    from ..policies.registry import PolicyError, make_policy
    try:
        policy = make_policy(init.policy)
    except PolicyError as exc:
        raise ConfigError(f"init.policy: {exc}") from None
    if not isinstance(policy, MLPPolicy):
        raise ConfigError(f"init.policy: {init.policy} is not a learned (MLP) policy")
    widths = [w.shape[0] for w, _, _ in policy.layers]
    activations = [act for _, _, act in policy.layers]
    wanted = [*ppo.net_arch, 1]
    if widths != wanted or activations != ["tanh"] * len(ppo.net_arch) + ["linear"]:
        shape = ", ".join(f"{w} {a}" for w, a in zip(widths, activations, strict=True))
        raise ConfigError(f"init.policy: {init.policy}'s layers ({shape}) are not ppo.net_arch "
                          f"{ppo.net_arch} (tanh) and a linear output")


def _check(config: TrainConfig) -> TrainConfig:
    """Every value of the config: JSON types (a bool or a string is not a number), ranges and
    the limits of :mod:`uchain_marl.limits`, and the scenarios and policies it names."""
    _integer(config.total_timesteps, "total_timesteps", 1, limits.MAX_TIMESTEPS)
    _integer(config.checkpoint_every, "checkpoint_every", 1, limits.MAX_TIMESTEPS)
    limits.seed(config.seed, "seed", ConfigError)
    _choice(config.dynamics, "dynamics", DYNAMICS)
    _integer(config.torch_threads, "torch_threads", 0, MAX_TORCH_THREADS)
    if len(config.groups) > MAX_GROUPS:
        raise ConfigError(f"groups: at most {MAX_GROUPS} groups, got {len(config.groups)}")
    scenarios = []
    for i, group in enumerate(config.groups):
        _integer(group.n_envs, f"groups[{i}].n_envs", 1, MAX_GROUP_ENVS)
        _span(group.noise_var_db2, f"groups[{i}].noise_var_db2", None)
        _span(group.packet_loss, f"groups[{i}].packet_loss", 1.0)
        scenarios.append(_scenario(group.scenario, group.overrides, f"groups[{i}].scenario"))
    _check_ppo(config.ppo)
    _check_eval(config.eval)
    teacher = config.teacher
    _check_teacher(teacher)
    _check_seed_splits(config, scenarios)
    if config.action_schedule and teacher.policy:
        raise ConfigError("action_schedule and teacher.policy: the teacher's labels are actions after any "
                          "schedule, which the network before the schedule cannot be fitted to; use one")
    _check_init(config.init, config.ppo)
    if config.init.policy and teacher.policy:
        raise ConfigError("init.policy and teacher.policy: both set the actor's start; use one")
    # the reward weights are checked here, before ``uchain train`` writes anything
    try:
        reward_weights(config.reward)
    except UChainError as exc:
        raise ConfigError(str(exc)) from None
    return config


def config_from_dict(data: dict) -> TrainConfig:
    """A validated TrainConfig from a (partial) JSON object."""
    return _check(_build(TrainConfig, data, ""))


def load_config(path: str | Path | None) -> TrainConfig:
    """The defaults, or a JSON file's settings over them."""
    if path is None:
        return _check(TrainConfig())
    path = Path(path)
    data = limits.read_json(path, ConfigError)
    try:
        return config_from_dict(data)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None
