"""A shortened long flight (5 simulated minutes, the head going back and forth):
no NaN, no filter drift, bounded filter variance, flat memory. The hour is
benchmarks/long_flight.py."""

import math

from uchain_marl.robust.long_flight import fly_long, long_flight_scenario

#: the estimate's mean error may wander this much between segments, dB
DRIFT_TOLERANCE_DB = 1.0
#: the filter variance stays under this many times max(P0, R)
VARIANCE_BOUND_FACTOR = 2.0
#: growth of the simulation's traced memory allowed over the flight, KiB
MEMORY_GROWTH_KIB = 64.0


def test_five_minutes_back_and_forth_stay_healthy():
    flight = fly_long(duration_s=300, segment_s=60)
    segments = flight.segments
    assert len(segments) == 5
    assert flight.head_direction_changes >= 4  # it did go back and forth
    assert all(seg.head_max_m - seg.head_min_m > 5.0 for seg in segments)
    assert all(seg.non_finite_values == 0 for seg in segments)
    # filter: centred on the true links in every segment, no trend from one to the next
    errors = [seg.filter_error_mean_db for seg in segments]
    assert all(math.isfinite(e) and abs(e) < DRIFT_TOLERANCE_DB for e in errors)
    assert abs(errors[-1] - errors[1]) < DRIFT_TOLERANCE_DB
    # variance: bounded by the filter's own scales (whatever the preset's tuning)
    radio = long_flight_scenario(300).radio
    bound_db2 = VARIANCE_BOUND_FACTOR * max(radio.kalman_p0_db2, radio.kalman_r_db2)
    assert all(seg.filter_variance_max_db2 <= bound_db2 for seg in segments)
    # memory: flat once the first segment has warmed the caches
    memory = [seg.traced_memory_kib for seg in segments[1:]]
    assert max(memory) - min(memory) < MEMORY_GROWTH_KIB
