"""Run one episode of a scenario with a policy: the single path behind
``uchain simulate`` and ``uchain eval`` (the PettingZoo environment steps the
same core the same way, so the same seed gives the same trace)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from .policies.base import Policy
from .policies.registry import make_policy
from .sim.core import ChainSim
from .sim.scenario import Scenario, load_scenario
from .trace import Trace, TraceRecorder, episode_meta


def run_episode(
    scenario: str | Scenario | dict,
    policy: str | Policy,
    seed: int | None = None,
    dynamics: str | None = None,
    on_step: Callable[[ChainSim], None] | None = None,
) -> Trace:
    """Fly one episode and return its trace (seed defaults to the scenario's)."""
    scn = load_scenario(scenario)
    pol = make_policy(policy).bind(scn.radio)
    seed = scn.seed if seed is None else int(seed)
    sim = ChainSim(scn, 1, dynamics=dynamics, base_signal=pol.base_signal)
    sim.reset(seed)
    pol.reset()
    recorder = TraceRecorder(sim)
    recorder.record(None, 0.0, np.zeros(scn.relays))
    for _ in range(scn.n_steps):
        action = pol.act(sim.observations()[0])
        result = sim.step(np.asarray(action, dtype=float).reshape(1, scn.relays))
        recorder.record(result, float(sim.head_cmd[0]), sim.relay_cmd[0])
        if on_step is not None:
            on_step(sim)
    meta = episode_meta(scn, pol.name, seed, sim)
    return recorder.trace(meta)
