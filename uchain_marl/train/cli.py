"""``uchain train [--config FILE] [--timesteps N] [--out DIR] [--seed N] [--resume]``."""

from __future__ import annotations

import argparse
import dataclasses

from ..cliargs import nonneg_int, positive_count
from .config import load_config


def cmd_train(args: argparse.Namespace) -> int:
    from .ppo import train

    config = load_config(args.config)
    if args.timesteps is not None:
        config = dataclasses.replace(config, total_timesteps=args.timesteps)
    if args.seed is not None:
        config = dataclasses.replace(config, seed=args.seed)
    train(config, args.out, resume=args.resume, progress=not args.no_progress)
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
    p.add_argument("--seed", type=nonneg_int, default=None, help="training seed (overrides the config)")
    p.add_argument("--out", default="out/train", help="output folder (default out/train)")
    p.add_argument("--resume", action="store_true", help="continue from the latest checkpoint in --out")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_train)
    p = sub.add_parser("import-sb3", help="convert a trusted SB3 PPO zip into a safe policy file")
    p.add_argument("zip", help="the SB3 PPO zip (it is unpickled: only files you trust)")
    p.add_argument("--vecnormalize", help="the VecNormalize statistics saved with it (also a pickle)")
    p.add_argument("--out", required=True, help="output policy path (writes OUT.json and OUT.npz)")
    p.add_argument("--i-trust-this-file", action="store_true",
                   help="required: loading runs code from the file; say you trust its source")
    p.set_defaults(func=cmd_import_sb3)


def run(args: argparse.Namespace) -> int:
    return args.func(args)
