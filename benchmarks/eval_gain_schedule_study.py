"""What sets the position std after convergence? (docs/research/position-std.md)

Flies hand-made relay laws next to uchain-k on the held-out seeds of the
PPO comparison (centerline) and prints, per law and map, the whole-episode
bottleneck gap, the position std after convergence (the harness's metric) and
its ratio to uchain-k's. The laws:

- ``uchain-k``: Eq. 12 on the Kalman estimates (the baseline);
- ``k=K``: Eq. 12 with the Lipschitz constant K dB/m (20 for uchain-k: k=40
  halves the gain, k=10 doubles it);
- ``slow``: Eq. 12 on the slow Kalman bank (``kalman_slow_q_db2``);
- ``anneal-T``: Eq. 12 with its gain divided by ``1 + t / T``, t the seconds the
  relay's slow estimates have stayed within ``settle_band_db`` (the
  ``settled`` observation field, read back as t);
- ``momentum-B``: Eq. 12 plus B times the last command (heavy ball: the
  ``last_command`` field);
- joined with ``+``, e.g. ``momentum-0.5+anneal-5``;
- ``uchain-ma``: the package's momentum 0.7 + anneal-2 law;
- ``ppo``: the shipped learned policy;
- ``ppo+momentum-B+anneal-T`` (either part may be left out): the shipped
  ``ppo``'s network with this action schedule (uchain_marl.schedule) in
  place of its own (docs/research/schedule-in-the-loop.md#after-a-network-not-trained-for-it
  flies a network trained without any schedule this way).

A lower gain or a smoother signal alone does not lower the std (the drift of
the convergence tail lasts longer); lowering the gain with the time spent
balanced does. That is why observation layout 3 carries ``settled``.

``--radio KEY=VALUE`` (repeatable) flies the same laws with radio parameters
replaced, e.g. ``--radio noise_var_db2=0``: without measurement noise what is
left of the std is the deterministic tail of the convergence (the relays'
remaining way after the link spread first stays under 3 dB), which a higher
gain or momentum shortens; with the noise, both amplify it.

    .venv/bin/python benchmarks/eval_gain_schedule_study.py [--seeds 10] [--workers 2]
        [--laws uchain-k,k=10,ppo] [--radio noise_var_db2=0] [--first-seed 2000000000]
"""

from __future__ import annotations

import argparse
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context

import numpy as np

MAPS = ("random", "paper-explore", "paper-a", "paper-b", "paper-c")
#: the first selection seed of the PPO comparison (docs/research/README.md#conventions)
FIRST_SEED = 1_000_000_000
#: anneal time constants T of the gain 1 / (1 + t / T), seconds
ANNEAL_TIMES_S = (5.0, 10.0, 20.0)
DEFAULT_LAWS = ("uchain-k", "k=40", "slow", *(f"anneal-{t:g}" for t in ANNEAL_TIMES_S), "ppo")


def make_law(name: str):
    from uchain_marl.policies.registry import make_policy
    from uchain_marl.policies.uchain import ScheduledUChainPolicy

    if name in ("uchain-k", "uchain-ma", "ppo"):
        return make_policy(name)
    if name.startswith("ppo+"):
        from uchain_marl.schedule import ActionSchedule

        options = _schedule_options(name, name.removeprefix("ppo+"), ("momentum", "anneal_s"))
        policy = make_policy("ppo")  # a fresh copy of the shipped network
        policy.schedule = ActionSchedule.from_json(options, name)
        policy.name = name
        return policy
    if name == "slow":
        return ScheduledUChainPolicy(name, slow=True, anneal_s=None, momentum=0.0)
    # k=K, momentum-B and anneal-T, alone or joined with "+" (e.g. momentum-0.5+anneal-10)
    options = _schedule_options(name, name, ("k_db_per_m", "momentum", "anneal_s"))
    try:
        return ScheduledUChainPolicy(name, **options)
    except ValueError as exc:
        raise ValueError(f"law {name!r}: {exc}") from None


def _schedule_options(name: str, parts: str, allowed: tuple[str, ...]) -> dict:
    """The options of ``k=K``, ``momentum-B`` and ``anneal-T`` joined with "+"."""
    options: dict = {"anneal_s": None, "momentum": 0.0}
    seen: set[str] = set()
    for part in parts.split("+"):
        key, value = next(((key, part.removeprefix(prefix)) for prefix, key in
                           (("k=", "k_db_per_m"), ("momentum-", "momentum"), ("anneal-", "anneal_s"))
                           if part.startswith(prefix) and key in allowed), (None, None))
        if key is None or key in seen:
            raise ValueError(f"unknown law {name!r}")
        seen.add(key)
        try:
            options[key] = float(value)
        except ValueError:
            raise ValueError(f"law {name!r}: {value!r} is not a number") from None
    return options



def one(job: tuple[str, str, int, dict]) -> tuple[str, str, float, float | None]:
    from uchain_marl.eval.metrics import compute_metrics
    from uchain_marl.runner import run_episode
    from uchain_marl.sim.scenario import load_scenario

    law, name, seed, radio = job
    scenario = load_scenario(name)
    if radio:
        scenario = scenario.with_overrides(radio=radio)
    metrics = compute_metrics(run_episode(scenario, make_law(law), seed=seed, dynamics="centerline"))
    return law, name, metrics["bottleneck_gap_db"], metrics["position_std_m"]


def radio_override(text: str) -> tuple[str, float]:
    """``KEY=VALUE`` of --radio (the scenario's validation checks the key and the value)."""
    key, sep, value = text.partition("=")
    if not sep or not key:
        raise argparse.ArgumentTypeError(f"--radio {text!r}: expected KEY=VALUE")
    try:
        return key, float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--radio {text!r}: {value!r} is not a number") from None


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--first-seed", type=int, default=FIRST_SEED,
                        help=f"first seed (default {FIRST_SEED}, the PPO comparison's selection seeds)")
    parser.add_argument("--laws", default=",".join(DEFAULT_LAWS),
                        help="comma-separated laws, the first is the ratios' reference")
    parser.add_argument("--radio", type=radio_override, action="append", default=[],
                        metavar="KEY=VALUE", help="replace a radio parameter of every map")
    args = parser.parse_args()
    laws = args.laws.split(",")
    for law in laws:
        try:
            make_law(law)
        except ValueError as exc:
            parser.error(str(exc))
    radio = dict(args.radio)
    if radio:  # a bad key or value fails here, before the pool starts
        from uchain_marl.errors import UChainError
        from uchain_marl.sim.scenario import load_scenario
        try:
            load_scenario(MAPS[0]).with_overrides(radio=radio)
        except UChainError as exc:
            parser.error(f"--radio: {exc}")
    jobs = [(law, m, args.first_seed + k, radio) for law in laws for m in MAPS for k in range(args.seeds)]
    with ProcessPoolExecutor(args.workers, mp_context=get_context("spawn")) as pool:
        results = list(pool.map(one, jobs, chunksize=4))
    std_k = {}
    changed = ", radio " + ", ".join(f"{k}={v:g}" for k, v in radio.items()) if radio else ""
    print(f"{args.seeds} seeds from {args.first_seed}, centerline{changed}; per map: gap dB / position std m "
          f"(ratio to {laws[0]})")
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
