"""A simulated hour with the head going back and forth: prints, per segment, the
figures that must not degrade (NaN count, filter error and variance, traced memory).

    .venv/bin/python benchmarks/long_flight.py [--duration-s 3600] [--segment-s 600]
                                               [--dynamics centerline|2d] [--policy uchain-k]
"""

import argparse
import resource
import time

from uchain_marl.robust.long_flight import LONG_FLIGHT_SCENARIO, fly_long


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration-s", type=float, default=3600.0)
    parser.add_argument("--segment-s", type=float, default=600.0)
    parser.add_argument("--dynamics", choices=("centerline", "2d"), default="centerline")
    parser.add_argument("--policy", default="uchain-k")
    args = parser.parse_args()
    print(f"long flight: {LONG_FLIGHT_SCENARIO['description']}")
    print(f"{args.duration_s:.0f} s simulated, {args.dynamics} dynamics, policy {args.policy}")
    started = time.process_time()
    flight = fly_long(args.duration_s, args.segment_s, args.dynamics, args.policy)
    cpu_s = time.process_time() - started
    print("| until (s) | head range (m) | relays flying | bottleneck mean (dB) | connected "
          "| filter error mean (dB) | filter error std (dB) | filter variance max (dB^2) "
          "| non-finite values | traced memory (KiB) |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for s in flight.segments:
        print(f"| {s.end_s:.0f} | {s.head_min_m:.1f}-{s.head_max_m:.1f} | {s.relays_flying} "
              f"| {s.bottleneck_mean_db:.2f} | {s.connected_fraction:.3f} | {s.filter_error_mean_db:+.3f} "
              f"| {s.filter_error_std_db:.3f} | {s.filter_variance_max_db2:.3f} | {s.non_finite_values} "
              f"| {s.traced_memory_kib:.1f} |")
    memory = [s.traced_memory_kib for s in flight.segments[1:]] or [flight.segments[0].traced_memory_kib]
    print(f"launches {flight.launches}, head direction changes {flight.head_direction_changes}; "
          f"traced memory after the first segment {min(memory):.1f}-{max(memory):.1f} KiB; "
          f"peak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB; "
          f"{cpu_s:.0f} s CPU")


if __name__ == "__main__":
    main()
