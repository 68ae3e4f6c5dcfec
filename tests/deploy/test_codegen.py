"""Code from data: hostile names and numbers are refused or written inertly by every export."""

from __future__ import annotations

import argparse
import shutil
import subprocess
from importlib import resources
from pathlib import Path
from urllib.parse import unquote

import numpy as np
import onnx
import pytest

from tests.random_policy import random_mlp
from uchain_marl.deploy import codegen
from uchain_marl.deploy.codegen import CodegenError, c_float, c_identifier, c_int, c_string, plain_text
from uchain_marl.deploy.export import ExportError, add_export_parser, export_policy
from uchain_marl.policies.uchain import UChainPolicy

CC = shutil.which("gcc")
#: -std=c99 turns trigraphs on: a ``??/`` left in a comment would splice the next line
CFLAGS = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-Os"]
STUBS = Path(__file__).parent / "firmware_stubs"
#: the firmware's headers use unnamed unions, which -pedantic C99 rejects
APP_CFLAGS = [flag for flag in CFLAGS if flag != "-pedantic"]
INJECTED = "INJECTED"
#: code a name would add to the build if it reached a source unescaped: it prints INJECTED
#: before main runs
CONSTRUCTOR = ('__attribute__((constructor)) static void injected(void) { __builtin_puts("'
               + INJECTED + '"); }')
HOSTILE_NAMES = [
    f"x */ {CONSTRUCTOR} /* y",
    f"line\n{CONSTRUCTOR}\n#define UCHAIN_OBS_SIZE 0\n",
    f"*/\n#include <stdio.h>\n{CONSTRUCTOR}\n/*",
    'quote " and \' and \\ backslash at the end \\',
    "trigraph ??/\n" + CONSTRUCTOR,
    "hash # define and ## paste",
    "nul \x00 byte and \x1b escape and \r return",
    "unicode é ✈ 飞 \u202e reversed",
    "percent %41 dollar ${policy_name} $$",
    "`backtick` <script>alert(1)</script> &amp; [link](x) *bold*",
]
#: a program that prints the bytes of UCHAIN_POLICY_NAME in hex, one per line
NAME_PROBE = r"""
#include <stdio.h>
#include "uchain_config.h"
int main(void)
{
  static const char name[] = UCHAIN_POLICY_NAME;
  size_t i;
  for (i = 0; i + 1 < sizeof name; i++) {
    printf("%02x\n", (unsigned)(unsigned char)name[i]);
  }
  return 0;
}
"""


def _compile(out: Path, sources: list[str], binary: str) -> Path:
    assert CC is not None, "gcc is needed to compile the exported C"
    result = subprocess.run([CC, *CFLAGS, "-o", binary, *sources], cwd=out, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    return out / binary


@pytest.mark.parametrize("name, kind", [*((name, "uchain-k") for name in HOSTILE_NAMES),
                                        *((name, "mlp") for name in HOSTILE_NAMES[:3])])
def test_hostile_name_compiles_inert_and_reads_back(name: str, kind: str, tmp_path: Path) -> None:
    policy = (UChainPolicy(name=name) if kind == "uchain-k"
              else random_mlp(np.random.default_rng(0), hidden=(4,), name=name))
    out = export_policy(policy, "c", tmp_path / "c")
    for path in out.iterdir():
        if path.suffix in (".c", ".h", ".md"):
            text = path.read_text()
            assert name not in text and f'"{INJECTED}"' not in text, path.name
    harness = _compile(out, ["uchain_host_harness.c", "uchain_step.c", "uchain_policy.c"], "harness")
    (tmp_path / "inputs.txt").write_text("reset\n")
    run = subprocess.run([str(harness), str(tmp_path / "inputs.txt")], capture_output=True, text=True,
                         timeout=30)
    assert run.returncode == 0, run.stderr
    assert INJECTED not in run.stdout + run.stderr
    (out / "probe.c").write_text(NAME_PROBE)
    probe = subprocess.run([str(_compile(out, ["probe.c"], "probe"))], capture_output=True, text=True,
                           check=True, timeout=30)
    assert bytes(int(h, 16) for h in probe.stdout.split()) == name.encode("utf-8")


@pytest.mark.parametrize("name", HOSTILE_NAMES[:3], ids=range(3))
def test_hostile_name_in_the_crazyflie_app_compiles_inert(name: str, tmp_path: Path) -> None:
    out = export_policy(UChainPolicy(name=name), "crazyflie-app", tmp_path / "app")
    for path in [*out.iterdir(), *(out / "src").iterdir()]:
        if path.is_file():
            assert name not in path.read_text(), path.name
    templates = resources.files("uchain_marl.deploy") / "templates" / "crazyflie_app"
    for build_file in ("Makefile", "Kbuild", "app-config", "src/Kbuild"):  # they hold no data at all
        assert (out / build_file).read_text() == templates.joinpath(build_file).read_text(), build_file
    for source in sorted((out / "src").glob("*.c")):
        result = subprocess.run([CC, *APP_CFLAGS, "-I", str(out / "src"), "-I", str(STUBS), "-c",
                                 str(source), "-o", str(tmp_path / f"{source.stem}.o")],
                                capture_output=True, text=True)
        assert result.returncode == 0, result.stderr


@pytest.mark.parametrize("name", HOSTILE_NAMES, ids=range(len(HOSTILE_NAMES)))
def test_hostile_name_in_onnx_metadata_is_plain_text(name: str, tmp_path: Path) -> None:
    out = export_policy(random_mlp(np.random.default_rng(0), hidden=(4,), name=name), "onnx",
                        tmp_path / "onnx")
    doc = onnx.load(str(out / "policy.onnx")).doc_string
    head = doc.split(": relay observation")[0]
    assert set(head) <= codegen.PLAIN_CHARACTERS | {"%"}
    assert unquote(head) == name


def test_plain_text_keeps_no_character_that_acts_in_a_target() -> None:
    for name in HOSTILE_NAMES:
        text = plain_text(name, "name")
        for dangerous in ("*", "\\", "?", "#", "\n", "\r", "\x00", '"', "`", "<", "&", "$", "[", "{"):
            assert dangerous not in text
        assert unquote(text) == name
    assert plain_text("uchain-k", "name") == "uchain-k"  # ordinary names read as they are


def test_c_string_escapes_every_byte_outside_the_plain_set() -> None:
    assert c_string("ppo", "name") == '"ppo"'
    assert c_string('a"b\\c??/', "name") == '"a\\042b\\134c\\077\\077/"'
    assert c_string("é\x00", "name") == '"\\303\\251\\000"'


@pytest.mark.parametrize("value, message", [
    (None, "expected a string"), (7, "expected a string"), ("x" * (codegen.MAX_TEXT_CHARS + 1), "at most"),
    ("\ud800", "not valid Unicode"),
])
def test_text_that_cannot_be_made_safe_is_refused(value: object, message: str) -> None:
    for writer in (plain_text, c_string):
        with pytest.raises(CodegenError, match=f"policy name: .*{message}"):
            writer(value, "policy name")


@pytest.mark.parametrize("value", [float("nan"), float("inf"), -float("inf"), 1e39, True, np.bool_(True),
                                   "1.5", None])
def test_c_float_refuses_what_is_not_a_finite_float32(value: object) -> None:
    with pytest.raises(CodegenError, match="^k_db_per_m: "):
        c_float(value, "k_db_per_m")


def test_c_float_and_c_int_write_literals_of_their_type() -> None:
    assert c_float(2, "x") == "2.0f" and c_float(np.float32(0.1), "x") == "0.1f"
    assert float(c_float(1e-7, "x")[:-1]) == pytest.approx(1e-7)
    assert c_int(np.int64(12), "n", 0, 20) == "12"
    for bad in (True, 1.0, "3", 21, -1):
        with pytest.raises(CodegenError, match="^n: "):
            c_int(bad, "n", 0, 20)
    assert c_identifier("rssi_lost_db", "field") == "rssi_lost_db"
    for bad in ("", "1x", "a b", "a*/", "é"):
        with pytest.raises(CodegenError, match="^field: "):
            c_identifier(bad, "field")


def test_non_finite_weights_set_after_loading_are_refused_naming_the_field(tmp_path: Path) -> None:
    mlp = random_mlp(np.random.default_rng(0), hidden=(4,))
    mlp.layers[0][0][0, 0] = np.inf  # the Python API can change a network after its checks
    for fmt in ("c", "crazyflie-app"):
        with pytest.raises(ExportError, match=r"^policy: layers\[0\]\.weight: inf is not a finite"):
            export_policy(mlp, fmt, tmp_path / fmt)
        assert not (tmp_path / fmt).exists()


def test_cli_refuses_an_unwritable_name_with_one_line_naming_the_file(tmp_path: Path, capsys) -> None:
    path = random_mlp(np.random.default_rng(0), hidden=(4,),
                      name="n" * (codegen.MAX_TEXT_CHARS + 1)).save(tmp_path / "long")
    parser = argparse.ArgumentParser(prog="uchain")
    add_export_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["export", "--policy", str(path), "--format", "c",
                              "--out", str(tmp_path / "out")])
    assert args.func(args) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert str(path) in err and "name" in err
    assert not (tmp_path / "out").exists()
