"""Batched rollouts: B episodes of one scenario, one policy and one dynamics in one ChainSim.

Every path that flies whole episodes goes through :func:`rollout`: ``run_episode``
(B = 1), ``uchain eval`` (the seeds of a cell), the fault table and sweeps, the Kalman
tuning's recordings, the long flight and training's periodic evaluation. Environment
``k`` flies seed ``seeds[k]`` (a procedural scenario draws its own tunnel from it) and
its trace is bit-identical to the B = 1 rollout of that seed: the core steps the
environments independently, and the policies act on observations shaped (B, R, OBS),
elementwise per relay or, for a network, one matrix product per environment's relays.
Batching changes only the speed: one policy call, one core step and one recorder row
per step for the whole batch.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from .policies.base import Policy
from .policies.registry import make_policy
from .sim.common import StepResult
from .sim.core import ChainSim
from .sim.scenario import Scenario, load_scenario
from .trace import BatchRecorder, Trace, episode_meta

#: called after every step with the sim and what the step produced
StepObserver = Callable[[ChainSim, StepResult], None]


@dataclass
class Rollout:
    """What a rollout flew: one trace per seed (none when not recorded) and the final sim."""

    traces: list[Trace]
    sim: ChainSim


def rollout(
    scenario: str | Scenario | dict,
    policy: str | Policy,
    seeds: Sequence[int] | np.ndarray,
    dynamics: str | None = None,
    packet_loss: Sequence[float] | np.ndarray | None = None,
    noise_var_db2: Sequence[float] | np.ndarray | None = None,
    on_step: StepObserver | None = None,
    record: bool = True,
) -> Rollout:
    """Fly one episode per seed, all in one batch.

    ``packet_loss`` and ``noise_var_db2`` override the preset per episode (one finite
    value >= 0 per seed); ``on_step`` sees the sim after every step; ``record=False``
    keeps no trace (a long flight whose memory must stay flat).
    """
    scn = load_scenario(scenario)
    pol = make_policy(policy).bind(scn.radio)
    seeds = np.asarray(seeds, dtype=np.int64)
    if seeds.ndim != 1 or len(seeds) == 0:
        raise ValueError("seeds: expected a non-empty list of seeds")
    batch = len(seeds)
    sim = ChainSim(scn, batch, dynamics=dynamics, base_signal=pol.base_signal)
    for name, values in (("packet_loss", packet_loss), ("noise_var_db2", noise_var_db2)):
        if values is not None:
            values = np.asarray(values, dtype=float)
            if values.shape != seeds.shape or not np.all(np.isfinite(values)) or np.any(values < 0):
                raise ValueError(f"{name}: expected {batch} finite values >= 0")
            getattr(sim, name)[:] = values
    if np.any(sim.packet_loss > 1.0):
        raise ValueError("packet_loss: must be in [0, 1]")
    sim.reset(seeds)
    pol.reset((batch, scn.relays))
    recorder = BatchRecorder(sim) if record else None
    if recorder is not None:
        recorder.record(None)
    for _ in range(scn.n_steps):
        action = np.asarray(pol.act(sim.observations()), dtype=float)
        result = sim.step(action.reshape(batch, scn.relays))
        if recorder is not None:
            recorder.record(result)
        if on_step is not None:
            on_step(sim, result)
    traces: list[Trace] = []
    if recorder is not None:
        traces = recorder.traces([episode_meta(scn, pol.name, int(seed), sim.tunnel_of(k), sim.dynamics)
                                  for k, seed in enumerate(seeds)])
    return Rollout(traces, sim)
