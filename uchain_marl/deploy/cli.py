"""Deploy subcommands: ``uchain sim-crazyflie``, ``uchain fly`` and ``uchain export``.

``export`` is the export module's (added here when it is installed); this module
only registers it next to the other two.
"""

from __future__ import annotations

import argparse
import ipaddress
import logging
import os
import signal
import sys
import threading
from pathlib import Path

from .. import limits
from ..cliargs import duration_s, nonneg_int, output_folder, positive_float, seed
from ..errors import UChainError

#: how long the bridge waits for each drone's handshake by default, s
FLY_CONNECT_TIMEOUT_S = 10.0
#: ``uchain fly``'s exit code for a flight cut short (the drones were sent down)
FLY_ABORTED_EXIT = 1


def _port(text: str) -> int:
    value = nonneg_int(text)
    if not 0 < value < 1 << 16:
        raise argparse.ArgumentTypeError(f"expected a UDP port 1..65535, got {value}")
    return value


def _uris(text: str) -> list[str]:
    uris = [u.strip() for u in text.split(",") if u.strip()]
    if not uris:
        raise argparse.ArgumentTypeError("expected URIs separated by commas")
    return uris


def add_parser(sub: argparse._SubParsersAction) -> None:
    from .softcf import DEFAULT_BASE_PORT, LOOPBACK_HOST

    p = sub.add_parser("sim-crazyflie",
                       help="serve a simulated chain as software Crazyflies on UDP (cflib udp://)")
    p.add_argument("--scenario", required=True, help="preset name or scenario JSON file")
    p.add_argument("--host", default=LOOPBACK_HOST,
                   help=f"address to bind (default {LOOPBACK_HOST}; anything else is reachable "
                        f"from the network)")
    p.add_argument("--base-port", type=_port, default=DEFAULT_BASE_PORT,
                   help=f"port of the head; slot k gets base-port + k (default {DEFAULT_BASE_PORT})")
    p.add_argument("--seed", type=seed, default=None, help="seed (default: the scenario's)")
    p.add_argument("--time-scale", type=positive_float, default=1.0,
                   help="simulated seconds per real second (default 1)")
    p.set_defaults(func=cmd_sim_crazyflie)

    p = sub.add_parser("fly", help="fly a chain of Crazyflies (or software ones) through cflib")
    p.add_argument("--uris", type=_uris, required=True,
                   help="comma-separated cflib URIs in slot order: head, relays, base")
    p.add_argument("--policy", required=True, help="policy name or learned-policy path")
    p.add_argument("--scenario", default="paper-explore",
                   help="scenario the chain flies: preset, thresholds, head script and duration "
                        "(default paper-explore)")
    p.add_argument("--head", choices=("script", "keyboard"), default="script",
                   help="head from the scenario's script or the keyboard (w/s faster/slower, "
                        "space stop, q land)")
    p.add_argument("--out", type=output_folder, default=None, help="folder for trace.npz and metrics.json "
                                                "(default out/fly-SCENARIO-POLICY)")
    p.add_argument("--connect-timeout", type=duration_s, default=FLY_CONNECT_TIMEOUT_S,
                   help=f"seconds to wait for each drone's handshake (default {FLY_CONNECT_TIMEOUT_S:g})")
    p.add_argument("--log-period-ms", type=nonneg_int, default=None,
                   help="period of the link log blocks, ms (default: the control period; "
                        "10 for a time-scaled software chain)")
    p.add_argument("--duration", type=duration_s, default=None,
                   help="flight length, s of control time (default: the scenario's)")
    p.add_argument("--seed", type=seed, default=None,
                   help="seed named in the trace (a procedural scenario's tunnel)")
    p.add_argument("--no-oracle", dest="oracle", action="store_false",
                   help="leave the oracle's metric keys null (the oracle can take minutes)")
    p.set_defaults(func=cmd_fly)

    from .export import add_export_parser

    add_export_parser(sub)


def _is_loopback(host: str) -> bool:
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return host == "localhost"


def cmd_sim_crazyflie(args: argparse.Namespace) -> int:
    from .simchain import SimChainServer

    server = SimChainServer(args.scenario, seed=args.seed, time_scale=args.time_scale,
                            host=args.host, base_port=args.base_port)
    if not _is_loopback(args.host):
        print(f"uchain sim-crazyflie: warning: binding {args.host}: the software Crazyflies "
              f"accept commands from anyone who can reach it", file=sys.stderr)
    try:
        server.start()
    except OSError as exc:
        raise UChainError(f"cannot bind {args.host}:{args.base_port}..: {exc}") from None
    world = server.world
    stop = threading.Event()
    previous = signal.signal(signal.SIGTERM, lambda *_: stop.set())
    print(f"uchain sim-crazyflie: {world.scenario.name}, seed {world.seed}, "
          f"time scale {world.time_scale:g}; {world.n_slots} drones:")
    for slot, uri in enumerate(server.uris):
        role = ("head", "relay", "base")[world.role(slot)]
        print(f"  {role:5s} {uri}")
    print(f"fly them with: uchain fly --scenario {args.scenario} --uris {','.join(server.uris)} "
          f"--policy uchain-k" + (" --log-period-ms 10" if world.time_scale > 1 else ""))
    print("Ctrl-C stops.", flush=True)
    try:
        while not stop.wait(0.5):
            if not server.server.running:
                break
    except KeyboardInterrupt:
        pass
    finally:
        signal.signal(signal.SIGTERM, previous)
        server.stop()
    print("uchain sim-crazyflie: stopped")
    return 0


def cmd_fly(args: argparse.Namespace) -> int:
    from .bridge import FlightAborted, FlightConfig, fly

    # cflib logs each link error as a warning with a traceback, and warns once per TOC that
    # it cannot cache it; the bridge reports what matters on one line of its own
    logging.getLogger("cflib").setLevel(logging.CRITICAL)
    default_out = Path("out") / limits.path_component(
        f"fly-{Path(str(args.scenario)).stem}-{Path(args.policy).stem}")
    out = args.out or default_out
    config = FlightConfig(uris=args.uris, policy=args.policy, scenario=args.scenario,
                          head=args.head, out=out, connect_timeout_s=args.connect_timeout,
                          log_period_ms=args.log_period_ms, duration_s=args.duration,
                          seed=args.seed, oracle=args.oracle, on_stall=_abort_process)
    try:
        result = fly(config)
    except FlightAborted as exc:
        print(f"uchain fly: flight aborted: {exc}", file=sys.stderr)
        return FLY_ABORTED_EXIT
    m = result.metrics
    if not m:
        print(f"uchain fly: flew {result.trace['time_s'][-1]:.0f} s, but the harness could not "
              f"compute metrics on the trace (see the warning above); wrote {out}/trace.npz")
        return 0
    print(f"uchain fly: {m['scenario']} / {m['policy']}: {m['duration_s']:.0f} s, "
          f"{m['relays_launched']} relays launched; converged: "
          f"{'yes' if m['converged'] else 'no'}"
          + (f" after {m['convergence_time_s']:.1f} s" if m['convergence_time_s'] is not None else "")
          + f"; bottleneck mean {m['bottleneck_rssi_mean']:.1f} dB; connected "
          f"{100 * m['connected_fraction']:.1f} % of steps")
    print(f"  wrote {out}/trace.npz, metrics.json ({result.trace.meta['link_true_source']})")
    return 0


def _abort_process(reason: str) -> None:
    """The bridge's watchdog fired (the drones were told to land): one line, exit 1 now,
    whatever the other threads are doing."""
    print(f"uchain fly: flight aborted: {reason}", file=sys.stderr, flush=True)
    sys.stdout.flush()
    os._exit(FLY_ABORTED_EXIT)


def run(args: argparse.Namespace) -> int:
    return args.func(args)
