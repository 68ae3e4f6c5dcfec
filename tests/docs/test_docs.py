"""The README and docs/ as a user reads them: every relative link resolves, and the
README's tested blocks run as written.

A fenced block right after an HTML comment ``<!-- tested: KIND -->`` is run here:

- ``shell``: every line is a ``uchain`` command that must exit 0;
- ``file NAME``: the block's text is written to NAME in a scratch folder, where the
  blocks after it run;
- ``exit 2``: a ``$ uchain ...`` line, then the lines it must print on stderr, with exit
  code 2;
- ``python``: the block runs as a script, with its episodes cut short.

Blocks without the comment (training runs, flights, long evaluations) are not run.
"""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from uchain_marl.envs import uchain_v0
from uchain_marl.eval.metrics import ALL_METRIC_KEYS
from uchain_marl.sim.observation import OBS_FIELDS

ROOT = Path(__file__).resolve().parents[2]
README = ROOT / "README.md"
PAGES = sorted([README, *ROOT.glob("docs/**/*.md")])
#: the README stays a manual: what it is, the set-up, a tour, the results, links
README_MAX_LINES = 250
#: simulated seconds of the README's Python example here (the preset flies 150 s)
EXAMPLE_DURATION_S = 2.0

FENCE = re.compile(r"^```.*?^```[ \t]*$", re.M | re.S)
INLINE_CODE = re.compile(r"`[^`\n]*`")
LINK = re.compile(r"!?\[[^\]\n]*\]\(([^)\s]+)\)")
HEADING = re.compile(r"^(#{1,6})[ \t]+(.+?)[ \t]*#*[ \t]*$", re.M)
TESTED = re.compile(r"^<!-- tested: (?P<kind>[^>]+?) -->\n```[^\n]*\n(?P<body>.*?)^```", re.M | re.S)
#: a docs/ page named in code, a docstring or a data file, with an optional anchor
CITATION = re.compile(r"\bdocs/[\w./-]+\.md(?:#[\w-]+)?")


def _prose(text: str) -> str:
    """The text without fenced blocks and inline code, where links are not links."""
    return INLINE_CODE.sub("", FENCE.sub("", text))


def _slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces to hyphens."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def _anchors(page: Path) -> set[str]:
    seen: dict[str, int] = {}
    out = set()
    for _, title in HEADING.findall(FENCE.sub("", page.read_text())):
        slug = _slug(title)
        count = seen.get(slug, 0)
        seen[slug] = count + 1
        out.add(slug if count == 0 else f"{slug}-{count}")
    return out


def _broken(target: str, base: Path) -> str | None:
    """Why a relative link from a page in ``base`` does not resolve, or None."""
    path_text, _, anchor = target.partition("#")
    path = (base / path_text).resolve() if path_text else None
    if path is not None and not path.is_relative_to(ROOT):
        return "leaves the repository"
    page = path
    if page is not None and not page.exists():
        return "no such file"
    if anchor and page is not None and page.suffix == ".md" and anchor not in _anchors(page):
        return f"no heading with anchor #{anchor}"
    return None


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_relative_links_resolve(page: Path) -> None:
    problems = []
    for target in LINK.findall(_prose(page.read_text())):
        if re.match(r"[a-z]+:", target):
            continue  # an absolute URL
        if target.startswith("#"):
            why = None if target[1:] in _anchors(page) else f"no heading with anchor {target}"
        else:
            why = _broken(target, page.parent)
        if why:
            problems.append(f"{target}: {why}")
    assert not problems, problems


def test_code_citations_of_docs_resolve() -> None:
    """Docstrings, comments and data files that cite a docs/ page (and anchor) point at one."""
    files = [*ROOT.glob("uchain_marl/**/*.py"), *ROOT.glob("uchain_marl/**/*.json"),
             *ROOT.glob("benchmarks/*.py"), *ROOT.glob("tests/**/*.py")]
    problems = []
    for path in files:
        for citation in CITATION.findall(path.read_text()):
            why = _broken(citation, ROOT)
            if why:
                problems.append(f"{path.relative_to(ROOT)}: {citation}: {why}")
    assert not problems, problems


def test_readme_is_a_manual() -> None:
    text = README.read_text()
    assert len(text.splitlines()) <= README_MAX_LINES
    assert "../shared" not in "".join(p.read_text() for p in PAGES)


def test_observation_fields_are_documented_in_order() -> None:
    rows = re.findall(r"^\| (\d+) \| `(\w+)` \|", (ROOT / "docs/training.md").read_text(), re.M)
    assert [(int(i), name) for i, name in rows] == [(i, name) for i, (name, _) in enumerate(OBS_FIELDS)]


def test_metric_keys_are_documented_in_order() -> None:
    text = (ROOT / "docs/model.md").read_text()
    section = text.split("### metrics.json", 1)[1].split("\n#", 1)[0]
    assert tuple(re.findall(r"`(\w+)`", section.split("in this order", 1)[1])) == ALL_METRIC_KEYS


def _tested_blocks() -> list[tuple[str, str]]:
    return [(m["kind"], m["body"]) for m in TESTED.finditer(README.read_text())]


def _uchain(args: list[str], cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    return subprocess.run([sys.executable, "-m", "uchain_marl.cli", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=120)


def test_readme_marks_its_tested_blocks() -> None:
    kinds = [kind.split()[0] for kind, _ in _tested_blocks()]
    assert sorted(set(kinds)) == ["exit", "file", "python", "shell"], kinds


def test_readme_commands_run(tmp_path: Path) -> None:
    for kind, body in _tested_blocks():
        if kind.startswith("file "):
            (tmp_path / kind.split(maxsplit=1)[1]).write_text(body)
        elif kind == "shell":
            for line in body.splitlines():
                words = shlex.split(line, comments=True)
                assert words[0] == "uchain", line
                done = _uchain(words[1:], tmp_path)
                assert done.returncode == 0 and done.stdout.strip(), (line, done.stderr)
        elif kind.startswith("exit "):
            command, *expected = body.strip().splitlines()
            words = shlex.split(command.removeprefix("$ "))
            assert words[0] == "uchain", command
            done = _uchain(words[1:], tmp_path)
            assert done.returncode == int(kind.split()[1]), (command, done.stderr)
            assert done.stderr.strip().splitlines() == expected


def test_readme_python_example_runs(monkeypatch: pytest.MonkeyPatch) -> None:
    """The environment example, as written, on a short episode (numpy backend: no compile)."""
    full = uchain_v0.parallel_env

    def short(*args, **kwargs):
        return full(*args, **{**kwargs, "duration_s": EXAMPLE_DURATION_S, "backend": "numpy"})

    monkeypatch.setattr(uchain_v0, "parallel_env", short)
    (code,) = [body for kind, body in _tested_blocks() if kind == "python"]
    namespace: dict = {"__name__": "readme_example"}
    exec(compile(code, str(README), "exec"), namespace)  # noqa: S102 - the README's own example
    assert not namespace["env"].agents
    assert namespace["trace"].arrays["time_s"][-1] == pytest.approx(EXAMPLE_DURATION_S)
