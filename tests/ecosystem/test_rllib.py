"""The RLlib recipe: PPO on the new API stack, one module shared by the relays, two tiny iterations."""

from __future__ import annotations

import numpy as np
import pytest

ray = pytest.importorskip("ray", reason="ray is not installed (pip install -e '.[ray]')")
pytest.importorskip("ray.rllib", reason="RLlib is not installed (pip install -e '.[ray]')")

from uchain_marl.envs.rllib_env import POLICY_ID, make_rllib_env, shared_policy_ppo  # noqa: E402
from uchain_marl.eval.ray_exec import init_local  # noqa: E402

EPISODE_STEPS = 32
BATCH = 256


@pytest.fixture(scope="module")
def local_ray():
    init_local(num_cpus=2)
    yield ray
    ray.shutdown()


def test_the_env_speaks_rllibs_multi_agent_api():
    env = make_rllib_env({"scenario": "paper-a", "max_cycles": 3})
    obs, infos = env.reset(seed=0)
    assert set(obs) == {"relay_1", "relay_2", "relay_3"} == set(infos)
    obs, rew, term, trunc, _ = env.step({a: np.zeros(1, np.float32) for a in obs})
    assert len(set(rew.values())) == 1 and not term["__all__"] and not trunc["__all__"]


def test_shared_policy_ppo_trains_two_iterations(local_ray):
    env_config = {"scenario": "paper-a", "max_cycles": EPISODE_STEPS, "dynamics": "centerline"}
    config = (shared_policy_ppo(env_config)
              .env_runners(num_env_runners=0)
              .training(train_batch_size_per_learner=BATCH, minibatch_size=BATCH // 2, num_epochs=1)
              .debugging(seed=0))
    algo = config.build_algo()
    try:
        steps = [algo.train()["num_env_steps_sampled_lifetime"] for _ in range(2)]
        module = algo.get_module(POLICY_ID)
        assert module is not None and set(algo.config.policies) == {POLICY_ID}
    finally:
        algo.stop()
    assert 0 < steps[0] < steps[1]
