"""Input limits and the strict checks every user file and flag goes through (docs/limits.md).

One place holds every documented bound (episode length, control period, sub-steps,
relays, centerline points, file size, names, seeds, speeds) and the helpers that
enforce them on values read from JSON files or the command line:

* :func:`read_json` reads a JSON file no larger than ``MAX_JSON_FILE_BYTES`` and
  nested no deeper than ``MAX_JSON_DEPTH``; anything else it cannot use (not a
  regular file, bad bytes, bad syntax, an integer of thousands of digits) is one
  error naming the file;
* :func:`number` and :func:`integer` accept only JSON numbers (a bool or a string
  is not a number), finite, within the field's range;
* :func:`check_name` holds names (of scenarios and policies) to ``NAME_PATTERN``,
  so that a name is safe wherever it goes: output folder names, generated sources,
  one-line messages;
* :func:`path_component` turns any text into a safe single folder name.

Each helper raises the error class its caller passes (a :class:`UChainError`
subclass, or ``ValueError`` for library dataclasses), with a message
``WHERE: what is wrong, got VALUE``.
"""

from __future__ import annotations

import difflib
import hashlib
import json
import math
import os
import re
import stat
from importlib import resources
from pathlib import Path
from typing import Any

from .errors import UChainError

#: the largest JSON file (scenario, policy description, training config) read, bytes
MAX_JSON_FILE_BYTES = 4 * 2**20
#: the deepest nesting of objects and lists in a JSON file
MAX_JSON_DEPTH = 32
#: the longest episode, seconds of simulated time (a day)
MAX_DURATION_S = 86_400.0
#: the shortest and the longest control period, seconds (100 Hz to 0.1 Hz)
MIN_CONTROL_DT_S = 0.01
MAX_CONTROL_DT_S = 10.0
#: the most control steps in one episode (duration / control period)
MAX_EPISODE_STEPS = 1_000_000
#: the most physics sub-steps per control step
MAX_PHYSICS_SUBSTEPS = 64
#: the largest relay pool
MAX_RELAYS = 32
#: the most faults a scenario may script
MAX_FAULTS = 64
#: the most centerline points of a tunnel
MAX_CENTERLINE_POINTS = 1000
#: the largest coordinate, abscissa or length in a map, metres
MAX_COORDINATE_M = 100_000.0
#: the widest tunnel or room, metres
MAX_WIDTH_M = 100.0
#: the fastest speed a file may ask for (head, relays, faults), m/s
MAX_SPEED_MPS = 10.0
#: the largest count a flag takes (--replicates, --seeds, a log period in ms)
MAX_FLAG_COUNT = 1_000_000
#: the most worker processes a command may start
MAX_WORKERS = 256
#: the most relay timesteps of a training run (--timesteps, a config's total_timesteps)
MAX_TIMESTEPS = 10**12
#: seeds are 0 .. MAX_SEED (numpy's int64 seeds)
MAX_SEED = 2**63 - 1
#: names: a letter or digit, then letters, digits, "_", "." or "-"; 64 characters at most
MAX_NAME_CHARS = 64
NAME_PATTERN = re.compile(rf"[A-Za-z0-9][A-Za-z0-9_.-]{{0,{MAX_NAME_CHARS - 1}}}")
#: learned policies: the most layers, the widest layer, the most members of a weights file
MAX_POLICY_LAYERS = 16
MAX_POLICY_WIDTH = 1024
MAX_POLICY_MEMBERS = 64
#: the largest normalisation epsilon and clip of a learned policy
MAX_NORMALISATION_EPSILON = 1.0
MAX_NORMALISATION_CLIP = 1e6
#: the longest free-text field (a scenario's description), characters
MAX_TEXT_CHARS = 2000
#: the longest folder name :func:`path_component` makes, characters (file systems allow 255 bytes)
MAX_PATH_COMPONENT_CHARS = 128
#: characters of a value shown in an error message
SHOWN_CHARS = 60
#: hex digits of the hash that keeps truncated folder names distinct
PATH_HASH_CHARS = 12


def shown(value: Any) -> str:
    """A short one-line rendering of a value for an error message (never the whole of a
    huge string or integer)."""
    if isinstance(value, int) and not isinstance(value, bool) and value.bit_length() > 64:
        return f"an integer of about {int(value.bit_length() * math.log10(2)) + 1} digits"
    if isinstance(value, str | list | dict) and len(value) > SHOWN_CHARS:
        return f"{type(value).__name__} of length {len(value)}: {repr(value)[:SHOWN_CHARS]}..."
    text = repr(value)
    return text if len(text) <= SHOWN_CHARS else text[:SHOWN_CHARS] + "..."


def one_line(message: str) -> str:
    """``message`` on one line: every character that is not printable (line feeds, carriage
    returns, the other line separators, control characters, from names in it) escaped as
    Python would write it in a string literal."""
    if message.isprintable():
        return message
    return "".join(ch if ch.isprintable() else ch.encode("unicode_escape").decode("ascii") for ch in message)


def key_text(key: Any) -> str:
    """A JSON key as it appears in a field path: itself when it is short printable text,
    else quoted and cut like :func:`shown` (a key holding a newline stays on one line)."""
    if isinstance(key, str) and key.isprintable() and len(key) <= SHOWN_CHARS:
        return key
    return shown(key)


def _rule(minimum: float | None, maximum: float | None, above: bool) -> str:
    if minimum is not None and maximum is not None:
        return f"in {'(' if above else '['}{minimum:g}, {maximum:g}]"
    if minimum is not None:
        return f"{'>' if above else '>='} {minimum:g}"
    if maximum is not None:
        return f"<= {maximum:g}"
    return "finite"


def number(value: Any, where: str, error: type[ValueError], minimum: float | None = None,
           maximum: float | None = None, above: bool = False) -> float:
    """``value`` as a float when it is a JSON number (int or float, not bool), finite, and
    within [minimum, maximum] (``above``: strictly greater than ``minimum``)."""
    rule = _rule(minimum, maximum, above)
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise error(f"{where}: must be a number {rule}, got {shown(value)}")
    try:
        as_float = float(value)
    except OverflowError:
        raise error(f"{where}: must be a number {rule}, got {shown(value)}") from None
    if not math.isfinite(as_float):
        raise error(f"{where}: must be finite, got {shown(value)}")
    too_low = minimum is not None and (as_float <= minimum if above else as_float < minimum)
    if too_low or (maximum is not None and as_float > maximum):
        raise error(f"{where}: must be {rule}, got {shown(value)}")
    return as_float


def integer(value: Any, where: str, error: type[ValueError], minimum: int | None = None,
            maximum: int | None = None) -> int:
    """``value`` when it is a JSON integer (not a bool, not 2.0) within [minimum, maximum]."""
    if isinstance(value, bool) or not isinstance(value, int) \
            or (minimum is not None and value < minimum) or (maximum is not None and value > maximum):
        span = ("" if minimum is None and maximum is None else
                f" in [{minimum}, {maximum}]" if minimum is not None and maximum is not None else
                f" >= {minimum}" if minimum is not None else f" <= {maximum}")
        raise error(f"{where}: must be an integer{span}, got {shown(value)}")
    return value


def seed(value: Any, where: str, error: type[ValueError]) -> int:
    """A seed: an integer in [0, MAX_SEED]."""
    return integer(value, where, error, 0, MAX_SEED)


def check_name(value: Any, where: str, error: type[ValueError]) -> str:
    """``value`` when it is a name matching NAME_PATTERN."""
    if not isinstance(value, str) or not NAME_PATTERN.fullmatch(value):
        raise error(f"{where}: must be a name of 1 to {MAX_NAME_CHARS} letters, digits, '_', '.' "
                    f"or '-' starting with a letter or digit, got {shown(value)}")
    return value


def safe_name(label: str, fallback: str) -> str:
    """A name matching NAME_PATTERN made from ``label`` (a file's stem): characters outside the
    set become "_", the ends lose ".", "_" and "-", and it is cut to MAX_NAME_CHARS; ``fallback``
    when nothing is left."""
    name = re.sub(r"[^A-Za-z0-9_.-]", "_", label).strip("._-")[:MAX_NAME_CHARS].rstrip("._-")
    return name or fallback


def text(value: Any, where: str, error: type[ValueError]) -> str:
    """A free-text field: a string of at most MAX_TEXT_CHARS characters."""
    if not isinstance(value, str) or len(value) > MAX_TEXT_CHARS:
        raise error(f"{where}: must be a string of at most {MAX_TEXT_CHARS} characters, "
                    f"got {shown(value)}")
    return value


def path_component(label: str) -> str:
    """A single safe folder name for ``label``: every character outside NAME_PATTERN's set
    becomes "_", a leading "." or "-" is dropped, and a label longer than
    MAX_PATH_COMPONENT_CHARS keeps its start and gains a hash of the whole (distinct labels
    stay distinct)."""
    safe = re.sub(r"[^A-Za-z0-9_.-]", "_", label).lstrip(".-") or "_"
    if len(safe) <= MAX_PATH_COMPONENT_CHARS and safe == label:
        return safe
    digest = hashlib.sha256(label.encode("utf-8", "surrogatepass")).hexdigest()[:PATH_HASH_CHARS]
    return f"{safe[:MAX_PATH_COMPONENT_CHARS - PATH_HASH_CHARS - 1]}-{digest}"


def json_depth_exceeds(data: Any, depth: int = MAX_JSON_DEPTH) -> bool:
    """Whether objects and lists nest deeper than ``depth`` in ``data`` (no recursion)."""
    level = [data]
    for _ in range(depth + 1):
        level = [child for node in level if isinstance(node, dict | list)
                 for child in (node.values() if isinstance(node, dict) else node)]
        if not level:
            return False
    return any(isinstance(node, dict | list) for node in level)


def check_depth(data: Any, where: str, error: type[ValueError]) -> None:
    """Refuse objects and lists nested deeper than MAX_JSON_DEPTH."""
    if json_depth_exceeds(data):
        raise error(f"{where}: objects and lists nest deeper than {MAX_JSON_DEPTH} levels")


def read_json(path: str | Path, error: type[UChainError], problem: str = "") -> Any:
    """The JSON value in the regular file ``path`` (at most MAX_JSON_FILE_BYTES, nesting at
    most MAX_JSON_DEPTH); any problem is one ``error`` naming the file (``PATH: PROBLEM
    what`` when the contents are the problem)."""
    path = Path(path)
    where = f"{path}: {problem}"
    try:
        # non-blocking: opening a FIFO must not wait for a writer (it is refused below)
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
        with os.fdopen(fd, "rb") as fh:
            if not stat.S_ISREG(os.fstat(fd).st_mode):
                raise error(f"{path}: not a regular file")
            raw = fh.read(MAX_JSON_FILE_BYTES + 1)
    except FileNotFoundError:
        raise error(f"{path}: no such file") from None
    except (OSError, ValueError) as exc:  # unreadable, a name too long, a NUL byte
        raise error(f"{shown(str(path))}: cannot read: {getattr(exc, 'strerror', None) or exc}") from None
    if len(raw) > MAX_JSON_FILE_BYTES:
        raise error(f"{path}: larger than {MAX_JSON_FILE_BYTES // 2**20} MiB, the most a JSON "
                    f"input may be")
    try:
        data = json.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise error(f"{where}not UTF-8 text (byte {exc.start})") from None
    except json.JSONDecodeError as exc:
        raise error(f"{where}not valid JSON: {exc.msg} at line {exc.lineno} column {exc.colno}") \
            from None
    except RecursionError:
        raise error(f"{where}objects and lists nest deeper than {MAX_JSON_DEPTH} levels") from None
    except ValueError as exc:  # an integer too long to convert
        raise error(f"{where}not usable JSON: {str(exc).splitlines()[0]}") from None
    if json_depth_exceeds(data):
        raise error(f"{where}objects and lists nest deeper than {MAX_JSON_DEPTH} levels")
    return data


def packaged_names(folder: str) -> list[str]:
    """Names of the JSON files shipped in the package folder ``uchain_marl/FOLDER``."""
    files = resources.files("uchain_marl") / folder
    return sorted(p.name[:-5] for p in files.iterdir() if p.name.endswith(".json"))


def read_named_json(spec: str, folder: str, kind: str, error: type[UChainError]) -> tuple[Any, Path, bool]:
    """The JSON of a shipped file named ``spec`` (``uchain_marl/FOLDER/SPEC.json``) or else of
    the file at path ``spec``, with its path and whether it was shipped. A spec that is
    neither is one ``error``: ``SPEC: no such KIND or file``, with the closest shipped name."""
    names = packaged_names(folder)
    if spec in names:
        path = Path(str(resources.files("uchain_marl") / folder / f"{spec}.json"))
        return json.loads(path.read_text()), path, True
    path = Path(spec)
    try:
        found = path.exists()
    except (OSError, ValueError) as exc:  # a name too long, a NUL byte
        raise error(f"{shown(spec)}: not a usable path ({exc})") from None
    if not found:
        close = difflib.get_close_matches(spec, names, n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise error(f"{spec}: no such {kind} or file{hint}; {kind}s: {', '.join(names)}")
    return read_json(path, error), path, False
