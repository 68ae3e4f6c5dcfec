"""Start a UDP server on random free consecutive loopback ports (tests run in parallel)."""

from __future__ import annotations

import random
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import pytest

#: where random base ports are drawn, and how many draws before giving up
PORT_RANGE = (20000, 60000)
BIND_ATTEMPTS = 50


@contextmanager
def serve_on_random_ports(make_server: Callable[[int], Any]) -> Iterator[Any]:
    """``make_server(base_port)`` started on the first base port that binds, stopped after."""
    rng = random.Random()
    for _ in range(BIND_ATTEMPTS):
        server = make_server(rng.randrange(*PORT_RANGE))
        try:
            server.start()
        except OSError:
            continue
        try:
            yield server
        finally:
            server.stop()
        return
    pytest.fail("no free consecutive UDP ports found")
