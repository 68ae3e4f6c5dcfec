"""Software Crazyflie: CRTP codec, drone logic, and real cflib end to end on loopback.

Every server binds random free ports of 127.0.0.1, so the tests can run in parallel.
cflib is given no TOC cache directory except ``tmp_path``.
"""

from __future__ import annotations

import random
import socket
import struct
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from pathlib import Path

import cflib.crtp
import pytest
from cflib.crazyflie.log import LogConfig, LogTocElement
from cflib.crazyflie.param import ParamTocElement
from cflib.crazyflie.syncCrazyflie import SyncCrazyflie
from cflib.crtp.crtpstack import CRTPPacket
from hypothesis import given, settings
from hypothesis import strategies as st

from uchain_marl.deploy import crtp
from uchain_marl.deploy.cflink import LinkTimeoutError, close_link, connect_with_timeout, connected
from uchain_marl.deploy.softcf import (
    E2BIG,
    EEXIST,
    ENOENT,
    ENOMEM,
    PROTOCOL_VERSION,
    SETPOINT_TYPE_HOVER,
    STATIC_LOG_VARIABLES,
    STATIC_PARAM_DEFAULTS,
    STATIC_PARAMS,
    WATCHDOG_HOVER_S,
    WATCHDOG_MOTORS_OFF_S,
    Backend,
    CommanderState,
    SoftCrazyflie,
    SoftCrazyflieServer,
    StaticBackend,
)

from .loopback import serve_on_random_ports

CONNECT_TIMEOUT_S = 10.0
RAW_RECV_TIMEOUT_S = 1.0
POLL_S = 0.005
SETPOINT_PERIOD_S = 0.05
"""20 Hz, well inside the 500 ms watchdog."""
GARBAGE_BURST = 50
"""Datagrams sent between two echo round trips: a longer burst can overflow the
socket's receive buffer, and UDP drops silently."""
TIMING_SLACK_S = 0.15
"""Scheduling slack allowed on a loaded 2-core CI machine, s."""

HOVER_HEADER = crtp.encode_packet(crtp.Port.COMMANDER_GENERIC, 0)
ECHO_HEADER = crtp.encode_packet(crtp.Port.LINK, 0)


@pytest.fixture(scope="module", autouse=True)
def _cflib_drivers() -> None:
    cflib.crtp.init_drivers()


@contextmanager
def serve(backends: Sequence[Backend], **kwargs: object) -> Iterator[SoftCrazyflieServer]:
    """A started server on random free consecutive loopback ports."""
    with serve_on_random_ports(
        lambda port: SoftCrazyflieServer(backends, base_port=port, **kwargs)  # type: ignore[arg-type]
    ) as server:
        yield server


@contextmanager
def raw_client(port: int) -> Iterator[socket.socket]:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.settimeout(RAW_RECV_TIMEOUT_S)
    sock.connect(("127.0.0.1", port))
    try:
        yield sock
    finally:
        sock.close()


def echo_round_trip(sock: socket.socket, token: bytes) -> None:
    """Ping through the echo port and wait for the answer, skipping other replies."""
    sock.send(ECHO_HEADER + token)
    while sock.recv(2048) != ECHO_HEADER + token:
        pass


def wait_until(condition: Callable[[], bool], timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(POLL_S)
    return condition()


def hover(vx: float, vy: float, yawrate: float, z: float) -> bytes:
    return HOVER_HEADER + struct.pack("<Bffff", SETPOINT_TYPE_HOVER, vx, vy, yawrate, z)


def fly(scf: SyncCrazyflie, vx: float, vy: float, z: float, duration_s: float) -> None:
    end = time.monotonic() + duration_s
    while time.monotonic() < end:
        scf.cf.commander.send_hover_setpoint(vx, vy, 0.0, z)
        time.sleep(SETPOINT_PERIOD_S)


class FakeClock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def drone_with_clock() -> tuple[SoftCrazyflie, StaticBackend, FakeClock]:
    clock = FakeClock()
    backend = StaticBackend()
    return SoftCrazyflie(backend, clock=clock), backend, clock


def log_control(command: int, block_id: int, body: bytes = b"") -> bytes:
    return crtp.encode_packet(crtp.Port.LOG, 1, bytes((command, block_id)) + body)


def log_var(drone: SoftCrazyflie, complete_name: str, fetch: str = "") -> bytes:
    entry = drone.log_toc.find(*complete_name.split("."))
    assert entry is not None
    code = crtp.LOG_TYPES[fetch].code if fetch else entry.vtype.code
    return struct.pack("<BH", code, entry.ident)


def control_error(reply: tuple[bytes, ...]) -> int:
    assert reply, "no log control reply"
    return reply[0][3]


# --- Codec ----------------------------------------------------------------------------------


def test_header_matches_cflib_for_every_port_and_channel() -> None:
    for port in range(16):
        for channel in range(4):
            ours = crtp.encode_packet(port, channel, b"ab")
            theirs = CRTPPacket()
            theirs.set_header(port, channel)
            assert ours[0] == theirs.header
            assert crtp.decode_packet(ours) == crtp.Packet(port, channel, b"ab")


def test_decode_rejects_empty_and_oversize_datagrams() -> None:
    with pytest.raises(crtp.CRTPError):
        crtp.decode_packet(b"")
    with pytest.raises(crtp.CRTPError):
        crtp.decode_packet(bytes(crtp.MAX_DATAGRAM_BYTES + 1))
    assert len(crtp.decode_packet(bytes(crtp.MAX_DATAGRAM_BYTES)).payload) == 30


def test_toc_items_parse_in_cflib() -> None:
    log_toc = crtp.build_log_toc(STATIC_LOG_VARIABLES)
    for entry in log_toc.entries:
        element = LogTocElement(entry.ident, log_toc.item_payload(entry.ident)[3:])
        assert (element.group, element.name, element.ctype) == (
            entry.group,
            entry.name,
            entry.vtype.ctype,
        )
    param_toc = crtp.build_param_toc(STATIC_PARAMS)
    for entry in param_toc.entries:
        element = ParamTocElement(entry.ident, param_toc.item_payload(entry.ident)[3:])
        assert (element.group, element.name, element.ctype) == (
            entry.group,
            entry.name,
            entry.vtype.ctype,
        )
        assert element.get_readable_access() == ("RO" if entry.read_only else "RW")
        assert not element.is_extended()
    assert log_toc.item_payload(len(log_toc)) == bytes((crtp.CMD_TOC_ITEM_V2,))


def test_toc_crc_follows_content_and_port() -> None:
    base = [("g", "a", "float"), ("g", "b", "uint8_t")]
    crc = crtp.build_log_toc(base).crc
    assert crtp.build_log_toc(base).crc == crc
    assert crtp.build_log_toc(base[::-1]).crc != crc
    assert crtp.build_log_toc([*base, ("g", "c", "float")]).crc != crc
    same_names_as_params = [(g, n, t, False) for g, n, t in base]
    assert crtp.build_param_toc(same_names_as_params).crc != crc


@pytest.mark.parametrize(
    "items",
    [
        [("g", "x" * 24, "float")],  # group + name over 24 characters
        [("g.h", "x", "float")],
        [("", "x", "float")],
        [("g", "x", "double")],  # not a log type
        [("g", "x", "float"), ("g", "x", "uint8_t")],
    ],
)
def test_log_toc_builder_rejects_what_cflib_cannot_represent(
    items: list[tuple[str, str, str]],
) -> None:
    with pytest.raises(ValueError):
        crtp.build_log_toc(items)


def test_log_value_encoding_follows_the_firmware() -> None:
    t = crtp.LOG_TYPES
    assert crtp.encode_log_value(300.7, t["uint8_t"], t["uint8_t"]) == b"\xff"  # saturates
    assert crtp.encode_log_value(-1.7, t["float"], t["int16_t"]) == struct.pack("<h", -1)
    assert crtp.encode_log_value(258.0, t["float"], t["uint8_t"]) == b"\x02"  # low byte
    assert crtp.encode_log_value(float("nan"), t["uint16_t"], t["uint16_t"]) == b"\0\0"
    assert struct.unpack("<e", crtp.encode_log_value(1e6, t["float"], t["FP16"]))[0] == float("inf")
    assert struct.unpack("<f", crtp.encode_log_value(1e300, t["float"], t["float"]))[0] == float(
        "inf"
    )
    payload = crtp.encode_log_data(7, 0x1234567, b"\x01")
    assert payload == bytes((7, 0x67, 0x45, 0x23, 1))


def test_param_values_pack_saturate_and_reject_wrong_sizes() -> None:
    for ctype, vtype in crtp.PARAM_TYPES.items():
        value = 1.5 if vtype.is_float else 3
        packed = crtp.pack_param_value(vtype, value)
        assert crtp.unpack_param_value(vtype, packed) == value, ctype
        with pytest.raises(crtp.CRTPError):
            crtp.unpack_param_value(vtype, packed + b"\0")
    assert crtp.pack_param_value(crtp.PARAM_TYPES["int8_t"], -1000) == struct.pack("<b", -128)
    assert crtp.pack_param_value(crtp.PARAM_TYPES["uint16_t"], 1e9) == b"\xff\xff"


# --- Fuzz -----------------------------------------------------------------------------------


@given(st.binary(max_size=2 * crtp.MAX_DATAGRAM_BYTES))
@settings(max_examples=500)
def test_parser_raises_only_crtp_error(datagram: bytes) -> None:
    try:
        packet = crtp.decode_packet(datagram)
    except crtp.CRTPError:
        assert not datagram or len(datagram) > crtp.MAX_DATAGRAM_BYTES
        return
    assert packet.encode()[1:] == datagram[1:]
    assert packet.encode()[0] == datagram[0] | crtp.LINK_BITS


@given(st.binary(max_size=2 * crtp.MAX_DATAGRAM_BYTES))
@settings(max_examples=500)
def test_handle_never_raises_on_random_bytes(datagram: bytes) -> None:
    drone, _, _ = drone_with_clock()
    reply = drone.handle(datagram)
    counters = drone.counters
    assert counters.received == counters.handled + counters.malformed + counters.unhandled == 1
    assert all(1 <= len(d) <= crtp.MAX_DATAGRAM_BYTES for d in reply.datagrams)


SERVED_PORTS = st.sampled_from([int(p) for p in crtp.Port])
PACKETS = st.tuples(
    SERVED_PORTS,
    st.integers(0, 3),
    st.one_of(
        st.binary(max_size=crtp.MAX_PAYLOAD_BYTES),
        # command bytes the handlers branch on, followed by anything
        st.builds(
            lambda head, rest: bytes(head) + rest,
            st.lists(st.integers(0, 12), min_size=1, max_size=3),
            st.binary(max_size=crtp.MAX_PAYLOAD_BYTES - 3),
        ),
    ),
    st.floats(0.0, 3.0),
)


@given(st.lists(PACKETS, max_size=30))
@settings(max_examples=300, deadline=None)
def test_handle_and_tick_never_raise_on_packet_sequences(
    packets: list[tuple[int, int, bytes, float]],
) -> None:
    drone, _, clock = drone_with_clock()
    for port, channel, payload, dt in packets:
        reply = drone.handle(crtp.encode_packet(port, channel, payload))
        clock.t += dt
        produced = [*reply.datagrams, *drone.tick()]
        assert all(1 <= len(d) <= crtp.MAX_DATAGRAM_BYTES for d in produced)
    counters = drone.counters
    assert counters.received == counters.handled + counters.malformed + counters.unhandled


# --- One drone, deterministic clock ---------------------------------------------------------


def test_watchdog_levels_out_after_500ms_and_stops_motors_after_2s() -> None:
    drone, backend, clock = drone_with_clock()
    assert drone.commander_state is CommanderState.MOTORS_OFF
    assert drone.handle(hover(0.5, 0.0, 0.0, 0.4)).accepted
    clock.t = WATCHDOG_HOVER_S - 0.01
    drone.tick()
    assert drone.commander_state is CommanderState.ACTIVE
    assert backend.state().vx_mps == 0.5
    clock.t = WATCHDOG_HOVER_S + 0.01
    drone.tick()
    state = backend.state()
    assert drone.commander_state is CommanderState.HOVER
    assert (state.vx_mps, state.vy_mps, state.motors_on) == (0.0, 0.0, True)
    assert state.z_m == pytest.approx(0.4)  # float32 on the wire
    assert state.x_m == pytest.approx(0.5 * (WATCHDOG_HOVER_S + 0.01), abs=1e-6)
    clock.t = WATCHDOG_MOTORS_OFF_S + 0.01
    drone.tick()
    state = backend.state()
    assert drone.commander_state is CommanderState.MOTORS_OFF
    assert (state.z_m, state.motors_on) == (0.0, False)
    assert drone.handle(hover(0.0, 0.0, 0.0, 0.3)).accepted  # a new setpoint takes off again
    assert backend.state().motors_on


def test_notify_setpoint_stop_keeps_the_setpoint_valid_for_the_given_time() -> None:
    drone, backend, clock = drone_with_clock()
    drone.handle(hover(0.0, 0.0, 0.0, 0.4))
    notify = crtp.encode_packet(crtp.Port.COMMANDER_GENERIC, 1, struct.pack("<BI", 0, 100))
    assert drone.handle(notify).accepted
    clock.t = 0.05
    drone.tick()
    assert drone.commander_state is CommanderState.HOVER
    clock.t = 0.11
    drone.tick()
    assert drone.commander_state is CommanderState.MOTORS_OFF
    assert not backend.state().motors_on


def test_stop_zero_thrust_and_emergency_stop() -> None:
    drone, backend, _ = drone_with_clock()
    stops = [
        crtp.encode_packet(crtp.Port.COMMANDER_GENERIC, 0, b"\0"),
        crtp.encode_packet(crtp.Port.COMMANDER, 0, struct.pack("<fffH", 0, 0, 0, 0)),
    ]
    for stop in stops:
        drone.handle(hover(0.0, 0.0, 0.0, 0.4))
        assert drone.handle(stop).accepted
        assert not backend.state().motors_on
    drone.handle(hover(0.0, 0.0, 0.0, 0.4))
    assert drone.handle(crtp.encode_packet(crtp.Port.SUPERVISOR, 1, b"\x03")).accepted
    assert drone.locked and not backend.state().motors_on
    assert not drone.handle(hover(0.0, 0.0, 0.0, 0.4)).accepted
    assert not backend.state().motors_on


def test_hover_setpoints_integrate_in_the_body_frame() -> None:
    drone, backend, clock = drone_with_clock()
    drone.handle(hover(0.0, 0.0, 90.0, 0.3))  # turn left to face +y
    clock.t = 1.0
    drone.handle(hover(1.0, 0.0, 0.0, 0.3))  # then fly forward
    clock.t = 1.4
    drone.tick()
    state = backend.state()
    assert state.yaw_deg == pytest.approx(90.0)
    assert (state.x_m, state.y_m) == (pytest.approx(0.0, abs=1e-9), pytest.approx(0.4))
    assert (state.vx_mps, state.vy_mps) == (pytest.approx(0.0, abs=1e-9), pytest.approx(1.0))


def test_log_block_limits_and_errors() -> None:
    drone, _, _ = drone_with_clock()
    x = log_var(drone, "stateEstimate.x")
    rssi = log_var(drone, "radio.rssi")
    assert control_error(drone.handle(log_control(6, 1, x * 6)).datagrams) == 0
    assert control_error(drone.handle(log_control(6, 1, x)).datagrams) == EEXIST
    assert control_error(drone.handle(log_control(7, 1, x)).datagrams) == E2BIG  # 28 bytes
    assert control_error(drone.handle(log_control(7, 1, rssi * 2)).datagrams) == 0  # 26 bytes
    assert control_error(drone.handle(log_control(7, 9, x)).datagrams) == ENOENT
    assert (
        control_error(drone.handle(log_control(6, 2, b"\x07\xff\xff")).datagrams) == ENOENT
    )  # raw memory
    assert drone.log_block_ids == (1,)  # failed creates leave nothing behind
    assert control_error(drone.handle(log_control(2, 1)).datagrams) == 0
    assert control_error(drone.handle(log_control(2, 1)).datagrams) == ENOENT
    per_block = crtp.LOG_MAX_OPS // crtp.LOG_MAX_BLOCKS
    for block_id in range(crtp.LOG_MAX_BLOCKS):
        reply = drone.handle(log_control(6, block_id, rssi * per_block))
        assert control_error(reply.datagrams) == 0
    assert control_error(drone.handle(log_control(6, 99, rssi)).datagrams) == ENOMEM  # blocks
    assert control_error(drone.handle(log_control(7, 0, rssi)).datagrams) == ENOMEM  # variables
    reset = drone.handle(crtp.encode_packet(crtp.Port.LOG, 1, b"\x05")).datagrams
    assert reset == (crtp.encode_packet(crtp.Port.LOG, 1, b"\x05\x00\x00"),)
    assert drone.log_block_ids == ()


def test_log_data_at_the_block_period() -> None:
    drone, _, clock = drone_with_clock()
    drone.handle(log_control(6, 3, log_var(drone, "stateEstimate.z") + log_var(drone, "pm.vbat")))
    drone.handle(log_control(3, 3, bytes((10,))))  # 10 x 10 ms
    stamps = []
    for step in range(1, 101):
        clock.t = step * 0.01
        for datagram in drone.tick():
            packet = crtp.decode_packet(datagram)
            assert (packet.port, packet.channel, packet.payload[0]) == (crtp.Port.LOG, 2, 3)
            assert len(packet.payload) == 4 + 8
            stamps.append(int.from_bytes(packet.payload[1:4], "little"))
    assert stamps == list(range(100, 1001, 100))
    drone.handle(log_control(4, 3))
    clock.t = 2.0
    assert drone.tick() == []


def test_param_errors_follow_the_firmware() -> None:
    drone, backend, _ = drone_with_clock()
    unknown = struct.pack("<H", 999)
    read = drone.handle(crtp.encode_packet(crtp.Port.PARAM, 1, unknown)).datagrams
    assert read == (crtp.encode_packet(crtp.Port.PARAM, 1, unknown + bytes((ENOENT,))),)
    flow = drone.param_toc.find("deck", "bcFlow2")
    assert flow is not None and flow.read_only
    write_ro = crtp.encode_packet(crtp.Port.PARAM, 2, struct.pack("<HB", flow.ident, 0))
    assert drone.handle(write_ro).datagrams == ()
    assert drone.counters.unhandled == 1
    assert backend.get_param("deck", "bcFlow2") == 1
    vel = drone.param_toc.find("posCtlPid", "xVelMax")
    assert vel is not None
    short = crtp.encode_packet(crtp.Port.PARAM, 2, struct.pack("<HH", vel.ident, 0))
    assert drone.handle(short).datagrams == ()
    assert drone.counters.malformed == 1


# --- Real cflib on loopback -----------------------------------------------------------------


def test_cflib_connects_reads_tocs_and_round_trips_params(tmp_path: Path) -> None:
    backend = StaticBackend()
    with (
        serve([backend]) as server,
        connected(server.uris[0], CONNECT_TIMEOUT_S, rw_cache=str(tmp_path)) as scf,
    ):
        cf = scf.cf
        drone = server.drones[0]
        assert cf.platform.get_protocol_version() == PROTOCOL_VERSION
        for group, name, ctype in STATIC_LOG_VARIABLES:
            assert cf.log.toc.get_element(group, name).ctype == ctype
        for (group, name), value in STATIC_PARAM_DEFAULTS.items():
            assert float(cf.param.get_value(f"{group}.{name}")) == value
        cached = {p.name for p in tmp_path.iterdir()}
        assert cached == {f"{drone.log_toc.crc:08X}.json", f"{drone.param_toc.crc:08X}.json"}

        updated = threading.Event()
        cf.param.add_update_callback(group="posCtlPid", cb=lambda name, value: updated.set())
        cf.param.set_value("posCtlPid.xVelMax", 0.75)
        assert updated.wait(CONNECT_TIMEOUT_S)
        assert backend.get_param("posCtlPid", "xVelMax") == 0.75
        assert cf.param.get_value("posCtlPid.xVelMax") == "0.75"

        updated.clear()
        backend.set_param("posCtlPid", "yVelMax", 0.5)
        cf.param.request_param_update("posCtlPid.yVelMax")
        assert updated.wait(CONNECT_TIMEOUT_S)
        assert cf.param.get_value("posCtlPid.yVelMax") == "0.5"

        with pytest.raises(AttributeError):
            cf.param.set_value("deck.bcFlow2", 0)  # read-only: cflib refuses
    assert drone.counters.malformed == drone.counters.unhandled == 0


def test_hover_setpoints_move_the_drone_and_logs_arrive_at_their_period() -> None:
    backend = StaticBackend()
    period_ms = 50
    duration_s = 1.0
    samples: list[tuple[int, dict[str, float]]] = []
    with serve([backend]) as server, connected(server.uris[0], CONNECT_TIMEOUT_S) as scf:
        config = LogConfig("state", period_ms)
        for name in ("stateEstimate.x", "stateEstimate.y", "range.front", "radio.rssi"):
            config.add_variable(name)
        config.data_received_cb.add_callback(lambda ts, data, conf: samples.append((ts, data)))
        scf.cf.log.add_config(config)
        config.start()
        assert wait_until(lambda: bool(samples), CONNECT_TIMEOUT_S)
        fly(scf, 0.5, 0.0, 0.3, duration_s)
        config.stop()
        scf.cf.commander.send_stop_setpoint()
        assert wait_until(lambda: not backend.state().motors_on, CONNECT_TIMEOUT_S)
        state = backend.state()
    assert state.x_m == pytest.approx(0.5 * duration_s, abs=0.5 * TIMING_SLACK_S + 0.05)
    assert state.y_m == pytest.approx(0.0)
    expected = duration_s * 1000 / period_ms
    assert expected * 0.8 <= len(samples) <= expected * 1.3
    steps = sorted(b[0] - a[0] for a, b in zip(samples, samples[1:], strict=False))
    assert steps[len(steps) // 2] == pytest.approx(period_ms, abs=2)
    logged_x = [data["stateEstimate.x"] for _, data in samples]
    assert logged_x == sorted(logged_x)
    assert logged_x[-1] == pytest.approx(state.x_m, abs=0.1)
    assert samples[-1][1]["range.front"] == 4000
    assert samples[-1][1]["radio.rssi"] == 40


def test_watchdog_over_cflib() -> None:
    backend = StaticBackend()
    with serve([backend]) as server, connected(server.uris[0], CONNECT_TIMEOUT_S) as scf:
        drone = server.drones[0]
        fly(scf, 0.3, 0.0, 0.4, 0.3)
        last_setpoint = server.time_s()
        assert drone.commander_state is CommanderState.ACTIVE
        assert wait_until(lambda: drone.commander_state is CommanderState.HOVER, 1.0)
        assert server.time_s() - last_setpoint == pytest.approx(
            WATCHDOG_HOVER_S, abs=TIMING_SLACK_S
        )
        state = backend.state()
        assert (state.vx_mps, state.z_m, state.motors_on) == (0.0, pytest.approx(0.4), True)
        assert wait_until(lambda: drone.commander_state is CommanderState.MOTORS_OFF, 2.0)
        assert server.time_s() - last_setpoint == pytest.approx(
            WATCHDOG_MOTORS_OFF_S, abs=TIMING_SLACK_S
        )
        assert (backend.state().z_m, backend.state().motors_on) == (0.0, False)


def test_garbage_is_ignored_and_counted_and_the_server_keeps_answering() -> None:
    backend = StaticBackend()
    rng = random.Random(1234)
    garbage = [
        b"",
        bytes(100),  # oversize
        crtp.encode_packet(1, 0, b"\x01"),  # port 1 is not served
        crtp.encode_packet(crtp.Port.LOG, 0, b"\x02\x01"),  # truncated TOC item request
        crtp.encode_packet(crtp.Port.COMMANDER_GENERIC, 0, b"\x0a\x00\x00"),  # truncated hover
        *(rng.randbytes(rng.randrange(64)) for _ in range(300)),
    ]
    with serve([backend]) as server, connected(server.uris[0], CONNECT_TIMEOUT_S) as scf:
        drone = server.drones[0]
        before = drone.counters.ignored
        with raw_client(server.ports[0]) as sock:
            for start in range(0, len(garbage), GARBAGE_BURST):
                for datagram in garbage[start : start + GARBAGE_BURST]:
                    sock.send(datagram)
                echo_round_trip(sock, f"burst {start}".encode())
        assert drone.counters.ignored - before >= 5
        assert drone.counters.malformed >= 3 and drone.counters.unhandled >= 1
        updated = threading.Event()
        scf.cf.param.add_update_callback(group="commander", cb=lambda name, value: updated.set())
        scf.cf.param.set_value("commander.enHighLevel", 1)
        assert updated.wait(CONNECT_TIMEOUT_S)
        assert server.running and server.error is None


def test_several_drones_on_consecutive_ports() -> None:
    backends = [StaticBackend(), StaticBackend(), StaticBackend()]
    velocities = [(0.4, 0.0), (0.0, 0.4), (-0.4, 0.0)]
    with serve(backends) as server, ThreadPoolExecutor(len(backends)) as pool:
        base = server.ports[0]
        assert server.ports == (base, base + 1, base + 2)
        assert server.uris[1] == f"udp://127.0.0.1:{base + 1}"
        links = list(
            pool.map(lambda uri: connect_with_timeout(uri, CONNECT_TIMEOUT_S), server.uris)
        )
        try:
            list(
                pool.map(
                    lambda job: fly(job[0], *job[1], 0.3, 0.5), zip(links, velocities, strict=True)
                )
            )
        finally:
            list(pool.map(close_link, links))
    for backend, (vx, vy) in zip(backends, velocities, strict=True):
        state = backend.state()
        assert state.x_m == pytest.approx(vx * 0.5, abs=0.1)
        assert state.y_m == pytest.approx(vy * 0.5, abs=0.1)


def test_a_connected_link_runs_no_latency_pings_and_closes() -> None:
    # cflib's ping thread (not a daemon) sends under the Crazyflie's send lock, and a failed
    # send stops it from inside that send: a deadlock, or the lock left held (see cflink)
    with serve([StaticBackend()]) as server:
        scf = connect_with_timeout(server.uris[0], CONNECT_TIMEOUT_S)
        assert scf.is_link_open()
        assert scf.cf.link_statistics.latency._ping_thread_instance is None
        close_link(scf)
        assert not scf.is_link_open()


def test_null_packet_probe_is_answered_like_cflib_scan_expects() -> None:
    with serve([StaticBackend()]) as server, raw_client(server.ports[0]) as sock:
        sock.send(b"\xff")
        assert sock.recv(2048) == b"\xff"


def test_tick_callback_runs_at_the_tick_rate() -> None:
    calls: list[float] = []
    with serve([StaticBackend()], tick_hz=100.0, tick_callback=calls.append):
        time.sleep(0.5)
    assert 35 <= len(calls) <= 55
    assert calls == sorted(calls)


def test_clean_shutdown_releases_thread_and_ports() -> None:
    with serve([StaticBackend(), StaticBackend()]) as server:
        ports = server.ports
        thread_names = {t.name for t in threading.enumerate()}
        assert f"SoftCrazyflieServer:{ports[0]}" in thread_names
    assert not server.running
    assert f"SoftCrazyflieServer:{ports[0]}" not in {t.name for t in threading.enumerate()}
    for port in ports:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            sock.bind(("127.0.0.1", port))  # free again
    server.stop()  # idempotent
    with pytest.raises(RuntimeError):
        server.start()


class _FailingBackend(StaticBackend):
    def step(self, t_s: float) -> None:
        raise ZeroDivisionError("simulation bug")


def test_backend_errors_stop_the_server_and_surface_in_stop() -> None:
    with pytest.raises(RuntimeError) as caught, serve([_FailingBackend()]) as server:
        assert wait_until(lambda: not server.running, 1.0)
    assert isinstance(caught.value.__cause__, ZeroDivisionError)


def test_connect_with_timeout_gives_up_when_nobody_answers() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]  # bound, silent
        started = time.monotonic()
        with pytest.raises(LinkTimeoutError):
            connect_with_timeout(f"udp://127.0.0.1:{port}", 0.3)
    assert time.monotonic() - started < 0.3 + 3.0
    assert not any(t.name.startswith("cflink-connect") for t in threading.enumerate())
