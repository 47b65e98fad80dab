"""The simulator as the robot on the other end of the driving node's topics, over DDS.

:class:`RobotLink` is the robot's side of the node: it publishes depth frames (``sensor_msgs/msg/Image``,
best effort, like a camera driver) and subscribes to the velocity commands (reliable, like a base
driver). :class:`SimulatedRobot` puts the pybullet simulation behind it: it publishes what its
camera sees, waits for the node's command and drives one control period with it. The tests and
``benchmarks/bench_deploy.py`` use them to run the node in a closed loop without a robot or ROS.
"""

from __future__ import annotations

import time

import numpy as np

from ..datasets.messages import CAMERA_FRAME, depth_to_mm
from ..sim import Simulation
from ..worlds import load_world
from .dds import (
    DataReader, DataWriter, DomainParticipant, Header, Image, Topic, Twist, TwistStamped, command_qos, dds_topic,
    sensor_qos, take_valid, time_of,
)
from .policy import Twist as Command


def depth_image(depth: np.ndarray, stamp_ns: int, encoding: str = "16UC1") -> Image:
    """A DDS ``sensor_msgs/msg/Image`` of a metric depth frame (NaN = no reading), REP 118 encoded.

    Args:
        depth: (H, W) metres.
        stamp_ns: header stamp, nanoseconds.
        encoding: ``16UC1`` (millimetres, 0 = no reading) or ``32FC1`` (metres, NaN).
    """
    h, w = depth.shape
    if encoding == "16UC1":
        data = depth_to_mm(depth).astype("<u2").tobytes()
    elif encoding == "32FC1":
        data = np.asarray(depth, dtype="<f4").tobytes()
    else:
        raise ValueError(f"depth_image: encoding must be 16UC1 or 32FC1, got {encoding!r}")
    return Image(Header(time_of(stamp_ns), CAMERA_FRAME), h, w, encoding, 0, len(data) // h, data)


class RobotLink:
    """The robot's endpoints of the node's topics: a depth publisher and a command subscriber.

    Args:
        domain_id: the DDS domain.
        depth_topic: ROS 2 topic to publish depth frames on.
        cmd_vel_topic: ROS 2 topic of the node's commands.
        stamped: the commands are ``TwistStamped`` (else ``Twist``).
    """

    def __init__(self, domain_id: int, depth_topic: str = "/camera/depth/image_raw",
                 cmd_vel_topic: str = "/cmd_vel", stamped: bool = False):
        self.stamped = stamped
        self.participant = DomainParticipant(domain_id)
        images = Topic(self.participant, dds_topic(depth_topic), Image, qos=sensor_qos())
        commands = Topic(self.participant, dds_topic(cmd_vel_topic), TwistStamped if stamped else Twist,
                         qos=command_qos())
        self.writer = DataWriter(self.participant, images, qos=sensor_qos())
        self.reader = DataReader(self.participant, commands, qos=command_qos())

    def connected(self, timeout: float) -> bool:
        """Wait until a node reads the depth topic and writes the command topic (DDS discovery)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.writer.get_matched_subscriptions() and self.reader.get_matched_publications():
                return True
            time.sleep(0.02)
        return False

    def publish(self, image: Image) -> None:
        self.writer.write(image)

    def commands(self, timeout: float, count: int = 1) -> list[tuple[Command, int | None]]:
        """The commands received within ``timeout`` seconds, returning once ``count`` have come:
        ``(Twist(linear, angular), header stamp in ns or None when unstamped)``."""
        deadline, out = time.monotonic() + timeout, []
        while len(out) < count and time.monotonic() < deadline:
            samples = take_valid(self.reader, 64)
            if not samples:
                time.sleep(0.001)
            for s in samples:
                twist = s.twist if self.stamped else s
                stamp = s.header.stamp.sec * 1_000_000_000 + s.header.stamp.nanosec if self.stamped else None
                out.append((Command(twist.linear.x, twist.angular.z), stamp))
        return out


class SimulatedRobot:
    """A simulated robot in a world that publishes its depth frames and obeys the node's commands.

    Args:
        link: its DDS endpoints.
        world: a built-in world name or world file.
        pose: the start pose (x, y, yaw); default the world's first start pose.
    """

    def __init__(self, link: RobotLink, world: str = "circular_corridor", pose=None):
        self.link = link
        self.sim = Simulation(load_world(world))
        self.sim.reset(*(pose or self.sim.world.start_poses[0]))
        self.stamp_ns = 0

    def step(self, timeout: float = 2.0) -> Command | None:
        """Publish the current frame, wait for the command it gets and drive one control period with it.

        The frame is stamped one control period after the last; a frame the best-effort topic lost
        is sent again (with the same stamp) until ``timeout``. Returns the command applied, or None
        when none came (the robot then stays where it is).
        """
        self.stamp_ns += round(self.sim.sim_config.control_period * 1e9)
        image = depth_image(self.sim.depth(), self.stamp_ns)
        take_valid(self.link.reader, 64)  # a stale stop or a late answer to a resent frame is not this frame's
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.link.publish(image)
            got = self.link.commands(timeout=min(0.5, max(deadline - time.monotonic(), 0.0)))
            if got:
                command = got[-1][0]
                self.sim.step(*command)
                return command
        return None

    def close(self) -> None:
        self.sim.close()


__all__ = ["RobotLink", "SimulatedRobot", "depth_image"]
