"""Benchmark suites: named sets of scenario families with fixed seed splits (docs/suites.md).

A suite is a JSON file (the shipped ones in ``uchain_marl/suites/``) naming its
families, each a scenario preset name or an inline scenario object, and the
number of test seeds each family is evaluated on:

```json
{"name": "heldout", "description": "...", "test_seeds": 20,
 "families": {"zigzag-4": {...scenario...}, "serpentine": "serpentine-random"}}
```

A family's episodes draw their tunnels from the episode seed
(``Scenario.tunnel_for_seed``), and every family shares the seed splits of
:data:`SPLITS`, which never overlap: training draws from ``train`` only,
model selection and tuning use ``validation``, and reported results use
``test``. A family is a scenario wherever one is named, as
``suite:SUITE/FAMILY`` (:func:`uchain_marl.sim.scenario.load_scenario` resolves
it), so training can fly a family's tunnels on the train split.

This module reads and checks suite files; turning a family into a validated
scenario is the scenario loader's (it imports this module, not the reverse).
"""

from __future__ import annotations

import difflib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .. import limits
from ..errors import ScenarioError

#: the seed splits, [first, end) per split; the same for every family, never overlapping
SPLITS: dict[str, tuple[int, int]] = {
    "train": (0, 1_000_000_000),
    "validation": (1_000_000_000, 2_000_000_000),
    "test": (6_000_000_000, 7_000_000_000),
}
#: the policies a suite is evaluated for unless others are named (the learned one and the
#: analytic ones it is held against)
SUITE_POLICIES = ("ppo", "uchain-k", "uchain-t0", "uchain-ma")
#: the splits an evaluation may run (training's own split is not one)
EVAL_SPLITS = ("test", "validation")
#: how a family is named as a scenario: ``suite:SUITE/FAMILY``
SUITE_PREFIX = "suite:"
FAMILY_SEPARATOR = "/"
SUITE_KEYS = {"name", "description", "test_seeds", "families"}
#: the most families of one suite
MAX_FAMILIES = 64
#: the folder of the shipped suites, inside the package
SUITES_FOLDER = "suites"


class SuiteError(ScenarioError):
    """A suite file, suite name or family reference that cannot be used (names the field)."""


@dataclass(frozen=True)
class Suite:
    """A validated suite: ``families`` maps each family's name to its scenario (a preset
    name or a scenario object, checked as a scenario when the family is loaded)."""

    name: str
    description: str
    test_seeds: int
    families: dict[str, str | dict]
    path: Path
    #: how the suite is named in scenario references (its name, or its file's path)
    spec: str

    def family(self, name: str) -> str | dict:
        """A family's scenario spec (raises :class:`SuiteError` naming the closest family)."""
        if name not in self.families:
            close = difflib.get_close_matches(name, sorted(self.families), n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise SuiteError(f"{self.spec}: families.{limits.key_text(name)}: no such family{hint}; "
                             f"families: {', '.join(self.families)}")
        return self.families[name]

    def family_source(self, name: str) -> str:
        """Where a family's problems are reported: the suite file and the field."""
        return f"{self.path}: families.{name}"

    def references(self) -> tuple[str, ...]:
        """``suite:SUITE/FAMILY`` for every family, in the file's order."""
        return tuple(f"{SUITE_PREFIX}{self.spec}{FAMILY_SEPARATOR}{name}" for name in self.families)


def suite_names() -> list[str]:
    """Names of the suites shipped in the package."""
    return limits.packaged_names(SUITES_FOLDER)


def split_seeds(split: str, count: int) -> list[int]:
    """The first ``count`` seeds of ``split``, raising :class:`SuiteError` when the split is
    unknown or the seeds would leave it."""
    if split not in SPLITS:
        raise SuiteError(f"split: must be one of {', '.join(SPLITS)}, got {limits.shown(split)}")
    start = SPLITS[split][0]
    check_in_split(start, count, split, "seeds", SuiteError)
    return list(range(start, start + count))


def check_in_split(first: int, count: int, split: str, where: str, error: type[ValueError]) -> None:
    """Raise ``error`` naming ``where`` unless seeds ``first .. first + count - 1`` all lie in
    ``split`` (no seeds at all always do)."""
    low, high = SPLITS[split]
    if count > 0 and not (low <= first and first + count <= high):
        raise error(f"{where}: seeds {first} .. {first + count - 1} leave the {split} split "
                    f"[{low}, {high})")


def is_family_reference(spec: Any) -> bool:
    """Whether a scenario spec names a suite family (``suite:SUITE/FAMILY``)."""
    return isinstance(spec, str) and spec.startswith(SUITE_PREFIX)


def parse_reference(spec: str) -> tuple[Suite, str]:
    """The suite and family name of ``suite:SUITE/FAMILY`` (SUITE a shipped name or a path)."""
    body = spec[len(SUITE_PREFIX):]
    suite_spec, separator, family = body.rpartition(FAMILY_SEPARATOR)
    if not separator or not suite_spec or not family:
        raise SuiteError(f"{limits.shown(spec)}: a family is named "
                         f"{SUITE_PREFIX}SUITE{FAMILY_SEPARATOR}FAMILY")
    suite = load_suite(suite_spec)
    suite.family(family)
    return suite, family


def load_suite(spec: str | Path) -> Suite:
    """A shipped suite by name, or a suite file by path."""
    text_spec = str(spec)
    data, path, _ = limits.read_named_json(text_spec, SUITES_FOLDER, "suite", SuiteError)
    return parse_suite(data, path, text_spec)


def parse_suite(data: Any, path: Path, spec: str) -> Suite:
    """Validate a suite object read from ``path``."""
    if not isinstance(data, dict):
        raise SuiteError(f"{path}: a suite must be a JSON object")
    limits.check_depth(data, str(path), SuiteError)
    for key in sorted(set(data) - SUITE_KEYS):
        close = difflib.get_close_matches(key, sorted(SUITE_KEYS), n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise SuiteError(f"{path}: {limits.key_text(key)}: unknown key{hint}")
    for key in ("name", "test_seeds", "families"):
        if key not in data:
            raise SuiteError(f"{path}: {key}: missing required key")
    name = limits.check_name(data["name"], f"{path}: name", SuiteError)
    description = limits.text(data.get("description", ""), f"{path}: description", SuiteError)
    test_low, test_high = SPLITS["test"]
    test_seeds = limits.integer(data["test_seeds"], f"{path}: test_seeds", SuiteError, 1,
                                test_high - test_low)
    families = data["families"]
    if not isinstance(families, dict) or not 1 <= len(families) <= MAX_FAMILIES:
        raise SuiteError(f"{path}: families: must be an object of 1 to {MAX_FAMILIES} families, "
                         f"got {limits.shown(families)}")
    for family, scenario in families.items():
        where = f"{path}: families.{limits.key_text(family)}"
        limits.check_name(family, where, SuiteError)
        if is_family_reference(scenario):
            raise SuiteError(f"{where}: a family is a preset name or a scenario object, "
                             f"not another suite's family")
        if not isinstance(scenario, str | dict):
            raise SuiteError(f"{where}: must be a preset name or a scenario object, "
                             f"got {limits.shown(scenario)}")
    return Suite(name, description, test_seeds, dict(families), path, spec)
