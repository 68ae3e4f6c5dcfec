"""A chain of software Crazyflies backed by one simulation core.

:class:`SimChainWorld` runs one :class:`~uchain_marl.sim.core.ChainSim` (batch 1) of a
scenario and gives every drone of the chain a :class:`SimDrone` backend for
:class:`~uchain_marl.deploy.softcf.SoftCrazyflie`; :class:`SimChainServer` serves them on
consecutive UDP ports, ``base_port + slot``.

Endpoints: every slot of the chain gets one, in slot order: the head (slot 0, port
``base_port``), the relays in launch order (slots 1..R) and the base (slot R + 1, the
last port). In the authors' firmware all of them are Crazyflies with a role taken
from their radio address (0 = head, N - 1 = base), and each one measures its own links,
so the host needs every one of them to see the whole chain: the base measures the last
link and decides the take-offs, the head the first link. The base never flies: it
reads and logs, and setpoints sent to it are ignored.

Flight commands: a hover setpoint's forward speed ``vx`` drives its drone along the
tunnel (the head's through ``ChainSim.external_head_speed_mps``, a relay's as its
action ``vx / max_speed``); the core's onboard safety rules and ToF centering still run
on the drone, as they do in the U-Chain firmware, so ``vy`` and the yaw rate of a
setpoint are not used. Take-offs are the base's decision, as in the firmware: a relay
is ``idle`` until the core launches it. The commander watchdog (real time, see
:mod:`~uchain_marl.deploy.softcf`): 500 ms without a setpoint, the drone hovers
(command 0); 2 s, or a stop setpoint, its motors stop: a relay lands and leaves the
chain (status ``GONE``, its neighbours re-link); the head lands where it is (the core
keeps the head in the chain, so its radio still links from the floor).

Time: the core steps at the preset's control rate in simulated time, which the
server's tick advances by ``time_scale`` times the real time elapsed (a scale above 1
lets tests fly faster than real time; the watchdog stays in real time).

The ``uchain`` log group is the one the exported onboard app exposes (per link:
the raw RSSI received this step, its received flag, the sender, the neighbour's
reported speed, the drone's own filter estimate, plus the state and role), with two
simulator-only extras, clearly named: ``uchain.bTrue`` (true noiseless RSSI of the
back link) and ``uchain.pos`` (abscissa along the tunnel). The ``uchain`` param group
holds the chain's RSSI thresholds; the simulated chain shares one preset, so a
threshold written to any drone applies to the whole chain.
"""

from __future__ import annotations

import logging
import math
import threading
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..sim.common import ARMING, BACK, FLYING, FRONT, GONE, GROUND
from ..sim.core import ChainSim
from ..sim.scenario import Scenario, load_scenario
from .softcf import (
    DEFAULT_BASE_PORT,
    DEFAULT_RSSI_DB,
    LOOPBACK_HOST,
    MM_PER_M,
    RANGE_GROUP,
    STATE_GROUP,
    SoftCrazyflieServer,
    WatchdogState,
)

__all__ = [
    "HOVER_HEIGHT_M",
    "LOG_GROUP",
    "PARAM_GROUP",
    "ROLE_BASE",
    "ROLE_HEAD",
    "ROLE_RELAY",
    "STATE_ARMED",
    "STATE_FLYING",
    "STATE_IDLE",
    "STATE_LANDED",
    "SimChainServer",
    "SimChainWorld",
    "SimDrone",
    "THRESHOLD_PARAMS",
]

logger = logging.getLogger(__name__)

LOG_GROUP = "uchain"
PARAM_GROUP = "uchain"

#: roles (``uchain.role``), as the firmware derives them from the radio address
ROLE_HEAD, ROLE_RELAY, ROLE_BASE = 0, 1, 2
#: drone states (``uchain.state``): the firmware's idle / armed / flying / landed
STATE_IDLE, STATE_ARMED, STATE_FLYING, STATE_LANDED = 0, 1, 2, 3
_STATE_OF_STATUS = {GROUND: STATE_IDLE, ARMING: STATE_ARMED, FLYING: STATE_FLYING, GONE: STATE_LANDED}
#: bits of ``uchain.flags``: a packet arrived this step from the front / back neighbour
FLAG_FRONT_RECEIVED, FLAG_BACK_RECEIVED = 0x01, 0x02
#: ``uchain.fId`` / ``uchain.bId`` of a side with no neighbour (head front, base back)
NO_NEIGHBOUR_ID = 0xFF
#: ``uchain.tick`` is the core's step count modulo 2**16 (a uint16 keeps blocks small)
TICK_MODULUS = 1 << 16

MAX_STEPS_PER_TICK = 2
"""Core steps one server tick may run (see :meth:`SimChainWorld.advance`)."""
HOVER_HEIGHT_M = 0.3
"""Flight height the bridge commands and a flying drone reports, m (the U-Chain
firmware's; the core is 2-D, so the height is reported, not simulated)."""
VBAT_FULL_V = 4.2
"""A full LiPo cell, V."""
VBAT_EMPTY_V = 3.0
"""Cell voltage at which a Crazyflie 2.1 is out of flight time, V."""
FLIGHT_ENDURANCE_S = 7 * 60.0
"""Crazyflie 2.1 flight time on a charge, s: the battery model discharges linearly
from full to empty over this much flying (simulated) time."""
MULTIRANGER_ANGLES_DEG = {"front": 0.0, "left": 90.0, "back": 180.0, "right": -90.0}
"""Multi-ranger directions relative to the body x axis, deg (counter-clockwise)."""
MULTIRANGER_RANGE_M = 4.0
"""VL53L1x reach of the Multi-ranger deck, m (nothing in view reads this)."""

_LINK_FLOATS = ("fRaw", "bRaw", "fSpeed", "bSpeed", "ownSpeed", "latSpeed", "fFilt", "bFilt", "bTrue", "pos")

SIM_LOG_VARIABLES: tuple[tuple[str, str, str], ...] = (
    (STATE_GROUP, "x", "float"),  # m, world frame
    (STATE_GROUP, "y", "float"),  # m
    (STATE_GROUP, "z", "float"),  # m
    (STATE_GROUP, "vx", "float"),  # m/s, world frame
    (STATE_GROUP, "vy", "float"),  # m/s
    (STATE_GROUP, "yaw", "float"),  # deg, counter-clockwise from +x
    ("radio", "rssi", "uint8_t"),  # host link attenuation, dB (not modelled: constant)
    *((RANGE_GROUP, d, "uint16_t") for d in MULTIRANGER_ANGLES_DEG),  # mm
    ("pm", "vbat", "float"),  # V
    (LOG_GROUP, "tick", "uint16_t"),  # control step count modulo 2**16
    (LOG_GROUP, "state", "uint8_t"),  # STATE_*
    (LOG_GROUP, "role", "uint8_t"),  # ROLE_*
    (LOG_GROUP, "flags", "uint8_t"),  # FLAG_*_RECEIVED this step
    (LOG_GROUP, "fId", "uint8_t"),  # front neighbour's slot (NO_NEIGHBOUR_ID: none)
    (LOG_GROUP, "bId", "uint8_t"),  # back neighbour's slot
    (LOG_GROUP, "fRaw", "float"),  # raw RSSI of this step's front packet, dB (0: none)
    (LOG_GROUP, "bRaw", "float"),  # raw RSSI of this step's back packet, dB (0: none)
    (LOG_GROUP, "fSpeed", "float"),  # speed the front neighbour reported, m/s
    (LOG_GROUP, "bSpeed", "float"),  # speed the back neighbour reported, m/s
    (LOG_GROUP, "ownSpeed", "float"),  # own optic-flow speed along body x, m/s
    (LOG_GROUP, "latSpeed", "float"),  # own lateral (body y) speed, m/s (the sway average's input)
    (LOG_GROUP, "fFilt", "float"),  # own Kalman estimate of the front link, dB (NaN: none)
    (LOG_GROUP, "bFilt", "float"),  # own Kalman estimate of the back link, dB (NaN: none)
    (LOG_GROUP, "bTrue", "float"),  # SIMULATOR ONLY: true back-link RSSI, dB (NaN: none)
    (LOG_GROUP, "pos", "float"),  # SIMULATOR ONLY: abscissa along the tunnel, m
)
"""The log TOC of every simulated drone (firmware names, types and units)."""

THRESHOLD_PARAMS: dict[str, str] = {
    "rssiLost": "rssi_lost_db",
    "rssiTakeoff": "rssi_takeoff_db",
    "rssiTooClose": "rssi_too_close_db",
    "headStopMargin": "head_stop_margin_db",
}
"""``uchain`` params (float, dB) and the preset fields they set."""

SIM_PARAMS: tuple[tuple[str, str, str, bool], ...] = (
    *((PARAM_GROUP, name, "float", False) for name in THRESHOLD_PARAMS),
    (PARAM_GROUP, "role", "uint8_t", True),
    (PARAM_GROUP, "slot", "uint8_t", True),
)


@dataclass
class _Command:
    """The last flight command a drone received."""

    vx_mps: float = 0.0
    z_m: float = 0.0
    motors_on: bool = False


class SimChainWorld:
    """One ChainSim (batch 1) of a scenario, advanced in simulated time.

    Not thread-safe by itself: the server thread calls :meth:`advance` and the
    backends; :attr:`lock` guards reads from other threads (:meth:`snapshot`).
    """

    def __init__(
        self, scenario: str | Scenario | dict, seed: int | None = None, time_scale: float = 1.0
    ) -> None:
        if not (math.isfinite(time_scale) and time_scale > 0):
            raise ValueError(f"time_scale: must be a positive number, got {time_scale}")
        self.scenario = load_scenario(scenario)
        self.seed = self.scenario.seed if seed is None else int(seed)
        self.time_scale = float(time_scale)
        self.sim = ChainSim(self.scenario, 1)
        self.sim.reset(self.seed)
        # the head waits for its first setpoint: it does not follow the script on its own
        self.sim.external_head_speed_mps[0] = 0.0
        self.n_slots = self.sim.n_slots
        self.lock = threading.Lock()
        self._commands = [_Command() for _ in range(self.n_slots)]
        self._landed = np.zeros(self.n_slots, dtype=bool)
        self._powered_off: set[int] = set()
        #: where a landed head came down: abscissa m, xy m, yaw rad (None: flying)
        self._head_pose: tuple[float, np.ndarray, float] | None = None
        self._flying_s = np.zeros(self.n_slots)
        self._real_start_s: float | None = None
        self.drones = [SimDrone(self, slot) for slot in range(self.n_slots)]
        self._refresh()

    # --- roles ------------------------------------------------------------------------------

    def role(self, slot: int) -> int:
        if slot == 0:
            return ROLE_HEAD
        return ROLE_BASE if slot == self.n_slots - 1 else ROLE_RELAY

    # --- time -------------------------------------------------------------------------------

    @property
    def sim_time_s(self) -> float:
        return float(self.sim.t[0])

    def advance(self, t_s: float) -> None:
        """Step the core toward ``time_scale * t_s`` of simulated time (server tick).

        At most :data:`MAX_STEPS_PER_TICK` steps per call: when the core cannot keep
        up, simulated time runs slower than asked rather than starving the sockets
        (the drones must keep answering), and the debt is dropped, not caught up.
        """
        if self._real_start_s is None:
            self._real_start_s = t_s
        target_s = (t_s - self._real_start_s) * self.time_scale
        dt = self.sim.dt
        # the tolerance keeps float drift from skipping a step that is due
        for _ in range(MAX_STEPS_PER_TICK):
            if self.sim_time_s + dt > target_s + 1e-9:
                return
            self.step_once()
        behind_s = target_s - self.sim_time_s
        if behind_s > dt:
            self._real_start_s += (behind_s - dt) / self.time_scale

    def step_once(self) -> None:
        """One core step now, with the drones' last commands (``advance`` calls it)."""
        sim = self.sim
        with self.lock:
            for slot in self._powered_off:
                self._land(slot)
            actions = np.zeros((1, sim.n_relays))
            for r in range(sim.n_relays):
                cmd = self._commands[r + 1]
                actions[0, r] = np.clip(cmd.vx_mps / sim.params.max_speed_mps, -1.0, 1.0)
            head = self._commands[0]
            sim.external_head_speed_mps[0] = head.vx_mps if not self._landed[0] else 0.0
            sim.step(actions)
            if self._head_pose is not None:
                self._pin_head()
            self._flying_s += np.where(self._airborne(), sim.dt, 0.0)
            self._refresh()

    def _pin_head(self) -> None:
        """Hold a landed head where it came down: the core keeps the head in the
        chain and would go on centering it (its radio still links from the floor)."""
        sim = self.sim
        sim.s[0, 0], sim.xy[0, 0], sim.yaw[0, 0] = self._head_pose
        sim.v_body[0, 0] = 0.0
        sim.v_along[0, 0] = 0.0

    def _airborne(self) -> np.ndarray:
        flying = np.zeros(self.n_slots, dtype=bool)
        flying[0] = not self._landed[0]
        flying[1:-1] = self.sim.status[0] == FLYING
        return flying

    # --- commands (server thread) -----------------------------------------------------------

    def command(self, slot: int, vx_mps: float, z_m: float) -> None:
        if slot == self.n_slots - 1 or self._landed[slot]:
            return  # the base stays on the ground; a landed drone stays landed
        self._commands[slot] = _Command(float(vx_mps), float(z_m), True)

    def commanded_speed_mps(self, slot: int) -> float:
        """The forward speed in force from the drone's setpoints (before the core's
        onboard rules), m/s."""
        return self._commands[slot].vx_mps

    def hover(self, slot: int) -> None:
        cmd = self._commands[slot]
        self._commands[slot] = _Command(0.0, cmd.z_m, cmd.motors_on)

    def motors_off(self, slot: int) -> None:
        with self.lock:
            self._land(slot)

    def power_off(self, slot: int) -> None:
        """The drone's battery is pulled: it lands at the next step. Any thread."""
        self._powered_off.add(slot)

    def _land(self, slot: int) -> None:
        """Motors off (call with the lock held): a relay leaves the chain."""
        self._commands[slot] = _Command()
        if slot == self.n_slots - 1:
            return
        if slot == 0:
            self._landed[0] = True
            self.sim.external_head_speed_mps[0] = 0.0
            sim = self.sim
            self._head_pose = (sim.s[0, 0], sim.xy[0, 0].copy(), sim.yaw[0, 0])
        else:  # a relay still on the ground is struck from the pool as well
            self.sim.status[0, slot - 1] = GONE
        self._landed[slot] = True

    # --- readings ---------------------------------------------------------------------------

    def _refresh(self) -> None:
        """Cache every drone's log values for the step just taken."""
        sim, n = self.sim, self.n_slots
        xy, yaw = sim.xy[0], sim.yaw[0]
        c, s = np.cos(yaw), np.sin(yaw)
        vb = sim.v_body[0]
        vworld = np.stack([c * vb[:, 0] - s * vb[:, 1], s * vb[:, 0] + c * vb[:, 1]], -1)
        angles = yaw[:, None] + np.deg2rad(list(MULTIRANGER_ANGLES_DEG.values()))[None]
        dirs = np.stack([np.cos(angles), np.sin(angles)], -1)
        ranges = sim.tunnels.ray_cast(xy[None], dirs[None], MULTIRANGER_RANGE_M)[0]
        true = np.full(n, np.nan)
        true[:-1] = sim.link_true_db()[0]
        airborne = self._airborne()
        member = sim.members[0]
        lateral = sim.lateral_flow_mps()[0]
        values: list[dict[tuple[str, str], float]] = []
        for slot in range(n):
            state = self._state(slot)
            nb = sim.neighbours[0, slot]
            received = sim.received[0, slot]
            has = (slot != 0, slot != n - 1)
            v: dict[tuple[str, str], float] = {
                (STATE_GROUP, "x"): xy[slot, 0],
                (STATE_GROUP, "y"): xy[slot, 1],
                (STATE_GROUP, "z"): self._commands[slot].z_m if airborne[slot] else 0.0,
                (STATE_GROUP, "vx"): vworld[slot, 0],
                (STATE_GROUP, "vy"): vworld[slot, 1],
                (STATE_GROUP, "yaw"): math.degrees(yaw[slot]),
                ("radio", "rssi"): DEFAULT_RSSI_DB,
                ("pm", "vbat"): max(
                    VBAT_EMPTY_V,
                    VBAT_FULL_V - (VBAT_FULL_V - VBAT_EMPTY_V) * self._flying_s[slot]
                    / FLIGHT_ENDURANCE_S,
                ),
                (LOG_GROUP, "tick"): int(sim.step_count[0]) % TICK_MODULUS,
                (LOG_GROUP, "state"): state,
                (LOG_GROUP, "role"): self.role(slot),
                (LOG_GROUP, "flags"): (FLAG_FRONT_RECEIVED if received[FRONT] else 0)
                | (FLAG_BACK_RECEIVED if received[BACK] else 0),
                (LOG_GROUP, "fId"): int(nb[FRONT]) if has[FRONT] else NO_NEIGHBOUR_ID,
                (LOG_GROUP, "bId"): int(nb[BACK]) if has[BACK] else NO_NEIGHBOUR_ID,
                (LOG_GROUP, "fRaw"): sim.raw[0, slot, FRONT],
                (LOG_GROUP, "bRaw"): sim.raw[0, slot, BACK],
                (LOG_GROUP, "fSpeed"): sim.neigh_speed[0, slot, FRONT],
                (LOG_GROUP, "bSpeed"): sim.neigh_speed[0, slot, BACK],
                (LOG_GROUP, "ownSpeed"): sim.flow[0, slot],
                (LOG_GROUP, "latSpeed"): lateral[slot],
                (LOG_GROUP, "fFilt"): sim.est[0, slot, FRONT] if sim.init[0, slot, FRONT] else np.nan,
                (LOG_GROUP, "bFilt"): sim.est[0, slot, BACK] if sim.init[0, slot, BACK] else np.nan,
                (LOG_GROUP, "bTrue"): true[slot] if member[slot] else np.nan,
                (LOG_GROUP, "pos"): sim.s[0, slot],
            }
            for direction, dist in zip(MULTIRANGER_ANGLES_DEG, ranges[slot], strict=True):
                v[(RANGE_GROUP, direction)] = dist * MM_PER_M
            values.append(v)
        self._values = values

    def _state(self, slot: int) -> int:
        if slot == self.n_slots - 1:
            return STATE_IDLE
        if slot == 0:
            return STATE_LANDED if self._landed[0] else STATE_FLYING
        return _STATE_OF_STATUS[int(self.sim.status[0, slot - 1])]

    def read(self, slot: int, group: str, name: str) -> float:
        try:
            return float(self._values[slot][(group, name)])
        except KeyError:
            raise KeyError(f"{group}.{name} is not a log variable") from None

    def snapshot(self) -> dict[str, np.ndarray]:
        """Copies of the core's state for another thread: step, status, positions."""
        with self.lock:
            return {
                "step": np.int64(self.sim.step_count[0]),
                "status": self.sim.status[0].copy(),
                "head_landed": np.bool_(self._landed[0]),
                "position_m": self.sim.s[0].copy(),
                "link_true_db": self.sim.link_true_db()[0],
            }

    # --- params -----------------------------------------------------------------------------

    def get_threshold(self, name: str) -> float:
        return float(getattr(self.sim.params, THRESHOLD_PARAMS[name]))

    def set_threshold(self, name: str, value: float) -> None:
        """Set one preset threshold for the whole chain; a value the preset rejects
        (e.g. thresholds out of order) is refused and the old one kept."""
        try:
            params = self.sim.params.replace(**{THRESHOLD_PARAMS[name]: float(value)})
        except ValueError as err:
            logger.warning("uchain.%s = %s refused: %s", name, value, err)
            return
        with self.lock:
            self.sim.params = params


class SimDrone:
    """The :class:`~uchain_marl.deploy.softcf.Backend` of one slot of a :class:`SimChainWorld`."""

    def __init__(self, world: SimChainWorld, slot: int) -> None:
        self.world = world
        self.slot = slot

    def log_variables(self) -> Sequence[tuple[str, str, str]]:
        return SIM_LOG_VARIABLES

    def read_log(self, group: str, name: str) -> float:
        return self.world.read(self.slot, group, name)

    def params(self) -> Sequence[tuple[str, str, str, bool]]:
        return SIM_PARAMS

    def get_param(self, group: str, name: str) -> float:
        if name == "role":
            return self.world.role(self.slot)
        if name == "slot":
            return self.slot
        return self.world.get_threshold(name)

    def set_param(self, group: str, name: str, value: float) -> None:
        self.world.set_threshold(name, value)

    def on_setpoint(
        self, vx_mps: float, vy_mps: float, yawrate_dps: float, z_m: float, t_s: float
    ) -> None:
        self.world.command(self.slot, vx_mps, z_m)

    def on_watchdog(self, state: WatchdogState, t_s: float) -> None:
        if state == "hover":
            self.world.hover(self.slot)
        else:
            self.world.motors_off(self.slot)

    def on_stop(self, t_s: float) -> None:
        self.world.motors_off(self.slot)

    def step(self, t_s: float) -> None:
        """The world is advanced once per tick by the server's tick callback."""


class SimChainServer:
    """A :class:`SimChainWorld` served on UDP ports ``base_port + slot`` of ``host``."""

    def __init__(
        self,
        scenario: str | Scenario | dict,
        *,
        seed: int | None = None,
        time_scale: float = 1.0,
        host: str = LOOPBACK_HOST,
        base_port: int = DEFAULT_BASE_PORT,
    ) -> None:
        self.world = SimChainWorld(scenario, seed=seed, time_scale=time_scale)
        self.server = SoftCrazyflieServer(
            self.world.drones, base_port=base_port, host=host, tick_callback=self.world.advance
        )

    @property
    def uris(self) -> tuple[str, ...]:
        return self.server.uris

    def start(self) -> None:
        self.server.start()

    def stop(self) -> None:
        self.server.stop()

    def kill(self, slot: int) -> None:
        """Pull drone ``slot``'s battery: its endpoint goes silent and it lands."""
        self.server.power_off(slot)
        self.world.power_off(slot)

    def __enter__(self) -> SimChainServer:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
