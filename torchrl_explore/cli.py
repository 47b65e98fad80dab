"""``torchrl-explore``: the command line. It only parses arguments and calls the library."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable


def _worlds_list(args) -> None:
    from .worlds import builtin_worlds, load_world

    for name in builtin_worlds():
        world = load_world(name)
        print(f"{name:20s} {world.description}")


def _worlds_show(args) -> None:
    from .plots import save_figure, world_figure
    from .worlds import Route, load_world

    world = load_world(args.world)
    route = Route.of(world)
    print(f"{world.name}: {len(world.walls)} walls, {len(world.obstacles)} obstacles, "
          f"route {route.length:.2f} m ({'loop' if world.loop else 'open'}), start poses {list(world.start_poses)}")
    if args.png:
        save_figure(world_figure(world), args.png)
        print(f"wrote {args.png}")


def _demo(args) -> None:
    from .demo import demo_drive

    demo_drive(args.world, args.out, steps=args.steps, seed=args.seed)


def _evaluate(args) -> None:
    import json

    from .control.evaluation import evaluate_policy
    from .fileio import write_text

    report = evaluate_policy(args.policy, args.world, args.episodes, args.max_steps, args.seed, args.start)
    for i, ep in enumerate(report["episodes"]):
        print(f"episode {i}: score {ep['score']:.0f}, steps {ep['steps']}, cause {ep['cause']}, "
              f"distance {ep['distance']:.2f} m, laps {ep['laps']}")
    survived = sum(ep["cause"] == "time_limit" for ep in report["episodes"])
    print(f"{report['world']}: mean score {report['mean_score']:.1f}, mean steps {report['mean_steps']:.1f}, "
          f"{survived}/{len(report['episodes'])} survived {args.max_steps} steps")
    if args.json:
        write_text(args.json, json.dumps(report, indent=2))
        print(f"wrote {args.json}")


def _plot(args) -> None:
    from .plots import plot_run

    for path in plot_run(args.run_dir):
        print(f"wrote {path}")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="torchrl-explore", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    worlds = sub.add_parser("worlds", help="list or show worlds").add_subparsers(dest="worlds_command", required=True)
    worlds.add_parser("list", help="list the built-in worlds").set_defaults(func=_worlds_list)
    show = worlds.add_parser("show", help="summarise a world and draw its map")
    show.add_argument("world", help="built-in name or world file path")
    show.add_argument("--png", help="write a top-down map (world, route, start poses) here")
    show.set_defaults(func=_worlds_show)

    demo = sub.add_parser("demo", help="drive the expert through a world and plot its trajectory")
    demo.add_argument("--world", default="circular_corridor", help="built-in name or world file path")
    demo.add_argument("--steps", type=int, default=300, help="environment steps to drive")
    demo.add_argument("--seed", type=int, default=0)
    demo.add_argument("--out", default="out/demo", help="folder for trajectory.png and summary.json")
    demo.set_defaults(func=_demo)

    ev = sub.add_parser("evaluate", help="run greedy episodes of a policy file in a world")
    ev.add_argument("--policy", required=True, help="policy.pt of a run, or data/policies/<world>.pt")
    ev.add_argument("--world", required=True, help="built-in name or world file path")
    ev.add_argument("--episodes", type=int, default=5)
    ev.add_argument("--max-steps", type=int, default=1000, help="an episode that lasts this long survived")
    ev.add_argument("--seed", type=int, default=0, help="episode i is seeded seed + i")
    ev.add_argument("--start", choices=("fixed", "jitter", "route"), default="jitter",
                    help="start poses: the world's own, jittered (default), or anywhere on the route")
    ev.add_argument("--json", help="write the per-episode report here")
    ev.set_defaults(func=_evaluate)

    plot = sub.add_parser("plot", help="write a run folder's PNG plots")
    plot.add_argument("run_dir")
    plot.set_defaults(func=_plot)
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
