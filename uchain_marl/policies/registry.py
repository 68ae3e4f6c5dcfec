"""Policy names -> Policy objects (``uchain policies`` lists them)."""

from __future__ import annotations

import difflib
from collections.abc import Callable

from ..errors import UChainError
from .base import Policy
from .uchain import T5_TOLERANCE_DB, FirmwarePolicy, ScheduledUChainPolicy, UChainPolicy


class PolicyError(UChainError):
    """Unknown policy name or unusable policy file."""


_BUILTIN: dict[str, tuple[Callable[[], Policy], str]] = {
    "uchain-k": (lambda: UChainPolicy("uchain-k", "filtered"),
                 "U-Chain: Eq. 12 on Kalman-filtered RSSI (the paper's algorithm)"),
    "uchain-t0": (lambda: UChainPolicy("uchain-t0", "raw"),
                  "Eq. 12 on raw RSSI, no filtering (paper T0)"),
    "uchain-t5": (lambda: UChainPolicy("uchain-t5", "raw", tolerance_db=T5_TOLERANCE_DB),
                  "Eq. 12 on raw RSSI, moving only beyond a 5 dB difference (paper T5)"),
    "uchain-firmware": (FirmwarePolicy,
                        "the authors' Crazyflie firmware: bang-bang 0.3 m/s, 1.5 dB dead band"),
    "uchain-ma": (ScheduledUChainPolicy,
                  "extension: Eq. 12 with momentum 0.7 and a gain annealed by the time balanced (2 s)"),
}
#: extra entries registered by other modules (e.g. the shipped learned policy)
_EXTRA: dict[str, tuple[Callable[[], Policy], str]] = {}


def register_policy(name: str, factory: Callable[[], Policy], description: str) -> None:
    _EXTRA[name] = (factory, description)


def policy_names() -> dict[str, str]:
    """Name -> one-line description of every available policy."""
    _load_plugins()
    return {name: desc for name, (_, desc) in {**_BUILTIN, **_EXTRA}.items()}


def _load_plugins() -> None:
    try:  # the learned-policy module registers "ppo" when it is installed
        from . import learned  # noqa: F401
    except ImportError:
        pass


def make_policy(spec: str | Policy) -> Policy:
    """A policy by name, or from a path to a saved learned policy."""
    if isinstance(spec, Policy):
        return spec
    _load_plugins()
    table = {**_BUILTIN, **_EXTRA}
    if spec in table:
        return table[spec][0]()
    from pathlib import Path

    try:
        found = Path(spec).exists()
    except (OSError, ValueError) as exc:  # a name too long, a NUL byte
        raise PolicyError(f"{spec[:60]!r}: not a policy name nor a usable path ({exc})") from None
    if found:
        try:
            from .learned import load_policy
        except ImportError as exc:
            raise PolicyError(f"{spec}: cannot load learned policies ({exc})") from None
        return load_policy(spec)
    close = difflib.get_close_matches(spec, list(table), n=1)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    raise PolicyError(f"{spec}: unknown policy{hint}; one of {', '.join(sorted(table))} or a path")
