"""``torchrl-explore drive-bag`` and ``torchrl-explore drive``: their options and what they call.

The top-level CLI wires them as::

    p = sub.add_parser("drive-bag", help=...); add_drive_bag_arguments(p); p.set_defaults(func=drive_bag_main)
    p = sub.add_parser("drive", help=...); add_drive_arguments(p); p.set_defaults(func=drive_main)
"""

from __future__ import annotations

import argparse
import logging
import os

from ..datasets.bag_import import ImportConfig
from ..datasets.messages import Topics
from .policy import DepthPolicy, DriveConfig
from .safety import SafetyConfig

_DRIVE, _SAFETY, _TOPICS = DriveConfig(), SafetyConfig(), Topics()


def _add_common_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--policy", required=True,
                        help="policy file (RUN/policy.pt) or the name of a shipped policy (circular_corridor)")
    parser.add_argument("--depth-topic", default=_TOPICS.depth,
                        help="sensor_msgs/Image depth frames, 16UC1 mm or 32FC1 m; 640x480, 320x240 or 160x120")
    parser.add_argument("--cmd-vel-topic", default=_TOPICS.cmd_vel,
                        help="where the velocity commands go (drive-bag: also where the recorded teleop is read)")
    parser.add_argument("--stamped", action="store_true",
                        help="geometry_msgs/TwistStamped commands (ROS 2 Jazzy's Turtlebot stack) instead of Twist")
    parser.add_argument("--fov", type=float, default=_DRIVE.horizontal_fov_deg,
                        help="the camera's horizontal field of view, degrees; wider ones are cropped to 57")
    parser.add_argument("--linear-speed", type=float, default=_DRIVE.linear_speed, help="forward speed, m/s")
    parser.add_argument("--angular-speed", type=float, default=_DRIVE.angular_speed,
                        help="turn rate of left / right, rad/s")
    parser.add_argument("--stop-distance", type=float, default=_SAFETY.stop_distance,
                        help="publish a stop when the nearest valid reading is nearer, m")


def _policy(args: argparse.Namespace) -> DepthPolicy:
    return DepthPolicy(args.policy, DriveConfig(linear_speed=args.linear_speed, angular_speed=args.angular_speed,
                                                horizontal_fov_deg=args.fov))


def add_drive_bag_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``drive-bag`` options to ``parser``."""
    parser.add_argument("bag", help="a ros2 bag record folder (metadata.yaml + .mcap files) or one .mcap file")
    parser.add_argument("--out", required=True, help="the .mcap bag to write: depth, commands, Q-values")
    _add_common_arguments(parser)
    parser.add_argument("--command-topic", default=_TOPICS.command,
                        help="std_msgs/UInt8 teleop labels to compare with (else the bag's cmd_vel Twists)")
    parser.add_argument("--max-age", type=float, default=ImportConfig().max_age,
                        help="a recorded command older than this at a frame is not compared, s")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def drive_bag_main(args: argparse.Namespace) -> dict:
    """Replay ``args.bag`` through the policy (:func:`~torchrl_explore.deploy.drive_bag.drive_bag`)."""
    from .drive_bag import drive_bag

    torch_threads()
    topics = Topics(depth=args.depth_topic, cmd_vel=args.cmd_vel_topic, command=args.command_topic)
    return drive_bag(args.bag, _policy(args), args.out, stamped=args.stamped,
                     labelling=ImportConfig(topics=topics, max_age=args.max_age),
                     safety=SafetyConfig(stop_distance=args.stop_distance), progress=not args.no_progress)


def add_drive_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``drive`` options to ``parser``."""
    _add_common_arguments(parser)
    parser.add_argument("--domain-id", type=int, default=int(os.environ.get("ROS_DOMAIN_ID", 0)),
                        help="DDS domain, as ROS_DOMAIN_ID (default: $ROS_DOMAIN_ID or 0)")
    parser.add_argument("--stale-after", type=float, default=_SAFETY.stale_after,
                        help="publish a stop when the newest frame is older than this, s")


def drive_main(args: argparse.Namespace) -> None:
    """Run the node until SIGINT / SIGTERM (:class:`~torchrl_explore.deploy.node.DriveNode`).

    Cyclone DDS is imported first, so that without it the command fails before anything is loaded.
    """
    from .node import run_node  # DeployError (one line) when cyclonedds is missing

    torch_threads()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    run_node(_policy(args), depth_topic=args.depth_topic, cmd_vel_topic=args.cmd_vel_topic, stamped=args.stamped,
             domain_id=args.domain_id,
             safety=SafetyConfig(stale_after=args.stale_after, stop_distance=args.stop_distance))


def torch_threads() -> None:
    """One torch thread: a single frame gains nothing from more, and spinning threads cost a lot on
    a robot's small computer shared with its drivers."""
    import torch

    torch.set_num_threads(1)


__all__ = ["add_drive_arguments", "add_drive_bag_arguments", "drive_bag_main", "drive_main"]
