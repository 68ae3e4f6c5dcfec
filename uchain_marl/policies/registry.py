"""Policy names -> Policy objects (``uchain policies`` lists them).

Each name maps to the import path of its factory (``"module:attribute"``) and
the keyword arguments it is called with. The factory's module is imported the
first time a policy is made, so this module depends on no policy module: the
learned-policy module, and anything added later, is one entry in the table.
"""

from __future__ import annotations

import difflib
import importlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Any

from .base import Policy, PolicyError
from .uchain import T5_TOLERANCE_DB

_UCHAIN = "uchain_marl.policies.uchain"
_LEARNED = "uchain_marl.policies.learned"
#: the factory of a policy given as a path to a saved learned policy
LOAD_FILE_FACTORY = f"{_LEARNED}:load_policy"


def _resolve(factory: str) -> Callable[..., Policy]:
    """The callable an import path ``"module:attribute"`` names (imports the module)."""
    module, _, attribute = factory.partition(":")
    return getattr(importlib.import_module(module), attribute)


@dataclass(frozen=True)
class PolicyEntry:
    """One registered policy: its factory's import path, its arguments, a description."""

    factory: str
    description: str
    kwargs: Mapping[str, Any]

    def make(self) -> Policy:
        return _resolve(self.factory)(**self.kwargs)


def _entry(factory: str, description: str, **kwargs: Any) -> PolicyEntry:
    return PolicyEntry(factory, description, MappingProxyType(kwargs))


POLICIES: Mapping[str, PolicyEntry] = MappingProxyType({
    "uchain-k": _entry(f"{_UCHAIN}:UChainPolicy",
                       "U-Chain: Eq. 12 on Kalman-filtered RSSI (the paper's algorithm)",
                       name="uchain-k", signal="filtered"),
    "uchain-t0": _entry(f"{_UCHAIN}:UChainPolicy", "Eq. 12 on raw RSSI, no filtering (paper T0)",
                        name="uchain-t0", signal="raw"),
    "uchain-t5": _entry(f"{_UCHAIN}:UChainPolicy",
                        "Eq. 12 on raw RSSI, moving only beyond a 5 dB difference (paper T5)",
                        name="uchain-t5", signal="raw", tolerance_db=T5_TOLERANCE_DB),
    "uchain-firmware": _entry(f"{_UCHAIN}:FirmwarePolicy",
                              "the authors' Crazyflie firmware: bang-bang 0.3 m/s, 1.5 dB dead band"),
    "uchain-ma": _entry(f"{_UCHAIN}:ScheduledUChainPolicy",
                        "extension: Eq. 12 with momentum 0.7 and a gain annealed by the time "
                        "balanced (2 s)"),
    "ppo": _entry(f"{_LEARNED}:shipped_policy",
                  "PPO-trained MLP relays shipped with the package (uchain train; see README)"),
})


def policy_names() -> dict[str, str]:
    """Name -> one-line description of every available policy."""
    return {name: entry.description for name, entry in POLICIES.items()}


def make_policy(spec: str | Policy) -> Policy:
    """A policy by name, or from a path to a saved learned policy."""
    if isinstance(spec, Policy):
        return spec
    if spec in POLICIES:
        return POLICIES[spec].make()
    try:
        found = Path(spec).exists()
    except (OSError, ValueError) as exc:  # a name too long, a NUL byte
        raise PolicyError(f"{spec[:60]!r}: not a policy name nor a usable path ({exc})") from None
    if found:
        return _resolve(LOAD_FILE_FACTORY)(spec)
    close = difflib.get_close_matches(spec, list(POLICIES), n=1)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    raise PolicyError(f"{spec}: unknown policy{hint}; one of {', '.join(sorted(POLICIES))} or a path")

