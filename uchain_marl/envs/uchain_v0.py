"""uchain_v0: the U-Chain relay chain as a PettingZoo parallel environment.

Usage::

    from uchain_marl.envs import uchain_v0
    env = uchain_v0.parallel_env(scenario="paper-explore", relays=4)
    observations, infos = env.reset(seed=0)
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv
from pettingzoo.utils import parallel_to_aec, wrappers

from ..errors import UChainError
from ..sim.observation import OBS_HIGH, OBS_LOW, OBS_SIZE
from ..sim.scenario import Scenario
from ..trace import Trace, TraceRecorder, episode_meta
from .batch import ChainBatch, scenario_with_overrides
from .reward import RewardWeights, reward_weights
from .state import global_state, relay_infos, state_space


class raw_env(ParallelEnv):  # noqa: N801 - PettingZoo's naming convention
    """A chain of relays keeping a head drone connected to the base in a tunnel.

    ## Description
    The head explores a tunnel (scripted); relays take off from the base when
    the base's link to its airborne neighbour weakens past s_min, and each
    relay decides how fast to move along the tunnel from what it knows: the
    RSSI of its links to its two neighbours (raw and Kalman-filtered), its own
    optic-flow speed and its neighbours' reported speeds. A reactive ToF
    centering policy keeps every drone in the tunnel, so no drone knows the
    map. The goal (paper Eq. 1): minimise the worst link, with as few relays
    as possible. Agents are the relays ``relay_1 ... relay_R`` in launch order.

    ## Action Space
    ``Box(-1, 1, (1,), float32)`` per relay: the forward-speed command as a
    fraction of the top speed (positive toward the head). Actions of relays
    on the ground or gone are ignored. The onboard safety rules (lost links,
    too close) may override the command, as on the real drones.

    ## Observation Space
    ``Box(-30, 30, (OBS_SIZE,), float32)`` per relay, laid out as
    ``uchain_marl.sim.observation.OBS_FIELDS``: active flag, raw front/back
    RSSI with validity flags, filtered RSSI with validity flags, filter
    variances, own speed, neighbours' reported speeds, whether the neighbours
    are the head / the base, margins to the take-off and lost thresholds,
    lost-link flags, slow link estimates, the last command, the ``settled``
    timer and the ``sway`` average (docs/training.md#observation-layouts).
    RSSI fields are ``(rssi_db - 60) / 10``. Inactive relays observe zeros
    with ``active = 0``.

    ## Rewards
    One team reward, the same for every relay, each step::

        quality * clip((s_min - bottleneck_db) / 10, -clip, clip)
        - relay_cost * airborne_relays
        - oscillation * mean |a_t - a_(t-1)| over flying relays
        - disconnection * [some link is past the lost threshold]

    with ``bottleneck_db`` the worst true link. Weights: ``RewardWeights``.

    ## Starting State
    As the scenario says: ``start: base`` (relays on the ground, head at the
    entrance) or ``start: random`` (all relays flying at random ordered
    positions whose chain is connected). The seed draws the start, the noise
    and, for procedural scenarios, the tunnel.

    ## Episode End
    Truncation after ``duration_s`` of simulated time (``max_cycles`` steps);
    no termination. ``env.trace()`` returns the episode's trace for the harness.

    ## Infos
    Every relay's info holds the same keys (``uchain_marl.envs.state.INFO_KEYS``),
    each a float: ``position_m`` (along the tunnel), ``x_m``, ``y_m``,
    ``flying`` (1.0 or 0.0), ``link_front_true_db`` and ``link_back_true_db``
    (true RSSI of its links, +inf while the relay is not flying: NaN would
    be unequal to itself),
    ``bottleneck_db`` (the worst true link of the chain) and
    ``head_position_m``. Fixed keys and types let batching wrappers (TorchRL's
    ``PettingZooWrapper``) stack them.

    ## State
    ``env.state()`` in ``env.state_space`` is the global state for centralised
    critics (MAPPO): time, head and relay positions, every link's true RSSI
    with its validity and every relay's status, laid out as
    ``uchain_marl.envs.state.state_fields(R)``.

    ## Arguments
    ``scenario``: preset name, scenario file, dict or Scenario (default
    ``paper-explore``); ``render_mode``: ``rgb_array`` or ``human``;
    ``dynamics``: ``2d`` or ``centerline`` (fast, exact centering);
    ``base_signal``: ``filtered`` or ``raw`` (what the base's take-off rule
    reads); ``reward``: a RewardWeights or dict; ``max_cycles``: steps per
    episode (default from the duration); ``record_trace``: keep the trace
    (default True); ``backend``: the core's ``auto`` (numba where it applies),
    ``numpy`` or ``numba``; any scenario key (``relays``, ``radio``, ``head``,
    ``duration_s``, ...) as an override.

    ## Version History
    * v0: initial release.
    """

    metadata = {
        "name": "uchain_v0",
        "render_modes": ["rgb_array", "human"],
        "is_parallelizable": True,
        "render_fps": 5,
    }

    def __init__(
        self,
        scenario: str | dict | Scenario = "paper-explore",
        render_mode: str | None = None,
        dynamics: str | None = None,
        base_signal: str = "filtered",
        reward: RewardWeights | dict | None = None,
        max_cycles: int | None = None,
        record_trace: bool = True,
        backend: str = "auto",
        **overrides: Any,
    ):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise UChainError(f"render_mode: must be one of {self.metadata['render_modes']}, "
                              f"got {render_mode!r}")
        scn = scenario_with_overrides(scenario, overrides, "uchain_v0")
        self.scenario = scn
        self.reward_weights = reward_weights(reward)
        self.render_mode = render_mode
        self.chains = ChainBatch(scn, 1, self.reward_weights, dynamics=dynamics, base_signal=base_signal,
                                 backend=backend, max_cycles=max_cycles)
        self.sim = self.chains.sim
        self.max_cycles = self.chains.max_cycles
        self.record_trace = record_trace
        self.possible_agents = [f"relay_{i + 1}" for i in range(scn.relays)]
        self.agents: list[str] = []
        self._obs_space = spaces.Box(OBS_LOW, OBS_HIGH, (OBS_SIZE,), np.float32)
        self._act_space = spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.observation_spaces = {a: self._obs_space for a in self.possible_agents}
        self.action_spaces = {a: self._act_space for a in self.possible_agents}
        self.state_space = state_space(scn.relays)
        self._episode = 0
        self._base_seed = scn.seed
        self._recorder: TraceRecorder | None = None
        self._figure = None
        self.steps = 0
        self.seed_used: int | None = None

    # PettingZoo API -------------------------------------------------------
    @functools.cache  # noqa: B019 - one space object per agent
    def observation_space(self, agent: str) -> spaces.Box:
        return self._obs_space

    @functools.cache  # noqa: B019
    def action_space(self, agent: str) -> spaces.Box:
        return self._act_space

    def reset(self, seed: int | None = None, options: dict | None = None):
        if seed is None:
            seed = self._base_seed + self._episode
        else:
            self._base_seed = int(seed)
            self._episode = 0
        self._episode += 1
        self.seed_used = int(seed)
        self.chains.reset(np.array([int(seed)]))
        self.agents = list(self.possible_agents)
        self.steps = 0
        if self.record_trace:
            self._recorder = TraceRecorder(self.sim)
            self._recorder.record(None, 0.0, np.zeros(self.scenario.relays))
        obs = self.sim.observations()[0]
        link_true = self.sim.link_true_db()[0]
        return self._obs_dict(obs), self._infos(link_true, float(np.nanmax(link_true)))

    def step(self, actions: dict[str, np.ndarray]):
        if not self.agents:
            raise UChainError("step() called on a finished episode: call reset() first")
        action = self._actions(actions)
        out = self.chains.step(action[None, :])
        result = out.result
        self.steps += 1
        if self._recorder is not None:
            self._recorder.record(result, float(self.sim.head_cmd[0]), self.sim.relay_cmd[0])
        bottleneck_db = float(result.bottleneck_db[0])
        obs = self._obs_dict(self.sim.observations()[0])
        truncated = bool(out.truncated[0])
        # the agents are all relays until the episode ends (relays never leave mid-episode);
        # out.rewards is (1, 1) unless a per-relay term is on
        per_relay = np.broadcast_to(out.rewards[0], (len(self.agents),)).tolist()
        rewards = dict(zip(self.agents, per_relay, strict=True))
        terminations = dict.fromkeys(self.agents, False)
        truncations = dict.fromkeys(self.agents, truncated)
        infos = self._infos(result.link_true_db[0], bottleneck_db)
        if truncated:
            self.agents = []
        if self.render_mode == "human":
            self.render()
        return obs, rewards, terminations, truncations, infos

    def _actions(self, actions: dict[str, np.ndarray]) -> np.ndarray:
        """The relays' actions (R,), 0 for a relay without one; one array conversion when
        every action is well formed, else the agent-by-agent check that names the bad one."""
        values = [actions.get(agent, 0.0) for agent in self.possible_agents]
        try:
            action = np.array(values, dtype=float).reshape(-1)
        except (TypeError, ValueError):
            action = None
        if action is not None and action.size == len(values) and np.isfinite(action).all():
            return action
        action = np.zeros(self.scenario.relays)
        for i, agent in enumerate(self.possible_agents):
            if agent in actions:
                value = np.asarray(actions[agent], dtype=float).reshape(-1)
                if value.size != 1 or not np.isfinite(value[0]):
                    raise UChainError(
                        f"action of {agent}: expected one finite number, got {actions[agent]!r}"
                    )
                action[i] = value[0]
        return action

    def _obs_dict(self, obs: np.ndarray) -> dict[str, np.ndarray]:
        return {a: obs[i] for i, a in enumerate(self.possible_agents) if a in self.agents}

    def _infos(self, link_true: np.ndarray, bottleneck_db: float) -> dict[str, dict]:
        # one Python list per key: per-element numpy indexing costs more than the rest of
        # a step on the fast path
        columns = {key: value[0].tolist() for key, value in
                   relay_infos(self.sim, link_true[None, :], np.array([bottleneck_db])).items()}
        return {agent: {key: column[i] for key, column in columns.items()}
                for i, agent in enumerate(self.possible_agents) if agent in self.agents}

    def state(self) -> np.ndarray:
        """The global state of the chain (``state_space``; layout: ``envs.state.state_fields``)."""
        return global_state(self.sim)[0]

    def trace(self) -> Trace:
        """The episode so far, in the harness's trace format."""
        if self._recorder is None:
            raise UChainError("no trace: reset() the environment with record_trace=True first")
        meta = episode_meta(self.scenario, "external", self.seed_used, self.sim.tunnel_of(0),
                            self.sim.dynamics)
        return self._recorder.trace(meta)

    # rendering --------------------------------------------------------------
    def render(self):
        if self.render_mode is None:
            import gymnasium

            gymnasium.logger.warn("render() called without a render_mode")
            return None
        from ..plots import _pyplot, draw_map

        plt = _pyplot()
        if self._figure is None:
            self._figure = plt.figure(figsize=(6, 5), dpi=80)
        fig = self._figure
        fig.clf()
        ax = fig.add_subplot(111)
        sim = self.sim
        prm = sim.params
        draw_map(ax, sim.tunnels.tunnels[0], sim.xy[0], sim.link_true_db()[0], sim.members[0],
                 lost_db=prm.rssi_lost_db, good_db=prm.rssi_too_close_db)
        ax.set_title(f"t = {sim.t[0]:.1f} s, bottleneck {np.nanmax(sim.link_true_db()[0]):.1f} dB")
        fig.canvas.draw()
        if self.render_mode == "human":
            plt.pause(0.001)
            return None
        buffer = np.asarray(fig.canvas.buffer_rgba())
        return buffer[..., :3].copy()

    def close(self):
        if self._figure is not None:
            from ..plots import _pyplot

            _pyplot().close(self._figure)
            self._figure = None


def parallel_env(**kwargs: Any) -> raw_env:
    """The parallel environment (see ``raw_env`` for the arguments)."""
    return raw_env(**kwargs)


def env(**kwargs: Any):
    """The AEC version, with PettingZoo's standard wrappers."""
    aec = parallel_to_aec(raw_env(**kwargs))
    aec = wrappers.ClipOutOfBoundsWrapper(aec)
    return wrappers.OrderEnforcingWrapper(aec)
