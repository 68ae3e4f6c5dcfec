"""The host bridge end to end: software Crazyflies on the core, real cflib, loopback.

Every chain binds random free ports of 127.0.0.1 and runs time-scaled (simulated time
faster than real time; the core slows it down by itself on a loaded machine, and the
bridge follows the drones' step counter, so nothing here depends on wall-clock
speed). The scenario is paper-explore shortened so that one relay takes off and the
chain settles within a minute of simulated time.
"""

from __future__ import annotations

import io
import json
import os
import pty
import random
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from importlib import resources
from pathlib import Path

import cflib.crtp
import numpy as np
import pytest

from uchain_marl import cli
from uchain_marl.deploy import bridge as bridge_module
from uchain_marl.deploy.bridge import FlightAborted, FlightConfig, _Watchdog, fly
from uchain_marl.deploy.cflink import connected
from uchain_marl.deploy.simchain import HOVER_HEIGHT_M, STATE_LANDED, SimChainServer
from uchain_marl.eval.metrics import compute_metrics, link_spread_db
from uchain_marl.policies.registry import PolicyError, make_policy, policy_names
from uchain_marl.sim.common import FLYING, GONE
from uchain_marl.sim.scenario import load_scenario
from uchain_marl.trace import Trace

from .loopback import BIND_ATTEMPTS, PORT_RANGE, serve_on_random_ports

TIME_SCALE = 10.0
LOG_PERIOD_MS = 10
"""Link blocks every server tick: every core step reaches the bridge."""
CONNECT_TIMEOUT_S = 10.0
WAIT_S = 60.0
"""Upper bound on waiting for something the chain does (a take-off), real s."""
POLL_S = 0.01
SPREAD_TOLERANCE_DB = 3.0
"""The harness's convergence tolerance: links within this of each other."""
LANDED_STEPS = 10
KEY_PERIOD_S = 0.2
"""Between two key presses, real s."""
KEYBOARD_TRAVEL_M = 0.3
"""How far the keyboard must move a static head, m."""
GARBAGE = [b"", b"\xff" * 64, b"\x5d", b"\x2d\x02", bytes(range(31)), b"\x7c\x0a\x01",
           b"\x5c\x06\x01\x22", b"\x1d\x00\x00"]
"""Empty, oversize, truncated and unknown-command datagrams."""


def short_explore() -> dict:
    """paper-explore, head at full speed for 30 s of a 60 s flight: one take-off."""
    raw = json.loads((resources.files("uchain_marl") / "scenarios" / "paper-explore.json")
                     .read_text())
    raw.update(duration_s=60.0, head={"mode": "explore", "speed_mps": 0.3, "travel_s": 30.0})
    return raw


@pytest.fixture(scope="module", autouse=True)
def _cflib_drivers() -> None:
    cflib.crtp.init_drivers()


@contextmanager
def chain(scenario: dict, time_scale: float = TIME_SCALE) -> Iterator[SimChainServer]:
    with serve_on_random_ports(
        lambda port: SimChainServer(scenario, time_scale=time_scale, base_port=port)
    ) as server:
        yield server


def flight(server: SimChainServer, scenario: dict, policy: str, out: Path) -> FlightConfig:
    return FlightConfig(uris=list(server.uris), policy=policy, scenario=scenario, out=out,
                        connect_timeout_s=CONNECT_TIMEOUT_S, log_period_ms=LOG_PERIOD_MS,
                        oracle=False, status=io.StringIO())


def assert_equalised(trace: Trace) -> None:
    metrics = compute_metrics(trace, oracle=False)
    final = trace["link_true_db"][-1]
    assert metrics["relays_launched"] >= 1, "no relay took off: nothing to equalise"
    assert np.sum(~np.isnan(final)) >= 2
    assert metrics["converged"], metrics
    assert link_spread_db(trace["link_true_db"])[-1] < SPREAD_TOLERANCE_DB


def test_uchain_k_flight_through_cflib_equalises_the_links(tmp_path: Path) -> None:
    scenario = short_explore()
    with chain(scenario) as server:
        result = fly(flight(server, scenario, "uchain-k", tmp_path / "k"))
    assert_equalised(result.trace)
    assert "truth" in result.trace.meta["link_true_source"]
    saved = Trace.load(tmp_path / "k" / "trace.npz")
    assert json.loads((tmp_path / "k" / "metrics.json").read_text())["converged"]
    assert compute_metrics(saved, oracle=False) == compute_metrics(result.trace, oracle=False)
    # the bridge's time axis is the control period's, from 0 to the scenario's end
    dt = load_scenario(scenario).radio.control_dt_s
    assert np.allclose(np.diff(saved["time_s"]), dt)
    assert saved["time_s"][-1] == pytest.approx(scenario["duration_s"])


def test_ppo_flies_when_shipped_and_is_refused_cleanly_when_not(tmp_path: Path, capsys) -> None:
    scenario = short_explore()
    assert "ppo" in policy_names()
    try:
        make_policy("ppo")
    except PolicyError as exc:  # weights not shipped: the bridge must refuse before flying
        uris = ",".join(f"udp://127.0.0.1:{port}" for port in range(1, 6))
        code = cli.main(["fly", "--uris", uris, "--policy", "ppo", "--out", str(tmp_path)])
        assert code == 2
        assert str(exc).split(":")[0] in capsys.readouterr().err
        return
    with chain(scenario) as server:
        result = fly(flight(server, scenario, "ppo", tmp_path / "ppo"))
    assert result.trace.meta["policy"] == "ppo"
    assert result.trace["time_s"][-1] == pytest.approx(scenario["duration_s"])


def test_killed_endpoint_lands_the_others_and_fails(tmp_path: Path, capsys) -> None:
    scenario = short_explore()
    path = tmp_path / "short.json"
    path.write_text(json.dumps(scenario))
    with chain(scenario) as server:
        world = server.world
        killed: dict[str, object] = {}

        def kill_first_relay_once_flying() -> None:
            deadline = time.monotonic() + WAIT_S
            while time.monotonic() < deadline:
                snap = world.snapshot()
                if snap["status"][0] == FLYING:
                    killed["flying_before"] = snap["status"] == FLYING
                    server.kill(1)
                    return
                time.sleep(POLL_S)

        killer = threading.Thread(target=kill_first_relay_once_flying, daemon=True)
        killer.start()
        code = cli.main(["fly", "--uris", ",".join(server.uris), "--policy", "uchain-k",
                         "--scenario", str(path), "--log-period-ms", str(LOG_PERIOD_MS),
                         "--no-oracle", "--out", str(tmp_path / "out")])
        killer.join()
        snap = world.snapshot()
    assert "flying_before" in killed, "the relay never took off"
    assert code == 1
    err = capsys.readouterr().err
    assert f"lost {server.uris[1]}" in err and "no log data" in err
    assert bool(snap["head_landed"])
    # every relay that flew is down (the killed one, and any the bridge sent down)
    assert np.all(snap["status"][killed["flying_before"]] == GONE)


def test_uchain_params_round_trip_through_cflib() -> None:
    with chain(short_explore()) as server, \
            connected(server.uris[2], CONNECT_TIMEOUT_S) as scf:
        cf = scf.cf
        params = server.world.sim.params
        assert float(cf.param.get_value("uchain.rssiTakeoff")) == params.rssi_takeoff_db
        assert int(cf.param.get_value("uchain.slot")) == 2
        updated = threading.Event()
        cf.param.add_update_callback(group="uchain", name="rssiTakeoff",
                                     cb=lambda name, value: updated.set())
        cf.param.set_value("uchain.rssiTakeoff", 58.5)
        assert updated.wait(CONNECT_TIMEOUT_S)
        assert float(cf.param.get_value("uchain.rssiTakeoff")) == 58.5
        assert server.world.sim.params.rssi_takeoff_db == 58.5
        # a threshold the preset rejects (take-off past lost) is refused: the old one stays
        cf.param.set_value("uchain.rssiTakeoff", params.rssi_lost_db + 1.0)
        assert float(cf.param.get_value("uchain.rssiTakeoff")) == 58.5


def test_garbage_datagrams_do_not_disturb_a_flight(tmp_path: Path) -> None:
    scenario = short_explore()
    with chain(scenario) as server:
        stop = threading.Event()

        def spray() -> None:
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            try:
                while not stop.is_set():
                    for port in server.server.ports:
                        for datagram in GARBAGE:
                            sock.sendto(datagram, ("127.0.0.1", port))
                    time.sleep(POLL_S)
            finally:
                sock.close()

        sprayer = threading.Thread(target=spray, daemon=True)
        sprayer.start()
        try:
            result = fly(flight(server, scenario, "uchain-k", tmp_path / "g"))
        finally:
            stop.set()
            sprayer.join()
        ignored = [d.counters.ignored for d in server.server.drones]
    assert min(ignored) > 0
    assert_equalised(result.trace)


def test_flight_aborts_cleanly_when_no_drone_answers(tmp_path: Path) -> None:
    scenario = short_explore()
    port = random.randrange(*PORT_RANGE)
    uris = [f"udp://127.0.0.1:{port + k}" for k in range(load_scenario(scenario).relays + 2)]
    with pytest.raises(FlightAborted, match="cannot connect"):
        fly(FlightConfig(uris=uris, policy="uchain-k", scenario=scenario,
                         connect_timeout_s=0.5, oracle=False))


def test_sim_world_watchdog_and_stop_land_a_relay_and_the_chain_relinks() -> None:
    world = SimChainServer(short_explore()).world
    head, relay = 0, 1
    for _ in range(round(WAIT_S / world.sim.dt)):
        world.command(head, world.sim.params.max_speed_mps, HOVER_HEIGHT_M)
        world.step_once()
        if world.sim.status[0, relay - 1] == FLYING:
            break
    assert world.sim.status[0, relay - 1] == FLYING
    assert world.read(head, "uchain", "bId") == relay
    assert world.read(relay, "stateEstimate", "z") == 0.0  # no setpoint of its own yet
    world.drones[relay].on_setpoint(world.sim.params.max_speed_mps, 0.0, 0.0, HOVER_HEIGHT_M, 0.0)
    assert world.commanded_speed_mps(relay) == world.sim.params.max_speed_mps
    world.step_once()
    assert world.read(relay, "stateEstimate", "z") == HOVER_HEIGHT_M
    world.drones[relay].on_watchdog("hover", 0.0)  # 500 ms without a setpoint
    assert world.commanded_speed_mps(relay) == 0.0
    world.drones[relay].on_watchdog("motors_off", 0.0)
    world.step_once()
    assert world.sim.status[0, relay - 1] == GONE
    assert world.read(relay, "uchain", "state") == STATE_LANDED
    assert world.read(head, "uchain", "bId") == world.n_slots - 1  # head links to the base
    x_landed = world.read(head, "uchain", "pos")
    world.drones[head].on_stop(0.0)
    world.command(head, world.sim.params.max_speed_mps, HOVER_HEIGHT_M)  # landed: ignored
    for _ in range(LANDED_STEPS):
        world.step_once()
    assert world.read(head, "uchain", "state") == STATE_LANDED
    assert world.read(head, "stateEstimate", "z") == 0.0
    assert world.read(head, "uchain", "pos") == x_landed


def test_keyboard_drives_the_head_and_q_lands_the_chain(tmp_path: Path) -> None:
    """``uchain fly --head keyboard`` in a child process whose stdin is a terminal."""
    scenario = short_explore()
    scenario["head"] = {"mode": "static", "position_m": 0.5}
    path = tmp_path / "static.json"
    path.write_text(json.dumps(scenario))
    with chain(scenario) as server:
        world = server.world
        controller, terminal = pty.openpty()
        child = subprocess.Popen(
            [sys.executable, "-m", "uchain_marl.cli", "fly", "--uris", ",".join(server.uris),
             "--policy", "uchain-k", "--scenario", str(path), "--head", "keyboard",
             "--log-period-ms", str(LOG_PERIOD_MS), "--no-oracle", "--out", str(tmp_path / "kb")],
            stdin=terminal, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        os.close(terminal)
        try:
            deadline = time.monotonic() + WAIT_S
            while world.commanded_speed_mps(0) <= 0 and time.monotonic() < deadline:
                os.write(controller, b"w")  # faster, until the head's setpoints say so
                time.sleep(KEY_PERIOD_S)
            assert world.commanded_speed_mps(0) > 0, "the head never got a forward setpoint"
            start_m = world.read(0, "uchain", "pos")
            while world.read(0, "uchain", "pos") < start_m + KEYBOARD_TRAVEL_M:
                assert time.monotonic() < deadline, "the head did not move"
                time.sleep(POLL_S)
            os.write(controller, b"q")
            output, _ = child.communicate(timeout=WAIT_S)
        finally:
            if child.poll() is None:
                child.kill()
                child.wait()
            os.close(controller)
        snap = world.snapshot()
    assert child.returncode == 0, output
    assert "uchain fly:" in output
    assert bool(snap["head_landed"])


class _Lines:
    """A child's merged output, read line by line in a thread, waited on with a timeout."""

    def __init__(self, child: subprocess.Popen) -> None:
        self.lines: list[str] = []
        self._new = threading.Condition()
        self._reader = threading.Thread(target=self._read, args=(child.stdout,), daemon=True)
        self._reader.start()

    def _read(self, stream) -> None:
        for line in stream:
            with self._new:
                self.lines.append(line.rstrip("\n"))
                self._new.notify_all()
        with self._new:
            self.lines.append("")  # end of output
            self._new.notify_all()

    def wait_for(self, text: str, timeout_s: float = WAIT_S) -> str | None:
        """The first line holding ``text`` (None at the end of output or after the timeout)."""
        deadline = time.monotonic() + timeout_s
        seen = 0
        with self._new:
            while time.monotonic() < deadline:
                for line in self.lines[seen:]:
                    if text in line:
                        return line
                seen = len(self.lines)
                if self.lines and self.lines[-1] == "" and not self._reader.is_alive():
                    return None
                self._new.wait(max(0.0, deadline - time.monotonic()))
        return None


def _cli(*argv: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "uchain_marl.cli", *argv], stdin=subprocess.DEVNULL,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _stop(child: subprocess.Popen) -> None:
    if child.poll() is None:
        child.kill()
    child.wait(WAIT_S)


@contextmanager
def sim_crazyflie_process(scenario_path: Path) -> Iterator[tuple[subprocess.Popen, list[str]]]:
    """``uchain sim-crazyflie`` in a child process on random free loopback ports."""
    rng = random.Random()
    for _ in range(BIND_ATTEMPTS):
        server = _cli("sim-crazyflie", "--scenario", str(scenario_path), "--base-port",
                      str(rng.randrange(*PORT_RANGE)), "--time-scale", str(TIME_SCALE))
        lines = _Lines(server)
        hint = lines.wait_for("fly them with:")
        if hint is None:  # the ports were taken: another draw
            _stop(server)
            continue
        try:
            yield server, hint.split("--uris ")[1].split()[0].split(",")
        finally:
            _stop(server)
        return
    pytest.fail("no free consecutive UDP ports found")


def test_fly_exits_when_the_software_crazyflie_process_is_killed_mid_flight(tmp_path: Path) -> None:
    """The pair of processes a user runs: SIGKILL of the chain's server while the bridge
    flies it ends ``uchain fly`` (exit 1, one "flight aborted" line), never a hang."""
    path = tmp_path / "short.json"
    path.write_text(json.dumps(short_explore()))
    with sim_crazyflie_process(path) as (server, uris):
        flight_process = _cli("fly", "--uris", ",".join(uris), "--policy", "uchain-k", "--scenario",
                              str(path), "--log-period-ms", str(LOG_PERIOD_MS), "--no-oracle",
                              "--out", str(tmp_path / "out"))
        try:
            output = _Lines(flight_process)
            assert output.wait_for(" flying ") is not None, "\n".join(output.lines)
            server.kill()  # mid-flight: the bridge is streaming and the head flies
            server.wait(WAIT_S)
            code = flight_process.wait(WAIT_S)  # a hang fails here
            output.wait_for("\x00", timeout_s=WAIT_S)  # the rest of its output
        finally:
            _stop(flight_process)
    assert code == 1, "\n".join(output.lines)
    aborted = [line for line in output.lines if "flight aborted" in line]
    assert len(aborted) == 1 and aborted[0].startswith("uchain fly: flight aborted: "), output.lines
    assert any(uri in aborted[0] for uri in uris)
    assert not any("Traceback" in line for line in output.lines), "\n".join(output.lines)


def test_connection_refused_is_one_line(tmp_path: Path) -> None:
    port = random.randrange(*PORT_RANGE)
    uris = [f"udp://127.0.0.1:{port + k}" for k in range(load_scenario("paper-explore").relays + 2)]
    child = _cli("fly", "--uris", ",".join(uris), "--policy", "uchain-k", "--connect-timeout", "2",
                 "--out", str(tmp_path / "out"))
    try:
        output, _ = child.communicate(timeout=WAIT_S)
    finally:
        _stop(child)
    assert child.returncode == 1
    assert output.strip().splitlines() == [output.strip()], output
    assert output.startswith(f"uchain fly: flight aborted: cannot connect to {uris[0]}")


def test_watchdog_fires_once_past_its_deadline_and_not_after_stop() -> None:
    fired: list[tuple[str, float]] = []
    done = threading.Event()
    watchdog = _Watchdog(lambda what, allowed_s: (fired.append((what, allowed_s)), done.set()))
    watchdog.arm(0.01, "a phase")
    assert done.wait(WAIT_S)
    assert fired == [("a phase", 0.01)]
    quiet = _Watchdog(lambda what, allowed_s: fired.append((what, allowed_s)))
    quiet.arm(WAIT_S, "a long phase")
    quiet.stop()
    quiet._thread.join(WAIT_S)
    assert not quiet._thread.is_alive() and len(fired) == 1


def test_a_stalled_control_loop_lands_the_drones_and_reports(tmp_path: Path, monkeypatch) -> None:
    """The main thread stuck (here: in the control step) does not keep the drones up."""
    scenario = short_explore()
    release, stalled = threading.Event(), threading.Event()
    reasons: list[str] = []
    real_control = bridge_module._Bridge._control

    def control_that_sticks(self) -> None:
        if self.drones[0].flying:
            release.wait(WAIT_S)  # stuck until the test has seen the watchdog act
        real_control(self)

    monkeypatch.setattr(bridge_module._Bridge, "_control", control_that_sticks)
    with chain(scenario) as server:
        config = flight(server, scenario, "uchain-k", tmp_path / "stall")
        config.on_stall = lambda reason: (reasons.append(reason), stalled.set())
        outcome: list[BaseException] = []

        def fly_and_keep_the_outcome() -> None:
            try:
                fly(config)
            except BaseException as err:  # noqa: BLE001 - checked below
                outcome.append(err)

        flying = threading.Thread(target=fly_and_keep_the_outcome, daemon=True)
        flying.start()
        try:
            assert stalled.wait(WAIT_S), "the watchdog never fired"
            snap = server.world.snapshot()
        finally:
            release.set()
            flying.join(WAIT_S)
    assert len(reasons) == 1 and "the control loop" in reasons[0] and "land" in reasons[0]
    assert bool(snap["head_landed"])
    # back from the stall, the bridge ends the flight rather than fly on
    assert not flying.is_alive()
    assert len(outcome) == 1 and isinstance(outcome[0], FlightAborted) and "watchdog" in str(outcome[0])
