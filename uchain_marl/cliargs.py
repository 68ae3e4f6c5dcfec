"""Argument types shared by every ``uchain`` subcommand (argparse ``type=``).

Each rejects a bad value with one line naming it, which argparse turns into a
usage error and exit code 2 (:class:`OneLineParser` prints that one line, and no
usage block). Bounds are those of :mod:`uchain_marl.limits` (docs/limits.md).
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
from typing import NoReturn

from . import limits
from .errors import UChainError

#: the longest file name where the file system does not say (POSIX systems' usual NAME_MAX)
DEFAULT_NAME_MAX_BYTES = 255


def _integer(text: str, allow_exponent: bool) -> int:
    try:
        if allow_exponent and "e" in text.lower():
            as_float = float(text)
            if not as_float.is_integer():
                raise ValueError
            return int(as_float)
        return int(text)
    except (ValueError, OverflowError):
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None


def nonneg_int(text: str) -> int:
    """An integer in [0, limits.MAX_FLAG_COUNT]."""
    return _within(_integer(text, allow_exponent=False), 0, limits.MAX_FLAG_COUNT)


def positive_int(text: str) -> int:
    """An integer in [1, limits.MAX_FLAG_COUNT]."""
    return _within(_integer(text, allow_exponent=False), 1, limits.MAX_FLAG_COUNT)


def workers(text: str) -> int:
    """A number of worker processes, 1 .. limits.MAX_WORKERS."""
    return _within(_integer(text, allow_exponent=False), 1, limits.MAX_WORKERS)


def positive_count(text: str) -> int:
    """A positive integer that may be written like 2e7 (timesteps), at most limits.MAX_TIMESTEPS."""
    return _within(_integer(text, allow_exponent=True), 1, limits.MAX_TIMESTEPS)


def _within(value: int, low: int, high: int) -> int:
    if not low <= value <= high:
        raise argparse.ArgumentTypeError(f"expected an integer in [{low}, {high}], got {limits.shown(value)}")
    return value


def positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}") from None
    if not 0 < value < float("inf"):
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text}")
    return value


def seed(text: str) -> int:
    """A seed, 0 .. limits.MAX_SEED."""
    return _within(_integer(text, allow_exponent=False), 0, limits.MAX_SEED)


def duration_s(text: str) -> float:
    """A duration in seconds, in (0, limits.MAX_DURATION_S]."""
    value = positive_float(text)
    if value > limits.MAX_DURATION_S:
        raise argparse.ArgumentTypeError(f"expected at most {limits.MAX_DURATION_S:g} s, got {text}")
    return value


def check_seed_span(first: int, count: int, flag: str) -> None:
    """Refuse ``count`` consecutive seeds from ``first`` that pass limits.MAX_SEED."""
    if first + count - 1 > limits.MAX_SEED:
        raise UChainError(f"{flag}: {count} seeds from {first} pass the largest seed, 2**63 - 1")


def output_folder(text: str) -> Path:
    """A folder that can be created or reused: not an existing file, not under one, every
    part a name the file system takes (at most NAME_MAX bytes, no NUL)."""
    if not text or "\0" in text:
        raise argparse.ArgumentTypeError(f"expected a folder path, got {limits.shown(text)}")
    path = Path(text)
    name_max = _name_max(path)
    for part in path.parts:
        if len(os.fsencode(part)) > name_max:
            raise argparse.ArgumentTypeError(f"{limits.shown(text)}: a part of the path is longer "
                                             f"than {name_max} bytes")
    for folder in (path, *path.parents):
        if folder.exists() and not folder.is_dir():
            raise argparse.ArgumentTypeError(f"{folder} exists and is not a folder")
    return path


def _name_max(path: Path) -> int:
    """The longest file name, in bytes, on the file system of path's nearest existing folder."""
    for folder in (*path.parents, Path(".")):
        try:
            if folder.is_dir():
                return os.pathconf(folder, "PC_NAME_MAX")
        except (OSError, ValueError, AttributeError):
            continue
    return DEFAULT_NAME_MAX_BYTES


class OneLineParser(argparse.ArgumentParser):
    """An argument parser whose errors are one line, ``PROG: error: MESSAGE``, exit code 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {limits.one_line(message)} (see {self.prog} --help)\n")
