"""``uchain train [--config FILE] [--timesteps N] [--out DIR] [--seed N] [--resume]``,
``uchain sweep --set KEY=V1,V2 ... [--ray [ADDRESS]]`` and ``uchain import-sb3``."""

from __future__ import annotations

import argparse
import dataclasses
import json

from ..cliargs import output_folder, positive_count, seed, workers
from .config import load_config


def cmd_train(args: argparse.Namespace) -> int:
    from .ppo import train

    config = load_config(args.config)
    if args.timesteps is not None:
        config = dataclasses.replace(config, total_timesteps=args.timesteps)
    if args.seed is not None:
        config = dataclasses.replace(config, seed=args.seed)
    train(config, args.out, resume=args.resume, progress=not args.no_progress,
          trust_file=args.i_trust_this_file)
    return 0


def cmd_sweep(args: argparse.Namespace) -> int:
    from .sweep import SWEEP_FILE, parse_setting, sweep

    settings = [parse_setting(text) for text in args.set]
    results = sweep(load_config(args.config), settings, args.out, timesteps=args.timesteps,
                    ray_address=args.ray, num_cpus=args.workers)
    for result in results:
        score = "-" if result["final_score"] is None else f"{result['final_score']:.2f}"
        print(f"trial {result['trial']:3d}  {json.dumps(result['settings'])}  "
              f"timesteps {result['timesteps']}  score {score}  ({result['wall_time_s']:.0f} s)")
    print(f"wrote {args.out}/{SWEEP_FILE} and {len(results)} trial folders")
    return 0


def cmd_import_sb3(args: argparse.Namespace) -> int:
    from .sb3_import import import_sb3_zip

    path = import_sb3_zip(args.zip, args.out, args.vecnormalize, trust_file=args.i_trust_this_file)
    print(f"uchain import-sb3: wrote {path} (and its .npz); use it as --policy {path}")
    return 0


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="train PPO relays (stable-baselines3) on the batched core")
    p.add_argument("--config", help="JSON file of TrainConfig settings (default: the built-in ones)")
    p.add_argument("--timesteps", type=positive_count, default=None,
                   help="total relay timesteps (overrides the config; 2e7 is accepted), rounded up to "
                   "whole PPO rollouts of n_steps x relay slots: the run says when it rounds")
    p.add_argument("--seed", type=seed, default=None, help="training seed (overrides the config)")
    p.add_argument("--out", type=output_folder, default="out/train", help="output folder (default out/train)")
    p.add_argument("--resume", action="store_true", help="continue from the latest checkpoint in --out")
    p.add_argument("--i-trust-this-file", action="store_true",
                   help="with --resume: allow a checkpoint that is only an SB3 zip (it is unpickled, "
                        "which runs code from the file); the project's own checkpoints need no trust")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_train)
    p = sub.add_parser("sweep", help="train every combination of --set values (one uchain train each), "
                       "optionally as Ray tasks")
    p.add_argument("--set", action="append", required=True, metavar="KEY=V1,V2",
                   help="a dotted TrainConfig key and its values (repeat for a grid)")
    p.add_argument("--config", help="JSON file of the base TrainConfig (default: the built-in one)")
    p.add_argument("--timesteps", type=positive_count, default=None,
                   help="total relay timesteps of every trial (overrides the config)")
    p.add_argument("--ray", nargs="?", const="local", default=None, metavar="ADDRESS",
                   help="run the trials as Ray tasks: alone, on a Ray started here; with an address, "
                   "on that cluster (pip install -e '.[ray]')")
    p.add_argument("--workers", type=workers, default=None,
                   help="with --ray alone, the CPUs of the local Ray (default: all)")
    p.add_argument("--out", type=output_folder, default="out/sweep", help="output folder (default out/sweep)")
    p.set_defaults(func=cmd_sweep)
    p = sub.add_parser("import-sb3", help="convert a trusted SB3 PPO zip into a safe policy file")
    p.add_argument("zip", help="the SB3 PPO zip (it is unpickled: only files you trust)")
    p.add_argument("--vecnormalize", help="the VecNormalize statistics saved with it (also a pickle)")
    p.add_argument("--out", required=True, help="output policy path (writes OUT.json and OUT.npz)")
    p.add_argument("--i-trust-this-file", action="store_true",
                   help="required: loading runs code from the file; say you trust its source")
    p.set_defaults(func=cmd_import_sb3)


def run(args: argparse.Namespace) -> int:
    return args.func(args)
