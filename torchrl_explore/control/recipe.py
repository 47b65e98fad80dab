"""The command line every recipe shares, and the run it opens: ``python recipes/<world>.py [options]``.

Each recipe fixes its world and default preset; the options are the same for all, and an
unknown one is an error (argparse), as are an unknown ``--set`` field and an unknown env option
(before any run folder is written). :func:`open_run` turns the options into a :class:`Run`: a
new run folder, or (``--resume``) the one to continue with its own config, worlds and seed.
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import json
import os
import sys
from dataclasses import dataclass
from pathlib import Path

from ..perception.checkpoint import SHIPPED_SYMMETRIC_PERCEPTION
from ..worlds import world_specs
from . import run_folder
from .collection import BACKENDS, Scale, WorkerError
from .config import PRESETS, DQNConfig, preset
from .metrics import MetricLog, make_logger
from .network import actor_for

DEFAULT_THREADS = 1
"""Torch threads of a run: 1, because with 2 on a 2-core machine OpenMP's spinning workers
collapse as soon as another process wants a core (README, Speed)."""


@dataclass
class Run:
    """An opened run folder and how to run it.

    Attributes:
        out: the run folder.
        config: the DQN settings (a resumed run's own, with a new ``iterations`` if given).
        worlds: the worlds trained on (``World`` objects or "random").
        seed: seeds torch, the envs and the evaluation.
        perception: the perception checkpoint (``None``: the shipped weights).
        resumed: whether the run continues from its last checkpoint.
        device: torch device of the networks and the replay.
        threads: torch intra-op threads.
        scale: simulator workers or Ray collectors.
        log: the run's metric log (TorchRL logger underneath).
        progress: show a progress bar.
        plots: draw the PNG plots at the end.
        logger: the kind of TorchRL logger ("csv" or "tensorboard").
        init_policy: the policy file whose control weights a new run starts from
            (``--init-policy``), or ``None``: fresh weights.
    """

    out: Path
    config: DQNConfig
    worlds: list
    seed: int
    perception: str | None
    resumed: bool
    device: str
    threads: int
    scale: Scale
    log: MetricLog
    progress: bool = True
    plots: bool = True
    logger: str = "csv"
    init_policy: Path | None = None
    _init_payload: dict | None = None

    def actor(self, perception=None):
        """The run's Q-value actor (:func:`~.network.actor_for` its config, on its device), with
        ``--init-policy``'s control weights if one was given. ``perception``: the CNN to fine-tune
        (``finetune_perception``), else ``None``. A resumed run's checkpoint then overwrites them."""
        actor = actor_for(self.config, perception)
        if self._init_payload is not None:
            run_folder.load_control_weights(actor, self._init_payload, self.init_policy)
        return actor.to(self.device)

    @property
    def name(self) -> str:
        """The worlds' label, e.g. "circular_corridor" or "straight_corridor+random"."""
        return run_folder.world_label(self.worlds)

    @property
    def env_world(self):
        """What :class:`~torchrl_explore.envs.CorridorEnv` takes for the run's worlds."""
        return run_folder.env_world(self.worlds)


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


def build_parser(world: str, default_preset: str, description: str, **defaults) -> argparse.ArgumentParser:
    """A recipe's options; ``defaults``: the recipe's own defaults of any of them (e.g. ``envs=64``)."""
    parser = argparse.ArgumentParser(description=description, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--preset", choices=sorted(PRESETS), default=default_preset,
                        help=f"DQN settings (default: {default_preset})")
    parser.add_argument("--iterations", type=int,
                        help="training iterations: env frames of all workers together, one gradient step each "
                             "(default: the preset's)")
    parser.add_argument("--out", help=f"run folder (default: runs/{world}-<preset>-seed<seed>)")
    parser.add_argument("--resume", metavar="RUN_DIR",
                        help="continue the run in RUN_DIR from its last checkpoint, with its config, worlds, seed "
                             "and layout (--backend, --envs, --workers, ...: those given override it)")
    parser.add_argument("--world", nargs="+", default=[world], metavar="WORLD",
                        help=f"built-in world, world file or 'random'; several: one drawn per episode "
                             f"(default: {world})")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--init-policy", metavar="POLICY",
                        help="start from this policy's control weights (a policy file or a shipped name, e.g. "
                             "explorer) instead of fresh ones, to fine-tune it; it needs the run's network and "
                             "perception CNN. Epsilon, the replay memory and the optimiser start anew "
                             "(e.g. --set eps_init=0.3 to explore less)")
    parser.add_argument("--device", default="cpu",
                        help="torch device of the networks, the replay buffer, the CNN and the batched backend "
                             "(e.g. cuda)")
    parser.add_argument("--perception", help="perception checkpoint (default: the shipped weights; the shipped "
                                              "mirror-symmetric ones with mirror_symmetric, as in the explorer preset)")
    parser.add_argument("--logger", choices=("csv", "tensorboard"), default="csv")
    parser.add_argument("--threads", type=int, default=DEFAULT_THREADS,
                        help=f"torch threads (default {DEFAULT_THREADS}: holds its speed when other jobs share "
                             f"the CPU; see README, Speed)")
    parser.add_argument("--prioritized", action="store_true", help="prioritised replay instead of uniform")
    parser.add_argument("--finetune-perception", action="store_true",
                        help="train the perception CNN end to end by the DQN loss (slow on a CPU)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override any DQN option, e.g. --set lr=1e-4 --set target_update=500")
    parser.add_argument("--no-plots", action="store_true", help="skip writing the PNG plots")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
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
    parser.add_argument("--backend", choices=BACKENDS, default="pybullet",
                        help="simulator: pybullet (the reference) or batched (N robots stepped at once in torch, "
                             "CPU or CUDA, checked against pybullet); default %(default)s")
    parser.add_argument("--envs", type=int, default=1, metavar="N",
                        help="robots of the batched backend; each collector step is one frame of each "
                             "(default %(default)s)")
    parser.add_argument("--updates-per-batch", type=int, default=1, metavar="K",
                        help="gradient steps per collector step of the batched backend (default %(default)s)")
    parser.add_argument("--random-pool", type=int, default=Scale.random_pool, metavar="W",
                        help="random worlds made for --world random on the batched backend, seeded by --seed "
                             "(default %(default)s; pybullet makes a new one every episode)")
    parser.add_argument("--hard-worlds", type=float, default=Scale.hard_worlds, metavar="P",
                        help="share of the pool's episodes (batched backend) that start in a pool world whose last "
                             "episode crashed, or that no episode has visited, rather than in any pool world: more "
                             "practice where the policy fails (default %(default)s: uniform)")
    parser.set_defaults(**defaults)
    return parser


def open_run(argv: list[str] | None, *, world: str, default_preset: str, description: str, **defaults) -> Run:
    """Parse a recipe's options (``argv``; ``None``: the command line's) and open its run folder.
    ``defaults``: the recipe's own defaults of options (e.g. ``backend="batched"``).

    Raises:
        ValueError: a bad option value, config field, env option or run folder, named.
    """
    parser = build_parser(world, default_preset, description, **defaults)
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    saved = run_folder.read_config(Path(args.resume)) if args.resume else None
    if saved is not None:
        _keep_layout(args, parser, saved.get("layout") or {})
    scale = Scale(args.workers, args.ray, args.envs_per_worker, args.backend, args.envs, args.updates_per_batch,
                  args.random_pool, args.hard_worlds)
    _check_device(args.device)
    if saved is not None:
        if args.init_policy:
            raise ValueError("--init-policy starts a new run; a resumed run continues from its own checkpoint")
        out = Path(args.resume)
        config, seed, perception = DQNConfig(**saved["dqn"]), saved["seed"], saved["perception"]
        if args.iterations is not None:
            config = config.replace(iterations=args.iterations)
        worlds = run_folder.read_worlds(out)
    else:
        out = Path(args.out or f"runs/{'+'.join(Path(w).stem for w in args.world)}-{args.preset}-seed{args.seed}")
        overrides = parse_overrides(args.set)
        if args.iterations is not None:
            overrides["iterations"] = args.iterations
        if args.prioritized:
            overrides["prioritized"] = True
        if args.finetune_perception:
            overrides["finetune_perception"] = True
        config = preset(args.preset, **overrides)
        worlds, seed, perception = world_specs(args.world), args.seed, args.perception
        if perception is None and config.mirror_symmetric:  # the symmetric network needs symmetric features
            perception = str(SHIPPED_SYMMETRIC_PERCEPTION)
    if config.expert_margin and scale.backend != "batched":
        raise ValueError("expert_margin needs --backend batched: only the batched env labels its frames with the "
                         "expert's command")
    if (config.last_action or config.history) and scale.workers > 1 and scale.ray is None:
        raise ValueError("last_action and history need the policy's memory where the env steps: use one simulator, "
                         "--backend batched or --ray, not --workers N (which applies the transforms to collected data)")
    if config.n_steps > 1 and not scale.in_process:
        raise ValueError("n_steps > 1 needs each robot's frames in order: use one simulator or --backend batched, "
                         "not --workers N or --ray (whose frames arrive from whichever simulator is ready)")
    if config.mirror_symmetric:
        _check_mirror_symmetric(perception)
    init_policy, init_payload = (run_folder.read_init_policy(args.init_policy, config, perception)
                                 if args.init_policy else (None, None))
    # The logger creates the folder: only once every option is known to be good, and before the
    # run folder's files, so that an unavailable logger fails before anything is written.
    logger = make_logger(args.logger, out)
    if not args.resume:
        run_folder.create(out, config, worlds, seed, perception, layout=scale.to_dict(), init_policy=init_policy)
    return Run(out=out, config=config, worlds=worlds, seed=seed,
               perception=str(perception) if perception is not None else None, resumed=bool(args.resume),
               device=args.device, threads=args.threads, scale=scale, log=MetricLog(logger),
               progress=not args.no_progress, plots=not args.no_plots, logger=args.logger,
               init_policy=init_policy, _init_payload=init_payload)


def _check_mirror_symmetric(perception) -> None:
    """Refuse ``mirror_symmetric`` on a CNN whose features of a mirrored frame are not its
    features mirrored: the symmetric network would then mirror the wrong thing."""
    from ..perception import is_mirror_symmetric
    from .train_env import perception_net

    if not is_mirror_symmetric(perception_net(perception)):
        raise ValueError(f"mirror_symmetric needs a perception CNN with left-right symmetric kernels "
                         f"(train-perception --mirror-symmetric, then --perception FILE); {perception} has none")


def _keep_layout(args, parser, layout: dict) -> None:
    """A resumed run keeps the layout its config.json records (backend, robots, workers, ...),
    except where the command line gives an option a value other than its default."""
    for name, value in layout.items():
        if hasattr(args, name) and getattr(args, name) == parser.get_default(name):
            setattr(args, name, value)


def _check_device(device: str) -> None:
    """Refuse a device torch cannot use here (e.g. cuda on a machine without a GPU), naming it."""
    import torch

    try:
        torch.empty(0, device=device)
    except (RuntimeError, AssertionError) as e:
        raise ValueError(f"--device {device}: not available here ({str(e).splitlines()[0][:150]})") from e


@contextlib.contextmanager
def errors_as_exit(script: str):
    """For a recipe's ``__main__``: bad input (a ValueError or missing file) ends it with one line
    and exit code 2, a dead worker or a full disk with one line naming it and exit code 1; no traceback."""
    prog = os.path.basename(script)
    try:
        yield
    except (ValueError, FileNotFoundError) as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    except WorkerError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        raise SystemExit(1) from None
    except OSError as exc:
        if exc.errno != errno.ENOSPC:
            raise
        print(f"{prog}: error: {exc.strerror}", file=sys.stderr)
        raise SystemExit(1) from None


def finish(run: Run, result) -> None:
    """The recipe's last step: the run's plots (drawn from the CSV metrics)."""
    if run.logger != "csv":
        print("plots are drawn from the CSV metrics; with --logger tensorboard, open TensorBoard on the run folder")
        return
    if not run.plots:
        return
    from .plots import plot_run

    for path in plot_run(result.run_dir):
        print(f"wrote {path}")




RECIPES = Path(__file__).resolve().parents[2] / "recipes"


def load_recipe(world: str):
    """The module of ``recipes/<world>.py`` (tests and benchmarks run recipes in-process).

    Raises:
        FileNotFoundError: the recipes are not here: they live in the project's checkout, not in
            an installed package.
    """
    import importlib.util

    path = RECIPES / f"{world}.py"
    if not path.is_file():
        raise FileNotFoundError(f"recipe {path} not found: the recipes and benchmarks are in the project's "
                                f"checkout (git clone it and pip install -e .), not in the installed package")
    spec = importlib.util.spec_from_file_location(f"torchrl_explore_recipes.{world}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def recipe_argv(config: DQNConfig | None, world, out, *, seed: int = 0, perception=None, resume: bool = False,
                iterations: int | None = None, scale: Scale | None = None, logger: str | None = None,
                threads: int = 1, progress: bool = False, init_policy=None, device: str | None = None) -> list[str]:
    """A recipe's command line for a run (see :func:`run_recipe`): ``config`` as ``--set``
    overrides of the paper preset, ``world`` as ``--world``, ``resume`` to continue ``out``."""
    argv = ["--no-plots", "--threads", str(threads)] + ([] if progress else ["--no-progress"])
    if resume:
        argv += ["--resume", str(out)]
    else:
        worlds = world if isinstance(world, (list, tuple)) else [world]
        argv += ["--out", str(out), "--seed", str(seed), "--world", *map(str, worlds), "--preset", "paper"]
        paper = PRESETS["paper"]
        for name in config.__dataclass_fields__:
            value = getattr(config, name)
            if value != getattr(paper, name):
                argv += ["--set", f"{name}={json.dumps(list(value) if isinstance(value, tuple) else value)}"]
        if perception is not None:
            argv += ["--perception", str(perception)]
    if iterations is not None:
        argv += ["--iterations", str(iterations)]
    if scale is not None:
        argv += ["--workers", str(scale.workers), "--envs-per-worker", str(scale.envs_per_worker)]
        if scale.ray is not None:
            argv += ["--ray", scale.ray]
        if scale.backend != "pybullet":
            argv += ["--backend", scale.backend, "--envs", str(scale.envs), "--updates-per-batch",
                     str(scale.updates_per_batch)]
            for name in ("random_pool", "hard_worlds"):  # where not the default: the recipe's own stays
                if getattr(scale, name) != getattr(Scale, name):
                    argv += [f"--{name.replace('_', '-')}", str(getattr(scale, name))]
    if logger is not None:
        argv += ["--logger", logger]
    if init_policy is not None:
        argv += ["--init-policy", str(init_policy)]
    if device is not None:
        argv += ["--device", device]
    return argv


def run_recipe(config: DQNConfig | None, world, out, *, recipe: str = "straight_corridor", on_iteration=None,
               **options):
    """Train through a recipe's command line, in this process (what tests and benchmarks call):
    ``recipes/<recipe>.py`` on :func:`recipe_argv`'s command line (``options`` are its keywords).
    Returns the TrainResult."""
    return load_recipe(recipe).main(recipe_argv(config, world, out, **options), on_iteration=on_iteration)


__all__ = ["DEFAULT_THREADS", "RECIPES", "Run", "build_parser", "errors_as_exit", "finish", "load_recipe",
           "open_run", "parse_overrides", "recipe_argv", "run_recipe"]
