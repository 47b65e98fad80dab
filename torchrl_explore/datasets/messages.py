"""The ROS 2 messages of a teleop dataset (and of a policy's drive output): topic names, schemas, and
numpy <-> message conversions.

Recordings hold the topics of the README ("Teleop datasets"). The schemas below are the standard
ROS 2 (Humble) message definitions in the ``ros2msg`` form that ``ros2 bag record`` stores in MCAP
(the top-level definition, then each dependency after a line of 80 ``=`` and ``MSG: pkg/Type``).
They are written out by hand because no ROS installation is needed here and neither ``mcap`` nor
``mcap-ros2-support`` ships message definitions; comments and constants are left out, which does
not change the wire format. ``mcap_ros2`` encodes and decodes CDR from these texts; ``rosbags``
and Foxglove parse the same texts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from ..commands import COMMANDS
from ..perception.model import has_reading
from .errors import DatasetError

IMAGE = "sensor_msgs/msg/Image"
TWIST = "geometry_msgs/msg/Twist"
UINT8 = "std_msgs/msg/UInt8"
ODOMETRY = "nav_msgs/msg/Odometry"
TWIST_STAMPED = "geometry_msgs/msg/TwistStamped"
FLOAT32_MULTI_ARRAY = "std_msgs/msg/Float32MultiArray"

#: Depth encodings understood on reading: OpenNI raw millimetres (0 = no reading, REP 118) and
#: metres as float (NaN = no reading). Recordings are always written as 16UC1.
DEPTH_ENCODINGS = ("16UC1", "32FC1")
#: Label values of ``/teleop/command`` by index: the env's actions 0, 1, 2.
LABEL_NAMES = COMMANDS
#: The camera frame of the depth images (REP 103 optical frame naming).
CAMERA_FRAME = "camera_depth_optical_frame"

_SEP = "=" * 80
_TIME = "int32 sec\nuint32 nanosec\n"
_HEADER = "builtin_interfaces/Time stamp\nstring frame_id\n"
_VECTOR3 = "float64 x\nfloat64 y\nfloat64 z\n"
_TWIST = "geometry_msgs/Vector3 linear\ngeometry_msgs/Vector3 angular\n"


def _msgdef(main: str, *deps: tuple[str, str]) -> str:
    return main + "".join(f"{_SEP}\nMSG: {name}\n{text}" for name, text in deps)


SCHEMAS: dict[str, str] = {
    IMAGE: _msgdef(
        "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\nuint8 is_bigendian\n"
        "uint32 step\nuint8[] data\n",
        ("std_msgs/Header", _HEADER), ("builtin_interfaces/Time", _TIME),
    ),
    TWIST: _msgdef(_TWIST, ("geometry_msgs/Vector3", _VECTOR3)),
    TWIST_STAMPED: _msgdef(
        "std_msgs/Header header\ngeometry_msgs/Twist twist\n",
        ("std_msgs/Header", _HEADER), ("builtin_interfaces/Time", _TIME),
        ("geometry_msgs/Twist", _TWIST), ("geometry_msgs/Vector3", _VECTOR3),
    ),
    FLOAT32_MULTI_ARRAY: _msgdef(
        "std_msgs/MultiArrayLayout layout\nfloat32[] data\n",
        ("std_msgs/MultiArrayLayout", "std_msgs/MultiArrayDimension[] dim\nuint32 data_offset\n"),
        ("std_msgs/MultiArrayDimension", "string label\nuint32 size\nuint32 stride\n"),
    ),
    UINT8: "uint8 data\n",
    ODOMETRY: _msgdef(
        "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/PoseWithCovariance pose\n"
        "geometry_msgs/TwistWithCovariance twist\n",
        ("std_msgs/Header", _HEADER), ("builtin_interfaces/Time", _TIME),
        ("geometry_msgs/PoseWithCovariance", "geometry_msgs/Pose pose\nfloat64[36] covariance\n"),
        ("geometry_msgs/Pose", "geometry_msgs/Point position\ngeometry_msgs/Quaternion orientation\n"),
        ("geometry_msgs/Point", _VECTOR3),
        ("geometry_msgs/Quaternion", "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n"),
        ("geometry_msgs/TwistWithCovariance", "geometry_msgs/Twist twist\nfloat64[36] covariance\n"),
        ("geometry_msgs/Twist", _TWIST), ("geometry_msgs/Vector3", _VECTOR3),
    ),
}


@dataclass(frozen=True)
class Topics:
    """Topic names of a dataset (README, "Teleop datasets"); each is an option of recording, reading and import."""

    depth: str = "/camera/depth/image_raw"
    """``sensor_msgs/msg/Image`` depth frames."""
    cmd_vel: str = "/cmd_vel"
    """``geometry_msgs/msg/Twist`` velocity commands (+angular.z = left)."""
    command: str = "/teleop/command"
    """``std_msgs/msg/UInt8`` labels: 0 left, 1 forward, 2 right."""
    odom: str = "/odom"
    """``nav_msgs/msg/Odometry`` poses (simulation ground truth)."""

    def types(self) -> dict[str, str]:
        """Topic name -> ROS 2 message type."""
        return {self.depth: IMAGE, self.cmd_vel: TWIST, self.command: UINT8, self.odom: ODOMETRY}


def stamp_message(stamp_ns: int) -> dict:
    """A ``builtin_interfaces/msg/Time`` of a time in nanoseconds."""
    return {"sec": stamp_ns // 1_000_000_000, "nanosec": stamp_ns % 1_000_000_000}


def stamp_ns_of(stamp) -> int:
    """Nanoseconds of a decoded ``builtin_interfaces/msg/Time`` (attributes ``sec``, ``nanosec``)."""
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def depth_to_mm(depth: np.ndarray) -> np.ndarray:
    """Metres (NaN or <= 0 = no reading) -> ``16UC1`` millimetres (0 = no reading), rounded."""
    depth = np.asarray(depth, dtype=np.float32)
    mm = np.rint(np.nan_to_num(depth, nan=0.0) * 1000.0)
    return np.clip(mm, 0, 65535).astype(np.uint16)


def image_message(depth: np.ndarray, stamp_ns: int) -> dict:
    """A ``16UC1`` ``sensor_msgs/msg/Image`` of a depth frame in metres (NaN = no reading)."""
    mm = depth_to_mm(depth)
    h, w = mm.shape
    return {
        "header": {"stamp": stamp_message(stamp_ns), "frame_id": CAMERA_FRAME},
        "height": h, "width": w, "encoding": "16UC1", "is_bigendian": 0, "step": 2 * w,
        "data": mm.astype("<u2").tobytes(),  # bytes: mcap_ros2's fast path for uint8[]
    }


def depth_from_image(msg, where: str) -> np.ndarray:
    """Decode a depth ``sensor_msgs/msg/Image`` to float32 metres with NaN where there is no reading.

    Args:
        msg: the decoded message (attributes ``height``, ``width``, ``encoding``, ``step``, ``data``).
        where: names the file and topic in error messages.

    Raises:
        DatasetError: an encoding other than 16UC1 / 32FC1, or a data size that does not match.
    """
    if msg.encoding not in DEPTH_ENCODINGS:
        raise DatasetError(f"{where}: depth encoding {msg.encoding!r} is not a depth image "
                           f"(expected one of {', '.join(DEPTH_ENCODINGS)})")
    itemsize = 2 if msg.encoding == "16UC1" else 4
    h, w, step = msg.height, msg.width, msg.step
    if step < w * itemsize or len(msg.data) < h * step:
        raise DatasetError(f"{where}: {msg.encoding} image of {w}x{h} has step {step} and "
                           f"{len(msg.data)} bytes of data (needs {h * w * itemsize})")
    rows = np.frombuffer(msg.data, np.uint8, count=h * step).reshape(h, step)[:, : w * itemsize]
    order = ">" if msg.is_bigendian else "<"
    if msg.encoding == "16UC1":
        mm = rows.copy().view(f"{order}u2")
        depth = mm.astype(np.float32) / 1000.0
        depth[mm == 0] = np.nan
    else:
        depth = rows.copy().view(f"{order}f4").astype(np.float32)
        depth[~has_reading(torch.from_numpy(depth)).numpy()] = np.nan
    return depth


def twist_message(linear: float, angular: float) -> dict:
    """A planar ``geometry_msgs/msg/Twist``: forward speed (m/s) and turn rate (rad/s, + = left)."""
    return {"linear": {"x": linear, "y": 0.0, "z": 0.0}, "angular": {"x": 0.0, "y": 0.0, "z": angular}}


def odometry_message(pose, stamp_ns: int, linear: float, angular: float) -> dict:
    """A ``nav_msgs/msg/Odometry`` of a planar pose (x, y, yaw) in the ``odom`` frame."""
    x, y, yaw = (float(v) for v in pose)
    zero = [0.0] * 36
    return {
        "header": {"stamp": stamp_message(stamp_ns), "frame_id": "odom"},
        "child_frame_id": "base_footprint",
        "pose": {"pose": {"position": {"x": x, "y": y, "z": 0.0},
                          "orientation": {"x": 0.0, "y": 0.0, "z": math.sin(yaw / 2), "w": math.cos(yaw / 2)}},
                 "covariance": zero},
        "twist": {"twist": twist_message(linear, angular), "covariance": zero},
    }


def pose_from_odometry(msg) -> tuple[float, float, float]:
    """(x, y, yaw) of a decoded ``nav_msgs/msg/Odometry`` (yaw about z; the robot is planar)."""
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    yaw = math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y * q.y + q.z * q.z))
    return p.x, p.y, yaw


__all__ = [
    "CAMERA_FRAME", "DEPTH_ENCODINGS", "FLOAT32_MULTI_ARRAY", "IMAGE", "LABEL_NAMES", "ODOMETRY", "SCHEMAS", "TWIST",
    "TWIST_STAMPED", "Topics", "UINT8", "depth_from_image", "depth_to_mm", "image_message", "odometry_message",
    "pose_from_odometry", "stamp_message", "stamp_ns_of", "twist_message",
]
