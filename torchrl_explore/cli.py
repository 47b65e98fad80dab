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
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``torchrl-explore`` console script."""
    from .worlds import WorldError

    args = build_parser().parse_args(argv)
    func: Callable = args.func
    try:
        func(args)
    except (WorldError, FileNotFoundError, ValueError) as exc:
        print(f"torchrl-explore: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
