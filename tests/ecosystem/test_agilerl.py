"""AgileRL's IPPO on uchain_v0 (one policy per homogeneous group: the relays), a tiny budget.

AgileRL 2.58 cannot share the main venv (it moves packaging past what cflib accepts and
tensordict off TorchRL 0.15's): this test runs in its own venv (make test-extras).
"""

from __future__ import annotations

import pytest

pytest.importorskip("agilerl", reason="AgileRL is not installed: it needs its own venv (make test-extras)")

from uchain_marl.envs import uchain_v0  # noqa: E402

EPISODE_STEPS = 16
LEARN_STEP = 32


def test_ippo_trains_on_the_parallel_env():
    from agilerl.algorithms import IPPO
    from agilerl.training.train_multi_agent_on_policy import train_multi_agent_on_policy

    env = uchain_v0.parallel_env(scenario="paper-a", max_cycles=EPISODE_STEPS, dynamics="centerline",
                                 record_trace=False)
    env.reset(seed=0)
    agent = IPPO(observation_spaces=[env.observation_space(a) for a in env.possible_agents],
                 action_spaces=[env.action_space(a) for a in env.possible_agents],
                 agent_ids=list(env.possible_agents), learn_step=LEARN_STEP, batch_size=LEARN_STEP,
                 update_epochs=1)
    pop, fitnesses = train_multi_agent_on_policy(env, "uchain_v0", "IPPO", [agent], max_steps=2 * LEARN_STEP,
                                                 evo_steps=LEARN_STEP, eval_loop=1, verbose=False)
    assert len(pop) == 1 and pop[0].steps >= 2 * LEARN_STEP
    assert len(fitnesses) >= 1
