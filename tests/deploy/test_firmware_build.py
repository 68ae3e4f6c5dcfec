"""The exported Crazyflie app built into the real firmware: ``make check-firmware``.

Runs only where a firmware checkout is named by ``CRAZYFLIE_BASE`` (with its
submodules) and ``arm-none-eabi-gcc`` is on PATH: a full cf2 build takes minutes.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from tests.random_policy import random_mlp
from uchain_marl.deploy.export import export_policy

FIRMWARE = os.environ.get("CRAZYFLIE_BASE")
pytestmark = pytest.mark.skipif(
    not FIRMWARE or shutil.which("arm-none-eabi-gcc") is None,
    reason="needs CRAZYFLIE_BASE (a crazyflie-firmware checkout) and arm-none-eabi-gcc on PATH")
#: a cf2 build from scratch on two cores takes about two minutes
BUILD_TIMEOUT_S = 1800
#: the firmware option that makes the app call the supervisor's arming
ARMING_CONFIG = "CONFIG_MOTORS_REQUIRE_ARMING=y"


def _check_firmware(out: Path) -> str:
    jobs = str(os.cpu_count() or 1)
    run = subprocess.run(["make", "-C", str(out), f"-j{jobs}", "check-firmware",
                          f"CRAZYFLIE_BASE={Path(FIRMWARE).resolve()}"],
                         capture_output=True, text=True, timeout=BUILD_TIMEOUT_S)
    assert run.returncode == 0, run.stdout[-4000:] + run.stderr[-4000:]
    assert "warning:" not in run.stdout + run.stderr
    return run.stdout


@pytest.mark.parametrize("policy, arming", [("uchain-k", False), ("mlp", True)])
def test_app_builds_into_the_firmware_and_the_image_holds_it(policy: str, arming: bool,
                                                              tmp_path: Path) -> None:
    spec = random_mlp(np.random.default_rng(0)) if policy == "mlp" else policy
    out = export_policy(spec, "crazyflie-app", tmp_path / "app")
    if arming:
        with open(out / "app-config", "a") as config:
            config.write(f"{ARMING_CONFIG}\n")
    assert "holds the app" in _check_firmware(out)
    def undefined(obj: Path) -> set[str]:
        listing = subprocess.run(["arm-none-eabi-nm", "--undefined-only", str(obj)], capture_output=True,
                                 text=True, check=True).stdout
        return {line.split()[-1] for line in listing.splitlines() if line.strip()}

    calls = undefined(out / "src" / "uchain_app.o")
    assert {"commanderSetSetpoint", "commanderRelaxPriority", "p2pRegisterCB"} <= calls
    assert ("supervisorRequestArming" in calls) == arming
