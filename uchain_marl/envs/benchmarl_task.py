"""BenchMARL tasks for the uchain scenarios, on the batched TorchRL environment.

Usage (in an environment with the ``benchmarl`` extra: BenchMARL 1.5 needs
torchrl 0.10-0.11, so it lives in its own virtual environment, see
docs/ecosystem.md)::

    from benchmarl.algorithms import MappoConfig
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models.mlp import MlpConfig
    from uchain_marl.envs.benchmarl_task import UChainTask

    task = UChainTask.PAPER_EXPLORE.get_task()  # or get_task({"max_cycles": 200, ...})
    mlp = MlpConfig.get_from_yaml()
    Experiment(task=task, algorithm_config=MappoConfig.get_from_yaml(), model_config=mlp,
               critic_model_config=mlp, seed=0, config=ExperimentConfig.get_from_yaml()).run()

Each member of :class:`UChainTask` is a scenario preset (``PAPER_EXPLORE`` is
``paper-explore``); its config holds the arguments of
:class:`~uchain_marl.envs.torchrl_env.UChainTorchRLEnv` but ``num_envs``,
``device`` and the seed, which BenchMARL sets (``TASK_DEFAULTS`` when no
config is given: the training dynamics ``centerline``). BenchMARL's
centralised critics (MAPPO, MASAC, ...) read the environment's global state
(``state_spec``); infos go to its logs.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from typing import Any

from benchmarl.environments.common import Task, TaskClass
from torchrl.data import Composite
from torchrl.envs import EnvBase

from .torchrl_env import GROUP, UChainTorchRLEnv

#: the config of a task created without one
TASK_DEFAULTS: dict[str, Any] = {"dynamics": "centerline"}


class UChainTaskClass(TaskClass):
    """How BenchMARL builds and reads a uchain task (the environment's specs, unbatched)."""

    def get_env_fun(self, num_envs: int, continuous_actions: bool, seed: int | None,
                    device: Any) -> Callable[[], EnvBase]:
        config = copy.deepcopy(self.config)
        scenario = config.pop("scenario", self.name.lower().replace("_", "-"))

        def make() -> EnvBase:
            env = UChainTorchRLEnv(scenario=scenario, num_envs=num_envs, device=device, **config)
            if seed is not None:
                env.set_seed(seed)
            return env

        return make

    def supports_continuous_actions(self) -> bool:
        return True

    def supports_discrete_actions(self) -> bool:
        return False

    def has_render(self, env: EnvBase) -> bool:
        return False

    def max_steps(self, env: EnvBase) -> int:
        return env.chains.max_cycles

    def group_map(self, env: EnvBase) -> dict[str, list[str]]:
        return env.group_map

    def observation_spec(self, env: EnvBase) -> Composite:
        spec = env.full_observation_spec_unbatched.clone()
        del spec[(GROUP, "info")]
        del spec["state"]
        return spec

    def info_spec(self, env: EnvBase) -> Composite | None:
        spec = env.full_observation_spec_unbatched.clone()
        del spec[(GROUP, "observation")]
        del spec["state"]
        return spec

    def state_spec(self, env: EnvBase) -> Composite | None:
        return Composite({"state": env.full_observation_spec_unbatched["state"].clone()})

    def action_spec(self, env: EnvBase) -> Composite:
        return env.full_action_spec_unbatched

    def action_mask_spec(self, env: EnvBase) -> Composite | None:
        return None

    @staticmethod
    def env_name() -> str:
        return "uchain"


class UChainTask(Task):
    """The uchain scenario presets as BenchMARL tasks."""

    PAPER_EXPLORE = None
    PAPER_A = None
    PAPER_B = None
    PAPER_C = None
    RANDOM = None

    @staticmethod
    def associated_class() -> type[TaskClass]:
        return UChainTaskClass

    def get_task(self, config: dict[str, Any] | None = None) -> TaskClass:
        """The task with ``config`` over TASK_DEFAULTS (no YAML file needed)."""
        return self.associated_class()(name=self.name, config={**TASK_DEFAULTS, **(config or {})})
