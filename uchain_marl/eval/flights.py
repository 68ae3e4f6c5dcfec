"""The authors' real flights, and the simulator's links measured the way they were.

The U-Chain authors logged two flights of 4 Crazyflies (head, two relays, base; 3 links)
with the host script of their firmware (repository resibots/crazyflie-firmware, branch
cavemod, folder ``tunnel/``: ``4drones_S_good_novideo`` and ``4drones_mid_good``). Each line
of a log is one chain ping as the host received it: its time and, for every link from the
head's, the RSSI that the link's back drone holds, that is its Kalman estimate of its front
link (the firmware's ``tunnelGetSignal``), sent as a ``uint8``, so truncated to an integer.
Pings leave the head every 1/3 s; the logs hold one every 0.4 s (median), and in the last
25 s a fifth of them are short of a link or more (a packet lost on the way).

The statistics (:data:`REAL_FLIGHTS`, computed from those logs as :func:`link_statistics`
does): over the last ``WINDOW_S`` seconds of the flight, ending at the last ping that carries
every link, the pings that carry every link; each link's mean, its standard deviation
(population) and the standard deviation of its change from one such ping to the next; the
mean over the pings of the worst link.

:func:`simulated_statistics` measures a simulated flight the same way: the back drone's
estimate of each link, sampled every ``PING_PERIOD_S``, truncated to an integer, over the
episode's last ``WINDOW_S`` seconds, at the samples where every link has an estimate.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np

#: the window of the statistics: the flight's last seconds
WINDOW_S = 25.0
#: the median interval between two pings in the authors' logs, seconds
PING_PERIOD_S = 0.4


@dataclass(frozen=True)
class LinkStatistics:
    """One flight's links over the window (links ordered from the head's)."""

    #: pings in the window that carry every link
    pings: int
    #: mean over those pings of the worst link, dB
    worst_mean_db: float
    #: each link's mean, dB
    link_mean_db: tuple[float, ...]
    #: each link's standard deviation, dB
    link_std_db: tuple[float, ...]
    #: the standard deviation of each link's change from one ping to the next, dB
    step_std_db: tuple[float, ...]

    def to_json(self) -> dict:
        return asdict(self)


#: the authors' two flights, by log name (computed from the logs by link_statistics)
REAL_FLIGHTS: dict[str, LinkStatistics] = {
    "4drones_S_good_novideo": LinkStatistics(41, 59.12, (56.46, 56.78, 55.12), (4.82, 3.89, 4.08),
                                             (3.19, 3.13, 2.47)),
    "4drones_mid_good": LinkStatistics(46, 59.20, (58.46, 55.00, 52.33), (2.44, 3.78, 5.22),
                                       (1.64, 3.29, 2.62)),
}


def link_statistics(time_s: np.ndarray, links_db: np.ndarray) -> LinkStatistics:
    """The statistics of pings ``links_db`` (P, L) at ``time_s`` (P,): NaN where a ping
    lacks a link. The window ends at the last ping that carries every link."""
    time_s = np.asarray(time_s, dtype=float)
    links_db = np.asarray(links_db, dtype=float)
    full = np.all(np.isfinite(links_db), axis=1)
    if full.sum() < 2:
        raise ValueError("link statistics: fewer than two pings carry every link")
    end = time_s[full][-1]
    rows = links_db[full & (time_s > end - WINDOW_S) & (time_s <= end)]
    if len(rows) < 2:
        raise ValueError("link statistics: fewer than two pings in the window")
    return LinkStatistics(
        pings=len(rows),
        worst_mean_db=float(rows.max(axis=1).mean()),
        link_mean_db=tuple(float(v) for v in rows.mean(axis=0)),
        link_std_db=tuple(float(v) for v in rows.std(axis=0)),
        step_std_db=tuple(float(v) for v in np.diff(rows, axis=0).std(axis=0)),
    )


def ping_samples(time_s: np.ndarray, estimates_db: np.ndarray, control_dt_s: float) -> tuple[np.ndarray,
                                                                                           np.ndarray]:
    """The pings of a simulated flight: every PING_PERIOD_S of the steps ``time_s`` (T,) the
    back drones' estimates ``estimates_db`` (T, L), truncated to integers as the firmware's
    ``uint8`` is (NaN kept)."""
    every = max(1, int(round(PING_PERIOD_S / control_dt_s)))
    pick = np.arange(every - 1, len(time_s), every)
    return np.asarray(time_s)[pick], np.trunc(np.asarray(estimates_db)[pick])


def simulated_statistics(scenario, policy: str, seeds: Sequence[int],
                         dynamics: str | None = None) -> list[LinkStatistics]:
    """Fly ``policy`` on ``scenario`` once per seed and measure each flight like the real ones."""
    from ..rollout import rollout
    from ..sim.common import BACK, FRONT
    from ..sim.scenario import load_scenario

    scn = load_scenario(scenario)
    times: list[np.ndarray] = []
    estimates: list[np.ndarray] = []

    def back_estimates(sim, _result) -> None:
        rows = np.arange(sim.batch_size)[:, None]
        back = sim.neighbours[:, :-1, BACK]
        held = sim.init[rows, back, FRONT] & sim.members[:, :-1]
        times.append(sim.t.copy())
        estimates.append(np.where(held, sim.est[rows, back, FRONT], np.nan))

    rollout(scn, policy, list(seeds), dynamics=dynamics, on_step=back_estimates, record=False)
    time_s, est = np.stack(times), np.stack(estimates)  # (T, B), (T, B, L)
    out = []
    for k in range(len(seeds)):
        pings_t, pings = ping_samples(time_s[:, k], est[:, k], scn.radio.control_dt_s)
        out.append(link_statistics(pings_t, pings))
    return out
