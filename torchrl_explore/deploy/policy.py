"""A trained policy on a real robot's depth frames: one REP 118 image in, a command and its Twist out.

A robot's depth camera sends ``sensor_msgs/msg/Image`` frames as REP 118 describes them: ``16UC1``
millimetres with 0 = no reading (OpenNI / Kinect raw), or ``32FC1`` metres with NaN = no reading.
:class:`DepthPolicy` turns one such frame into what the policy was trained on and asks it:

1. decode (the dataset reader's :func:`~torchrl_explore.datasets.messages.depth_from_image`);
2. crop the centre to the training camera's 57 degree horizontal field of view when the robot's
   camera sees wider (pinhole model: the kept width is ``tan(57 / 2) / tan(fov / 2)`` of the frame,
   the height likewise, so the aspect stays); a narrower camera cannot show what the policy
   expects and is refused;
3. shrink to 160 x 120 by block means of the valid readings, as the bag import does
   (:func:`~torchrl_explore.datasets.bag_import.reduce_depth`);
4. the policy file's perception transform and greedy Q-value actor, as ``evaluate`` loads them.

The command becomes the Twist the simulator drove with: a constant forward speed, turning left
(+angular.z) or right at a fixed rate, both configurable.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import torch

from ..control.evaluation import GreedyPolicy
from ..control.run_folder import load_policy
from ..control.shipped import policy_path
from ..datasets.bag_import import reduce_depth
from ..datasets.messages import depth_from_image
from ..commands import TURN_SIGN
from ..sim.config import CameraConfig, RobotConfig

#: Frame sizes (width, height) a robot may send: the Kinect's native 640 x 480 and its 2x / 4x binnings.
FRAME_SIZES = ((640, 480), (320, 240), (160, 120))
#: Horizontal field of view the policies were trained with, degrees (the simulated Kinect's).
TRAINED_FOV_DEG = CameraConfig().horizontal_fov_deg
#: A camera within this many degrees of :data:`TRAINED_FOV_DEG` is used as it is (no crop).
FOV_TOLERANCE_DEG = 0.5


class DeployError(ValueError):
    """A frame, camera setting or topic the deploy layer cannot use; the message names it."""


class Twist(NamedTuple):
    """A planar velocity command: forward speed (m/s) and turn rate (rad/s, + = left)."""

    linear: float
    angular: float


#: The zero Twist: what every safety stop publishes.
STOP = Twist(0.0, 0.0)


class Action(NamedTuple):
    """What the policy does with one frame; unpacks as ``command, q_values, twist``."""

    command: int
    """0 turn left, 1 forward, 2 turn right."""
    q_values: np.ndarray
    """(3,) float32 Q-values of left, forward, right."""
    twist: Twist
    """The command as a velocity."""


@dataclass(frozen=True)
class DriveConfig:
    """How a command becomes a velocity, and what the robot's camera is."""

    linear_speed: float = RobotConfig().linear_speed
    """Forward speed of every command, m/s (the simulator's; a Turtlebot's teleop default is 0.5)."""
    angular_speed: float = RobotConfig().angular_speed
    """Turn rate of the left / right commands, rad/s (the simulator's)."""
    horizontal_fov_deg: float = TRAINED_FOV_DEG
    """The robot camera's horizontal field of view, degrees: 57 for a Kinect v1 / Xtion, about 58
    for an Astra, about 86-87 for a RealSense D435 depth stream. Wider ones are cropped to 57."""

    def __post_init__(self):
        if not 0 < self.horizontal_fov_deg < 180:
            raise DeployError(f"horizontal_fov_deg must be in (0, 180) degrees, got {self.horizontal_fov_deg}")
        if self.horizontal_fov_deg < TRAINED_FOV_DEG - FOV_TOLERANCE_DEG:
            raise DeployError(f"a camera with a {self.horizontal_fov_deg:g} degree horizontal field of view sees less "
                              f"than the {TRAINED_FOV_DEG:g} degrees the policies were trained with; it cannot be "
                              f"cropped to it (use a camera of at least {TRAINED_FOV_DEG:g} degrees)")

    @property
    def crop_fraction(self) -> float:
        """Share of the frame's width (and height) that spans the trained field of view."""
        if self.horizontal_fov_deg <= TRAINED_FOV_DEG + FOV_TOLERANCE_DEG:
            return 1.0
        return math.tan(math.radians(TRAINED_FOV_DEG) / 2) / math.tan(math.radians(self.horizontal_fov_deg) / 2)


class RawImage(NamedTuple):
    """The fields of a ``sensor_msgs/msg/Image`` that decoding reads, for frames given as arrays."""

    height: int
    width: int
    encoding: str
    is_bigendian: int
    step: int
    data: bytes


def image_of_array(depth: np.ndarray) -> RawImage:
    """A REP 118 image of an array: ``uint16`` is ``16UC1`` millimetres, ``float32`` ``32FC1`` metres.

    Raises:
        DeployError: another dtype, or not two-dimensional.
    """
    depth = np.asarray(depth)
    if depth.ndim != 2 or depth.dtype not in (np.uint16, np.float32):
        raise DeployError(f"a depth array must be (H, W) uint16 millimetres (16UC1) or float32 metres (32FC1), "
                          f"got {depth.dtype} of shape {depth.shape}")
    encoding, little = ("16UC1", "<u2") if depth.dtype == np.uint16 else ("32FC1", "<f4")
    h, w = depth.shape
    return RawImage(h, w, encoding, 0, w * depth.itemsize, depth.astype(little, copy=False).tobytes())


class DepthPolicy:
    """A policy file as a function of one depth frame: ``command, q_values, twist = policy(image)``.

    A policy trained with its last command as an input (``--set last_action=true``) is given the
    command it returned last, one trained with earlier frames (``--set history=[...]``) the frames
    it was given; call :meth:`rest` whenever the robot is stopped instead (both start again).

    Args:
        policy_file: a policy written by training or ``export-policy`` (``RUN/policy.pt``), or the name
            of a shipped one (``circular_corridor``).
        config: speeds of the Twist and the robot camera's field of view.

    Raises:
        FileNotFoundError: neither a file nor the name of a shipped policy.
        RunFolderError: the file is not a policy.
        DeployError: the camera's field of view is narrower than the trained one.

    Example::

        policy = DepthPolicy("circular_corridor", DriveConfig(horizontal_fov_deg=58))
        command, q_values, twist = policy(image_msg)   # a decoded sensor_msgs/msg/Image
        command, q_values, twist = policy(mm)          # or a (480, 640) uint16 array
    """

    def __init__(self, policy_file: str | os.PathLike, config: DriveConfig = DriveConfig()):
        self.policy_file = policy_path(policy_file)
        perception, actor, self.metadata = load_policy(self.policy_file)
        self.config = config
        shield = self.metadata["shield"]
        robot = RobotConfig()
        if shield is not None and (config.linear_speed, config.angular_speed) != (robot.linear_speed, robot.angular_speed):
            raise DeployError(f"{self.policy_file} carries a shield, which predicts the simulator's motion "
                              f"({robot.linear_speed} m/s, {robot.angular_speed} rad/s): drive it at those speeds, or "
                              f"export the policy without it (torchrl-explore export-policy POLICY OUT --no-shield)")
        self._greedy = GreedyPolicy(perception, actor, shield)
        self._last_stamp = None
        self._height, self._width = perception[0].config.frame_shape

    def frame(self, image, where: str = "depth image") -> np.ndarray:
        """The policy's input of one image: (120, 160) float32 metres, NaN = no reading.

        Args:
            image: a decoded ``sensor_msgs/msg/Image`` (anything with its fields as attributes) or
                an array (see :func:`image_of_array`).
            where: names the source (file and topic) in error messages.

        Raises:
            DatasetError: an encoding other than ``16UC1`` / ``32FC1``, or data of the wrong size.
            DeployError: a frame size other than those of :data:`FRAME_SIZES`.
        """
        if isinstance(image, np.ndarray):
            image = image_of_array(image)
        if (image.width, image.height) not in FRAME_SIZES:
            sizes = ", ".join(f"{w}x{h}" for w, h in FRAME_SIZES)
            raise DeployError(f"{where}: {image.width}x{image.height} frames are not supported (expected {sizes})")
        depth = depth_from_image(image, where=where)
        return reduce_depth(self._crop(depth), self._height, self._width)

    def _crop(self, depth: np.ndarray) -> np.ndarray:
        fraction = self.config.crop_fraction
        if fraction == 1.0:
            return depth
        h, w = depth.shape
        kh, kw = round(h * fraction), round(w * fraction)
        top, left = (h - kh) // 2, (w - kw) // 2
        return depth[top:top + kh, left:left + kw]

    @torch.no_grad()
    def act(self, frame: np.ndarray, stamp: float | None = None) -> Action:
        """The greedy command of a :meth:`frame`, its Q-values and Twist. ``stamp``: the frame's
        time, seconds: a policy file's shield (:class:`~torchrl_explore.control.shield.DepthShield`)
        moves what it remembers by the last command for the time since the frame before; without
        stamps it takes each frame as one 0.5 s simulator step."""
        elapsed = stamp - self._last_stamp if stamp is not None and self._last_stamp is not None else None
        self._last_stamp = stamp
        td = self._greedy.act(frame, elapsed)
        command = int(td["action"])
        twist = Twist(self.config.linear_speed, TURN_SIGN[command] * self.config.angular_speed)
        return Action(command, td["action_value"].numpy().astype(np.float32), twist)

    def rest(self) -> None:
        """The robot was stopped: a policy that reads its last command (its earlier frames) starts again
        from rest (from the next frame)."""
        self._greedy.rest()
        self._last_stamp = None

    def __call__(self, image, where: str = "depth image") -> Action:
        """:meth:`act` on the :meth:`frame` of one image."""
        return self.act(self.frame(image, where))


__all__ = ["Action", "DeployError", "DepthPolicy", "DriveConfig", "FRAME_SIZES", "RawImage", "STOP",
           "TRAINED_FOV_DEG", "Twist", "image_of_array"]
