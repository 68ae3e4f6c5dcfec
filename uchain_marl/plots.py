"""Figures: a simulated episode like the paper's Fig. 4 panels, and the map.

Matplotlib is imported only when a figure is drawn (headless Agg backend).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .sim.tunnel import Tunnel
from .trace import Trace


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def draw_map(ax, tunnel: Tunnel, xy: np.ndarray | None = None, link_rssi: np.ndarray | None = None,
             members: np.ndarray | None = None, lost_db: float = 70.0, good_db: float = 40.0) -> None:
    """The tunnel walls, and optionally the drones and their links coloured by RSSI."""
    left, right = tunnel.walls()
    ax.fill(*tunnel.polygon().T, color="#f4efe6", zorder=0)
    ax.plot(*left.T, color="#5b4636", lw=1.5)
    ax.plot(*right.T, color="#5b4636", lw=1.5)
    ax.plot(*tunnel.points_m.T, color="#bbb", lw=0.8, ls=":")
    if xy is not None:
        cmap = _pyplot().get_cmap("RdYlGn_r")
        order = np.flatnonzero(members) if members is not None else np.arange(len(xy))
        for a, b in zip(order[:-1], order[1:], strict=False):
            rssi = link_rssi[a] if link_rssi is not None else good_db
            level = np.clip((rssi - good_db) / (lost_db - good_db), 0, 1)
            ax.plot([xy[a, 0], xy[b, 0]], [xy[a, 1], xy[b, 1]], color=cmap(level), lw=2.5, zorder=2)
        ax.scatter(xy[order[1:-1], 0], xy[order[1:-1], 1], s=36, c="#1f4e9c", zorder=3, label="relays")
        ax.scatter([xy[0, 0]], [xy[0, 1]], s=60, marker="^", c="#c0392b", zorder=3, label="head")
        ax.scatter([xy[-1, 0]], [xy[-1, 1]], s=60, marker="s", c="#333", zorder=3, label="base")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")


def episode_figure(trace: Trace, path: str | Path, tunnel: Tunnel | None = None) -> Path:
    """Per-link RSSI (true dashed, raw light, filtered solid) and positions over time."""
    plt = _pyplot()
    t = trace["time_s"]
    true = trace["link_true_db"]
    raw = trace["link_raw_db"]
    filt = trace["link_filtered_db"]
    pos = trace["position_m"]
    fig = plt.figure(figsize=(12, 7.5), constrained_layout=True)
    grid = fig.add_gridspec(2, 3)
    ax_sig = fig.add_subplot(grid[0, :2])
    ax_pos = fig.add_subplot(grid[1, :2], sharex=ax_sig)
    ax_map = fig.add_subplot(grid[:, 2])
    colors = plt.get_cmap("tab10")
    radio = trace.meta.get("radio", {})
    for i in range(true.shape[1]):
        if np.all(np.isnan(true[:, i])):
            continue
        c = colors(i % 10)
        ax_sig.plot(t, raw[:, i], color=c, alpha=0.25, lw=0.8)
        ax_sig.plot(t, filt[:, i], color=c, lw=1.6, label=f"link {i}")
        ax_sig.plot(t, true[:, i], color=c, lw=1.2, ls="--")
    ax_sig.axhline(radio.get("rssi_takeoff_db", 60.0), color="k", lw=0.8, ls=":", label="s_min")
    ax_sig.set_ylabel("RSSI (dB, higher is worse)")
    finite = true[np.isfinite(true)]
    if finite.size:
        ax_sig.set_ylim(max(20.0, finite.min() - 5), min(finite.max() + 5, 100.0))
    ax_sig.legend(loc="upper left", ncol=4, fontsize=8)
    ax_sig.set_title(f"{trace.meta.get('scenario')} - {trace.meta.get('policy')} - seed "
                     f"{trace.meta.get('seed')}: true (dashed), raw (light), filtered (solid)")
    ax_pos.plot(t, pos[:, 0], color="#c0392b", lw=1.6, label="head")
    status = trace["status"]
    for r in range(status.shape[1]):
        flying = status[:, r] >= 2
        if flying.any():
            ax_pos.plot(t, np.where(flying, pos[:, r + 1], np.nan), lw=1.3, label=f"relay {r + 1}")
    ax_pos.set_xlabel("time (s)")
    ax_pos.set_ylabel("abscissa (m)")
    ax_pos.legend(loc="upper left", ncol=4, fontsize=8)
    if tunnel is not None:
        members = np.concatenate([[True], status[-1] == 2, [True]])
        draw_map(ax_map, tunnel, trace["xy_m"][-1], true[-1], members,
                 lost_db=radio.get("rssi_lost_db", 70.0), good_db=radio.get("rssi_too_close_db", 40.0))
        ax_map.set_title("final positions")
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
