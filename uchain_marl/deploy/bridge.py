"""The host bridge: fly a U-Chain relay chain of Crazyflies through cflib.

:func:`fly` connects every drone (URIs in slot order: head, relays, base) with its own
timeout, creates log blocks of the ``uchain`` group (see
:mod:`~uchain_marl.deploy.simchain` for the layout, the onboard app's), and runs one
:class:`~uchain_marl.deploy.onboard.OnboardStep` per relay: the same radio update,
observation, policy and safety rules as the simulator, fed with what the relay logged
for each control step (raw RSSI, received flags, neighbour ids and speeds, own speed).
The head flies a script (the scenario's head script) or the keyboard. Every flying
drone gets a hover setpoint at least every :data:`SETPOINT_PERIOD_S`.

Safety: a drone with no log data for :data:`LOST_AFTER_S` or a link error, an
exception or Ctrl-C sends every flying drone down (a short descent, then a stop
setpoint and notify-stop) and ends the flight with a :class:`FlightAborted`.

Every wait is bounded: each connect by its timeout, the landing by
:data:`LANDING_S`, the closing of the links by :data:`CLOSE_TIMEOUT_S` (a link still
closing then is abandoned to its daemon threads). A watchdog thread holds a deadline
for each phase (connecting, each pass of the control loop, landing, closing); when
one passes, whatever the main thread is doing, it tells every flying drone to land
(bounded too) and calls ``FlightConfig.on_stall``: ``uchain fly`` prints one line
and exits 1. So the drones are told to land at most :data:`LOST_AFTER_S` +
:data:`WATCHDOG_STALL_S` after a drone falls silent, and a flight's links are down,
or the process gone, within :data:`FLY_EXIT_BOUND_S` of it (then, on the normal
path, the trace is written and the metrics computed: the oracle's can take minutes).

The bridge writes a :class:`~uchain_marl.trace.Trace` in the format of ``uchain
simulate``, one row per control step. ``link_true_db`` is the software Crazyflie's
simulator-only truth (``uchain.bTrue``) when the drones expose it, else the drones'
own filtered estimates (``uchain.bFilt``), as ``meta['link_true_source']`` says.
"""

from __future__ import annotations

import logging
import os
import select
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TextIO

import numpy as np

from ..io import write_json_atomic
from ..policies.registry import make_policy
from ..sim.common import ARMING, FLYING, GONE, GROUND
from ..sim.scenario import Scenario, load_scenario
from ..trace import TRACE_ARRAYS, Trace, episode_meta
from .cflink import ABORT_GRACE_S, DEFAULT_CONNECT_TIMEOUT_S, close_link, connect_with_timeout, one_line
from .onboard import INPUT_INDEX, INPUT_SIZE, OnboardStep
from .simchain import (
    FLAG_BACK_RECEIVED,
    FLAG_FRONT_RECEIVED,
    HOVER_HEIGHT_M,
    NO_NEIGHBOUR_ID,
    STATE_ARMED,
    STATE_FLYING,
    STATE_IDLE,
    STATE_LANDED,
    TICK_MODULUS,
)

__all__ = ["FLY_EXIT_BOUND_S", "FlightAborted", "FlightConfig", "FlightResult", "fly", "LOST_AFTER_S",
           "SETPOINT_PERIOD_S", "WATCHDOG_STALL_S"]

logger = logging.getLogger(__name__)

SETPOINT_PERIOD_S = 0.05
"""Longest gap between two setpoints to a flying drone, s: 20 Hz, a tenth of the
firmware's 500 ms watchdog."""
LOST_AFTER_S = 1.0
"""A drone with no log data for this long is lost, s."""
LOOP_PERIOD_S = 0.005
"""Sleep of the control loop between polls, s."""
LANDING_S = 1.0
"""Descent from the hover height before the motors stop, s."""
CLOSE_TIMEOUT_S = 3.0
"""Longest wait for the links to close, s (cflib's close joins threads that poll once a
second)."""
WATCHDOG_STALL_S = 2.0
"""Slack of every watchdog deadline, s: the control loop must come round within it
(it does every :data:`LOOP_PERIOD_S`), the landing and the closing within their own
bounds plus it."""
FLY_EXIT_BOUND_S = LOST_AFTER_S + 2 * (LANDING_S + WATCHDOG_STALL_S) + CLOSE_TIMEOUT_S
"""After a drone falls silent, the links are down or the process gone within this, s:
detection, a landing that may stall, the closing, the watchdog's own landing."""
STATUS_PERIOD_S = 0.5
"""Refresh of the status lines on a terminal, s."""
STATUS_PERIOD_LOG_S = 5.0
"""Status lines printed into a file or pipe, s."""
MISC_LOG_PERIOD_MS = 100
"""Period of the status-only log block (battery, ranges), ms."""
KEYBOARD_STEP_MPS = 0.05
"""Head speed change per w/s key press, m/s."""
HALF_TICK = TICK_MODULUS // 2

#: the link block: what the relay's onboard step needs, 26 bytes (the firmware's limit)
LINK_BLOCK = (
    ("uchain.tick", "uint16_t"), ("uchain.state", "uint8_t"), ("uchain.flags", "uint8_t"),
    ("uchain.fId", "uint8_t"), ("uchain.bId", "uint8_t"), ("uchain.fRaw", "float"),
    ("uchain.bRaw", "float"), ("uchain.fSpeed", "float"), ("uchain.bSpeed", "float"),
    ("uchain.ownSpeed", "float"),
)
#: the state block: what the trace needs besides, and the lateral speed of the onboard step's
#: sway average (the link block is full); ``uchain.bTrue`` and ``uchain.pos`` only where the
#: drone has them (the software Crazyflie)
STATE_BLOCK = (
    ("uchain.tick", "uint16_t"), ("uchain.role", "uint8_t"), ("uchain.bFilt", "float"),
    ("stateEstimate.x", "float"), ("stateEstimate.y", "float"), ("uchain.latSpeed", "float"),
)
#: what a drone must have reported before the trace starts
FIRST_ROW_KEYS = ("uchain.state", "uchain.bFilt")
TRUTH_VARIABLES = (("uchain.bTrue", "float"), ("uchain.pos", "float"))
MISC_BLOCK = (
    ("stateEstimate.vx", "float"), ("radio.rssi", "uint8_t"), ("range.front", "uint16_t"),
    ("range.back", "uint16_t"), ("range.left", "uint16_t"), ("range.right", "uint16_t"),
    ("pm.vbat", "float"),
)
# the trace stores the drones' states as they are: the app's codes are the core's
assert (STATE_IDLE, STATE_ARMED, STATE_FLYING, STATE_LANDED) == (GROUND, ARMING, FLYING, GONE)
ROLE_NAMES = ("head", "relay", "base")
STATE_NAMES = ("idle", "armed", "flying", "landed")


class FlightAborted(RuntimeError):
    """The flight was cut short; every flying drone was sent down."""


@dataclass
class FlightConfig:
    """What :func:`fly` needs. ``uris`` in slot order: head, relays, base."""

    uris: list[str]
    policy: str
    scenario: str | Scenario | dict = "paper-explore"
    head: str = "script"
    out: Path | None = None
    connect_timeout_s: float = DEFAULT_CONNECT_TIMEOUT_S
    log_period_ms: int | None = None
    """Period of the link and state blocks, ms (default: the control period)."""
    duration_s: float | None = None
    """Flight length in control steps' time, s (default: the scenario's)."""
    seed: int | None = None
    """Seed the trace's metadata names (the tunnel of a procedural scenario)."""
    oracle: bool = True
    """Fill the oracle's metric keys (as ``uchain simulate`` does; its first call on
    a map can take minutes)."""
    status: TextIO | None = field(default=None, repr=False)
    """Where the status lines go (default: stderr)."""
    on_stall: Callable[[str], None] | None = field(default=None, repr=False)
    """Called from the watchdog thread, with a one-line reason, once it has told the drones
    to land after a phase overran its deadline (the main thread may never come back:
    ``uchain fly`` prints the reason and ends the process). Default: log it."""


@dataclass
class FlightResult:
    trace: Trace
    metrics: dict


@dataclass
class _Drone:
    uri: str
    slot: int
    scf: object = None
    latest: dict = field(default_factory=dict)
    #: merged block values by unwrapped tick (the trace reads each drone at one step)
    history: dict = field(default_factory=dict)
    #: link samples not yet run through the onboard step
    pending: list = field(default_factory=list)
    last_tick: int | None = None
    first_tick: int | None = None
    #: the last step its onboard step ran for (relays)
    last_stepped: int | None = None
    last_data_s: float = 0.0
    error: str | None = None
    last_setpoint_s: float = -np.inf
    command_mps: float = 0.0
    flying: bool = False


class _Keyboard:
    """Non-blocking w/s/space/q from a terminal's stdin (cbreak mode while flying)."""

    def __init__(self, max_speed_mps: float) -> None:
        if not sys.stdin.isatty():
            raise ValueError("--head keyboard: stdin is not a terminal")
        import termios
        import tty

        self._fd = sys.stdin.fileno()
        self._saved = termios.tcgetattr(self._fd)
        tty.setcbreak(self._fd)
        self.max_speed_mps = max_speed_mps
        self.speed_mps = 0.0
        self.quit = False

    def poll(self) -> None:
        while select.select([self._fd], [], [], 0)[0]:
            key = os.read(self._fd, 1).decode(errors="ignore").lower()
            if key == "w":
                self.speed_mps += KEYBOARD_STEP_MPS
            elif key == "s":
                self.speed_mps -= KEYBOARD_STEP_MPS
            elif key == " ":
                self.speed_mps = 0.0
            elif key == "q":
                self.quit = True
        self.speed_mps = float(np.clip(self.speed_mps, -self.max_speed_mps, self.max_speed_mps))

    def close(self) -> None:
        import termios

        termios.tcsetattr(self._fd, termios.TCSADRAIN, self._saved)


class _Bridge:
    def __init__(self, config: FlightConfig) -> None:
        if len(config.uris) < 2:
            raise ValueError("--uris: need at least a head and a base")
        if config.head not in ("script", "keyboard"):
            raise ValueError(f"--head: 'script' or 'keyboard', got {config.head!r}")
        if config.head == "keyboard" and not sys.stdin.isatty():
            raise ValueError("--head keyboard: stdin is not a terminal")
        self.config = config
        self.scenario = load_scenario(config.scenario)
        self.params = self.scenario.radio
        n = len(config.uris)
        if n != self.scenario.relays + 2:
            raise ValueError(f"--uris: scenario {self.scenario.name} has {self.scenario.relays} "
                             f"relays, so {self.scenario.relays + 2} drones; got {n} URIs")
        self.policy = make_policy(config.policy).bind(self.params)  # fails early on a bad name
        self.relays = [OnboardStep(self.params, config.policy) for _ in range(n - 2)]
        self.dt = self.params.control_dt_s
        period = config.log_period_ms or round(self.dt * 1000)
        self.log_period_ms = max(10, int(period))
        self.duration_s = config.duration_s or self.scenario.duration_s
        self.drones = [_Drone(uri, slot) for slot, uri in enumerate(config.uris)]
        self.lock = threading.Lock()
        #: the first step any drone reported (reference for unwrapping 16-bit ticks)
        self.tick_ref: int | None = None
        #: the trace's first step: the first that every drone has reported
        self.tick0: int | None = None
        self.rows: dict[str, list] = {name: [] for name in TRACE_ARRAYS}
        self.last_row_tick: int | None = None
        self.has_truth = False
        self.status_out = config.status or sys.stderr
        self.status_tty = self.status_out.isatty() if hasattr(self.status_out, "isatty") else False
        self.last_status_s = -np.inf
        self.status_lines = 0
        self.keyboard: _Keyboard | None = None
        #: set by the watchdog once it has sent the drones down
        self.stall_reason: str | None = None

    # ------------------------------------------------------------------ link set-up
    def connect(self) -> None:
        for drone in self.drones:
            try:
                drone.scf = connect_with_timeout(drone.uri, self.config.connect_timeout_s)
            except (TimeoutError, ConnectionError) as err:  # the message names the URI
                raise FlightAborted(f"cannot connect to {err}") from None
            cf = drone.scf.cf
            cf.connection_lost.add_callback(self._on_link_error(drone))
            cf.disconnected.add_callback(self._on_link_error(drone, "disconnected"))
        for drone in self.drones:
            self._start_logging(drone)

    def _on_link_error(self, drone: _Drone, fixed: str | None = None) -> Callable:
        def callback(uri: str, message: str = "") -> None:
            with self.lock:
                drone.error = drone.error or fixed or f"link error: {one_line(message)}"
        return callback

    def _start_logging(self, drone: _Drone) -> None:
        from cflib.crazyflie.log import LogConfig

        cf = drone.scf.cf
        toc = cf.log.toc

        def present(name: str) -> bool:
            group, var = name.split(".")
            return toc.get_element(group, var) is not None

        missing = [name for name, _ in (*LINK_BLOCK, *STATE_BLOCK) if not present(name)]
        if missing:
            raise FlightAborted(f"{drone.uri}: no {', '.join(missing)} in its log TOC "
                                f"(is the U-Chain app flashed?)")
        truth = [v for v in TRUTH_VARIABLES if present(v[0])]
        if drone.slot == 0:
            self.has_truth = len(truth) == len(TRUTH_VARIABLES)
        blocks = [("link", LINK_BLOCK, self.log_period_ms),
                  ("state", STATE_BLOCK, self.log_period_ms),
                  ("misc", tuple(v for v in MISC_BLOCK if present(v[0])), MISC_LOG_PERIOD_MS)]
        if truth:  # a block of its own: the state block has no room left (26 bytes)
            blocks.insert(2, ("truth", (("uchain.tick", "uint16_t"), *truth), self.log_period_ms))
        drone.last_data_s = time.monotonic()
        for name, variables, period in blocks:
            config = LogConfig(name=f"uchain-{name}", period_in_ms=period)
            for var, ctype in variables:
                config.add_variable(var, ctype)
            cf.log.add_config(config)
            config.data_received_cb.add_callback(self._on_data(drone, name == "link"))
            config.start()

    def _on_data(self, drone: _Drone, is_link: bool) -> Callable:
        def callback(timestamp: int, data: dict, config: object) -> None:
            with self.lock:
                drone.last_data_s = time.monotonic()
                drone.latest.update(data)
                raw_tick = data.get("uchain.tick")
                if raw_tick is None:
                    return
                tick = self._unwrap(drone, int(raw_tick))
                merged = drone.history.setdefault(tick, {})
                merged.update(drone.latest)
                merged.update(data)
                if is_link:
                    drone.pending.append((tick, dict(data)))
        return callback

    def _unwrap(self, drone: _Drone, raw: int) -> int:
        """The step count from its 16-bit log value, near the drone's last (or the
        flight's first) step."""
        ref = drone.last_tick if drone.last_tick is not None else self.tick_ref
        if ref is None:
            self.tick_ref = ref = raw
        tick = ref + (raw - ref + HALF_TICK) % TICK_MODULUS - HALF_TICK
        if drone.last_tick is None or tick > drone.last_tick:
            drone.last_tick = tick
        # the trace starts once both blocks have come in (a row needs all the values)
        if drone.first_tick is None and all(k in drone.latest for k in FIRST_ROW_KEYS):
            drone.first_tick = tick
        return tick

    # ------------------------------------------------------------------ control
    def run(self, watchdog: _Watchdog) -> None:
        if self.config.head == "keyboard":
            self.keyboard = _Keyboard(self.params.max_speed_mps)
        try:
            while True:
                watchdog.arm(WATCHDOG_STALL_S, "the control loop")
                now = time.monotonic()
                self._check_links(now)
                with self.lock:
                    self._control()
                    self._record_rows()
                    done = self._elapsed_s() >= self.duration_s
                self._send_setpoints(now)
                self._show_status(now)
                if done or (self.keyboard is not None and self.keyboard.quit):
                    return
                time.sleep(LOOP_PERIOD_S)
        finally:
            if self.keyboard is not None:
                self.keyboard.close()

    def _elapsed_s(self) -> float:
        if self.last_row_tick is None or self.tick0 is None:
            return 0.0
        return (self.last_row_tick - self.tick0) * self.dt

    def _check_links(self, now: float) -> None:
        if self.stall_reason is not None:
            raise FlightAborted(self.stall_reason)
        with self.lock:
            for drone in self.drones:
                if drone.error:
                    raise FlightAborted(f"lost {drone.uri} ({drone.error})")
                if now - drone.last_data_s > LOST_AFTER_S:
                    raise FlightAborted(f"lost {drone.uri} (no log data for {LOST_AFTER_S:.1f} s)")

    def _control(self) -> None:
        n = len(self.drones)
        head = self.drones[0]
        if head.pending:
            tick = head.pending[-1][0]
            head.pending.clear()
            head.flying = head.latest.get("uchain.state") == STATE_FLYING
            if self.keyboard is not None:
                self.keyboard.poll()
                speed = self.keyboard.speed_mps
            else:
                origin = self.tick0 if self.tick0 is not None else self.tick_ref
                t = (tick - origin) * self.dt
                speed = float(self.scenario.head.commanded_speed_mps(t))
            head.command_mps = speed
        for r, step in enumerate(self.relays):
            drone = self.drones[r + 1]
            for tick, sample in drone.pending:
                gap = 1 if drone.last_stepped is None else tick - drone.last_stepped
                if gap < 1:  # a sample from a step already run (reordered): skip it
                    continue
                # the state block's lateral speed of the same step, or the latest one
                lateral = drone.history.get(tick, {}).get("uchain.latSpeed",
                                                          drone.latest.get("uchain.latSpeed"))
                inputs = _relay_inputs(sample, n, lateral)
                # steps the log did not deliver: the onboard filters only predict
                missed = inputs.copy()
                missed[INPUT_INDEX["front_received"]] = missed[INPUT_INDEX["back_received"]] = 0
                for _ in range(max(0, gap - 1)):
                    step.step(missed)
                out = step.step(inputs)
                drone.last_stepped = tick
                drone.command_mps = out.command_mps
                drone.flying = sample["uchain.state"] == STATE_FLYING
            drone.pending.clear()
        self.drones[-1].pending.clear()

    def _send_setpoints(self, now: float) -> None:
        for drone in self.drones[:-1]:
            if drone.flying and now - drone.last_setpoint_s >= SETPOINT_PERIOD_S:
                drone.scf.cf.commander.send_hover_setpoint(drone.command_mps, 0.0, 0.0,
                                                           HOVER_HEIGHT_M)
                drone.last_setpoint_s = now

    # ------------------------------------------------------------------ trace
    def _record_rows(self) -> None:
        """Rows for every step each drone has reported (history pairs the blocks)."""
        if any(d.first_tick is None for d in self.drones):
            return
        upto = min(d.last_tick for d in self.drones)
        # the trace starts at the first step every drone has reported
        if self.last_row_tick is None:
            self.tick0 = max(d.first_tick for d in self.drones)
        start = self.tick0 if self.last_row_tick is None else self.last_row_tick + 1
        upto = min(upto, self.tick0 + round(self.duration_s / self.dt))
        for tick in range(start, upto + 1):
            self._row(tick)
            self.last_row_tick = tick
        for drone in self.drones:
            for old in [k for k in drone.history if k < upto]:
                del drone.history[old]

    def _values_at(self, drone: _Drone, tick: int) -> dict:
        earlier = [k for k in drone.history if k <= tick]
        return drone.history[max(earlier)] if earlier else drone.latest

    def _row(self, tick: int) -> None:
        n = len(self.drones)
        values = [self._values_at(d, tick) for d in self.drones]
        state = np.array([v.get("uchain.state", 0) for v in values])
        member = np.ones(n, dtype=bool)
        member[1:-1] = state[1:-1] == STATE_FLYING
        filt = np.array([v.get("uchain.bFilt", np.nan) for v in values[:-1]], dtype=float)
        true = (np.array([v.get("uchain.bTrue", np.nan) for v in values[:-1]], dtype=float)
                if self.has_truth else filt)
        true = np.where(member[:-1], true, np.nan)
        received = np.array([int(v.get("uchain.flags", 0)) & FLAG_BACK_RECEIVED
                             for v in values[:-1]]) > 0
        raw = np.where(received & member[:-1],
                       [v.get("uchain.bRaw", np.nan) for v in values[:-1]], np.nan)
        pos_key = "uchain.pos" if self.has_truth else "stateEstimate.x"
        rows = self.rows
        rows["time_s"].append((tick - self.tick0) * self.dt)
        rows["position_m"].append(np.array([v.get(pos_key, np.nan) for v in values], dtype=float))
        rows["xy_m"].append(np.array([[v.get("stateEstimate.x", np.nan),
                                       v.get("stateEstimate.y", np.nan)] for v in values]))
        # the app's states idle/armed/flying/landed are the core's status codes
        rows["status"].append(state[1:-1].astype(np.int8))
        rows["link_true_db"].append(true)
        rows["link_raw_db"].append(raw)
        rows["link_filtered_db"].append(np.where(member[:-1], filt, np.nan))
        rows["head_command_mps"].append(self.drones[0].command_mps if member[0] else 0.0)
        rows["relay_command_mps"].append(np.array(
            [d.command_mps if member[d.slot] else 0.0 for d in self.drones[1:-1]]))
        valid = true[~np.isnan(true)]
        rows["connected"].append(bool(np.all(valid <= self.params.rssi_lost_db)))
        rows["delivered"].append(bool(np.all(received[member[:-1]])))

    def trace(self) -> Trace:
        scn = self.scenario
        seed = scn.seed if self.config.seed is None else int(self.config.seed)
        meta = {
            **episode_meta(scn, self.policy.name, seed, scn.tunnel_for_seed(seed),
                           duration_s=self.duration_s),
            "source": "uchain fly", "uris": self.config.uris, "head_control": self.config.head,
            "link_true_source": ("software Crazyflie truth (uchain.bTrue, simulator only)"
                                 if self.has_truth else "the drones' filtered estimates "
                                 "(uchain.bFilt): no truth on real hardware"),
        }
        arrays = {name: np.asarray(rows) for name, rows in self.rows.items()}
        return Trace(arrays, meta)

    # ------------------------------------------------------------------ status
    def _show_status(self, now: float) -> None:
        period = STATUS_PERIOD_S if self.status_tty else STATUS_PERIOD_LOG_S
        if now - self.last_status_s < period:
            return
        self.last_status_s = now
        with self.lock:
            lines = [self._status_line(d) for d in self.drones]
        out = self.status_out
        if self.status_tty and self.status_lines:
            out.write(f"\x1b[{self.status_lines}F")
        out.write("".join(f"{line}\x1b[K\n" if self.status_tty else f"{line}\n" for line in lines))
        out.flush()
        self.status_lines = len(lines)

    def _status_line(self, drone: _Drone) -> str:
        v = drone.latest
        role = ROLE_NAMES[int(v.get("uchain.role", 0))] if "uchain.role" in v else "?"
        state = STATE_NAMES[int(v["uchain.state"])] if "uchain.state" in v else "?"
        back = v.get("uchain.bFilt", np.nan)
        return (f"{drone.uri:22s} {role:5s} {state:7s} t={self._elapsed_s():6.1f}s "
                f"x={v.get('stateEstimate.x', np.nan):6.2f}m cmd={drone.command_mps:+.2f}m/s "
                f"back={back:5.1f}dB vbat={v.get('pm.vbat', np.nan):.2f}V")

    # ------------------------------------------------------------------ shutdown
    def land_all(self) -> None:
        """A short descent for every flying drone, then a stop and notify-stop."""
        flying = [d for d in self.drones[:-1] if d.flying and d.scf is not None]
        steps = max(1, round(LANDING_S / SETPOINT_PERIOD_S))
        for k in range(steps):
            height = HOVER_HEIGHT_M * (1 - (k + 1) / steps)
            for drone in flying:
                _quietly(drone.scf.cf.commander.send_hover_setpoint, 0.0, 0.0, 0.0, height)
            time.sleep(SETPOINT_PERIOD_S)
        for drone in flying:
            _quietly(drone.scf.cf.commander.send_stop_setpoint)
            _quietly(drone.scf.cf.commander.send_notify_setpoint_stop)
            drone.flying = False

    def close(self) -> None:
        """Close every link, all at once (cflib's close waits for its threads), for at most
        CLOSE_TIMEOUT_S: a link still closing then is left to its daemon thread."""
        closers = [threading.Thread(target=_quietly, args=(close_link, d.scf), daemon=True,
                                    name=f"uchain-fly-close {d.uri}")
                   for d in self.drones if d.scf is not None]
        deadline = time.monotonic() + CLOSE_TIMEOUT_S
        for closer in closers:
            closer.start()
        for closer in closers:
            closer.join(max(0.0, deadline - time.monotonic()))
        stuck = [c.name.split(" ", 1)[1] for c in closers if c.is_alive()]
        if stuck:
            logger.warning("links still closing after %.0f s, abandoned: %s", CLOSE_TIMEOUT_S,
                           ", ".join(stuck))

    def stalled(self, what: str, allowed_s: float) -> None:
        """The watchdog's action: tell every flying drone to land (for a bounded time), then
        report through ``on_stall``."""
        lander = threading.Thread(target=self.land_all, name="uchain-fly-watchdog-landing", daemon=True)
        lander.start()
        lander.join(LANDING_S + WATCHDOG_STALL_S)
        reason = (f"watchdog: {what} did not finish within {allowed_s:.1f} s; told every flying "
                  "drone to land")
        self.stall_reason = reason  # should the main thread come back, the flight is over
        if self.config.on_stall is not None:
            self.config.on_stall(reason)
        else:
            logger.error("uchain fly: %s", reason)


class _Watchdog:
    """One deadline at a time, in a daemon thread; past it, ``expire(what, allowed_s)`` runs
    there, once, whatever the thread that set the deadline is doing."""

    def __init__(self, expire: Callable[[str, float], None]) -> None:
        self._expire = expire
        self._condition = threading.Condition()
        self._deadline: float | None = None
        self._what, self._allowed_s = "", 0.0
        self._stopped = False
        self._thread = threading.Thread(target=self._watch, name="uchain-fly-watchdog", daemon=True)
        self._thread.start()

    def arm(self, allowed_s: float, what: str) -> None:
        """``what`` must be done within ``allowed_s`` from now (replaces the last deadline)."""
        with self._condition:
            self._deadline = time.monotonic() + allowed_s
            self._what, self._allowed_s = what, allowed_s
            self._condition.notify()

    def stop(self) -> None:
        with self._condition:
            self._stopped = True
            self._condition.notify()

    def _watch(self) -> None:
        with self._condition:
            while not self._stopped:
                left = None if self._deadline is None else self._deadline - time.monotonic()
                if left is not None and left <= 0:
                    break
                self._condition.wait(left)
            else:
                return
        self._expire(self._what, self._allowed_s)


def _quietly(fn: Callable, *args: object) -> None:
    """Shutdown sends to a link that may be gone must not stop the others'."""
    try:
        fn(*args)
    except Exception as err:  # noqa: BLE001 - keep landing the rest
        logger.warning("during shutdown: %s", err)


def _relay_inputs(sample: dict, n_slots: int, lateral_speed_mps: float | None = None) -> np.ndarray:
    """One relay's onboard-step inputs from its link block (and the state block's lateral
    speed: 0 if none came)."""
    i = INPUT_INDEX
    x = np.zeros(INPUT_SIZE)
    flags = int(sample["uchain.flags"])
    front_id, back_id = int(sample["uchain.fId"]), int(sample["uchain.bId"])
    x[i["active"]] = sample["uchain.state"] == STATE_FLYING
    x[i["front_id"]] = front_id
    x[i["back_id"]] = back_id
    x[i["front_received"]] = bool(flags & FLAG_FRONT_RECEIVED)
    x[i["back_received"]] = bool(flags & FLAG_BACK_RECEIVED)
    x[i["front_raw_db"]] = sample["uchain.fRaw"]
    x[i["back_raw_db"]] = sample["uchain.bRaw"]
    x[i["front_speed_mps"]] = sample["uchain.fSpeed"]
    x[i["back_speed_mps"]] = sample["uchain.bSpeed"]
    x[i["own_speed_mps"]] = sample["uchain.ownSpeed"]
    lateral = 0.0 if lateral_speed_mps is None else float(lateral_speed_mps)
    x[i["lateral_speed_mps"]] = lateral if np.isfinite(lateral) else 0.0
    x[i["front_is_head"]] = front_id == 0
    x[i["back_is_base"]] = back_id == n_slots - 1 and back_id != NO_NEIGHBOUR_ID
    return x


def fly(config: FlightConfig) -> FlightResult:
    """Fly the chain until the scenario's duration (or ``q`` on the keyboard).

    Raises :class:`FlightAborted` (after sending every flying drone down) when a
    drone is lost, the loop fails or on Ctrl-C (chained to the KeyboardInterrupt), and
    ValueError for a bad configuration. Writes ``trace.npz`` to ``config.out`` when
    given, also for an aborted flight, and ``metrics.json`` when the harness can compute
    them on the trace (``FlightResult.metrics`` is empty otherwise).
    """
    import cflib.crtp

    cflib.crtp.init_drivers()
    bridge = _Bridge(config)
    failure: BaseException | None = None
    watchdog = _Watchdog(bridge.stalled)
    landing_s = LANDING_S + WATCHDOG_STALL_S
    try:
        # each connect ends within its timeout and cflink's grace for an abandoned one
        watchdog.arm(len(bridge.drones) * (config.connect_timeout_s + ABORT_GRACE_S) + WATCHDOG_STALL_S,
                     "connecting")
        bridge.connect()
        bridge.run(watchdog)
        watchdog.arm(landing_s, "landing")
        bridge.land_all()
    except BaseException as err:
        failure = err
        watchdog.arm(landing_s, "landing")
        bridge.land_all()
    finally:
        watchdog.arm(CLOSE_TIMEOUT_S + WATCHDOG_STALL_S, "closing the links")
        bridge.close()
        watchdog.stop()
    trace = bridge.trace()
    metrics: dict = {}
    if trace.n_steps > 1:
        if config.out is not None:
            trace.save(Path(config.out) / "trace.npz")
        try:
            metrics = _metrics(trace, config.oracle)
        except Exception as err:  # the trace is saved: the harness can be rerun on it
            logger.warning("no metrics for this flight's trace: %r", err)
        if config.out is not None and metrics:
            write_json_atomic(Path(config.out) / "metrics.json", metrics, indent=2)
    if isinstance(failure, FlightAborted):
        raise failure
    if isinstance(failure, KeyboardInterrupt):
        raise FlightAborted("interrupted (Ctrl-C): sent every flying drone down") from failure
    if failure is not None:
        raise FlightAborted(f"{type(failure).__name__}: {failure}; sent every flying drone "
                            f"down") from failure
    return FlightResult(trace, metrics)


def _metrics(trace: Trace, with_oracle: bool) -> dict:
    """The harness's metrics, with the oracle's keys where asked."""
    from ..eval.metrics import compute_metrics

    return compute_metrics(trace, oracle=with_oracle)
