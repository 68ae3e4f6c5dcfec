"""Safe loading: learned policies load without unpickling, and the software
Crazyflie binds loopback unless told otherwise.

Each pickle below carries a payload that would create a marker file when
unpickled; the loaders must refuse the file with a PolicyError and the marker
must not exist."""

import inspect
import ipaddress
import json
import pickle
import zipfile

import numpy as np
import pytest

from uchain_marl.cli import build_parser
from uchain_marl.deploy.softcf import SoftCrazyflieServer
from uchain_marl.policies.learned import FORMAT_NAME, FORMAT_VERSION, load_policy
from uchain_marl.policies.registry import PolicyError, make_policy
from uchain_marl.sim.observation import OBS_SIZE, layout_description


class Payload:
    """Unpickling this creates ``marker``."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


def description(weights="policy.npz"):
    return {"format": FORMAT_NAME, "format_version": FORMAT_VERSION, "name": "evil",
            "weights": weights, "observation_layout": layout_description(),
            "normalisation": {"mean": [0.0] * OBS_SIZE, "var": [1.0] * OBS_SIZE},
            "layers": [{"weight": "w0", "bias": "b0", "activation": "linear"}]}


def test_weights_with_a_pickled_object_array_are_refused_unopened(tmp_path):
    marker = tmp_path / "unpickled"
    (tmp_path / "policy.json").write_text(json.dumps(description()))
    evil = np.empty(1, dtype=object)
    evil[0] = Payload(marker)
    np.savez(tmp_path / "policy.npz", w0=evil, b0=np.zeros(1, np.float32))
    with pytest.raises(PolicyError, match="policy.npz"):
        load_policy(tmp_path / "policy.json")
    assert not marker.exists()


@pytest.mark.parametrize("loader", [load_policy, make_policy])
def test_an_sb3_zip_is_not_unpickled(tmp_path, loader):
    """An SB3 checkpoint (a zip holding pickles) given where a policy is expected."""
    marker = tmp_path / "unpickled"
    path = tmp_path / "sb3_model.zip"
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("data", json.dumps({"policy_class": {":serialized:": "gASV"}}))
        zf.writestr("policy.pth", pickle.dumps(Payload(marker)))
        zf.writestr("pytorch_variables.pth", pickle.dumps(Payload(marker)))
    with pytest.raises(PolicyError, match="sb3_model.zip"):
        loader(str(path))
    assert not marker.exists()


def test_a_pickle_named_like_a_policy_description_is_refused(tmp_path):
    marker = tmp_path / "unpickled"
    path = tmp_path / "policy.json"
    path.write_bytes(pickle.dumps(Payload(marker)))
    with pytest.raises(PolicyError, match="policy.json"):
        make_policy(str(path))
    assert not marker.exists()


def test_software_crazyflie_binds_loopback_by_default():
    args = build_parser().parse_args(["sim-crazyflie", "--scenario", "paper-a"])
    assert ipaddress.ip_address(args.host).is_loopback
    default = inspect.signature(SoftCrazyflieServer).parameters["host"].default
    assert ipaddress.ip_address(default).is_loopback
