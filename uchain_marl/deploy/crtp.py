"""CRTP wire codec for the software Crazyflie.

One UDP datagram carries one CRTP packet, exactly as cflib's UDP driver
(``cflib/crtp/udpdriver.py``, cflib >= 0.1.32) sends and expects it::

    byte 0      header: port << 4 | 0x0C | channel
    bytes 1..   payload, 0 to 30 bytes

There is no checksum and no handshake. The two ``0x0C`` bits are the legacy
"link" bits: cflib always sets them, the firmware ignores them, so this codec
sets them on encode and ignores them on decode.

Besides the packet framing this module holds every payload layout the software
Crazyflie speaks: TOC (table of contents) v2 entries for the log and param
subsystems, log block settings and data, parameter values and commander
setpoints. Each layout was checked against cflib 0.1.34 (``crazyflie/toc.py``,
``log.py``, ``param.py``, ``commander.py``) and the Bitcraze firmware
(``log.c``, ``param_logic.c``, ``crtp_commander_generic.c``).

Every decoder raises :class:`CRTPError` (a :class:`ValueError`) on malformed
input and nothing else.
"""

from __future__ import annotations

import math
import struct
import zlib
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from enum import IntEnum

__all__ = [
    "MAX_PAYLOAD_BYTES",
    "MAX_DATAGRAM_BYTES",
    "LINK_BITS",
    "TOC_ID_FORMAT",
    "TOC_ID_BYTES",
    "CMD_TOC_ITEM_V2",
    "CMD_TOC_INFO_V2",
    "LOG_MAX_BLOCKS",
    "LOG_MAX_OPS",
    "LOG_MAX_BLOCK_BYTES",
    "CRTPError",
    "Port",
    "Packet",
    "encode_packet",
    "decode_packet",
    "ValueType",
    "LOG_TYPES",
    "LOG_TYPES_BY_CODE",
    "PARAM_TYPES",
    "TocEntry",
    "Toc",
    "build_log_toc",
    "build_param_toc",
    "LogSetting",
    "decode_log_settings",
    "encode_log_value",
    "encode_log_data",
    "pack_param_value",
    "unpack_param_value",
    "HoverSetpoint",
    "decode_hover_setpoint",
    "decode_rpyt_thrust",
    "decode_notify_stop_ms",
    "unpack_exact",
]

# --- Packet framing -------------------------------------------------------------------------

MAX_PAYLOAD_BYTES = 30
"""Largest CRTP payload (firmware ``CRTP_MAX_DATA_SIZE``), bytes."""

HEADER_BYTES = 1
"""Size of the CRTP header, bytes."""

MAX_DATAGRAM_BYTES = HEADER_BYTES + MAX_PAYLOAD_BYTES
"""Largest valid datagram, bytes."""

PORT_SHIFT = 4
PORT_MASK = 0x0F
CHANNEL_MASK = 0x03
LINK_BITS = 0x0C
"""The two legacy link bits cflib sets in every header (``3 << 2``)."""


class Port(IntEnum):
    """CRTP ports (cflib ``CRTPPort``)."""

    CONSOLE = 0x00
    PARAM = 0x02
    COMMANDER = 0x03
    MEM = 0x04
    LOG = 0x05
    LOCALIZATION = 0x06
    COMMANDER_GENERIC = 0x07
    SETPOINT_HL = 0x08
    SUPERVISOR = 0x09
    PLATFORM = 0x0D
    LINK = 0x0F


class CRTPError(ValueError):
    """A datagram or payload that is not valid CRTP.

    The only exception the decoders of this module raise.
    """


@dataclass(frozen=True)
class Packet:
    """One decoded CRTP packet."""

    port: int
    """CRTP port, 0-15 (see :class:`Port`)."""
    channel: int
    """Channel within the port, 0-3."""
    payload: bytes
    """0 to :data:`MAX_PAYLOAD_BYTES` bytes."""

    def encode(self) -> bytes:
        """Return the datagram for this packet."""
        return encode_packet(self.port, self.channel, self.payload)


def encode_packet(port: int, channel: int, payload: bytes = b"") -> bytes:
    """Return the datagram ``header + payload`` for one CRTP packet.

    Raises :class:`ValueError` for a port outside 0-15, a channel outside 0-3 or a
    payload longer than :data:`MAX_PAYLOAD_BYTES`: those are programming errors.
    """
    if not 0 <= port <= PORT_MASK:
        raise ValueError(f"CRTP port {port} outside 0-{PORT_MASK}")
    if not 0 <= channel <= CHANNEL_MASK:
        raise ValueError(f"CRTP channel {channel} outside 0-{CHANNEL_MASK}")
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise ValueError(f"CRTP payload of {len(payload)} bytes exceeds {MAX_PAYLOAD_BYTES}")
    header = port << PORT_SHIFT | LINK_BITS | channel
    return bytes((header,)) + bytes(payload)


def decode_packet(datagram: bytes) -> Packet:
    """Decode one datagram into a :class:`Packet`.

    Raises :class:`CRTPError` for an empty datagram (no header) or one longer than
    :data:`MAX_DATAGRAM_BYTES`. The link bits of the header are ignored.
    """
    if len(datagram) < HEADER_BYTES:
        raise CRTPError("empty datagram: no CRTP header")
    if len(datagram) > MAX_DATAGRAM_BYTES:
        raise CRTPError(
            f"datagram of {len(datagram)} bytes exceeds {MAX_DATAGRAM_BYTES} (header + payload)"
        )
    header = datagram[0]
    return Packet(
        port=header >> PORT_SHIFT & PORT_MASK,
        channel=header & CHANNEL_MASK,
        payload=bytes(datagram[HEADER_BYTES:]),
    )


def unpack_exact(fmt: str, data: bytes) -> tuple:
    """``struct.unpack`` that raises :class:`CRTPError` unless ``data`` has exactly the size."""
    size = struct.calcsize(fmt)
    if len(data) != size:
        raise CRTPError(f"expected {size} bytes for {fmt!r}, got {len(data)}")
    return struct.unpack(fmt, data)


# --- Value types ----------------------------------------------------------------------------


@dataclass(frozen=True)
class ValueType:
    """A C type as the log or param TOC announces it."""

    ctype: str
    """cflib's name for it: ``'uint8_t'``, ``'float'``, ``'FP16'``..."""
    code: int
    """The TOC type code (low nibble of the TOC type byte)."""
    fmt: str
    """Little-endian ``struct`` format."""

    @property
    def size(self) -> int:
        """Size on the wire, bytes."""
        return struct.calcsize(self.fmt)

    @property
    def is_float(self) -> bool:
        """True for the floating-point types (``FP16``, ``float``, ``double``)."""
        return self.fmt in ("<e", "<f", "<d")


def _types_by_ctype(*types: ValueType) -> Mapping[str, ValueType]:
    return {t.ctype: t for t in types}


LOG_TYPES: Mapping[str, ValueType] = _types_by_ctype(
    ValueType("uint8_t", 0x01, "<B"),
    ValueType("uint16_t", 0x02, "<H"),
    ValueType("uint32_t", 0x03, "<I"),
    ValueType("int8_t", 0x04, "<b"),
    ValueType("int16_t", 0x05, "<h"),
    ValueType("int32_t", 0x06, "<i"),
    ValueType("float", 0x07, "<f"),
    ValueType("FP16", 0x08, "<e"),
)
"""Log variable types by cflib name (cflib ``LogTocElement.types``)."""

LOG_TYPES_BY_CODE: Mapping[int, ValueType] = {t.code: t for t in LOG_TYPES.values()}

PARAM_TYPES: Mapping[str, ValueType] = _types_by_ctype(
    ValueType("int8_t", 0x00, "<b"),
    ValueType("int16_t", 0x01, "<h"),
    ValueType("int32_t", 0x02, "<i"),
    ValueType("int64_t", 0x03, "<q"),
    ValueType("FP16", 0x05, "<e"),
    ValueType("float", 0x06, "<f"),
    ValueType("double", 0x07, "<d"),
    ValueType("uint8_t", 0x08, "<B"),
    ValueType("uint16_t", 0x09, "<H"),
    ValueType("uint32_t", 0x0A, "<I"),
    ValueType("uint64_t", 0x0B, "<Q"),
)
"""Parameter types by cflib name (cflib ``ParamTocElement.types``)."""

PARAM_FLAG_READ_ONLY = 0x40
"""Param TOC type-byte flag: read-only (cflib ``metadata & 0x40``)."""
# 0x10 (extended type) is never set: cflib would then query extended types on the
# misc channel, which the software Crazyflie does not implement.

_SIGNED_INT_FORMATS = ("<b", "<h", "<i", "<q")
_C_INT = LOG_TYPES["int32_t"]
"""The firmware's ``int``, through which integer log values pass."""


def _to_int_range(value: float, vtype: ValueType) -> int:
    """Truncate ``value`` toward zero and saturate it to the range of integer ``vtype``.

    NaN becomes 0.
    """
    bits = vtype.size * 8
    signed = vtype.fmt in _SIGNED_INT_FORMATS
    low, high = (-(1 << (bits - 1)), (1 << (bits - 1)) - 1) if signed else (0, (1 << bits) - 1)
    if math.isnan(value):
        return 0
    if math.isinf(value):
        return high if value > 0 else low
    return min(max(math.trunc(value), low), high)


def _pack_float(value: float, vtype: ValueType) -> bytes:
    """Pack a float, saturating values too large for the format to +-inf.

    That is what the firmware's ``single2half`` does for FP16; for float32 it is the
    IEEE rounding of a double to single precision.
    """
    try:
        return struct.pack(vtype.fmt, value)
    except OverflowError:
        return struct.pack(vtype.fmt, math.copysign(math.inf, value))


# --- TOC ------------------------------------------------------------------------------------

TOC_ID_FORMAT = "<H"
"""TOC v2 ids (log variables, params) are u16."""
TOC_ID_BYTES = 2
CMD_TOC_ITEM_V2 = 2
"""TOC command: get one entry, v2 (``<u16 id>``)."""
CMD_TOC_INFO_V2 = 3
"""TOC command: get count and CRC, v2."""

TOC_ITEM_HEADER_BYTES = 4
"""``cmd, u16 id, type`` before the names in a TOC item reply."""
MAX_TOC_NAME_BYTES = MAX_PAYLOAD_BYTES - TOC_ITEM_HEADER_BYTES - 2
"""Room for ``group`` + ``name`` in one TOC item reply (two NUL terminators), bytes."""
MAX_TOC_ENTRIES = 0xFFFF
"""Ids 0..0xFFFE; 0xFFFF marks a raw-memory log variable."""

LOG_MAX_BLOCKS = 16
"""Firmware ``LOG_MAX_BLOCKS``: log blocks that can exist at once."""
LOG_MAX_OPS = 128
"""Firmware ``LOG_MAX_OPS``: variables over all log blocks."""
LOG_MAX_BLOCK_BYTES = 26
"""Firmware ``LOG_MAX_LEN`` (cflib ``LogConfig.MAX_LEN``): value bytes per block."""


@dataclass(frozen=True)
class TocEntry:
    """One variable of a log or param TOC."""

    ident: int
    """TOC id, the entry's index."""
    group: str
    name: str
    vtype: ValueType
    read_only: bool = False
    """Params only. Log TOC type bytes carry no flags: cflib looks the whole byte up
    in its type table."""

    @property
    def complete_name(self) -> str:
        """``group.name``, the name cflib uses."""
        return f"{self.group}.{self.name}"

    @property
    def type_byte(self) -> int:
        """The TOC type byte: type code plus flags."""
        return self.vtype.code | (PARAM_FLAG_READ_ONLY if self.read_only else 0)

    def serialise(self) -> bytes:
        """``type group\\0 name\\0``: the part of a TOC item reply after ``cmd, id``."""
        names = self.group.encode("ascii") + b"\0" + self.name.encode("ascii") + b"\0"
        return bytes((self.type_byte,)) + names


class Toc:
    """A log or param table of contents, with the v2 replies cflib asks for."""

    def __init__(self, port: Port, entries: Iterable[TocEntry], info_suffix: bytes = b"") -> None:
        self.port = port
        self.entries: tuple[TocEntry, ...] = tuple(entries)
        self._by_name = {(e.group, e.name): e for e in self.entries}
        self._info_suffix = info_suffix
        # The CRC only names cflib's TOC cache file ('%08X.json'); log and param TOCs
        # share one cache directory, so the port is part of what is hashed.
        content = bytes((port,)) + b"".join(e.serialise() for e in self.entries)
        self.crc = zlib.crc32(content)
        """CRC32 of the port and the serialised entries."""

    def __len__(self) -> int:
        return len(self.entries)

    def entry(self, ident: int) -> TocEntry | None:
        """The entry with TOC id ``ident``, or None."""
        return self.entries[ident] if 0 <= ident < len(self.entries) else None

    def find(self, group: str, name: str) -> TocEntry | None:
        """The entry named ``group.name``, or None."""
        return self._by_name.get((group, name))

    def info_payload(self) -> bytes:
        """Reply to TOC info v2: ``03 <u16 count> <u32 crc>`` plus any suffix."""
        return struct.pack("<BHI", CMD_TOC_INFO_V2, len(self.entries), self.crc) + (
            self._info_suffix
        )

    def item_payload(self, ident: int) -> bytes:
        """Reply to TOC item v2: ``02 <u16 id> type group\\0 name\\0``.

        Like the firmware, an id past the end is answered with the bare command byte.
        """
        entry = self.entry(ident)
        if entry is None:
            return bytes((CMD_TOC_ITEM_V2,))
        return struct.pack("<BH", CMD_TOC_ITEM_V2, ident) + entry.serialise()


def _validate_name(kind: str, text: str) -> None:
    if not text:
        raise ValueError(f"empty TOC {kind}")
    if not text.isascii() or not text.isprintable() or "." in text or "\0" in text:
        raise ValueError(f"TOC {kind} {text!r} must be printable ASCII without '.'")


def _build_toc(
    port: Port,
    items: Iterable[tuple[str, str, str, bool]],
    types: Mapping[str, ValueType],
    info_suffix: bytes = b"",
) -> Toc:
    entries: list[TocEntry] = []
    seen: set[tuple[str, str]] = set()
    for group, name, ctype, read_only in items:
        _validate_name("group", group)
        _validate_name("name", name)
        if len(group) + len(name) > MAX_TOC_NAME_BYTES:
            raise ValueError(
                f"{group}.{name}: group and name together exceed {MAX_TOC_NAME_BYTES} characters"
            )
        if ctype not in types:
            raise ValueError(f"{group}.{name}: type {ctype!r} not one of {sorted(types)}")
        if (group, name) in seen:
            raise ValueError(f"{group}.{name} listed twice")
        seen.add((group, name))
        entries.append(TocEntry(len(entries), group, name, types[ctype], read_only))
    if len(entries) > MAX_TOC_ENTRIES:
        raise ValueError(f"{len(entries)} TOC entries exceed {MAX_TOC_ENTRIES}")
    return Toc(port, entries, info_suffix)


def build_log_toc(variables: Iterable[tuple[str, str, str]]) -> Toc:
    """Build the log TOC from ``(group, name, ctype)`` triples, ids in the given order.

    ``ctype`` is a key of :data:`LOG_TYPES`. The TOC info reply carries the firmware's
    block and variable limits after the CRC, as the firmware's does. Raises
    :class:`ValueError` for names cflib cannot represent or types it does not know.
    """
    return _build_toc(
        Port.LOG,
        ((group, name, ctype, False) for group, name, ctype in variables),
        LOG_TYPES,
        info_suffix=bytes((LOG_MAX_BLOCKS, LOG_MAX_OPS)),
    )


def build_param_toc(params: Iterable[tuple[str, str, str, bool]]) -> Toc:
    """Build the param TOC from ``(group, name, ctype, read_only)``, ids in the given order.

    ``ctype`` is a key of :data:`PARAM_TYPES`. Raises :class:`ValueError` like
    :func:`build_log_toc`.
    """
    return _build_toc(Port.PARAM, params, PARAM_TYPES)


# --- Log blocks -----------------------------------------------------------------------------

LOG_SETTING_FORMAT = "<BH"
"""One v2 log block setting: ``type_byte, u16 toc_id``."""
LOG_MEMORY_VARIABLE_ID = 0xFFFF
"""TOC id that marks a raw-memory variable in a v2 setting."""
LOG_FETCH_TYPE_MASK = 0x0F
"""Low nibble of a setting's type byte: the type to send the value as."""
LOG_TIMESTAMP_BYTES = 3
"""Log data carries a 24-bit millisecond timestamp."""
LOG_TIMESTAMP_MASK = (1 << (8 * LOG_TIMESTAMP_BYTES)) - 1


@dataclass(frozen=True)
class LogSetting:
    """One variable requested in a log block create/append v2 command."""

    fetch_code: int
    """Type code to send the value as (the firmware ignores the stored-as nibble for
    TOC variables)."""
    toc_id: int
    """Log TOC id, or :data:`LOG_MEMORY_VARIABLE_ID` for a raw-memory variable."""


def decode_log_settings(body: bytes) -> list[LogSetting]:
    """Decode the settings after ``cmd, block_id`` of a create/append v2 command.

    A trailing partial setting is ignored, as the firmware does (it counts
    ``(size - 2) / 3`` settings): cflib 0.1.34 splits a block of ten or more variables
    into a create and an append and leaves the next variable's type byte at the end
    of the full create packet, then sends that variable again in the append.
    """
    size = struct.calcsize(LOG_SETTING_FORMAT)
    whole = len(body) - len(body) % size
    return [
        LogSetting(type_byte & LOG_FETCH_TYPE_MASK, toc_id)
        for type_byte, toc_id in struct.iter_unpack(LOG_SETTING_FORMAT, body[:whole])
    ]


def encode_log_value(value: float, stored: ValueType, fetch: ValueType) -> bytes:
    """Encode one log value the way the firmware's ``logRunBlock`` does.

    ``value`` is first held in the stored type (integers truncated toward zero and
    saturated, as a sensor register would hold them), then converted to the fetch
    type: a float fetch type takes the value (FP16 overflows to +-inf); an integer
    fetch type takes the low bytes of the value as a C ``int``.
    """
    held: float = value if stored.is_float else float(_to_int_range(value, stored))
    if fetch.is_float:
        return _pack_float(held, fetch)
    return struct.pack(_C_INT.fmt, _to_int_range(held, _C_INT))[: fetch.size]


def encode_log_data(block_id: int, timestamp_ms: int, values: bytes) -> bytes:
    """Payload of a log data packet (port 5 channel 2): ``id ts0 ts1 ts2 values``.

    ``timestamp_ms`` is milliseconds since boot; only its low 24 bits are sent.
    """
    if len(values) > LOG_MAX_BLOCK_BYTES:
        raise ValueError(f"{len(values)} log value bytes exceed {LOG_MAX_BLOCK_BYTES}")
    stamp = (timestamp_ms & LOG_TIMESTAMP_MASK).to_bytes(LOG_TIMESTAMP_BYTES, "little")
    return bytes((block_id,)) + stamp + values


# --- Params ---------------------------------------------------------------------------------


def pack_param_value(vtype: ValueType, value: float) -> bytes:
    """Pack a parameter value: floats saturate to +-inf, integers truncate toward zero
    and saturate to the type's range."""
    if vtype.is_float:
        return _pack_float(float(value), vtype)
    return struct.pack(vtype.fmt, _to_int_range(float(value), vtype))


def unpack_param_value(vtype: ValueType, raw: bytes) -> float:
    """Unpack a parameter value; raises :class:`CRTPError` unless ``raw`` has its size."""
    (value,) = unpack_exact(vtype.fmt, raw)
    return value


# --- Commander ------------------------------------------------------------------------------

HOVER_FORMAT = "<ffff"
"""Hover setpoint body after the type byte: vx, vy (m/s, body frame), yaw rate
(deg/s), zDistance (m)."""
RPYT_FORMAT = "<fffH"
"""Legacy commander (port 3): roll (deg), pitch (deg), yaw rate (deg/s), thrust (0-65535)."""
NOTIFY_STOP_FORMAT = "<I"
"""Notify-setpoint-stop body after the type byte: how long the last setpoint stays
valid, ms."""


@dataclass(frozen=True)
class HoverSetpoint:
    """A hover setpoint (generic commander type 10)."""

    vx_mps: float
    """Forward velocity in the body frame, m/s."""
    vy_mps: float
    """Leftward velocity in the body frame, m/s."""
    yawrate_dps: float
    """Yaw rate, deg/s, positive counter-clockwise seen from above."""
    z_m: float
    """Height above the ground, m."""


def decode_hover_setpoint(body: bytes) -> HoverSetpoint:
    """Decode a hover setpoint body; raises :class:`CRTPError` on a wrong size or a
    non-finite value (the firmware would fly it; a simulation should not)."""
    values = unpack_exact(HOVER_FORMAT, body)
    if not all(math.isfinite(v) for v in values):
        raise CRTPError(f"non-finite hover setpoint {values}")
    return HoverSetpoint(*values)


def decode_rpyt_thrust(payload: bytes) -> int:
    """Thrust (0-65535) of a legacy roll/pitch/yawrate/thrust setpoint; raises
    :class:`CRTPError` on a wrong size."""
    return unpack_exact(RPYT_FORMAT, payload)[-1]


def decode_notify_stop_ms(body: bytes) -> int:
    """Milliseconds the current setpoint stays valid, from a notify-setpoint-stop body."""
    return unpack_exact(NOTIFY_STOP_FORMAT, body)[0]
