"""Argument types shared by every ``uchain`` subcommand (argparse ``type=``).

Each rejects a bad value with one line naming it, which argparse turns into a
usage error and exit code 2.
"""

from __future__ import annotations

import argparse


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
    value = _integer(text, allow_exponent=False)
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer, got {value}")
    return value


def positive_int(text: str) -> int:
    return _at_least_one(_integer(text, allow_exponent=False))


def positive_count(text: str) -> int:
    """A positive integer that may be written like 2e7 (timesteps)."""
    return _at_least_one(_integer(text, allow_exponent=True))


def _at_least_one(value: int) -> int:
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {value}")
    return value


def positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}") from None
    if not 0 < value < float("inf"):
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text}")
    return value
