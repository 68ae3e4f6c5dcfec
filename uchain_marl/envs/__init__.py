"""Environment adapters over the simulation core."""

from . import uchain_v0

__all__ = ["uchain_v0"]
