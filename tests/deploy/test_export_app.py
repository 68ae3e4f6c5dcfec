"""The Crazyflie app export: its build files, its glue compiled against firmware stubs,
and a run of the glue on a fake firmware compared with the Python reference step."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from tests.random_policy import random_mlp
from uchain_marl.deploy import simchain
from uchain_marl.deploy.bridge import LINK_BLOCK, STATE_BLOCK, TRUTH_VARIABLES
from uchain_marl.deploy.export import export_policy
from uchain_marl.deploy.onboard import INPUT_INDEX, INPUT_SIZE, NO_NEIGHBOUR_ID, OnboardStep
from uchain_marl.sim.observation import OBS_INDEX
from uchain_marl.sim.radio import RADIO_PRESETS

CC = shutil.which("gcc")
STUBS = Path(__file__).parent / "firmware_stubs"
CFLAGS = ["-std=c99", "-Wall", "-Wextra", "-Werror"]
#: the fake firmware's chain (see firmware_stubs/fake_firmware.c): relay 1 between head 0 and base 3
HEAD_ID, BASE_ID = 0, 3
#: the log contract shared with the bridge and the software Crazyflie
IDLE, ARMED, FLYING, LANDED = (simchain.STATE_IDLE, simchain.STATE_ARMED, simchain.STATE_FLYING,
                               simchain.STATE_LANDED)
ROLE_HEAD, ROLE_RELAY = simchain.ROLE_HEAD, simchain.ROLE_RELAY
FLAG_FRONT, FLAG_BACK = simchain.FLAG_FRONT_RECEIVED, simchain.FLAG_BACK_RECEIVED
LOG_NO_NEIGHBOUR = simchain.NO_NEIGHBOUR_ID
HOVER_HEIGHT_M = simchain.HOVER_HEIGHT_M
LOG_TYPES = {"LOG_UINT8": "uint8_t", "LOG_UINT16": "uint16_t", "LOG_FLOAT": "float"}
#: the firmware's commander.h: the app commands at the host's CRTP level, below an external receiver
COMMANDER_PRIORITY_CRTP = 2
#: the firmware option under which the app must arm the motors
ARMING_OPTION = "-DCONFIG_MOTORS_REQUIRE_ARMING=1"
P2P_MAX_DATA_SIZE = 60


def test_app_has_the_out_of_tree_build_files(tmp_path: Path) -> None:
    out = export_policy("uchain-k", "crazyflie-app", tmp_path / "app")
    makefile = (out / "Makefile").read_text()
    assert "CRAZYFLIE_BASE ?=" in makefile and "include $(CRAZYFLIE_BASE)/tools/make/oot.mk" in makefile
    assert "OOT := $(CURDIR)" in makefile and "OOT_CONFIG := $(OOT)/app-config" in makefile
    assert "check-firmware:" in makefile
    assert "CONFIG_APP_ENABLE=y" in (out / "app-config").read_text().splitlines()
    assert (out / "Kbuild").read_text().strip() == "obj-y += src/"
    objects = {line.split("+=")[1].strip() for line in (out / "src" / "Kbuild").read_text().splitlines()}
    assert objects == {p.with_suffix(".o").name for p in (out / "src").glob("*.c")}
    readme = (out / "README.md").read_text()
    assert "make CRAZYFLIE_BASE=" in readme and "cfloader flash" in readme
    app = (out / "src" / "uchain_app.c").read_text()
    for api in ("p2pRegisterCB", "radiolinkSendP2PPacketBroadcast", "commanderSetSetpoint",
                "LOG_GROUP_START(uchain)", "PARAM_GROUP_START(uchain)", "void appMain(void)"):
        assert api in app, api
    assert "#define UCHAIN_RUNTIME_THRESHOLDS 1" in (out / "src" / "uchain_config.h").read_text()


def test_app_logs_and_params_are_the_bridges_contract(tmp_path: Path) -> None:
    """`uchain fly` reads the uchain log group the software Crazyflie defines: the app has it all."""
    out = export_policy("uchain-k", "crazyflie-app", tmp_path / "app")
    app = (out / "src" / "uchain_app.c").read_text()
    logged = {f"uchain.{name}": LOG_TYPES[kind]
              for kind, name in re.findall(r"LOG_ADD\((\w+), (\w+),", app)}
    needed = dict(LINK_BLOCK + STATE_BLOCK)
    simulator_only = dict(TRUTH_VARIABLES)
    for name, kind in needed.items():
        if name.startswith("uchain.") and name not in simulator_only:
            assert logged.get(name) == kind, name
    for group, name, kind in simchain.SIM_LOG_VARIABLES:
        full = f"{group}.{name}"
        if group == simchain.LOG_GROUP and full not in simulator_only:
            assert logged.get(full) == kind, full
    params = {name: flags for flags, name in re.findall(r"PARAM_ADD\(([\w |]+), (\w+),", app)}
    for group, name, _, read_only in simchain.SIM_PARAMS:
        if name == "headStopMargin":
            continue  # the head's override: the host flies the head
        assert group == simchain.PARAM_GROUP and name in params, name
        assert ("PARAM_RONLY" in params[name]) == read_only, name


@pytest.mark.parametrize("policy", ["uchain-k", "uchain-t0", "mlp"])
def test_app_compiles_against_the_firmware_stubs(policy: str, tmp_path: Path) -> None:
    assert CC is not None, "gcc is needed to test the app export"
    spec = random_mlp(np.random.default_rng(0), hidden=(8,)) if policy == "mlp" else policy
    out = export_policy(spec, "crazyflie-app", tmp_path / "app")
    for source in sorted((out / "src").glob("*.c")):
        subprocess.run([CC, *CFLAGS, "-I", str(out / "src"), "-I", str(STUBS), "-c", str(source),
                        "-o", str(tmp_path / (source.stem + ".o"))], check=True, capture_output=True,
                       text=True)


def _periods(host_control: int = 0, head_sends: bool = True) -> list[dict]:
    """What the fake firmware feeds: take-off at 3, front silent 30-42 (timeout), land at 50."""
    rows = []
    for k in range(75):
        rows.append({
            "fly": int(3 <= k < 50), "host_ctl": host_control, "own_speed": 0.05,
            "front_sent": int(head_sends and not 30 <= k < 43 and k % 7 != 3),
            "front_rssi": 50 + (k // 4) % 12, "front_speed": 0.1,
            "back_sent": int(k % 5 != 1), "back_rssi": 52, "back_speed": 0.0,
        })
    return rows


def _run_fake(out: Path, tmp_path: Path, periods: list[dict], my_id: int = 1,
              options: tuple[str, ...] = (), console: list[str] | None = None) -> list[dict]:
    """Run the app on the fake firmware (built with the ``-D`` firmware ``options``); its
    console output goes to ``console``."""
    assert CC is not None, "gcc is needed to test the app export"
    binary = tmp_path / "fake_app"
    sources = [*sorted((out / "src").glob("*.c")), STUBS / "fake_firmware.c"]
    subprocess.run([CC, *CFLAGS, *options, "-I", str(out / "src"), "-I", str(STUBS), "-o", str(binary),
                    *map(str, sources)], check=True, capture_output=True, text=True)
    keys = ("fly", "host_ctl", "own_speed", "front_sent", "front_rssi", "front_speed", "back_sent",
            "back_rssi", "back_speed")
    stdin = "".join(" ".join(str(p[k]) for k in keys) + "\n" for p in periods)
    run = subprocess.run([str(binary), str(my_id)], input=stdin, check=True, capture_output=True, text=True)
    if console is not None:
        console += run.stderr.splitlines()
    report = [dict(item.split("=") for item in line.split()) for line in run.stdout.splitlines()]
    assert len(report) == len(periods)
    return [{k: float(v) for k, v in row.items()} for row in report]


def _reference_inputs(periods: list[dict], report: list[dict], my_id: int = 1) -> np.ndarray:
    """The step's inputs as the app should build them: a relay is active while it flies."""
    x = np.zeros((len(periods), INPUT_SIZE))
    i = INPUT_INDEX
    state_before = IDLE
    for k, p in enumerate(periods):
        head = my_id == HEAD_ID
        x[k, i["active"]] = head or state_before == FLYING
        x[k, i["front_id"]] = NO_NEIGHBOUR_ID if head else HEAD_ID
        x[k, i["back_id"]] = BASE_ID
        x[k, i["front_received"]] = 0 if head else p["front_sent"]
        x[k, i["back_received"]] = p["back_sent"]
        x[k, i["front_raw_db"]], x[k, i["back_raw_db"]] = p["front_rssi"], p["back_rssi"]
        x[k, i["front_speed_mps"]], x[k, i["back_speed_mps"]] = p["front_speed"], p["back_speed"]
        x[k, i["own_speed_mps"]] = np.float32(p["own_speed"])
        x[k, i["front_is_head"]] = not head
        x[k, i["back_is_base"]] = 1
        state_before = report[k]["state"]
    return x


def _check_links_against_the_reference(periods, report, my_id: int = 1) -> list:
    """Every logged link variable and command equals the Python reference step's."""
    relay = OnboardStep(RADIO_PRESETS["firmware"], "uchain-k")
    outputs = []
    for k, x in enumerate(_reference_inputs(periods, report, my_id)):
        want = relay.step(x)
        got = report[k]
        outputs.append(want)
        assert got["fId"] == (LOG_NO_NEIGHBOUR if my_id == HEAD_ID else HEAD_ID), "relay 2 on the ground"
        assert got["bId"] == BASE_ID
        np.testing.assert_allclose(got["cmd"], want.command_mps, atol=1e-4, err_msg=f"period {k}")
        st = relay.state
        assert got["flags"] == st.received[0] * FLAG_FRONT + st.received[1] * FLAG_BACK
        for side, name in ((0, "f"), (1, "b")):
            est = st.estimate_db[side] if st.initialised[side] else np.nan
            np.testing.assert_allclose(got[f"{name}Filt"], est, atol=1e-4, err_msg=f"period {k}")
            np.testing.assert_allclose(got[f"{name}Raw"], st.raw_db[side], atol=1e-6)
            np.testing.assert_allclose(got[f"{name}Speed"], st.neighbour_speed_mps[side], atol=1e-6)
            side_name = "front" if side == 0 else "back"
            assert got[f"{name}Lost"] == want.observation[OBS_INDEX[f"{side_name}_lost"]]
        assert got["tick"] == k + 1
    return outputs


def test_app_glue_runs_the_step_and_flies(tmp_path: Path) -> None:
    out = export_policy("uchain-k", "crazyflie-app", tmp_path / "app", radio="firmware")
    periods = _periods()
    console: list[str] = []
    report = _run_fake(out, tmp_path, periods, console=console)
    assert console and all(line.startswith("UCHAIN: ") for line in console), console
    states = [int(r["state"]) for r in report]
    assert [s for k, s in enumerate(states) if k == 0 or s != states[k - 1]] == [
        IDLE, ARMED, FLYING, LANDED]
    _check_links_against_the_reference(periods, report)
    seen_rules = set()
    for k, got in enumerate(report):
        assert got["role"] == ROLE_RELAY
        if got["setpoints"]:
            assert got["priority"] == COMMANDER_PRIORITY_CRTP
        if k > 0 and states[k - 1] == FLYING and states[k] == FLYING:
            assert got["setpoints"] == 1 and got["vx"] == pytest.approx(got["cmd"])
            assert got["z"] == pytest.approx(HOVER_HEIGHT_M) and got["body"] == 1
            seen_rules.add("hover" if got["fLost"] else "move" if got["cmd"] else "still")
        if states[k] == ARMED and got["setpoints"]:
            assert got["vx"] == 0 and 0 < got["z"] <= HOVER_HEIGHT_M
        assert got["broadcasts"] == 1 and got["size"] <= P2P_MAX_DATA_SIZE
        assert got["magic"] == 0x55 and got["sender"] == 1 and got["sent_state"] == states[k]
        assert got["sent_speed"] == pytest.approx(0.05)
    assert {"hover", "move"} <= seen_rules, seen_rules
    assert report[-1]["zmode"] == 0 and report[-1]["z"] == 0, "after landing the motors get a stop setpoint"
    relaxed = [k for k in range(1, len(report)) if report[k]["relaxations"] > report[k - 1]["relaxations"]]
    assert len(relaxed) == 1 and report[relaxed[0]]["setpoints"] == 1 and report[relaxed[0]]["zmode"] == 0, (
        "the commander is relaxed once, with the stop setpoint after landing")
    assert all(r["setpoints"] == 0 for r in report[relaxed[0] + 1:]), "and then left to the host"
    assert report[-1]["arm_requests"] == 0, "a firmware that needs no arming gets no call"


def test_app_arms_the_motors_where_the_firmware_requires_it(tmp_path: Path) -> None:
    out = export_policy("uchain-k", "crazyflie-app", tmp_path / "app", radio="firmware")
    report = _run_fake(out, tmp_path, _periods(), options=(ARMING_OPTION,))
    states = [int(r["state"]) for r in report]
    first_armed = states.index(ARMED)
    assert report[first_armed]["arm_requests"] == 1 and report[first_armed]["armed"] == 1
    assert report[first_armed - 1]["arm_requests"] == 0, "no arming before the take-off"
    assert all(r["armed"] == 1 for r, s in zip(report, states, strict=True) if s == FLYING)
    assert report[-1]["arm_requests"] == 2 and report[-1]["armed"] == 0, "disarmed once landed"


def test_app_under_host_control_leaves_the_flying_to_the_host(tmp_path: Path) -> None:
    """uchain.hostCtl = 1 (uchain fly): the app takes off and lands, the host flies the chain."""
    out = export_policy("uchain-k", "crazyflie-app", tmp_path / "app", radio="firmware")
    periods = _periods(host_control=1)
    report = _run_fake(out, tmp_path, periods)
    _check_links_against_the_reference(periods, report)
    states = [int(r["state"]) for r in report]
    flying = [k for k in range(1, len(states)) if states[k - 1] == FLYING and states[k] == FLYING]
    assert flying and all(report[k]["setpoints"] == 0 for k in flying)
    assert report[flying[0]]["relaxations"] == 1, "the commander is handed to the host on joining"
    assert report[-1]["zmode"] == 0, "the app still lands the relay"
    assert report[-1]["relaxations"] == 2, "and hands the commander back once landed"


def test_app_on_the_head_only_measures(tmp_path: Path) -> None:
    """The head (id 0) logs its back link's filter for the host and never sends setpoints."""
    out = export_policy("uchain-k", "crazyflie-app", tmp_path / "app", radio="firmware")
    periods = _periods(head_sends=False)
    report = _run_fake(out, tmp_path, periods, my_id=HEAD_ID)
    _check_links_against_the_reference(periods, report, my_id=HEAD_ID)
    assert all(r["role"] == ROLE_HEAD and r["setpoints"] == 0 for r in report)
    assert all(r["sent_state"] == FLYING for r in report), "the head always counts as in the chain"
    assert np.isfinite(report[-1]["bFilt"])
