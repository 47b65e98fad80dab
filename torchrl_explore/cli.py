"""``torchrl-explore``: the command line. It only parses arguments and calls the library."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path


def _worlds_list(args) -> None:
    from .worlds import builtin_worlds, load_world

    for name in builtin_worlds():
        world = load_world(name)
        print(f"{name:20s} {world.description}")


def _worlds_show(args) -> None:
    from .maps import save_figure, world_figure
    from .worlds import Route, load_world

    world = load_world(args.world)
    route = Route.of(world)
    print(f"{world.name}: {len(world.walls)} walls, {len(world.obstacles)} obstacles, "
          f"route {route.length:.2f} m ({'loop' if world.loop else 'open'}), start poses {list(world.start_poses)}")
    if args.png:
        save_figure(world_figure(world), args.png)
        print(f"wrote {args.png}")


def _worlds_generate(args) -> None:
    import numpy as np

    from .worlds import save_world
    from .worlds.generate import random_world

    default_name = f"{'tight' if args.tight_bends else 'random'}_{args.seed}"  # not the usual ring of that seed
    world = random_world(np.random.default_rng(args.seed), name=args.name or default_name,
                         open_end=args.open_end, corner_obstacle=args.corner_obstacle, tight=args.tight_bends,
                         obstacle_run=args.obstacle_run)
    save_world(world, args.out)
    print(f"{world.name}: {world.description}; wrote {args.out}")


def _worlds_pool(args) -> None:
    from pathlib import Path

    from .worlds import save_world
    from .worlds.generate import training_pool

    if args.count < 1:
        raise ValueError(f"worlds pool: --count must be >= 1, got {args.count}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for world in training_pool(args.seed, args.count, args.open_routes, args.corner_obstacles, args.tight_bends,
                               args.obstacle_runs):
        save_world(world, out / f"pool{args.seed}_{world.name}.json")
    print(f"wrote the first {args.count} worlds of seed {args.seed}'s training pool to {out}/")


def _worlds_mirror(args) -> None:
    from .worlds import load_world, mirror_world, save_world

    world = mirror_world(load_world(args.world))
    save_world(world, args.out)
    print(f"{world.name}: {world.description}; wrote {args.out}")


def _demo(args) -> None:
    from .demo import demo_drive

    demo_drive(args.world, args.out, steps=args.steps, seed=args.seed)


def _evaluate(args) -> None:
    import json

    import torch

    from .control.results import evaluate_many, goal_interval, markdown_table, summarise
    from .fileio import write_text

    torch.set_num_threads(args.threads)
    reports = evaluate_many(args.policy, args.world or None, args.episodes, args.max_steps, args.seed, args.start,
                            plot_dir=args.plot, depth_noise=None if args.depth_noise == "none" else args.depth_noise,
                            backend=args.backend, trace_dir=args.trace, shield=_shield_option(args))
    for report in reports:
        print(f"{report['policy']} on {report['world']}:")
        for i, ep in enumerate(report["episodes"]):
            print(f"  episode {i}: score {ep['score']:.0f}, steps {ep['steps']}, cause {ep['cause']}, "
                  f"distance {ep['distance']:.2f} m, progress {ep['progress']:.2f} m, laps {ep['laps']}, "
                  f"{ep['outcome']}" + (f", shield changed {ep['overridden']} commands" if report["shield"] else ""))
        goals, episodes = sum(ep["outcome"] == "goal" for ep in report["episodes"]), len(report["episodes"])
        low, high = goal_interval(goals, episodes)
        print(f"  mean score {report['mean_score']:.1f}, mean steps {report['mean_steps']:.1f}, "
              f"{goals}/{episodes} met the goal (95%: {low:.0%}-{high:.0%})")
        if "trace" in report:
            print(f"  wrote {report['trace']}")
    table = markdown_table(summarise(reports))
    print(table)
    if args.json:
        write_text(args.json, json.dumps(reports[0] if len(reports) == 1 else reports, indent=2))
        print(f"wrote {args.json}")
    if args.markdown:
        write_text(args.markdown, table + "\n")
        print(f"wrote {args.markdown}")


def _shield_option(args):
    """``--shield JSON`` as a ShieldConfig, ``--no-shield`` as False, neither as True (the file's own)."""
    if getattr(args, "no_shield", False):
        return False
    if args.shield is None:
        return True
    import json

    from .control.shield import ShieldConfig

    try:
        return ShieldConfig.from_dict(json.loads(args.shield))
    except json.JSONDecodeError as e:
        raise ValueError(f"--shield must be a JSON object of shield options, e.g. '{{}}' or '{{\"horizon\": 4}}': {e}") from e


def _export_policy(args) -> None:
    from .control.run_folder import export_policy

    shield = _shield_option(args)
    if len(args.policy) == 1 and Path(args.policy[0]).is_dir():  # a checkpoint folder
        from .control.checkpointer import checkpoint_policy

        if shield is not True:
            raise ValueError("export-policy: --shield and --no-shield go with policy files; export the checkpoint "
                             "first, then export that file with one")
        path = checkpoint_policy(args.policy[0], args.out, half=not args.full_precision)
    else:
        path = export_policy(args.policy, args.out, half=not args.full_precision, shield=shield)
    print(f"wrote {path} ({path.stat().st_size / 1e6:.1f} MB)")


def _plot(args) -> None:
    from .control.plots import plot_run, plot_seeds

    if len(args.run_dir) == 1 and not args.out:
        paths = plot_run(args.run_dir[0])
    elif not args.out:
        raise ValueError("plot: several run folders are drawn together; say where with --out DIR")
    else:
        paths = plot_seeds(args.run_dir, args.out, args.label)
    for path in paths:
        print(f"wrote {path}")


def _teleop(args) -> None:
    from .envs import EnvConfig
    from .teleop import ExpertConfig, run_teleop

    run_teleop(args.world, args.labeller, steps=args.steps, out=args.out, seed=args.seed,
               expert=ExpertConfig(label_noise=args.label_noise),
               env=EnvConfig(start=args.start, max_episode_steps=args.episode_steps), drive_noise=args.drive_noise)


def _dataset_info(args) -> None:
    import json

    from .datasets import dataset_info, format_dataset_info
    from .fileio import write_text

    info = dataset_info(args.files)
    print(format_dataset_info(info))
    if args.json:
        write_text(args.json, json.dumps(info, indent=2))
    if args.strip:
        from .datasets.info import strip_figure
        from .maps import save_figure

        save_figure(strip_figure(args.files[0]), args.strip)
        print(f"wrote {args.strip}")


def _dataset_import(args) -> None:
    from .datasets import ImportConfig, Topics, import_bag

    topics = Topics(depth=args.depth_topic, cmd_vel=args.cmd_vel_topic, command=args.command_topic,
                    odom=args.odom_topic)
    import_bag(args.bag, args.out, ImportConfig(topics=topics, dead_band=args.dead_band, max_age=args.max_age,
                                                min_speed=args.min_speed))


BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


def _benchmark_names() -> list[str]:
    return [p.stem[len("bench_"):] for p in sorted(BENCHMARKS.glob("bench_*.py"))]


def _bench(args) -> None:
    import runpy

    if not BENCHMARKS.is_dir():
        raise FileNotFoundError(f"the benchmarks are scripts of the project's checkout (benchmarks/), not part of the "
                                f"installed package (looked in {BENCHMARKS}): clone the repository, pip install -e . "
                                f"there and run torchrl-explore bench from it")
    script = BENCHMARKS / f"bench_{args.name}.py"
    if not script.exists():
        raise FileNotFoundError(f"no benchmark {args.name!r} in {BENCHMARKS} (have: {', '.join(_benchmark_names())})")
    sys.argv = [str(script), *args.args]
    runpy.run_path(str(script), run_name="__main__")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="torchrl-explore", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    worlds = sub.add_parser("worlds", help="list or show worlds").add_subparsers(dest="worlds_command", required=True)
    worlds.add_parser("list", help="list the built-in worlds").set_defaults(func=_worlds_list)
    show = worlds.add_parser("show", help="summarise a world and draw its map")
    show.add_argument("world", help="built-in name or world file path")
    show.add_argument("--png", help="write a top-down map (world, route, start poses) here")
    show.set_defaults(func=_worlds_show)
    gen = worlds.add_parser("generate", help="write a random ring-corridor world file")
    gen.add_argument("--seed", type=int, default=0)
    gen.add_argument("--name", help="the world's name (default random_<seed>, tight_<seed> with --tight-bends)")
    gen.add_argument("--out", required=True, help="world file to write")
    gen.add_argument("--open-end", action="store_true",
                     help="cut the ring into an open route that ends at a wall (the goal: reach its end)")
    gen.add_argument("--corner-obstacle", action="store_true",
                     help="one more obstacle just past a corner, in view as the robot comes round it")
    gen.add_argument("--obstacle-run", action="store_true",
                     help="a run of two or three obstacles along a leg, passed on alternate sides (a slalom)")
    gen.add_argument("--tight-bends", action="store_true",
                     help="a tight ring: many corners on short legs, steps whose next corner turns the other way")
    gen.set_defaults(func=_worlds_generate)
    pool = worlds.add_parser("pool", help="write the random worlds a run of --seed trains on (batched backend, --world random)")
    pool.add_argument("--seed", type=int, default=0, help="the run's --seed")
    pool.add_argument("--count", type=int, default=10, help="how many of the pool's first worlds")
    pool.add_argument("--open-routes", type=float, default=0.0, metavar="SHARE",
                      help="the run's env open_routes: the share of worlds cut into open routes (default 0)")
    pool.add_argument("--corner-obstacles", type=float, default=0.0, metavar="SHARE",
                      help="the run's env corner_obstacles: the share of worlds with an obstacle past a corner (default 0)")
    pool.add_argument("--tight-bends", type=float, default=0.0, metavar="SHARE",
                      help="the run's env tight_bends: the share of worlds drawn as tight rings (default 0)")
    pool.add_argument("--obstacle-runs", type=float, default=0.0, metavar="SHARE",
                      help="the run's env obstacle_runs: the share of worlds with a run of obstacles (default 0)")
    pool.add_argument("--out", required=True, help="folder to write the world files into")
    pool.set_defaults(func=_worlds_pool)
    mirror = worlds.add_parser("mirror", help="write a world mirrored left-right (its rings driven the other way round)")
    mirror.add_argument("world", help="built-in name or world file path")
    mirror.add_argument("--out", required=True, help="world file to write")
    mirror.set_defaults(func=_worlds_mirror)

    demo = sub.add_parser("demo", help="drive the expert through a world and plot its trajectory")
    demo.add_argument("--world", default="circular_corridor", help="built-in name or world file path")
    demo.add_argument("--steps", type=int, default=300, help="environment steps to drive")
    demo.add_argument("--seed", type=int, default=0)
    demo.add_argument("--out", default="out/demo", help="folder for trajectory.png and summary.json")
    demo.set_defaults(func=_demo)

    ev = sub.add_parser("evaluate", help="run greedy episodes of policy files in worlds; print the results table",
                        description="Greedy episodes of each policy in each world, then a Markdown table with one "
                                    "row per policy group (file names that differ only by a -s<seed> suffix) "
                                    "and world: mean ± std over the seeds.")
    ev.add_argument("--policy", required=True, nargs="+",
                    help="policy files (RUN/policy.pt) or names of shipped policies (circular_corridor, "
                         "complex_world-s1, ...: torchrl_explore/data/policies)")
    ev.add_argument("--world", nargs="*", default=[],
                    help="built-in names, world files or 'random' (default: each policy's own training world)")
    ev.add_argument("--episodes", type=int, default=5)
    ev.add_argument("--max-steps", type=int, default=1000, help="an episode that lasts this long survived")
    ev.add_argument("--seed", type=int, default=0, help="episode i is seeded seed + i")
    ev.add_argument("--start", choices=("fixed", "jitter", "route"), default="jitter",
                    help="start poses: the world's own, jittered (default), or anywhere on the route")
    ev.add_argument("--depth-noise", choices=("none", "kinect"), default="none",
                    help="corrupt every frame the policy sees: 'kinect' is the axial noise and missing "
                         "pixels of perception training, seeded per episode (default: exact frames)")
    ev.add_argument("--backend", choices=("pybullet", "batched"), default="pybullet",
                    help="simulator of the episodes: pybullet (the reference, default) or batched (all episodes "
                         "at once in torch; its own seeded starts)")
    ev.add_argument("--json", help="write the per-episode report(s) here")
    ev.add_argument("--markdown", help="write the results table here")
    ev.add_argument("--plot", metavar="DIR", help="draw each policy's episodes over each world's map into DIR")
    ev.add_argument("--trace", metavar="DIR",
                    help="write every step of each policy's episodes in each world into DIR/<policy>-<world>.csv "
                         "(<policy>: its file name, or its path where two policies share one): pose, nearest "
                         "depth, command, the three Q-values and the expert teleoperator's command there, by the "
                         "rule of the policy's training labels (where an episode left the expert's line, and "
                         "whether its Q-values saw the end coming)")
    shield = ev.add_mutually_exclusive_group()
    shield.add_argument("--shield", metavar="JSON",
                        help="drive through a depth-memory safety shield with these options (a JSON object, "
                             "'{}' for the defaults: memory, horizon, hold, margin, contact_margin, "
                             "column_stride, extend, fill, shadow, carve, onward), instead of the policy file's own")
    shield.add_argument("--no-shield", action="store_true",
                        help="drive the network's own commands, even where the policy file carries a shield")
    ev.add_argument("--threads", type=int, default=1,
                    help="torch threads (default 1: one frame at a time gains nothing from more, and "
                         "spinning threads cost a lot where other jobs share the CPU)")
    ev.set_defaults(func=_evaluate)

    from .perception.cli import (
        add_evaluate_perception_arguments,
        add_train_perception_arguments,
        evaluate_perception_main,
        train_perception_main,
    )

    perception = sub.add_parser("train-perception", help="train the perception CNN on teleop recordings")
    add_train_perception_arguments(perception)
    perception.set_defaults(func=train_perception_main)
    perception_eval = sub.add_parser("evaluate-perception", help="accuracy of a perception checkpoint on recordings")
    add_evaluate_perception_arguments(perception_eval)
    perception_eval.set_defaults(func=evaluate_perception_main)

    bench = sub.add_parser("bench", help="run a benchmark of benchmarks/ (prints JSON)")
    bench.add_argument("name", help=f"the benchmark: {', '.join(_benchmark_names()) or '(none: they are in the checkout)'}")
    bench.add_argument("args", nargs=argparse.REMAINDER, help="the benchmark's own options")
    bench.set_defaults(func=_bench)

    export = sub.add_parser("export-policy", help="copy a run's policy file for shipping (half precision), "
                                                   "write one from a checkpoint, or one ensemble of several")
    export.add_argument("policy", nargs="+", help="RUN/policy.pt, RUN/policy_best.pt, or a checkpoint "
                                                  "RUN/checkpoints/it_N (the weights mid-way); several policy files "
                                                  "(or shipped names): one file whose Q-values are the mean of theirs")
    export.add_argument("out", help="where to write it, e.g. torchrl_explore/data/policies/<world>.pt")
    export.add_argument("--full-precision", action="store_true", help="keep the control weights in float32")
    shield = export.add_mutually_exclusive_group()
    shield.add_argument("--shield", metavar="JSON",
                        help="the copy carries a depth-memory safety shield with these options (a JSON object, "
                             "'{}' for the defaults), which evaluate and drive then apply to its commands")
    shield.add_argument("--no-shield", action="store_true", help="the copy carries no shield (default: the source's)")
    export.set_defaults(func=_export_policy)

    plot = sub.add_parser("plot", help="write a run folder's PNG plots, or several seeds' together")
    plot.add_argument("run_dir", nargs="+", help="one run folder (plots go into it), or several seeds of one "
                                                 "setting (with --out: Figs. 4-6 over the seeds)")
    plot.add_argument("--out", help="folder for the several-seed plots")
    plot.add_argument("--label", help="title of the several-seed plots (default: world and seed count)")
    plot.set_defaults(func=_plot)

    tele = sub.add_parser("teleop", help="drive a world with the expert or the keyboard, recording an MCAP dataset")
    tele.add_argument("--world", nargs="+", default=["circular_corridor"],
                      help="built-in names or world files; the steps are shared equally")
    tele.add_argument("--labeller", choices=("expert", "keyboard"), default="expert",
                      help="keyboard: a/w/d or arrows label each step, q quits")
    tele.add_argument("--steps", type=int, default=1000, help="labelled frames to record in all")
    tele.add_argument("--out", required=True, help="the .mcap file to write")
    tele.add_argument("--seed", type=int, default=0, help="world i's first reset is seeded seed + i")
    tele.add_argument("--start", choices=("fixed", "jitter", "route"), default="fixed",
                      help="start poses of the episodes (route: anywhere on the route, for variety)")
    tele.add_argument("--episode-steps", type=int, default=1000, help="episodes are truncated after this many steps")
    tele.add_argument("--label-noise", type=float, default=0.0,
                      help="probability that the expert slips to another command (human-like)")
    tele.add_argument("--drive-noise", type=float, default=0.0,
                      help="probability of executing a random other command than the label (DAgger-style data)")
    tele.set_defaults(func=_teleop)

    dataset = sub.add_parser("dataset", help="inspect or import MCAP datasets").add_subparsers(
        dest="dataset_command", required=True)
    info = dataset.add_parser("info", help="frames, duration, per-label counts, topics and episodes of recordings")
    info.add_argument("files", nargs="+", help=".mcap recordings")
    info.add_argument("--json", help="also write the summary here as JSON")
    info.add_argument("--strip", help="write a PNG strip of labelled frames of the first file here")
    info.set_defaults(func=_dataset_info)
    imp = dataset.add_parser("import", help="convert a ROS 2 bag (folder or .mcap) into a labelled dataset")
    imp.add_argument("bag", help="the bag: a ros2 bag record folder (metadata.yaml + .mcap files) or one .mcap file")
    imp.add_argument("--out", required=True, help="the .mcap dataset to write")
    imp.add_argument("--depth-topic", default="/camera/depth/image_raw", help="sensor_msgs/Image, 16UC1 or 32FC1")
    imp.add_argument("--cmd-vel-topic", default="/cmd_vel", help="geometry_msgs/Twist, labels when there are no commands")
    imp.add_argument("--command-topic", default="/teleop/command", help="std_msgs/UInt8 labels, used when present")
    imp.add_argument("--odom-topic", default="/odom", help="nav_msgs/Odometry poses (optional)")
    imp.add_argument("--dead-band", type=float, default=0.1, help="|angular.z| up to this is forward, rad/s")
    imp.add_argument("--max-age", type=float, default=0.5, help="older commands are stale: frame dropped, s")
    imp.add_argument("--min-speed", type=float, default=0.01, help="slower without a turn is stopped: dropped, m/s")
    imp.set_defaults(func=_dataset_import)

    from .deploy.cli import add_drive_arguments, add_drive_bag_arguments, drive_bag_main, drive_main

    drive_bag = sub.add_parser("drive-bag", help="replay a robot's ROS 2 bag through a policy: its commands, "
                                                 "Q-values and agreement with the recorded teleop")
    add_drive_bag_arguments(drive_bag)
    drive_bag.set_defaults(func=drive_bag_main)
    drive = sub.add_parser("drive", help="drive a robot: a ROS 2-compatible node over Cyclone DDS (depth in, "
                                         "cmd_vel out, stops when unsafe); needs the [ros2] extra")
    add_drive_arguments(drive)
    drive.set_defaults(func=drive_main)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``torchrl-explore`` console script."""
    args = build_parser().parse_args(argv)
    func: Callable = args.func
    try:
        func(args)
    except (FileNotFoundError, ValueError) as exc:  # WorldError, CheckpointError, ... are ValueErrors
        print(f"torchrl-explore: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
