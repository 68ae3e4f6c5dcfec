"""What sets the position std after convergence? (issue 4, point 6)

Flies hand-made relay laws next to uchain-k on the held-out seeds of the
PPO comparison (centerline) and prints, per law and map, the whole-episode
bottleneck gap, the position std after convergence (the harness's metric) and
its ratio to uchain-k's. The laws:

- ``uchain-k``: Eq. 12 on the Kalman estimates (the baseline);
- ``k=40``: half the gain (the Lipschitz constant doubled);
- ``slow``: Eq. 12 on the slow Kalman bank (``kalman_slow_q_db2``);
- ``anneal-T``: Eq. 12 with its gain divided by ``1 + t / T``, t the seconds the
  relay's slow estimates have stayed within ``settle_band_db`` (the
  ``settled`` observation field, read back as t);
- ``ppo``: the shipped learned policy.

A lower gain or a smoother signal alone does not lower the std (the drift of
the convergence tail lasts longer); lowering the gain with the time spent
balanced does. That is why observation layout 3 carries ``settled``.

    .venv/bin/python benchmarks/eval_gain_schedule_study.py [--seeds 10] [--workers 2]
"""

from __future__ import annotations

import argparse
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context

import numpy as np

MAPS = ("random", "paper-explore", "paper-a", "paper-b", "paper-c")
#: the first held-out seed of the PPO comparison (docs/eval-notes.md, section d)
FIRST_SEED = 1_000_000_000
#: anneal time constants T of the gain 1 / (1 + t / T), seconds
ANNEAL_TIMES_S = (5.0, 10.0, 20.0)


def make_law(name: str):
    from uchain_marl.policies.registry import make_policy
    from uchain_marl.policies.uchain import UChainPolicy
    from uchain_marl.sim.observation import OBS_INDEX, RSSI_SCALE_DB

    class ScheduledLaw(UChainPolicy):
        """Eq. 12 on the fast or slow estimates, its gain divided by 1 + t / anneal_s."""

        def __init__(self, label: str, k_db_per_m: float | None = None, slow: bool = False,
                     anneal_s: float | None = None):
            super().__init__(label, "filtered", k_db_per_m=k_db_per_m)
            self.slow, self.anneal_s = slow, anneal_s

        def act(self, obs: np.ndarray) -> np.ndarray:
            i, prm = OBS_INDEX, self.params
            diff_db = self.link_difference_db(obs)  # NaN where a side is unknown
            if self.slow:  # the slow bank is valid exactly where the fast one is
                diff_db = np.where(np.isnan(diff_db), np.nan,
                                   (obs[..., i["front_slow"]] - obs[..., i["back_slow"]]) * RSSI_SCALE_DB)
            speed = np.nan_to_num(diff_db, nan=0.0) / (3.0 * self.k_db_per_m) / prm.control_dt_s
            if self.anneal_s is not None:
                settled = obs[..., i["settled"]].astype(float)
                settled_s = settled / (1.0 - settled) * prm.settle_time_scale_s
                speed = speed / (1.0 + settled_s / self.anneal_s)
            action = np.clip(speed / prm.max_speed_mps, -1.0, 1.0)
            return action * (obs[..., i["active"]] > 0)

    if name == "uchain-k" or name == "ppo":
        return make_policy(name)
    if name == "k=40":
        return ScheduledLaw(name, k_db_per_m=40.0)
    if name == "slow":
        return ScheduledLaw(name, slow=True)
    if name.startswith("anneal-"):
        return ScheduledLaw(name, anneal_s=float(name.removeprefix("anneal-")))
    raise ValueError(f"unknown law {name!r}")


def one(job: tuple[str, str, int]) -> tuple[str, str, float, float | None]:
    from uchain_marl.eval.metrics import compute_metrics
    from uchain_marl.runner import run_episode

    law, scenario, seed = job
    metrics = compute_metrics(run_episode(scenario, make_law(law), seed=seed, dynamics="centerline"))
    return law, scenario, metrics["bottleneck_gap_db"], metrics["position_std_m"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    laws = ["uchain-k", "k=40", "slow", *(f"anneal-{t:g}" for t in ANNEAL_TIMES_S), "ppo"]
    jobs = [(law, m, FIRST_SEED + k) for law in laws for m in MAPS for k in range(args.seeds)]
    with ProcessPoolExecutor(args.workers, mp_context=get_context("spawn")) as pool:
        results = list(pool.map(one, jobs, chunksize=4))
    std_k = {}
    print(f"{args.seeds} seeds from {FIRST_SEED}, centerline; per map: gap dB / position std m "
          "(ratio to uchain-k)")
    print("| law | " + " | ".join(MAPS) + " |")
    print("|---" * (len(MAPS) + 1) + "|")
    for law in laws:
        cells = []
        for m in MAPS:
            rows = [r for r in results if r[0] == law and r[1] == m]
            gap = float(np.mean([r[2] for r in rows]))
            stds = [r[3] for r in rows if r[3] is not None]
            std = float(np.mean(stds)) if stds else float("nan")
            std_k.setdefault(m, std)
            cells.append(f"{gap:.2f} / {std:.3f} ({std / std_k[m]:.2f})")
        print(f"| {law} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
