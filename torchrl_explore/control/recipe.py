"""The command line every recipe shares: ``python recipes/<world>.py [options]``.

Each recipe fixes its world and default preset; the options are the same for all, and an
unknown one is an error (argparse), as is an unknown ``--set`` field.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from .collection import Scale, WorkerError
from .config import PRESETS, DQNConfig, preset
from .trainer import TrainResult, train


def parse_overrides(pairs: list[str]) -> dict:
    """``["lr=1e-4", "hidden=[128,64,32]"]`` -> typed DQNConfig overrides (values are JSON)."""
    fields = DQNConfig.__dataclass_fields__
    overrides = {}
    for pair in pairs:
        key, sep, raw = pair.partition("=")
        if not sep:
            raise ValueError(f"--set expects KEY=VALUE, got {pair!r}")
        if key not in fields:
            raise ValueError(f"--set: unknown DQN option {key!r}; known: {sorted(fields)}")
        try:
            value = json.loads(raw)
        except json.JSONDecodeError:
            value = raw  # a bare string such as optimizer=adam
        overrides[key] = tuple(value) if isinstance(value, list) else value
    return overrides


def build_parser(world: str, default_preset: str, description: str) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=description, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--preset", choices=sorted(PRESETS), default=default_preset,
                        help=f"DQN settings (default: {default_preset})")
    parser.add_argument("--iterations", type=int,
                        help="training iterations: env frames of all workers together, one gradient step each "
                             "(default: the preset's)")
    parser.add_argument("--out", help=f"run folder (default: runs/{world}-<preset>-seed<seed>)")
    parser.add_argument("--resume", metavar="RUN_DIR", help="continue the run in RUN_DIR from its last checkpoint")
    parser.add_argument("--world", nargs="+", default=[world], metavar="WORLD",
                        help=f"built-in world, world file or 'random'; several: one drawn per episode "
                             f"(default: {world})")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--device", default="cpu", help="torch device of the networks")
    parser.add_argument("--perception", help="perception checkpoint (default: the shipped weights)")
    parser.add_argument("--logger", choices=("csv", "tensorboard"), default="csv")
    parser.add_argument("--threads", type=int,
                        help="torch threads (default 2, or 1 with --workers or --ray; 1 where other jobs share "
                             "the CPU, see README, Speed)")
    parser.add_argument("--prioritized", action="store_true", help="prioritised replay instead of uniform")
    parser.add_argument("--finetune-perception", action="store_true",
                        help="train the perception CNN end to end by the DQN loss (slow on a CPU)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override any DQN option, e.g. --set lr=1e-4 --set target_update=500")
    parser.add_argument("--no-plots", action="store_true", help="skip writing the PNG plots")
    parser.add_argument("--workers", type=int, default=1,
                        help="simulator processes (default 1: the simulator in this process); the CNN and the "
                             "policy run batched in this process, still one gradient step per frame")
    parser.add_argument("--envs-per-worker", type=int, default=Scale.envs_per_worker, metavar="K",
                        help=f"simulators in each worker process, stepped in turn while the others wait for "
                             f"their actions (default {Scale.envs_per_worker}; not with --ray)")
    parser.add_argument("--ray", nargs="?", const="local", metavar="ADDRESS",
                        help="collect with TorchRL's Ray collectors, --workers of them: on a local cluster "
                             "started for the run, or on the cluster at ADDRESS (e.g. auto, HOST:6379); "
                             "needs pip install 'torchrl_explore[ray]'")
    return parser


def main(world: str, default_preset: str, description: str, argv: list[str] | None = None) -> TrainResult:
    """Parse a recipe's options, train, plot; exits with a one-line error on bad input."""
    parser = build_parser(world, default_preset, description)
    args = parser.parse_args(argv)
    try:
        scale = Scale(args.workers, args.ray, args.envs_per_worker)
        if args.resume:
            result = train(None, None, args.resume, resume=True, device=args.device, logger=args.logger,
                           iterations=args.iterations, threads=args.threads, scale=scale)
        else:
            overrides = parse_overrides(args.set)
            if args.iterations is not None:
                overrides["iterations"] = args.iterations
            if args.prioritized:
                overrides["prioritized"] = True
            if args.finetune_perception:
                overrides["finetune_perception"] = True
            config = preset(args.preset, **overrides)
            out = args.out or f"runs/{'+'.join(Path(w).stem for w in args.world)}-{args.preset}-seed{args.seed}"
            result = train(config, args.world, out, seed=args.seed, perception=args.perception,
                           device=args.device, logger=args.logger, threads=args.threads, scale=scale)
    except (ValueError, FileNotFoundError) as exc:
        parser.exit(2, f"{parser.prog}: error: {exc}\n")
    except WorkerError as exc:
        parser.exit(1, f"{parser.prog}: error: {exc}\n")
    if args.logger != "csv":
        print("plots are drawn from the CSV metrics; with --logger tensorboard, open TensorBoard on the run folder")
    elif not args.no_plots:
        from ..plots import plot_run

        for path in plot_run(result.run_dir):
            print(f"wrote {path}")
    return result
