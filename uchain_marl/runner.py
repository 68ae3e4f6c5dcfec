"""Run one episode of a scenario with a policy: the B = 1 case of
:func:`uchain_marl.rollout.rollout`, behind ``uchain simulate`` (the PettingZoo
environment steps the same core the same way, so the same seed gives the same trace)."""

from __future__ import annotations

from .policies.base import Policy
from .rollout import StepObserver, rollout
from .sim.scenario import Scenario, load_scenario
from .trace import Trace


def run_episode(
    scenario: str | Scenario | dict,
    policy: str | Policy,
    seed: int | None = None,
    dynamics: str | None = None,
    on_step: StepObserver | None = None,
) -> Trace:
    """Fly one episode and return its trace (seed defaults to the scenario's)."""
    scn = load_scenario(scenario)
    seed = scn.seed if seed is None else int(seed)
    return rollout(scn, policy, [seed], dynamics=dynamics, on_step=on_step).traces[0]
