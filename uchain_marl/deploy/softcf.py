"""Software Crazyflie: the firmware's CRTP services over UDP, for real cflib clients.

A :class:`SoftCrazyflie` answers CRTP packets the way the Crazyflie firmware does, for
the subset cflib (>= 0.1.32) uses to connect, log, set parameters and fly with hover
setpoints. It knows nothing about physics: a :class:`Backend` supplies the log and
parameter tables and receives the flight commands, so a simulation can plug in.
:class:`StaticBackend` is a small reference backend, a 2-D point mass.

A :class:`SoftCrazyflieServer` serves N drones on consecutive UDP ports of 127.0.0.1
(another host only if asked), one socket per drone, all in one thread that also runs a
fixed-rate tick for the simulation::

    cflib.crtp.init_drivers()
    with SoftCrazyflieServer([StaticBackend(), StaticBackend()], base_port=19850) as server:
        scf = connect_with_timeout(server.uris[0], timeout_s=5.0)   # see cflink.py

What is served (port.channel):

- 15.0 echo (cflib's 100 ms latency ping), 15.1 link source (``Bitcraze Crazyflie``),
  15.2 sink, 15.3 null packet (answered with a null packet: cflib's UDP scan probe);
- 13.1 protocol version: 12;
- 5.0 log TOC v2, 5.1 log block create/append v2, start, stop, delete, reset,
  5.2 log data at each block's period;
- 4.0 memory count: no memories;
- 2.0 param TOC v2, 2.1 read, 2.2 write (echoed);
- 7.0 generic setpoints: stop (type 0) and hover (type 10); 7.1 notify-setpoint-stop;
  3.0 legacy setpoint with zero thrust (what ``Crazyflie.close_link`` sends): motors off;
- 9.1 supervisor emergency stop: motors off and locked until the server restarts.

The commander watchdog is the firmware's: 500 ms after the last setpoint the drone
levels out and holds its height (``on_watchdog('hover')``), after 2 s its motors stop
(``on_watchdog('motors_off')``).

Anything else (an empty or oversize datagram, an unserved port or command, a truncated
payload) is ignored and counted in :class:`LinkCounters`; :meth:`SoftCrazyflie.handle`
never raises for any datagram.
"""

from __future__ import annotations

import logging
import math
import selectors
import socket
import struct
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from enum import StrEnum
from types import TracebackType
from typing import Literal, NamedTuple, Protocol

from uchain_marl.deploy.crtp import (
    CMD_TOC_INFO_V2,
    CMD_TOC_ITEM_V2,
    LOG_MAX_BLOCK_BYTES,
    LOG_MAX_BLOCKS,
    LOG_MAX_OPS,
    LOG_TYPES_BY_CODE,
    MAX_PAYLOAD_BYTES,
    TOC_ID_BYTES,
    TOC_ID_FORMAT,
    CRTPError,
    LogSetting,
    Port,
    Toc,
    TocEntry,
    ValueType,
    build_log_toc,
    build_param_toc,
    decode_hover_setpoint,
    decode_log_settings,
    decode_notify_stop_ms,
    decode_packet,
    decode_rpyt_thrust,
    encode_log_data,
    encode_log_value,
    encode_packet,
    pack_param_value,
    unpack_exact,
    unpack_param_value,
)

__all__ = [
    "Backend",
    "WatchdogState",
    "CommanderState",
    "LinkCounters",
    "Reply",
    "SoftCrazyflie",
    "SoftCrazyflieServer",
    "PointMassState",
    "StaticBackend",
    "PROTOCOL_VERSION",
    "WATCHDOG_HOVER_S",
    "WATCHDOG_MOTORS_OFF_S",
]

logger = logging.getLogger(__name__)

# --- Protocol constants (cflib names in parentheses) ----------------------------------------

PROTOCOL_VERSION = 12
"""CRTP protocol version announced: >= 4 for TOC v2, > 8 for hover type 10, >= 11 for
the v2 param misc commands, >= 12 for the supervisor port."""
LINK_SOURCE_NAME = b"Bitcraze Crazyflie"
"""cflib asks for the protocol version only if the link source reply starts with this."""

LINK_ECHO_CHANNEL = 0
LINK_SOURCE_CHANNEL = 1  # (LINKSERVICE_SOURCE)
LINK_SINK_CHANNEL = 2
LINK_NULL_CHANNEL = 3  # header 0xFF: the null packet cflib's UDP scan sends as a probe

PLATFORM_VERSION_CHANNEL = 1  # (VERSION_COMMAND)
VERSION_GET_PROTOCOL = 0
PROTOCOL_VERSION_FORMAT = "<Bi"
"""Protocol version reply: command byte, int32 version (cflib reads the first byte)."""

LOG_TOC_CHANNEL = 0
LOG_CONTROL_CHANNEL = 1  # (CHAN_SETTINGS)
LOG_DATA_CHANNEL = 2
LOG_CMD_DELETE = 2
LOG_CMD_START = 3
LOG_CMD_STOP = 4
LOG_CMD_RESET = 5
LOG_CMD_CREATE_V2 = 6
LOG_CMD_APPEND_V2 = 7
LOG_PERIOD_UNIT_MS = 10
"""Unit of the period byte of a log start command (cflib ``period_in_ms / 10``), ms."""
LOG_ONE_SHOT_PERIOD = 0
"""A start period of 0 sends the block once, now (firmware ``logStartBlock``)."""

MEM_INFO_CHANNEL = 0
MEM_CMD_INFO_NBR = 1
MEMORY_COUNT = 0

PARAM_TOC_CHANNEL = 0
PARAM_READ_CHANNEL = 1
PARAM_WRITE_CHANNEL = 2
PARAM_READ_OK = 0

COMMANDER_SETPOINT_CHANNEL = 0
COMMANDER_META_CHANNEL = 1
SETPOINT_TYPE_STOP = 0
SETPOINT_TYPE_HOVER = 10
META_NOTIFY_SETPOINT_STOP = 0
RPYT_MOTORS_OFF_THRUST = 0

SUPERVISOR_COMMAND_CHANNEL = 1
SUPERVISOR_CMD_EMERGENCY_STOP = 3

# Error codes the firmware answers with (newlib errno values, the ones cflib maps).
ERR_OK = 0
ENOENT = 2
E2BIG = 7
ENOEXEC = 8
ENOMEM = 12
EEXIST = 17

WATCHDOG_HOVER_S = 0.5
"""Firmware ``COMMANDER_WDT_TIMEOUT_STABILIZE``: setpoint age at which the drone levels
out, s."""
WATCHDOG_MOTORS_OFF_S = 2.0
"""Firmware ``COMMANDER_WDT_TIMEOUT_SHUTDOWN``: setpoint age at which the motors stop, s."""

MS_PER_S = 1000.0

# --- Backend interface ----------------------------------------------------------------------

WatchdogState = Literal["hover", "motors_off"]
"""``'hover'``: level out, velocity zero, yaw rate zero, keep the height.
``'motors_off'``: motors stop, the drone comes down."""


class Backend(Protocol):
    """What a simulated drone provides to its :class:`SoftCrazyflie`.

    All calls come from the server's single thread. Times ``t_s`` are seconds on the
    server's clock (since the server was created), never decreasing. Exceptions are
    bugs: they stop the server and are re-raised by :meth:`SoftCrazyflieServer.stop`.
    """

    def log_variables(self) -> Sequence[tuple[str, str, str]]:
        """The log TOC, ``(group, name, ctype)``; ``ctype`` a key of ``crtp.LOG_TYPES``.

        Read once, when the :class:`SoftCrazyflie` is created.
        """
        ...

    def read_log(self, group: str, name: str) -> float:
        """Current value of a log variable, in the firmware's units."""
        ...

    def params(self) -> Sequence[tuple[str, str, str, bool]]:
        """The param TOC, ``(group, name, ctype, read_only)``; ``ctype`` a key of
        ``crtp.PARAM_TYPES``. Read once, when the :class:`SoftCrazyflie` is created."""
        ...

    def get_param(self, group: str, name: str) -> float:
        """Current value of a parameter."""
        ...

    def set_param(self, group: str, name: str, value: float) -> None:
        """A client wrote a (writable) parameter."""
        ...

    def on_setpoint(
        self, vx_mps: float, vy_mps: float, yawrate_dps: float, z_m: float, t_s: float
    ) -> None:
        """A hover setpoint: body-frame velocities (m/s, x forward, y left), yaw rate
        (deg/s, positive counter-clockwise seen from above), height (m)."""
        ...

    def on_watchdog(self, state: WatchdogState, t_s: float) -> None:
        """The commander watchdog fired (no setpoint for 0.5 s, then 2 s)."""
        ...

    def on_stop(self, t_s: float) -> None:
        """Motors off now: stop setpoint, zero-thrust setpoint or emergency stop."""
        ...

    def step(self, t_s: float) -> None:
        """Advance to time ``t_s``; called every server tick, before log sampling."""
        ...


# --- One drone ------------------------------------------------------------------------------


class CommanderState(StrEnum):
    """What the commander is doing with the last setpoint."""

    ACTIVE = "active"
    """Setpoints are arriving."""
    HOVER = "hover"
    """No setpoint for 0.5 s: levelled out, holding height."""
    MOTORS_OFF = "motors_off"
    """Before the first setpoint, after a stop or 2 s without a setpoint."""


@dataclass
class LinkCounters:
    """Datagram counts of one :class:`SoftCrazyflie`; ``received`` is the sum of
    ``handled``, ``malformed`` and ``unhandled``."""

    received: int = 0
    handled: int = 0
    """Valid CRTP that was acted on (answered or applied)."""
    malformed: int = 0
    """Not CRTP (empty, oversize) or a payload of the wrong size or content."""
    unhandled: int = 0
    """Well-formed, but a port, channel or command not served, or a write to a
    read-only parameter, or a setpoint while locked."""
    sent: int = 0
    """Datagrams produced (replies and log data)."""

    @property
    def ignored(self) -> int:
        """Datagrams dropped without effect."""
        return self.malformed + self.unhandled


class Reply(NamedTuple):
    """Outcome of :meth:`SoftCrazyflie.handle`."""

    accepted: bool
    """The datagram was valid CRTP that the drone acted on."""
    datagrams: tuple[bytes, ...]
    """Datagrams to send back to the sender."""


class _Unhandled(Exception):
    """Raised inside a handler for a well-formed packet that is not served."""


@dataclass
class _LogVariable:
    entry: TocEntry
    fetch: ValueType


@dataclass
class _LogBlock:
    block_id: int
    variables: list[_LogVariable]
    period_ms: int | None = None
    """None while stopped. Scheduling is in whole milliseconds, like the firmware's."""
    next_due_ms: int = 0

    @property
    def size_bytes(self) -> int:
        return sum(v.fetch.size for v in self.variables)


@dataclass
class _Commander:
    state: CommanderState = CommanderState.MOTORS_OFF
    setpoint_time_s: float = 0.0
    locked: bool = False
    """After an emergency stop: setpoints are ignored."""


_Handler = Callable[[bytes, float], list[bytes]]


class SoftCrazyflie:
    """The CRTP services of one Crazyflie, on top of a :class:`Backend`.

    Transport-free: :meth:`handle` takes one datagram and returns the replies,
    :meth:`tick` returns the log data due. Not thread-safe: call both from one thread.
    """

    def __init__(self, backend: Backend, *, clock: Callable[[], float] | None = None) -> None:
        """``clock`` returns the drone's time in seconds (default: since this call).

        Raises :class:`ValueError` if the backend's tables cannot be represented.
        """
        if clock is None:
            boot = time.monotonic()

            def clock() -> float:
                return time.monotonic() - boot

        self._clock = clock
        self._backend = backend
        self.log_toc: Toc = build_log_toc(backend.log_variables())
        self.param_toc: Toc = build_param_toc(backend.params())
        self.counters = LinkCounters()
        self._log_blocks: dict[int, _LogBlock] = {}
        self._commander = _Commander()
        self._handlers: Mapping[tuple[int, int], _Handler] = {
            (Port.LINK, LINK_ECHO_CHANNEL): self._on_echo,
            (Port.LINK, LINK_SOURCE_CHANNEL): self._on_link_source,
            (Port.LINK, LINK_SINK_CHANNEL): self._on_sink,
            (Port.LINK, LINK_NULL_CHANNEL): self._on_null,
            (Port.PLATFORM, PLATFORM_VERSION_CHANNEL): self._on_version,
            (Port.LOG, LOG_TOC_CHANNEL): self._on_log_toc,
            (Port.LOG, LOG_CONTROL_CHANNEL): self._on_log_control,
            (Port.MEM, MEM_INFO_CHANNEL): self._on_mem_info,
            (Port.PARAM, PARAM_TOC_CHANNEL): self._on_param_toc,
            (Port.PARAM, PARAM_READ_CHANNEL): self._on_param_read,
            (Port.PARAM, PARAM_WRITE_CHANNEL): self._on_param_write,
            (Port.COMMANDER_GENERIC, COMMANDER_SETPOINT_CHANNEL): self._on_setpoint,
            (Port.COMMANDER_GENERIC, COMMANDER_META_CHANNEL): self._on_meta,
            (Port.COMMANDER, COMMANDER_SETPOINT_CHANNEL): self._on_rpyt,
            (Port.SUPERVISOR, SUPERVISOR_COMMAND_CHANNEL): self._on_supervisor,
        }

    @property
    def backend(self) -> Backend:
        return self._backend

    @property
    def commander_state(self) -> CommanderState:
        return self._commander.state

    @property
    def locked(self) -> bool:
        """True after an emergency stop: setpoints are ignored from then on."""
        return self._commander.locked

    @property
    def log_block_ids(self) -> tuple[int, ...]:
        """Ids of the log blocks that exist, started or not."""
        return tuple(self._log_blocks)

    def handle(self, datagram: bytes) -> Reply:
        """Process one datagram from a client. Never raises because of the datagram's
        content; exceptions from the backend propagate."""
        self.counters.received += 1
        try:
            packet = decode_packet(datagram)
            handler = self._handlers.get((packet.port, packet.channel))
            if handler is None:
                raise _Unhandled(f"port {packet.port} channel {packet.channel} not served")
            replies = handler(packet.payload, self._clock())
        except CRTPError as err:
            self.counters.malformed += 1
            logger.debug("malformed datagram %r: %s", bytes(datagram[:8]), err)
            return Reply(False, ())
        except _Unhandled as err:
            self.counters.unhandled += 1
            logger.debug("unhandled datagram %r: %s", bytes(datagram[:8]), err)
            return Reply(False, ())
        self.counters.handled += 1
        self.counters.sent += len(replies)
        return Reply(True, tuple(replies))

    def tick(self) -> list[bytes]:
        """Run the commander watchdog, advance the backend and return the log data due."""
        now = self._clock()
        self._run_watchdog(now)
        self._backend.step(now)
        now_ms = _to_ms(now)
        out: list[bytes] = []
        for block in self._log_blocks.values():
            if block.period_ms is None or now_ms < block.next_due_ms:
                continue
            out.append(self._sample(block, now))
            block.next_due_ms += block.period_ms
            if block.next_due_ms <= now_ms:  # fell behind: skip the missed samples
                block.next_due_ms = now_ms + block.period_ms
        self.counters.sent += len(out)
        return out

    # --- Link and platform ------------------------------------------------------------------

    def _on_echo(self, payload: bytes, now: float) -> list[bytes]:
        return [encode_packet(Port.LINK, LINK_ECHO_CHANNEL, payload)]

    def _on_link_source(self, payload: bytes, now: float) -> list[bytes]:
        name = LINK_SOURCE_NAME.ljust(MAX_PAYLOAD_BYTES, b"\0")
        return [encode_packet(Port.LINK, LINK_SOURCE_CHANNEL, name)]

    def _on_sink(self, payload: bytes, now: float) -> list[bytes]:
        return []

    def _on_null(self, payload: bytes, now: float) -> list[bytes]:
        return [encode_packet(Port.LINK, LINK_NULL_CHANNEL)]

    def _on_version(self, payload: bytes, now: float) -> list[bytes]:
        if payload[:1] != bytes((VERSION_GET_PROTOCOL,)):
            raise _Unhandled(f"platform version command {payload[:1]!r}")
        body = struct.pack(PROTOCOL_VERSION_FORMAT, VERSION_GET_PROTOCOL, PROTOCOL_VERSION)
        return [encode_packet(Port.PLATFORM, PLATFORM_VERSION_CHANNEL, body)]

    def _on_mem_info(self, payload: bytes, now: float) -> list[bytes]:
        if payload[:1] != bytes((MEM_CMD_INFO_NBR,)):
            raise _Unhandled(f"memory info command {payload[:1]!r}")
        return [encode_packet(Port.MEM, MEM_INFO_CHANNEL, bytes((MEM_CMD_INFO_NBR, MEMORY_COUNT)))]

    # --- TOCs -------------------------------------------------------------------------------

    def _on_log_toc(self, payload: bytes, now: float) -> list[bytes]:
        return [encode_packet(Port.LOG, LOG_TOC_CHANNEL, _toc_reply(self.log_toc, payload))]

    def _on_param_toc(self, payload: bytes, now: float) -> list[bytes]:
        return [encode_packet(Port.PARAM, PARAM_TOC_CHANNEL, _toc_reply(self.param_toc, payload))]

    # --- Log blocks -------------------------------------------------------------------------

    def _on_log_control(self, payload: bytes, now: float) -> list[bytes]:
        if not payload:
            raise CRTPError("empty log control packet")
        command = payload[0]
        if command == LOG_CMD_RESET:
            self._log_blocks.clear()
            # The firmware answers every control command with 'cmd, data[1], error'.
            return [_log_control_reply(command, payload[1] if len(payload) > 1 else 0, ERR_OK)]
        if len(payload) < 2:
            raise CRTPError(f"log control command {command} without a block id")
        block_id = payload[1]
        extra: list[bytes] = []
        if command == LOG_CMD_CREATE_V2:
            error = self._create_block(block_id, decode_log_settings(payload[2:]))
        elif command == LOG_CMD_APPEND_V2:
            error = self._append_block(block_id, decode_log_settings(payload[2:]))
        elif command == LOG_CMD_DELETE:
            error = ERR_OK if self._log_blocks.pop(block_id, None) else ENOENT
        elif command == LOG_CMD_START:
            if len(payload) < 3:
                raise CRTPError("log start command without a period")
            error, extra = self._start_block(block_id, payload[2], now)
        elif command == LOG_CMD_STOP:
            error = self._stop_block(block_id)
        else:  # includes the v1 create/append commands, which cflib uses below protocol 4
            error = ENOEXEC
        return [_log_control_reply(command, block_id, error), *extra]

    def _create_block(self, block_id: int, settings: list[LogSetting]) -> int:
        """Create a block atomically: on an error nothing is created.

        (The firmware keeps a block whose variables failed to append; a retry then
        reports EEXIST, which cflib takes for success.)
        """
        if block_id in self._log_blocks:
            return EEXIST
        if len(self._log_blocks) >= LOG_MAX_BLOCKS:
            return ENOMEM
        error, variables = self._resolve(settings, used_bytes=0)
        if error == ERR_OK:
            self._log_blocks[block_id] = _LogBlock(block_id, variables)
        return error

    def _append_block(self, block_id: int, settings: list[LogSetting]) -> int:
        """Append variables to a block atomically."""
        block = self._log_blocks.get(block_id)
        if block is None:
            return ENOENT
        error, variables = self._resolve(settings, used_bytes=block.size_bytes)
        if error == ERR_OK:
            block.variables.extend(variables)
        return error

    def _resolve(
        self, settings: list[LogSetting], used_bytes: int
    ) -> tuple[int, list[_LogVariable]]:
        """Check settings in the firmware's order (size, variable count, variable id)."""
        ops_in_use = sum(len(b.variables) for b in self._log_blocks.values())
        variables: list[_LogVariable] = []
        for setting in settings:
            fetch = LOG_TYPES_BY_CODE.get(setting.fetch_code)
            if fetch is None:
                return ENOENT, []
            if used_bytes + fetch.size > LOG_MAX_BLOCK_BYTES:
                return E2BIG, []
            if ops_in_use + len(variables) >= LOG_MAX_OPS:
                return ENOMEM, []
            entry = self.log_toc.entry(setting.toc_id)  # raw-memory variables are not served
            if entry is None:
                return ENOENT, []
            variables.append(_LogVariable(entry, fetch))
            used_bytes += fetch.size
        return ERR_OK, variables

    def _start_block(self, block_id: int, period: int, now: float) -> tuple[int, list[bytes]]:
        block = self._log_blocks.get(block_id)
        if block is None:
            return ENOENT, []
        if period == LOG_ONE_SHOT_PERIOD:
            return ERR_OK, [self._sample(block, now)]
        block.period_ms = period * LOG_PERIOD_UNIT_MS
        block.next_due_ms = _to_ms(now) + block.period_ms
        return ERR_OK, []

    def _stop_block(self, block_id: int) -> int:
        block = self._log_blocks.get(block_id)
        if block is None:
            return ENOENT
        block.period_ms = None
        return ERR_OK

    def _sample(self, block: _LogBlock, now: float) -> bytes:
        values = b"".join(
            encode_log_value(
                self._backend.read_log(v.entry.group, v.entry.name), v.entry.vtype, v.fetch
            )
            for v in block.variables
        )
        return encode_packet(
            Port.LOG, LOG_DATA_CHANNEL, encode_log_data(block.block_id, _to_ms(now), values)
        )

    # --- Params -----------------------------------------------------------------------------

    def _param_entry(self, payload: bytes) -> TocEntry | None:
        """The parameter a read or write names by its leading u16 id."""
        if len(payload) < TOC_ID_BYTES:
            raise CRTPError("param packet without an id")
        (ident,) = unpack_exact(TOC_ID_FORMAT, payload[:TOC_ID_BYTES])
        return self.param_toc.entry(ident)

    def _on_param_read(self, payload: bytes, now: float) -> list[bytes]:
        entry = self._param_entry(payload)
        head = payload[:TOC_ID_BYTES]
        if entry is None:
            body = head + bytes((ENOENT,))
        else:
            value = self._backend.get_param(entry.group, entry.name)
            body = head + bytes((PARAM_READ_OK,)) + pack_param_value(entry.vtype, value)
        return [encode_packet(Port.PARAM, PARAM_READ_CHANNEL, body)]

    def _on_param_write(self, payload: bytes, now: float) -> list[bytes]:
        entry = self._param_entry(payload)
        if entry is None:
            body = payload[:TOC_ID_BYTES] + bytes((ENOENT,))
            return [encode_packet(Port.PARAM, PARAM_WRITE_CHANNEL, body)]
        value = unpack_param_value(entry.vtype, payload[TOC_ID_BYTES:])
        if entry.read_only:  # the firmware does not answer
            raise _Unhandled(f"write to read-only parameter {entry.complete_name}")
        self._backend.set_param(entry.group, entry.name, value)
        return [encode_packet(Port.PARAM, PARAM_WRITE_CHANNEL, payload)]

    # --- Commander --------------------------------------------------------------------------

    def _require_unlocked(self) -> None:
        if self._commander.locked:
            raise _Unhandled("setpoint after an emergency stop")

    def _motors_off(self, now: float) -> None:
        self._commander.state = CommanderState.MOTORS_OFF
        self._commander.setpoint_time_s = now
        self._backend.on_stop(now)

    def _on_setpoint(self, payload: bytes, now: float) -> list[bytes]:
        if not payload:
            raise CRTPError("setpoint without a type")
        kind, body = payload[0], payload[1:]
        if kind == SETPOINT_TYPE_HOVER:
            hover = decode_hover_setpoint(body)
            self._require_unlocked()
            self._commander.state = CommanderState.ACTIVE
            self._commander.setpoint_time_s = now
            self._backend.on_setpoint(hover.vx_mps, hover.vy_mps, hover.yawrate_dps, hover.z_m, now)
        elif kind == SETPOINT_TYPE_STOP:
            self._require_unlocked()
            self._motors_off(now)
        else:
            raise _Unhandled(f"setpoint type {kind}")
        return []

    def _on_rpyt(self, payload: bytes, now: float) -> list[bytes]:
        if decode_rpyt_thrust(payload) != RPYT_MOTORS_OFF_THRUST:
            raise _Unhandled("roll/pitch/yaw-rate/thrust setpoints are not simulated")
        self._require_unlocked()
        self._motors_off(now)
        return []

    def _on_meta(self, payload: bytes, now: float) -> list[bytes]:
        if payload[:1] != bytes((META_NOTIFY_SETPOINT_STOP,)):
            raise _Unhandled(f"meta command {payload[:1]!r}")
        remain_s = min(decode_notify_stop_ms(payload[1:]) / MS_PER_S, WATCHDOG_MOTORS_OFF_S)
        # Firmware commanderNotifySetpointsStop: age the last setpoint so that the motors
        # stop 'remain' from now; the watchdog does the rest.
        self._commander.setpoint_time_s = now - (WATCHDOG_MOTORS_OFF_S - remain_s)
        return []

    def _on_supervisor(self, payload: bytes, now: float) -> list[bytes]:
        if payload[:1] != bytes((SUPERVISOR_CMD_EMERGENCY_STOP,)):
            raise _Unhandled(f"supervisor command {payload[:1]!r}")
        self._motors_off(now)
        self._commander.locked = True
        return []

    def _run_watchdog(self, now: float) -> None:
        commander = self._commander
        if commander.state is CommanderState.MOTORS_OFF:
            return
        age = now - commander.setpoint_time_s
        if age > WATCHDOG_MOTORS_OFF_S:
            commander.state = CommanderState.MOTORS_OFF
            self._backend.on_watchdog("motors_off", now)
        elif age > WATCHDOG_HOVER_S and commander.state is CommanderState.ACTIVE:
            commander.state = CommanderState.HOVER
            self._backend.on_watchdog("hover", now)


def _to_ms(t_s: float) -> int:
    """Whole milliseconds of a time in seconds."""
    return round(t_s * MS_PER_S)


def _toc_reply(toc: Toc, payload: bytes) -> bytes:
    if payload[:1] == bytes((CMD_TOC_INFO_V2,)):
        return toc.info_payload()
    if payload[:1] == bytes((CMD_TOC_ITEM_V2,)):
        (ident,) = unpack_exact(TOC_ID_FORMAT, payload[1:])
        return toc.item_payload(ident)
    raise _Unhandled(f"TOC command {payload[:1]!r}")


def _log_control_reply(command: int, block_id: int, error: int) -> bytes:
    return encode_packet(Port.LOG, LOG_CONTROL_CHANNEL, bytes((command, block_id, error)))


# --- UDP server -----------------------------------------------------------------------------

LOOPBACK_HOST = "127.0.0.1"
DEFAULT_BASE_PORT = 19850
"""First port cflib's UDP scan probes (it probes ten)."""
MAX_PORT = 0xFFFF
DEFAULT_TICK_HZ = 100.0
"""Tick rate: the log period unit is 10 ms."""
RECV_BUFFER_BYTES = 0xFFFF
"""Receive buffer: a whole UDP datagram, so an oversize one is seen as oversize rather
than truncated into something valid."""
MAX_DATAGRAMS_PER_WAKEUP = 64
"""Datagrams read from one socket before the loop looks at the tick again."""
STOP_TIMEOUT_S = 5.0
"""How long :meth:`SoftCrazyflieServer.stop` waits for the server thread, s."""

Address = tuple[str, int]


class SoftCrazyflieServer:
    """N software Crazyflies on UDP ports ``base_port``, ``base_port + 1``, ...

    One IPv4 socket per drone, bound to ``host`` (loopback unless told otherwise).
    Replies leave from the socket the request came to (cflib's client socket is
    connected) towards the sender; log data goes to the last sender whose datagram was
    accepted. One thread services all sockets with a selector and, every
    ``1 / tick_hz`` seconds, calls ``tick_callback(t_s)`` and then each drone's
    :meth:`SoftCrazyflie.tick`.

    Use as a context manager, or :meth:`start` then :meth:`stop`. A server runs once.
    """

    def __init__(
        self,
        backends: Sequence[Backend],
        *,
        base_port: int = DEFAULT_BASE_PORT,
        host: str = LOOPBACK_HOST,
        tick_hz: float = DEFAULT_TICK_HZ,
        tick_callback: Callable[[float], None] | None = None,
    ) -> None:
        """``tick_callback(t_s)`` runs in the server thread before the drones tick, with
        ``t_s`` the server time (:meth:`time_s`), e.g. to advance a shared world."""
        if not backends:
            raise ValueError("at least one backend is needed")
        if not 0 < base_port <= MAX_PORT - len(backends) + 1:
            raise ValueError(f"ports {base_port}..{base_port + len(backends) - 1} out of range")
        if not (math.isfinite(tick_hz) and tick_hz > 0):
            raise ValueError(f"tick rate {tick_hz} Hz must be positive")
        self._epoch = time.monotonic()
        self._host = host
        self._ports = tuple(range(base_port, base_port + len(backends)))
        self._tick_period_s = 1.0 / tick_hz
        self._tick_callback = tick_callback
        self._drones = tuple(SoftCrazyflie(b, clock=self.time_s) for b in backends)
        self._peers: list[Address | None] = [None] * len(backends)
        self._sockets: list[socket.socket] = []
        self._selector: selectors.BaseSelector | None = None
        self._wake_reader: socket.socket | None = None
        self._wake_writer: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._stopping = threading.Event()
        self._error: BaseException | None = None
        self._send_errors = 0
        self._powered_off: set[int] = set()

    # --- Introspection ----------------------------------------------------------------------

    @property
    def drones(self) -> tuple[SoftCrazyflie, ...]:
        return self._drones

    @property
    def ports(self) -> tuple[int, ...]:
        return self._ports

    @property
    def uris(self) -> tuple[str, ...]:
        """cflib URIs of the drones, ``udp://host:port``."""
        return tuple(f"udp://{self._host}:{port}" for port in self._ports)

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    @property
    def error(self) -> BaseException | None:
        """The exception that stopped the server thread, if any."""
        return self._error

    @property
    def send_errors(self) -> int:
        """Datagrams the OS refused to send (dropped)."""
        return self._send_errors

    def time_s(self) -> float:
        """Server time: seconds since the server was created (monotonic)."""
        return time.monotonic() - self._epoch

    def power_off(self, index: int) -> None:
        """Drone ``index`` goes silent for good, as if its battery were pulled: its
        datagrams are read and dropped, it sends nothing and its tick stops (no
        watchdog, no backend steps). Callable from any thread."""
        if not 0 <= index < len(self._drones):
            raise ValueError(f"no drone {index}: the server has {len(self._drones)}")
        self._powered_off.add(index)

    # --- Life cycle -------------------------------------------------------------------------

    def start(self) -> None:
        """Bind the sockets and start the server thread.

        Raises :class:`OSError` if a port cannot be bound (nothing stays open then) and
        :class:`RuntimeError` if the server was started before.
        """
        if self._thread is not None:
            raise RuntimeError("a SoftCrazyflieServer can be started once")
        selector = selectors.DefaultSelector()
        wake_reader, wake_writer = socket.socketpair()
        opened = [wake_reader, wake_writer]
        try:
            for index, port in enumerate(self._ports):
                sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                opened.append(sock)
                sock.bind((self._host, port))
                sock.setblocking(False)
                selector.register(sock, selectors.EVENT_READ, index)
            wake_reader.setblocking(False)
            selector.register(wake_reader, selectors.EVENT_READ, None)
        except BaseException:
            for sock in opened:
                sock.close()
            selector.close()
            raise
        self._selector = selector
        self._wake_reader, self._wake_writer = wake_reader, wake_writer
        self._sockets = opened[2:]
        self._thread = threading.Thread(
            target=self._run, name=f"SoftCrazyflieServer:{self._ports[0]}", daemon=True
        )
        self._thread.start()
        logger.info("serving %d software Crazyflies on %s", len(self._drones), self.uris)

    def stop(self) -> None:
        """Stop the thread and close every socket. Idempotent.

        Raises :class:`RuntimeError` (from the original exception) if a backend or the
        tick callback made the server thread fail.
        """
        thread = self._thread
        if thread is None or self._stopping.is_set():
            return
        self._stopping.set()
        assert self._wake_writer is not None
        self._wake_writer.send(b"\0")
        thread.join(STOP_TIMEOUT_S)
        if thread.is_alive():
            raise RuntimeError(f"server thread did not stop within {STOP_TIMEOUT_S} s")
        for sock in (*self._sockets, self._wake_reader, self._wake_writer):
            if sock is not None:
                sock.close()
        if self._selector is not None:
            self._selector.close()
        if self._error is not None:
            raise RuntimeError("software Crazyflie server failed") from self._error

    def __enter__(self) -> SoftCrazyflieServer:
        self.start()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.stop()

    # --- Server thread ----------------------------------------------------------------------

    def _run(self) -> None:
        assert self._selector is not None
        next_tick = time.monotonic() + self._tick_period_s
        try:
            while not self._stopping.is_set():
                timeout = max(0.0, next_tick - time.monotonic())
                for key, _events in self._selector.select(timeout):
                    if key.data is not None:
                        self._service(key.data)
                now = time.monotonic()
                if now >= next_tick:
                    self._tick()
                    next_tick += self._tick_period_s
                    if next_tick <= now:  # fell behind: skip the missed ticks
                        next_tick = now + self._tick_period_s
        except Exception as err:  # surfaced by stop()
            logger.exception("software Crazyflie server stopped by an error")
            self._error = err

    def _service(self, index: int) -> None:
        sock, drone = self._sockets[index], self._drones[index]
        for _ in range(MAX_DATAGRAMS_PER_WAKEUP):
            try:
                datagram, sender = sock.recvfrom(RECV_BUFFER_BYTES)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as err:  # e.g. an ICMP error reported on some platforms
                logger.debug("receive error on port %d: %s", self._ports[index], err)
                return
            if index in self._powered_off:
                continue
            reply = drone.handle(datagram)
            if reply.accepted:
                self._peers[index] = sender
            for out in reply.datagrams:
                self._send(sock, out, sender)

    def _tick(self) -> None:
        if self._tick_callback is not None:
            self._tick_callback(self.time_s())
        for index, drone in enumerate(self._drones):
            if index in self._powered_off:
                continue
            datagrams = drone.tick()
            peer = self._peers[index]
            if peer is None:
                continue
            for out in datagrams:
                self._send(self._sockets[index], out, peer)

    def _send(self, sock: socket.socket, datagram: bytes, address: Address) -> None:
        try:
            sock.sendto(datagram, address)
        except OSError as err:
            self._send_errors += 1
            logger.debug("send to %s failed: %s", address, err)


# --- Reference backend ----------------------------------------------------------------------

STATE_GROUP = "stateEstimate"
RANGE_GROUP = "range"
RANGE_DIRECTIONS = ("front", "back", "left", "right", "up")
"""Multi-ranger deck directions."""

STATIC_LOG_VARIABLES: tuple[tuple[str, str, str], ...] = (
    (STATE_GROUP, "x", "float"),  # m, world frame
    (STATE_GROUP, "y", "float"),  # m
    (STATE_GROUP, "z", "float"),  # m
    (STATE_GROUP, "vx", "float"),  # m/s, world frame
    (STATE_GROUP, "vy", "float"),  # m/s
    (STATE_GROUP, "vz", "float"),  # m/s
    (STATE_GROUP, "yaw", "float"),  # deg, counter-clockwise from +x
    ("radio", "rssi", "uint8_t"),  # host link attenuation, dB (40 means -40 dBm)
    *((RANGE_GROUP, d, "uint16_t") for d in RANGE_DIRECTIONS),  # mm
    (RANGE_GROUP, "zrange", "uint16_t"),  # mm, flow deck's downward sensor
    ("pm", "vbat", "float"),  # V
)
"""The log variables of a Crazyflie 2.1 with Flow deck v2 and Multi-ranger deck that the
reference backend serves, with the firmware's names, types and units."""

STATIC_PARAMS: tuple[tuple[str, str, str, bool], ...] = (
    ("commander", "enHighLevel", "uint8_t", False),
    ("deck", "bcFlow2", "uint8_t", True),
    ("deck", "bcMultiranger", "uint8_t", True),
    ("posCtlPid", "xVelMax", "float", False),  # m/s
    ("posCtlPid", "yVelMax", "float", False),  # m/s
)
"""Parameters of the reference backend (firmware names and types)."""

STATIC_PARAM_DEFAULTS: Mapping[tuple[str, str], float] = {
    ("commander", "enHighLevel"): 0,
    ("deck", "bcFlow2"): 1,  # deck present
    ("deck", "bcMultiranger"): 1,
    ("posCtlPid", "xVelMax"): 1.0,
    ("posCtlPid", "yVelMax"): 1.0,
}

DEFAULT_RSSI_DB = 40.0
"""Host link attenuation the reference backend reports, dB."""
DEFAULT_RANGE_M = 4.0
"""Multi-ranger reading with nothing in view (the VL53L1x's reach), m."""
DEFAULT_VBAT_V = 4.0
"""Battery voltage the reference backend reports, V."""
MM_PER_M = 1000.0


@dataclass(frozen=True)
class PointMassState:
    """A snapshot of :class:`StaticBackend`'s drone."""

    x_m: float
    y_m: float
    z_m: float
    vx_mps: float
    """World-frame velocity, m/s."""
    vy_mps: float
    yaw_deg: float
    """Heading, deg, counter-clockwise from +x."""
    yawrate_dps: float
    motors_on: bool
    t_s: float
    """Time of the snapshot's integration, s."""


@dataclass
class _PointMass:
    x_m: float
    y_m: float
    yaw_deg: float
    z_m: float = 0.0
    body_vx_mps: float = 0.0
    body_vy_mps: float = 0.0
    yawrate_dps: float = 0.0
    motors_on: bool = False
    t_s: float = 0.0

    def world_velocity(self) -> tuple[float, float]:
        return _rotate(self.body_vx_mps, self.body_vy_mps, self.yaw_deg)


def _rotate(x: float, y: float, angle_deg: float) -> tuple[float, float]:
    c, s = math.cos(math.radians(angle_deg)), math.sin(math.radians(angle_deg))
    return c * x - s * y, s * x + c * y


class StaticBackend:
    """Reference :class:`Backend`: a 2-D point mass that flies hover setpoints exactly.

    The commanded body velocity and yaw rate apply at once (no dynamics) and the height
    jumps to the commanded one; ``'hover'`` zeroes the velocities and yaw rate and keeps
    the height; ``'motors_off'`` and stops land it (height 0, still). The radio and
    range readings are constants given at construction. Thread-safe: :meth:`state` may
    be called from any thread.
    """

    def __init__(
        self,
        *,
        x_m: float = 0.0,
        y_m: float = 0.0,
        yaw_deg: float = 0.0,
        rssi_db: float = DEFAULT_RSSI_DB,
        ranges_m: Mapping[str, float] | None = None,
        vbat_v: float = DEFAULT_VBAT_V,
    ) -> None:
        """``ranges_m`` maps Multi-ranger directions (:data:`RANGE_DIRECTIONS`) to
        readings in m; missing ones read :data:`DEFAULT_RANGE_M`."""
        ranges = dict.fromkeys(RANGE_DIRECTIONS, DEFAULT_RANGE_M)
        unknown = set(ranges_m or {}) - set(ranges)
        if unknown:
            raise ValueError(f"unknown range directions {sorted(unknown)}")
        ranges.update(ranges_m or {})
        self._lock = threading.Lock()
        self._mass = _PointMass(x_m, y_m, yaw_deg)
        self._params = dict(STATIC_PARAM_DEFAULTS)
        self._rssi_db = rssi_db
        self._ranges_m = ranges
        self._vbat_v = vbat_v

    def state(self) -> PointMassState:
        """A consistent snapshot of the drone."""
        with self._lock:
            m = self._mass
            vx, vy = m.world_velocity()
            return PointMassState(
                m.x_m, m.y_m, m.z_m, vx, vy, m.yaw_deg, m.yawrate_dps, m.motors_on, m.t_s
            )

    # --- Tables -----------------------------------------------------------------------------

    def log_variables(self) -> Sequence[tuple[str, str, str]]:
        return STATIC_LOG_VARIABLES

    def params(self) -> Sequence[tuple[str, str, str, bool]]:
        return STATIC_PARAMS

    def read_log(self, group: str, name: str) -> float:
        with self._lock:
            m = self._mass
            if group == STATE_GROUP:
                vx, vy = m.world_velocity()
                state = {"x": m.x_m, "y": m.y_m, "z": m.z_m, "vx": vx, "vy": vy, "vz": 0.0}
                return m.yaw_deg if name == "yaw" else state[name]
            if group == RANGE_GROUP:
                return (m.z_m if name == "zrange" else self._ranges_m[name]) * MM_PER_M
            if (group, name) == ("radio", "rssi"):
                return self._rssi_db
            if (group, name) == ("pm", "vbat"):
                return self._vbat_v
        raise KeyError(f"{group}.{name} is not a log variable")

    def get_param(self, group: str, name: str) -> float:
        with self._lock:
            return self._params[(group, name)]

    def set_param(self, group: str, name: str, value: float) -> None:
        with self._lock:
            if (group, name) not in self._params:
                raise KeyError(f"{group}.{name} is not a parameter")
            self._params[(group, name)] = value

    # --- Commands ---------------------------------------------------------------------------

    def on_setpoint(
        self, vx_mps: float, vy_mps: float, yawrate_dps: float, z_m: float, t_s: float
    ) -> None:
        with self._lock:
            self._advance(t_s)
            m = self._mass
            m.body_vx_mps, m.body_vy_mps, m.yawrate_dps = vx_mps, vy_mps, yawrate_dps
            m.z_m = z_m
            m.motors_on = True

    def on_watchdog(self, state: WatchdogState, t_s: float) -> None:
        with self._lock:
            self._advance(t_s)
            if state == "hover":
                self._hold()
            else:
                self._land()

    def on_stop(self, t_s: float) -> None:
        with self._lock:
            self._advance(t_s)
            self._land()

    def step(self, t_s: float) -> None:
        with self._lock:
            self._advance(t_s)

    # --- Integration (call with the lock held) ------------------------------------------------

    def _advance(self, t_s: float) -> None:
        """Integrate to ``t_s`` with the heading at the middle of the interval."""
        m = self._mass
        dt = t_s - m.t_s
        if dt <= 0.0:
            return
        mid_yaw = m.yaw_deg + 0.5 * m.yawrate_dps * dt
        vx, vy = _rotate(m.body_vx_mps, m.body_vy_mps, mid_yaw)
        m.x_m += vx * dt
        m.y_m += vy * dt
        m.yaw_deg = math.remainder(m.yaw_deg + m.yawrate_dps * dt, 360.0)
        m.t_s = t_s

    def _hold(self) -> None:
        m = self._mass
        m.body_vx_mps = m.body_vy_mps = m.yawrate_dps = 0.0

    def _land(self) -> None:
        self._hold()
        self._mass.z_m = 0.0
        self._mass.motors_on = False
