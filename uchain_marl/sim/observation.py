"""The relay observation: only what a real relay knows, as one float32 vector.

The layout is a contract between the simulator, the policies, saved policy
files and the exported onboard code (``OBS_LAYOUT_VERSION`` changes whenever
it does). RSSI-valued fields are scaled as ``(rssi_db - RSSI_CENTER_DB) /
RSSI_SCALE_DB``; speeds as a fraction of the top speed; variances by
``VAR_SCALE_DB2``. A relay on the ground or gone reads all zeros except
``active = 0``.
"""

from __future__ import annotations

import numpy as np

OBS_LAYOUT_VERSION = 4
RSSI_CENTER_DB = 60.0
RSSI_SCALE_DB = 10.0
VAR_SCALE_DB2 = 10.0

#: (name, meaning) in vector order
OBS_FIELDS: tuple[tuple[str, str], ...] = (
    ("active", "1 while flying in the chain, 0 on the ground or gone"),
    ("front_raw_valid", "1 if a packet from the front neighbour arrived this step"),
    ("front_raw", "raw RSSI of that packet (scaled), 0 if none"),
    ("back_raw_valid", "1 if a packet from the back neighbour arrived this step"),
    ("back_raw", "raw RSSI of that packet (scaled), 0 if none"),
    ("front_filtered_valid", "1 once the front link's Kalman filter has a measurement"),
    ("front_filtered", "Kalman estimate of the front link RSSI (scaled), 0 if not valid"),
    ("back_filtered_valid", "1 once the back link's Kalman filter has a measurement"),
    ("back_filtered", "Kalman estimate of the back link RSSI (scaled), 0 if not valid"),
    ("front_variance", "Kalman variance of the front estimate (/ VAR_SCALE_DB2)"),
    ("back_variance", "Kalman variance of the back estimate (/ VAR_SCALE_DB2)"),
    ("own_speed", "own optic-flow ground speed along the body x axis (/ top speed)"),
    ("front_speed", "front neighbour's last reported speed (/ top speed)"),
    ("back_speed", "back neighbour's last reported speed (/ top speed)"),
    ("front_is_head", "1 if the front neighbour is the head"),
    ("back_is_base", "1 if the back neighbour is the base"),
    ("front_margin_takeoff", "(s_min - front estimate) / RSSI_SCALE_DB"),
    ("back_margin_takeoff", "(s_min - back estimate) / RSSI_SCALE_DB"),
    ("front_margin_lost", "(lost threshold - front estimate) / RSSI_SCALE_DB"),
    ("back_margin_lost", "(lost threshold - back estimate) / RSSI_SCALE_DB"),
    ("front_lost", "1 if the front link counts as lost (timeout or estimate past lost)"),
    ("back_lost", "1 if the back link counts as lost"),
    # layout 2: what lets a policy hold still once the links are equal
    ("front_slow", "slow Kalman estimate of the front link (kalman_slow_q_db2, scaled), 0 if not valid"),
    ("back_slow", "slow Kalman estimate of the back link (scaled), 0 if not valid"),
    ("last_command", "own forward-speed command of the last step, after the safety rules (/ top speed)"),
    # layout 3: what lets a policy lower its gain once the chain has converged
    ("settled", "t / (t + settle_time_scale_s), t the seconds the slow link estimates have differed by "
                "less than settle_band_db"),
    # layout 4: what tells a relay that its centering swings it (near a turn)
    ("sway", "mean square of the own lateral (body y) speed over about sway_time_s (an exponential "
             "average of vy^2, / top speed^2); 0 in centerline flight"),
)
OBS_INDEX: dict[str, int] = {name: i for i, (name, _) in enumerate(OBS_FIELDS)}
OBS_SIZE = len(OBS_FIELDS)
#: bounds of the observation space (scaled RSSI of 250 dB is far beyond any map)
OBS_LOW = -30.0
OBS_HIGH = 30.0


def layout_description() -> dict:
    """JSON description of the layout (saved with policy files and exports)."""
    return {
        "version": OBS_LAYOUT_VERSION,
        "size": OBS_SIZE,
        "fields": [name for name, _ in OBS_FIELDS],
        "rssi_center_db": RSSI_CENTER_DB,
        "rssi_scale_db": RSSI_SCALE_DB,
        "var_scale_db2": VAR_SCALE_DB2,
    }


def sway_weights(control_dt_s: float, sway_time_s: float) -> tuple[float, float]:
    """(keep, gain) of the ``sway`` average: ``sway_ms2 = keep * sway_ms2 + gain * vy^2`` per step."""
    gain = min(1.0, control_dt_s / sway_time_s)
    return 1.0 - gain, gain


def sway_average(sway_ms2, lateral_mps, params):
    """One step of the ``sway`` average (m^2/s^2) with lateral speeds ``lateral_mps`` (m/s):
    the core's and the onboard step's (the kernels and the C repeat these operations)."""
    keep, gain = sway_weights(params.control_dt_s, params.sway_time_s)
    return keep * sway_ms2 + gain * (lateral_mps * lateral_mps)


def sway_field(sway_ms2, max_speed_mps: float):
    """The ``sway`` field of sway averages (m^2/s^2): over the top speed squared."""
    return sway_ms2 / (max_speed_mps * max_speed_mps)


def settled_fraction(settled_s: np.ndarray, time_scale_s: float) -> np.ndarray:
    """The ``settled`` field, t / (t + time_scale_s), of settle timers t in seconds."""
    return settled_s / (settled_s + time_scale_s)
