"""Connecting cflib to a Crazyflie without hanging forever.

``SyncCrazyflie.open_link()`` waits without a timeout for the TOCs, and the UDP
driver never resends: one lost reply (or no server at all) hangs the caller. The
helpers here run the connect in a worker thread and give up after a deadline, failing
the pending connection through cflib's own ``connection_failed`` event so that cflib
closes the link and its threads end.

An open link runs no latency pings: cflib's ping thread (started on connect, not a
daemon) sends under the Crazyflie's send lock, and when a send fails (the drone is
gone) cflib's link-error handling, still inside that send, stops the ping thread. From
the ping thread itself that fails (a thread cannot join itself) and leaves the send
lock held; from another thread it waits for the ping thread, which waits for the lock.
Either way every later send, a landing setpoint included, waits forever, and the
process cannot exit. :func:`connect_with_timeout` stops the pings once connected.

cflib's error messages carry a traceback; :func:`one_line` keeps their first lines,
one line.

Call ``cflib.crtp.init_drivers()`` once before using them.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager

from cflib.crazyflie import Crazyflie
from cflib.crazyflie.syncCrazyflie import SyncCrazyflie

__all__ = ["LinkTimeoutError", "close_link", "connect_with_timeout", "connected", "one_line"]

DEFAULT_CONNECT_TIMEOUT_S = 10.0
"""Default deadline for a connect, s."""
ABORT_POLL_S = 0.1
"""Interval at which an abandoned connect is told again to fail, s."""
ABORT_GRACE_S = 5.0
"""How long an abandoned connect may take to close its link, s (cflib's close joins
threads that poll once a second)."""


#: where cflib's error messages start the traceback they carry
TRACEBACK_MARK = "Traceback (most recent call last)"


class LinkTimeoutError(TimeoutError):
    """The Crazyflie did not finish the connection handshake in time."""


def connect_with_timeout(
    uri: str,
    timeout_s: float = DEFAULT_CONNECT_TIMEOUT_S,
    *,
    wait_for_params: bool = True,
    rw_cache: str | None = None,
) -> SyncCrazyflie:
    """Open a link to ``uri`` and return the open :class:`SyncCrazyflie`.

    Waits for the log and param TOCs and, with ``wait_for_params``, for every
    parameter value, all within ``timeout_s`` seconds. ``rw_cache`` is a directory for
    cflib's TOC cache; by default nothing is cached or written. The caller closes the
    link with :func:`close_link` (or uses :func:`connected`).

    Raises :class:`LinkTimeoutError` when the deadline passes (the link is closed
    then) and :class:`ConnectionError` when cflib reports a failure.
    """
    deadline = time.monotonic() + timeout_s
    cf = Crazyflie(rw_cache=rw_cache)
    scf = SyncCrazyflie(uri, cf=cf)
    params_ready = threading.Event()

    def on_fully_connected(_uri: str) -> None:
        params_ready.set()

    cf.fully_connected.add_callback(on_fully_connected)
    outcome: list[Exception | None] = []

    def open_link() -> None:
        try:
            scf.open_link()
        except Exception as err:  # cflib raises a bare Exception with its message
            outcome.append(err)
        else:
            outcome.append(None)

    opener = threading.Thread(target=open_link, name=f"cflink-connect {uri}", daemon=True)
    try:
        opener.start()
        opener.join(timeout_s)
        if opener.is_alive():
            _abort(cf, opener, uri, timeout_s)
            if outcome == [None]:  # connected just as the deadline passed
                close_link(scf)
            raise LinkTimeoutError(f"{uri}: no connection within {timeout_s} s")
        if outcome[0] is not None:
            raise ConnectionError(f"{uri}: {one_line(str(outcome[0]))}") from None
        if wait_for_params and not params_ready.wait(max(0.0, deadline - time.monotonic())):
            close_link(scf)
            raise LinkTimeoutError(f"{uri}: parameter values not received within {timeout_s} s")
    finally:
        cf.fully_connected.remove_callback(on_fully_connected)
    cf.link_statistics.stop()  # no ping thread (see the module)
    return scf


@contextmanager
def connected(
    uri: str,
    timeout_s: float = DEFAULT_CONNECT_TIMEOUT_S,
    *,
    wait_for_params: bool = True,
    rw_cache: str | None = None,
) -> Iterator[SyncCrazyflie]:
    """:func:`connect_with_timeout` as a context manager that closes the link."""
    scf = connect_with_timeout(uri, timeout_s, wait_for_params=wait_for_params, rw_cache=rw_cache)
    try:
        yield scf
    finally:
        close_link(scf)


def one_line(message: str) -> str:
    """cflib's error text on one line: what precedes its traceback, whitespace collapsed."""
    head = message.split(TRACEBACK_MARK)[0]
    lines = [" ".join(line.split()) for line in head.splitlines() if line.strip()]
    return "; ".join(lines) or "no reason given"


def close_link(scf: SyncCrazyflie) -> None:
    """Close ``scf``'s link, stopping cflib's latency pings first (a link that
    :func:`connect_with_timeout` returned has none left; one it gives up on may).

    cflib 0.1.34 closes the socket before it stops its ping thread (the stop runs
    from the disconnected callback), so a ping sent in between fails, and the
    link-error callback then joins the ping thread from inside it: a
    RuntimeError in that thread (seen once in a fresh-clone test run). Stopping
    the statistics first closes that window; cflib's own stop afterwards finds
    nothing left to stop.
    """
    stats = getattr(scf.cf, "link_statistics", None)
    if stats is not None:
        stats.stop()
    scf.close_link()


def _abort(cf: Crazyflie, opener: threading.Thread, uri: str, timeout_s: float) -> None:
    """Fail the connect that ``opener`` is waiting on, and wait for it to end.

    ``SyncCrazyflie.open_link`` returns when ``connection_failed`` fires, then closes
    the link itself. The event is fired until the thread ends, in case the thread had
    not yet started waiting.
    """
    give_up = time.monotonic() + ABORT_GRACE_S
    while opener.is_alive() and time.monotonic() < give_up:
        cf.connection_failed.call(uri, f"no answer within {timeout_s} s")
        opener.join(ABORT_POLL_S)
