"""Run independent tasks as Ray tasks: the evaluation's and the training sweep's executor on a cluster.

``ray_map(fn, tasks, address)`` submits ``fn(task)`` for every task and
yields the results as they finish. ``address`` is Ray's: ``"local"`` starts a
Ray instance on this machine for the call (every service on the loopback
interface, no dashboard: see :func:`init_local`) and stops it afterwards; ``"auto"`` or
``"HOST:PORT"`` joins a running cluster (``ray start --head`` there), and
``"ray://HOST:PORT"`` goes through Ray Client. When Ray is already
initialised in this process, that instance is used and left running.

Workers import ``fn`` by reference, so they need this package importable
(installed, or on their ``PYTHONPATH``: a local instance inherits this
process's environment), and a task that writes files writes them on the
worker's machine: on a multi-machine cluster the output folder must be a
shared filesystem.

Ray is an optional dependency (``pip install -e '.[ray]'``).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Iterator
from typing import Any, TypeVar

from ..errors import UChainError

T = TypeVar("T")
R = TypeVar("R")

#: the address value that starts a Ray instance on this machine
LOCAL = "local"
#: the environment that makes Ray take the loopback address as this node's address, so
#: that every service of a local instance listens on loopback only (read when ray is
#: imported, by this process and by each Ray process it starts)
LOOPBACK_ENV = {"RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0"}


class RayTaskFailed(UChainError):
    """A task raised on a Ray worker (the message names it and the error)."""


def _ray(local: bool):
    """The ray module; for a local instance, imported with LOOPBACK_ENV (see init_local)."""
    if local:
        for key, value in LOOPBACK_ENV.items():
            os.environ.setdefault(key, value)
    try:
        import ray
    except ImportError:
        raise UChainError("ray: not installed (pip install -e '.[ray]')") from None
    return ray


def init_local(num_cpus: int | None = None):
    """Start a Ray instance on this machine, listening on loopback only; returns the ray module.

    Its services bind to the loopback interface when ray is first imported
    under LOOPBACK_ENV (this function sets it first): a process that
    imported ray before without it gets Ray's default node address instead.
    """
    ray = _ray(local=True)
    _init(ray, LOCAL, num_cpus)
    return ray


def ray_map(
    fn: Callable[[T], R],
    tasks: Iterable[T],
    address: str = LOCAL,
    num_cpus: int | None = None,
    label: Callable[[T], str] = repr,
) -> Iterator[R]:
    """``fn(task)`` for every task as Ray tasks; the results in completion order.

    ``num_cpus``: the CPUs of a Ray instance started here (default: all).
    A failed task raises :class:`RayTaskFailed` naming ``label(task)``; the
    tasks still pending are cancelled.
    """
    tasks = list(tasks)
    if not tasks:
        return
    ray = _ray(local=address == LOCAL)
    started_here = not ray.is_initialized()
    if started_here:
        _init(ray, address, num_cpus)
    remote = ray.remote(fn)
    pending = {remote.remote(task): task for task in tasks}
    try:
        while pending:
            finished, _ = ray.wait(list(pending), num_returns=1)
            for ref in finished:
                task = pending.pop(ref)
                try:
                    result = ray.get(ref)
                except ray.exceptions.RayError as exc:
                    cause = getattr(exc, "cause", None) or exc
                    raise RayTaskFailed(f"{label(task)} failed: {type(cause).__name__}: {cause}") from None
                yield result
    finally:
        for ref in pending:
            ray.cancel(ref, force=True)
        if started_here:
            ray.shutdown()


def _init(ray: Any, address: str, num_cpus: int | None) -> None:
    """Start (``local``) or join a Ray instance, quietly."""
    options: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False,
                               "configure_logging": False}
    options["address"] = address
    if address == LOCAL:
        options["num_cpus"] = num_cpus
    try:
        ray.init(**options)
    except (ConnectionError, ValueError, RuntimeError) as exc:
        raise UChainError(f"ray: cannot reach {address!r}: {exc}") from None
