"""``uchain export`` on the command line: outputs, and one-line errors with exit 2 on bad input."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest

from tests.random_policy import random_mlp
from uchain_marl.deploy import export as export_module
from uchain_marl.deploy.export import add_export_parser


def _run(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="uchain")
    add_export_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["export", *argv])
    return args.func(args)


def _one_line_error(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert "Traceback" not in err
    return err


@pytest.fixture()
def policy_file(tmp_path: Path) -> Path:
    return random_mlp(np.random.default_rng(0), hidden=(8,)).save(tmp_path / "policy" / "net")


@pytest.mark.parametrize("fmt, expected", [
    ("c", {"uchain_config.h", "uchain_step.h", "uchain_step.c", "uchain_policy.c",
           "uchain_host_harness.c", "Makefile", "README.md", "manifest.json"}),
    ("crazyflie-app", {"Makefile", "Kbuild", "app-config", "README.md", "manifest.json", "src"}),
])
def test_export_writes_the_format(fmt: str, expected: set, tmp_path: Path, capsys) -> None:
    assert _run(["--policy", "uchain-t5", "--format", fmt, "--out", str(tmp_path / "out")]) == 0
    assert {p.name for p in (tmp_path / "out").iterdir()} == expected
    manifest = json.loads((tmp_path / "out" / "manifest.json").read_text())
    assert manifest["policy"]["name"] == "uchain-t5" and manifest["radio"]["name"] == "firmware"
    assert "wrote" in capsys.readouterr().out
    assert [p.name for p in tmp_path.iterdir()] == ["out"], "no staging folder is left behind"


def test_export_onnx_of_a_policy_file(policy_file: Path, tmp_path: Path) -> None:
    out = tmp_path / "onnx"
    assert _run(["--policy", str(policy_file), "--format", "onnx", "--out", str(out)]) == 0
    assert {p.name for p in out.iterdir()} == {"policy.onnx", "manifest.json"}


def test_radio_preset_is_chosen_on_the_command_line(tmp_path: Path) -> None:
    out = tmp_path / "c"
    assert _run(["--policy", "uchain-k", "--format", "c", "--out", str(out), "--radio", "paper"]) == 0
    assert "#define UCHAIN_CONTROL_DT_S 0.2f" in (out / "uchain_config.h").read_text()
    overrides = tmp_path / "radio.json"
    overrides.write_text(json.dumps({"preset": "firmware", "rssi_lost_db": 68.0}))
    out = tmp_path / "c2"
    assert _run(["--policy", "uchain-k", "--format", "c", "--out", str(out), "--radio", str(overrides)]) == 0
    assert "#define UCHAIN_DEFAULT_RSSI_LOST_DB 68.0f" in (out / "uchain_config.h").read_text()


def test_unknown_policy_name(tmp_path: Path, capsys) -> None:
    assert _run(["--policy", "uchain-kk", "--format", "c", "--out", str(tmp_path / "out")]) == 2
    err = _one_line_error(capsys)
    assert "unknown policy" in err and "uchain-k" in err
    assert not (tmp_path / "out").exists()


def test_policy_file_with_wrong_shapes(policy_file: Path, tmp_path: Path, capsys) -> None:
    weights = policy_file.with_suffix(".npz")
    with np.load(weights) as data:
        arrays = {k: data[k] for k in data.files}
    arrays["w0"] = arrays["w0"][:, :5]
    np.savez(weights, **arrays)
    assert _run(["--policy", str(policy_file), "--format", "c", "--out", str(tmp_path / "out")]) == 2
    assert "expected a weight" in _one_line_error(capsys)
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("which", ["json", "npz"])
def test_corrupt_policy_file(which: str, policy_file: Path, tmp_path: Path, capsys) -> None:
    target = policy_file if which == "json" else policy_file.with_suffix(".npz")
    target.write_bytes(b"\x00garbage{")
    assert _run(["--policy", str(policy_file), "--format", "onnx", "--out", str(tmp_path / "out")]) == 2
    assert "corrupt" in _one_line_error(capsys)
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("fmt", ["c", "crazyflie-app"])
def test_a_scheduled_law_is_refused_not_exported_as_plain_eq12(fmt: str, tmp_path: Path, capsys) -> None:
    # uchain-ma is a UChainPolicy whose momentum and annealing the C law does not have
    assert _run(["--policy", "uchain-ma", "--format", fmt, "--out", str(tmp_path / "out")]) == 2
    assert "without momentum or annealing" in _one_line_error(capsys)
    assert not (tmp_path / "out").exists()


def test_onnx_of_an_analytic_policy(tmp_path: Path, capsys) -> None:
    assert _run(["--policy", "uchain-k", "--format", "onnx", "--out", str(tmp_path / "out")]) == 2
    assert "analytic policy has no network" in _one_line_error(capsys)
    assert not (tmp_path / "out").exists()


def test_bad_radio(tmp_path: Path, capsys) -> None:
    out = str(tmp_path / "out")
    assert _run(["--policy", "uchain-k", "--format", "c", "--out", out, "--radio", "papr"]) == 2
    assert "paper" in _one_line_error(capsys)


def test_existing_folder_with_content_needs_force(tmp_path: Path, capsys) -> None:
    out = tmp_path / "out"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    assert _run(["--policy", "uchain-k", "--format", "c", "--out", str(out)]) == 2
    assert "--force" in _one_line_error(capsys)
    assert [p.name for p in out.iterdir()] == ["notes.txt"]
    assert _run(["--policy", "uchain-k", "--format", "c", "--out", str(out), "--force"]) == 0
    assert not (out / "notes.txt").exists() and (out / "uchain_step.c").exists()
    assert [p.name for p in tmp_path.iterdir()] == ["out"]


def test_empty_existing_folder_is_used(tmp_path: Path) -> None:
    (tmp_path / "out").mkdir()
    assert _run(["--policy", "uchain-k", "--format", "c", "--out", str(tmp_path / "out")]) == 0
    assert (tmp_path / "out" / "uchain_step.c").exists()


def test_out_is_a_file(tmp_path: Path, capsys) -> None:
    (tmp_path / "out").write_text("x")
    assert _run(["--policy", "uchain-k", "--format", "c", "--out", str(tmp_path / "out")]) == 2
    assert "not a folder" in _one_line_error(capsys)


def test_failed_write_leaves_nothing_half_written(tmp_path: Path, capsys, monkeypatch) -> None:
    """A write that fails midway (disk full) leaves neither the output nor a staging folder."""
    out = tmp_path / "out"
    out.mkdir()
    (out / "old.txt").write_text("previous export")
    written = []
    real_write_text = Path.write_text

    def failing_write_text(self, *args, **kwargs):
        written.append(self.name)
        if len(written) == 3:
            raise OSError(28, "No space left on device")
        return real_write_text(self, *args, **kwargs)

    monkeypatch.setattr(Path, "write_text", failing_write_text)
    assert _run(["--policy", "uchain-k", "--format", "c", "--out", str(out), "--force"]) == 2
    assert "No space left" in _one_line_error(capsys)
    monkeypatch.undo()
    assert [p.name for p in out.iterdir()] == ["old.txt"], "the old export is kept whole"
    assert [p.name for p in tmp_path.iterdir()] == ["out"]


def test_formats_are_the_documented_ones() -> None:
    assert export_module.FORMATS == ("onnx", "c", "crazyflie-app")
