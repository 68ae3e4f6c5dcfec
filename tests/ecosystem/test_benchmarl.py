"""BenchMARL on the batched environment: the task's specs, and a two-iteration MAPPO run.

BenchMARL 1.5 needs torchrl 0.10-0.11, so these tests run in their own virtual
environment (``make test-extras``); elsewhere they skip.
"""

from __future__ import annotations

import pytest

pytest.importorskip("benchmarl", reason="BenchMARL is not installed: it pins torchrl 0.10-0.11, "
                    "so it has its own venv (make test-extras)")

from torchrl.envs.utils import check_env_specs  # noqa: E402

from uchain_marl.envs.benchmarl_task import UChainTask  # noqa: E402
from uchain_marl.envs.torchrl_env import GROUP  # noqa: E402

N_ENVS = 4
EPISODE_STEPS = 16


def _task():
    return UChainTask.PAPER_EXPLORE.get_task({"max_cycles": EPISODE_STEPS})


def test_task_builds_the_batched_env_and_splits_its_specs():
    task = _task()
    env = task.get_env_fun(N_ENVS, True, 0, "cpu")()
    check_env_specs(env, seed=0)
    assert task.max_steps(env) == EPISODE_STEPS and task.group_map(env) == {GROUP: env.agent_names}
    assert set(task.observation_spec(env)[GROUP].keys()) == {"observation"}
    assert set(task.info_spec(env)[GROUP].keys()) == {"info"}
    assert "state" in task.state_spec(env).keys()


def test_mappo_runs_two_iterations(tmp_path):
    from benchmarl.algorithms import MappoConfig
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models.mlp import MlpConfig

    config = ExperimentConfig.get_from_yaml()
    config.max_n_iters = 2
    config.max_n_frames = None
    config.on_policy_collected_frames_per_batch = N_ENVS * EPISODE_STEPS
    config.on_policy_n_envs_per_worker = N_ENVS
    config.on_policy_n_minibatch_iters = 1
    config.on_policy_minibatch_size = N_ENVS * EPISODE_STEPS // 2
    config.evaluation = False
    config.render = False
    config.loggers = ["csv"]
    config.save_folder = str(tmp_path)
    mlp = MlpConfig.get_from_yaml()
    experiment = Experiment(task=_task(), algorithm_config=MappoConfig.get_from_yaml(), model_config=mlp,
                            critic_model_config=mlp, seed=0, config=config)
    experiment.run()
    assert experiment.n_iters_performed == 2
    assert experiment.total_frames == 2 * N_ENVS * EPISODE_STEPS
