"""The Crazyflie app export: its build files, its glue compiled against firmware stubs,
and a run of the glue on a fake firmware compared with the Python reference step."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from uchain_marl.deploy.export import export_policy, random_mlp
from uchain_marl.deploy.onboard import INPUT_INDEX, INPUT_SIZE, OnboardStep
from uchain_marl.sim.observation import OBS_INDEX
from uchain_marl.sim.radio import RADIO_PRESETS

CC = shutil.which("gcc")
STUBS = Path(__file__).parent / "firmware_stubs"
CFLAGS = ["-std=c99", "-Wall", "-Wextra", "-Werror"]
#: the fake firmware's chain (see firmware_stubs/fake_firmware.c): relay 1 between head 0 and base 3
HEAD_ID, BASE_ID = 0, 3
IDLE, TAKING_OFF, FLYING, LANDING = 0, 1, 2, 3
HOVER_HEIGHT_M = 0.3
P2P_MAX_DATA_SIZE = 60


def test_app_has_the_out_of_tree_build_files(tmp_path: Path) -> None:
    out = export_policy("uchain-k", "crazyflie-app", tmp_path / "app")
    makefile = (out / "Makefile").read_text()
    assert "CRAZYFLIE_BASE ?=" in makefile and "include $(CRAZYFLIE_BASE)/tools/make/oot.mk" in makefile
    assert "OOT_CONFIG := $(PWD)/app-config" in makefile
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


@pytest.mark.parametrize("policy", ["uchain-k", "uchain-t0", "mlp"])
def test_app_compiles_against_the_firmware_stubs(policy: str, tmp_path: Path) -> None:
    assert CC is not None, "gcc is needed to test the app export"
    spec = random_mlp(np.random.default_rng(0), hidden=(8,)) if policy == "mlp" else policy
    out = export_policy(spec, "crazyflie-app", tmp_path / "app")
    for source in sorted((out / "src").glob("*.c")):
        subprocess.run([CC, *CFLAGS, "-I", str(out / "src"), "-I", str(STUBS), "-c", str(source),
                        "-o", str(tmp_path / (source.stem + ".o"))], check=True, capture_output=True,
                       text=True)


def _periods() -> list[dict]:
    """What the fake firmware feeds: take-off at 3, front silent 30-42 (timeout), land at 50."""
    rows = []
    for k in range(75):
        rows.append({
            "fly": int(3 <= k < 50), "own_speed": 0.05,
            "front_sent": int(not 30 <= k < 43 and k % 7 != 3), "front_rssi": 50 + (k // 4) % 12,
            "front_speed": 0.1, "back_sent": int(k % 5 != 1), "back_rssi": 52, "back_speed": 0.0,
        })
    return rows


def _run_fake(out: Path, tmp_path: Path, periods: list[dict]) -> list[dict]:
    assert CC is not None, "gcc is needed to test the app export"
    binary = tmp_path / "fake_app"
    sources = [*sorted((out / "src").glob("*.c")), STUBS / "fake_firmware.c"]
    subprocess.run([CC, *CFLAGS, "-I", str(out / "src"), "-I", str(STUBS), "-o", str(binary),
                    *map(str, sources)], check=True, capture_output=True, text=True)
    keys = ("fly", "own_speed", "front_sent", "front_rssi", "front_speed", "back_sent", "back_rssi",
            "back_speed")
    stdin = "".join(" ".join(str(p[k]) for k in keys) + "\n" for p in periods)
    run = subprocess.run([str(binary)], input=stdin, check=True, capture_output=True, text=True)
    report = [dict(item.split("=") for item in line.split()) for line in run.stdout.splitlines()]
    assert len(report) == len(periods)
    return [{k: float(v) for k, v in row.items()} for row in report]


def _reference_inputs(periods: list[dict], report: list[dict]) -> np.ndarray:
    """The step's inputs as the app should build them: active while it was flying."""
    x = np.zeros((len(periods), INPUT_SIZE))
    i = INPUT_INDEX
    state_before = IDLE
    for k, p in enumerate(periods):
        x[k, i["active"]] = state_before == FLYING
        x[k, i["front_id"]], x[k, i["back_id"]] = HEAD_ID, BASE_ID
        x[k, i["front_received"]], x[k, i["back_received"]] = p["front_sent"], p["back_sent"]
        x[k, i["front_raw_db"]], x[k, i["back_raw_db"]] = p["front_rssi"], p["back_rssi"]
        x[k, i["front_speed_mps"]], x[k, i["back_speed_mps"]] = p["front_speed"], p["back_speed"]
        x[k, i["own_speed_mps"]] = np.float32(p["own_speed"])
        x[k, i["front_is_head"]] = x[k, i["back_is_base"]] = 1
        state_before = report[k]["state"]
    return x


def test_app_glue_runs_the_step_and_flies(tmp_path: Path) -> None:
    params = RADIO_PRESETS["firmware"]
    out = export_policy("uchain-k", "crazyflie-app", tmp_path / "app", radio="firmware")
    periods = _periods()
    report = _run_fake(out, tmp_path, periods)
    states = [int(r["state"]) for r in report]
    assert states[0] == IDLE and FLYING in states and states[-1] == IDLE
    assert [s for k, s in enumerate(states) if k == 0 or s != states[k - 1]] == [
        IDLE, TAKING_OFF, FLYING, LANDING, IDLE]

    relay = OnboardStep(params, "uchain-k")
    seen_rules = set()
    for k, x in enumerate(_reference_inputs(periods, report)):
        want = relay.step(x)
        got = report[k]
        assert got["front"] == HEAD_ID and got["back"] == BASE_ID, "relay 2 on the ground is no neighbour"
        np.testing.assert_allclose(got["cmd"], want.command_mps, atol=1e-4, err_msg=f"period {k}")
        for side, name in ((0, "Front"), (1, "Back")):
            est = relay.state.estimate_db[side] if relay.state.initialised[side] else 0.0
            np.testing.assert_allclose(got[f"filt{name}"], est, atol=1e-4, err_msg=f"period {k}")
            assert got[f"lost{name}"] == want.observation[OBS_INDEX[f"{name.lower()}_lost"]]
        if x[INPUT_INDEX["active"]] and states[k] == FLYING:
            assert got["vx"] == pytest.approx(got["cmd"]) and got["z"] == pytest.approx(HOVER_HEIGHT_M)
            seen_rules.add("hover" if got["lostFront"] else "move" if got["cmd"] else "still")
        if states[k] == TAKING_OFF and got["setpoints"]:
            assert got["vx"] == 0 and 0 < got["z"] <= HOVER_HEIGHT_M
        assert got["broadcasts"] == 1 and got["size"] <= P2P_MAX_DATA_SIZE
        assert got["magic"] == 0x55 and got["sender"] == 1 and got["sent_state"] == states[k]
        assert got["sent_speed"] == pytest.approx(0.05)
    assert {"hover", "move"} <= seen_rules, seen_rules
    landed = report[-1]
    assert landed["zmode"] == 0 and landed["z"] == 0, "after landing the motors get a stop setpoint"
