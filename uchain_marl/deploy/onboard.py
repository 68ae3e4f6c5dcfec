"""One relay's whole onboard control step, in Python: the reference the exported C follows.

What a relay does every control period (``RadioParams.control_dt_s``), in the
order the simulation core does it (``ChainSim._radio`` at the end of step k,
then ``observations`` and ``apply_onboard_rules`` at the start of step k + 1):

1. radio: for each side (front, back), a packet from the neighbour may have
   arrived this period, carrying its raw RSSI and the neighbour's optic-flow
   speed. A side whose neighbour changed (another sender id) starts afresh.
   Each side's Kalman filter predicts with the separation speed (neighbour's
   last reported speed minus own, front side; own minus neighbour's, back
   side) and updates where a packet arrived; the unheard timer counts up;
   the settled timer counts up while both slow estimates are within
   ``settle_band_db`` of each other, and restarts from 0 otherwise; the sway
   average takes in the lateral speed squared (``sway_time_s``);
2. the observation vector (``uchain_marl.sim.observation``);
3. the policy: an action in [-1, 1] (fraction of the top speed);
4. the safety rules (``uchain_marl.sim.rules``): the forward-speed command, m/s.

A relay that is not flying (``active = 0``) still runs its filters (they stay
empty: it hears nobody) and commands 0.

The per-step inputs are one float vector in the order of :data:`INPUT_FIELDS`
(the exported C harness reads the same layout); values that did not arrive
(raw RSSI, neighbour speed of a side with no packet) may be NaN: they are
never read.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..policies.base import Policy
from ..policies.registry import make_policy
from ..sim.kalman import kalman_step
from ..sim.observation import (
    OBS_INDEX,
    OBS_SIZE,
    RSSI_CENTER_DB,
    RSSI_SCALE_DB,
    VAR_SCALE_DB2,
    sway_average,
    sway_field,
)
from ..sim.radio import RadioParams
from ..sim.rules import lost_flags, onboard_rules

FRONT, BACK = 0, 1
#: a neighbour id no real drone has: the state before the first step
NO_NEIGHBOUR_ID = -1

#: (name, meaning) of one step's inputs, in vector order
INPUT_FIELDS: tuple[tuple[str, str], ...] = (
    ("active", "1 while this relay flies in the chain"),
    ("front_id", "id of the front neighbour (the sender of front packets)"),
    ("back_id", "id of the back neighbour"),
    ("front_received", "1 if a packet from the front neighbour arrived this period"),
    ("front_raw_db", "its raw RSSI, dB (positive attenuation); unused if none arrived"),
    ("front_speed_mps", "the front neighbour's reported optic-flow speed, m/s; unused if none"),
    ("back_received", "1 if a packet from the back neighbour arrived this period"),
    ("back_raw_db", "its raw RSSI, dB; unused if none arrived"),
    ("back_speed_mps", "the back neighbour's reported speed, m/s; unused if none"),
    ("own_speed_mps", "own optic-flow ground speed along the body x axis, m/s"),
    ("front_is_head", "1 if the front neighbour is the head"),
    ("back_is_base", "1 if the back neighbour is the base"),
    ("lateral_speed_mps", "own lateral (body y) ground speed, m/s (the flow deck's second axis); "
                          "0 without one"),
)
INPUT_INDEX: dict[str, int] = {name: i for i, (name, _) in enumerate(INPUT_FIELDS)}
INPUT_SIZE = len(INPUT_FIELDS)


@dataclass
class RelayState:
    """What a relay remembers between steps; index 0 front, 1 back."""

    estimate_db: np.ndarray = field(default_factory=lambda: np.zeros(2))
    variance_db2: np.ndarray = field(default_factory=lambda: np.zeros(2))
    #: the slow filter bank (``kalman_slow_q_db2``), initialised with the fast one
    estimate_slow_db: np.ndarray = field(default_factory=lambda: np.zeros(2))
    variance_slow_db2: np.ndarray = field(default_factory=lambda: np.zeros(2))
    initialised: np.ndarray = field(default_factory=lambda: np.zeros(2, dtype=bool))
    unheard_s: np.ndarray = field(default_factory=lambda: np.zeros(2))
    neighbour_speed_mps: np.ndarray = field(default_factory=lambda: np.zeros(2))
    neighbour_id: np.ndarray = field(default_factory=lambda: np.full(2, NO_NEIGHBOUR_ID))
    #: this period's packets (the observation's raw fields)
    received: np.ndarray = field(default_factory=lambda: np.zeros(2, dtype=bool))
    raw_db: np.ndarray = field(default_factory=lambda: np.zeros(2))
    #: the command this relay sent last period, after the rules, m/s
    last_command_mps: float = 0.0
    #: seconds the slow estimates have differed by less than ``settle_band_db``
    settled_s: float = 0.0
    #: exponential average of the lateral speed squared (observation field ``sway``), m^2/s^2
    sway_ms2: float = 0.0


@dataclass
class StepOutput:
    """One step's results."""

    #: forward-speed command after the safety rules, m/s (positive: toward the head)
    command_mps: float
    #: the policy's action in [-1, 1] before the rules
    action: float
    #: the observation vector (OBS_SIZE,) float32
    observation: np.ndarray


class OnboardStep:
    """One relay's control step under ``params`` with ``policy`` (a Policy or a name)."""

    def __init__(self, params: RadioParams, policy: Policy | str):
        self.params = params
        self.policy = make_policy(policy).bind(params)
        self.reset()

    def reset(self) -> None:
        """Fresh filters, timers and policy memory (power-up)."""
        p0 = self.params.kalman_p0_db2
        self.state = RelayState(variance_db2=np.full(2, p0), variance_slow_db2=np.full(2, p0))
        self.policy.reset((1,))

    def step(self, inputs: np.ndarray) -> StepOutput:
        """Advance one control period with one input vector (see :data:`INPUT_FIELDS`)."""
        x = np.asarray(inputs, dtype=float)
        if x.shape != (INPUT_SIZE,):
            raise ValueError(f"inputs: expected shape ({INPUT_SIZE},), got {x.shape}")
        self._radio(x)
        obs = self.observation(x)
        action = float(np.asarray(self.policy.act(obs[None]))[0])
        command = self.command_mps(action, bool(x[INPUT_INDEX["active"]]))
        self.state.last_command_mps = command
        return StepOutput(command, action, obs)

    def _radio(self, x: np.ndarray) -> None:
        prm, st, i = self.params, self.state, INPUT_INDEX
        active = bool(x[i["active"]])
        ids = np.array([x[i["front_id"]], x[i["back_id"]]]).astype(np.int64)
        changed = ids != st.neighbour_id
        st.neighbour_id = ids
        initialised = st.initialised & ~changed
        unheard_s = np.where(changed, 0.0, st.unheard_s)
        speed = np.where(changed, 0.0, st.neighbour_speed_mps)
        # a relay on the ground is no chain member: it hears nobody
        received = np.array([x[i["front_received"]], x[i["back_received"]]]) > 0
        received &= active
        raw = np.where(received, [x[i["front_raw_db"]], x[i["back_raw_db"]]], 0.0)
        reported = np.array([x[i["front_speed_mps"]], x[i["back_speed_mps"]]])
        speed = np.where(received, reported, speed)
        own = x[i["own_speed_mps"]]
        separation = np.array([speed[FRONT] - own, own - speed[BACK]])
        st.estimate_slow_db, st.variance_slow_db2, _ = kalman_step(
            st.estimate_slow_db, st.variance_slow_db2, initialised, raw, received, separation,
            prm.kalman_a_db_per_m, prm.control_dt_s, prm.kalman_slow_q_db2, prm.kalman_r_db2,
            prm.kalman_p0_db2,
        )
        st.estimate_db, st.variance_db2, st.initialised = kalman_step(
            st.estimate_db, st.variance_db2, initialised, raw, received, separation,
            prm.kalman_a_db_per_m, prm.control_dt_s, prm.kalman_q_db2, prm.kalman_r_db2,
            prm.kalman_p0_db2,
        )
        unheard_s = np.where(received, 0.0, unheard_s + prm.control_dt_s)
        st.unheard_s = unheard_s if active else np.zeros(2)
        near = st.initialised.all() and abs(st.estimate_slow_db[FRONT] - st.estimate_slow_db[BACK]) < (
            prm.settle_band_db)
        st.settled_s = st.settled_s + prm.control_dt_s if near else 0.0
        st.sway_ms2 = float(sway_average(st.sway_ms2, float(x[i["lateral_speed_mps"]]), prm))
        st.neighbour_speed_mps = speed
        st.received = received
        st.raw_db = raw
        self._own_speed_mps = own

    def observation(self, x: np.ndarray) -> np.ndarray:
        """The observation vector after this step's radio update (the core's layout)."""
        prm, st, i = self.params, self.state, OBS_INDEX
        active = bool(x[INPUT_INDEX["active"]])
        obs = np.zeros(OBS_SIZE, dtype=np.float32)
        est, init = st.estimate_db, st.initialised
        lost = lost_flags(prm, est, init, st.unheard_s)
        for side, name in ((FRONT, "front"), (BACK, "back")):
            obs[i[f"{name}_raw_valid"]] = st.received[side]
            obs[i[f"{name}_raw"]] = (
                (st.raw_db[side] - RSSI_CENTER_DB) / RSSI_SCALE_DB if st.received[side] else 0.0
            )
            obs[i[f"{name}_filtered_valid"]] = init[side]
            obs[i[f"{name}_filtered"]] = (est[side] - RSSI_CENTER_DB) / RSSI_SCALE_DB if init[side] else 0.0
            obs[i[f"{name}_variance"]] = st.variance_db2[side] / VAR_SCALE_DB2
            obs[i[f"{name}_speed"]] = st.neighbour_speed_mps[side] / prm.max_speed_mps
            obs[i[f"{name}_margin_takeoff"]] = (
                (prm.rssi_takeoff_db - est[side]) / RSSI_SCALE_DB if init[side] else 0.0
            )
            obs[i[f"{name}_margin_lost"]] = (
                (prm.rssi_lost_db - est[side]) / RSSI_SCALE_DB if init[side] else 0.0
            )
            obs[i[f"{name}_lost"]] = lost[side]
            obs[i[f"{name}_slow"]] = (
                (st.estimate_slow_db[side] - RSSI_CENTER_DB) / RSSI_SCALE_DB if init[side] else 0.0
            )
        obs[i["last_command"]] = st.last_command_mps / prm.max_speed_mps
        obs[i["settled"]] = st.settled_s / (st.settled_s + prm.settle_time_scale_s)
        obs[i["sway"]] = sway_field(st.sway_ms2, prm.max_speed_mps)
        obs[i["own_speed"]] = self._own_speed_mps / prm.max_speed_mps
        obs[i["front_is_head"]] = x[INPUT_INDEX["front_is_head"]] > 0
        obs[i["back_is_base"]] = x[INPUT_INDEX["back_is_base"]] > 0
        obs *= np.float32(active)
        obs[i["active"]] = active
        return np.clip(obs, -30.0, 30.0)

    def command_mps(self, action: float, active: bool) -> float:
        """The policy's action as a speed, after the safety rules (0 when not flying)."""
        prm, st = self.params, self.state
        cmd = np.clip(action, -1.0, 1.0) * prm.max_speed_mps
        out = onboard_rules(prm, np.array(cmd), st.estimate_db, st.initialised, st.unheard_s,
                            np.array(False), np.array(False))
        return float(out) if active else 0.0


def link_timeout_steps(params: RadioParams) -> int:
    """Control periods without a packet after which a side counts as lost.

    Found by running the reference timer (seconds accumulated in float64 and
    compared by :func:`uchain_marl.sim.rules.lost_flags`), so that exported code
    counting whole periods trips on the same step as the simulator.
    """
    unheard_s, steps = 0.0, 0
    no_estimate = np.zeros(1, dtype=bool)
    while not lost_flags(params, np.zeros(1), no_estimate, np.array([unheard_s]))[0]:
        unheard_s += params.control_dt_s
        steps += 1
    return steps


def relay_inputs_from_sim(sim) -> np.ndarray:
    """Every relay's inputs for the step the core just took, (B, R, INPUT_SIZE).

    Read after ``ChainSim.reset`` or ``ChainSim.step`` (after its radio update):
    what each relay's radio and optic flow delivered, NaN where nothing arrived.
    """
    b, r = sim.batch_size, sim.n_relays
    sl = slice(1, r + 1)
    x = np.zeros((b, r, INPUT_SIZE))
    i = INPUT_INDEX
    neighbours = sim.neighbours[:, sl]
    received = sim.received[:, sl]
    nb_flow = np.take_along_axis(sim.flow, neighbours.reshape(b, -1), 1).reshape(b, r, 2)
    x[..., i["active"]] = sim.members[:, sl]
    for side, name in ((FRONT, "front"), (BACK, "back")):
        x[..., i[f"{name}_id"]] = neighbours[..., side]
        x[..., i[f"{name}_received"]] = received[..., side]
        x[..., i[f"{name}_raw_db"]] = np.where(received[..., side], sim.raw[:, sl, side], np.nan)
        x[..., i[f"{name}_speed_mps"]] = np.where(received[..., side], nb_flow[..., side], np.nan)
    x[..., i["own_speed_mps"]] = sim.flow[:, sl]
    x[..., i["front_is_head"]] = neighbours[..., FRONT] == 0
    x[..., i["back_is_base"]] = neighbours[..., BACK] == sim.n_slots - 1
    x[..., i["lateral_speed_mps"]] = sim.lateral_flow_mps()[:, sl]
    return x


@dataclass
class RecordedEpisode:
    """Per-step relay inputs and what the core made of them (environment 0)."""

    #: (T, R, INPUT_SIZE)
    inputs: np.ndarray
    #: the core's observations at each step, (T, R, OBS_SIZE) float32
    observations: np.ndarray
    #: the policy's actions, (T, R)
    actions: np.ndarray
    #: the core's commands after the rules (``ChainSim.relay_cmd``), (T, R) m/s
    commands_mps: np.ndarray


def record_episode(sim, policy: Policy | str, seed: int, steps: int) -> RecordedEpisode:
    """Run ``sim`` (batch 1) with ``policy`` for ``steps`` steps, recording each relay."""
    if sim.batch_size != 1:
        raise ValueError(f"record_episode: needs a batch of 1, got {sim.batch_size}")
    pol = make_policy(policy).bind(sim.params)
    pol.reset((1, sim.n_relays))
    sim.reset(seed)
    inputs, observations, actions, commands = [], [], [], []
    for _ in range(steps):
        inputs.append(relay_inputs_from_sim(sim)[0])
        obs = sim.observations()
        action = pol.act(obs)
        sim.step(action)
        observations.append(obs[0])
        actions.append(np.asarray(action)[0])
        commands.append(sim.relay_cmd[0].copy())
    return RecordedEpisode(np.array(inputs), np.array(observations), np.array(actions), np.array(commands))
