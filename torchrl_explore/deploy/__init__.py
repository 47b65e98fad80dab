"""Driving a real robot with a trained policy: raw depth frames in, velocity commands out.

- :class:`DepthPolicy`: one REP 118 depth frame -> command, Q-values, Twist;
- :func:`drive_bag`: a recorded ROS 2 bag replayed through the policy (``torchrl-explore drive-bag``);
- ``deploy.node.DriveNode``: a ROS 2-compatible node over Cyclone DDS (``torchrl-explore drive``;
  needs the optional ``cyclonedds``, so it is not imported here);
- :mod:`~torchrl_explore.deploy.safety`: when either of them publishes the zero Twist instead.
"""

from .drive_bag import drive_bag
from .policy import STOP, Action, DeployError, DepthPolicy, DriveConfig, Twist
from .safety import SafetyConfig

__all__ = ["STOP", "Action", "DeployError", "DepthPolicy", "DriveConfig", "SafetyConfig", "Twist", "drive_bag"]
