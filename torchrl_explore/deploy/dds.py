"""ROS 2 messages over plain DDS (Cyclone DDS's Python binding), so that ROS 2 nodes see ours.

A ROS 2 node is a DDS participant; what makes its topics ROS 2 topics is a naming convention of
the ROS middleware layer (``rmw``), which this module follows without any ROS install:

- topic ``/cmd_vel`` is the DDS topic ``rt/cmd_vel`` (``rt`` = ROS topic; rmw_cyclonedds'
  ``ROS_TOPIC_PREFIX``);
- message ``geometry_msgs/msg/Twist`` is the DDS type ``geometry_msgs::msg::dds_::Twist_``
  (rmw_cyclonedds' ``create_type_name``: the package and ``msg`` modules, ``dds_``, the name
  and a trailing ``_``);
- samples are plain (XCDR1) CDR of final structs whose fields are those of the ``.msg`` file, in
  its order; nested messages are nested structs.

The structs below spell out ``builtin_interfaces/msg/Time``, ``std_msgs/msg/Header``,
``sensor_msgs/msg/Image``, ``geometry_msgs/msg/Vector3``, ``Twist`` and ``TwistStamped``
field by field from ROS 2's ``common_interfaces`` / ``rcl_interfaces`` definitions; the tests
check that each serialises to exactly the bytes that ``rosbags`` (an independent implementation
of ROS 2 CDR from its own copy of the definitions) produces. ``Image.data`` (``uint8[]``) is a
``sequence[uint8]`` whose serialiser is swapped for cyclonedds' raw-bytes one (see
:func:`uint8_sequence_as_bytes`): the same bytes on the wire, 200x faster.

QoS follows ROS 2's profiles: depth frames are read best effort (ROS's sensor-data profile; a
best-effort reader also matches a reliable camera), commands are written reliable, volatile,
keep last 10 (ROS's default profile, which a ``/cmd_vel`` subscriber asks for).

``cyclonedds`` is an optional dependency (``pip install 'torchrl_explore[ros2]'``); importing
this module without it raises :class:`~torchrl_explore.deploy.policy.DeployError` with that line.
"""

# No "from __future__ import annotations": cyclonedds reads the struct field types at run time.

import re
from dataclasses import dataclass

from .policy import DeployError

try:  # the one place cyclonedds is imported: the node takes its entities from here
    from cyclonedds.core import DDSException, InstanceState, ReadCondition, SampleState, ViewState, WaitSet
    from cyclonedds.domain import DomainParticipant
    from cyclonedds.idl import IdlStruct
    from cyclonedds.idl.types import float64, int32, sequence, uint8, uint32
    from cyclonedds.internal import InvalidSample
    from cyclonedds.pub import DataWriter
    from cyclonedds.qos import Policy, Qos
    from cyclonedds.sub import DataReader
    from cyclonedds.topic import Topic
    from cyclonedds.util import duration
except ImportError as exc:  # tested in a subprocess with the package hidden
    raise DeployError(f"driving over DDS needs Cyclone DDS, which is not installed ({exc}); "
                      f"pip install 'torchrl_explore[ros2]' (or pip install cyclonedds)") from None

#: DDS topic prefix of ROS 2 topics.
ROS_TOPIC_PREFIX = "rt"
#: A Cyclone DDS configuration that keeps all traffic on this machine: the loopback interface (``lo``,
#: its Linux name), no multicast, discovery by unicast to 127.0.0.1 (``CYCLONEDDS_URI``). For trying the node against
#: the simulator on one machine, and for the tests.
LOOPBACK_CONFIG = (
    '<CycloneDDS><Domain id="any">'
    '<General><Interfaces><NetworkInterface name="lo" multicast="false"/></Interfaces>'
    "<AllowMulticast>false</AllowMulticast></General>"
    "<Discovery><ParticipantIndex>auto</ParticipantIndex><MaxAutoParticipantIndex>32</MaxAutoParticipantIndex>"
    '<Peers><Peer address="127.0.0.1"/></Peers></Discovery>'
    "</Domain></CycloneDDS>"
)
_ROS_NAME = re.compile(r"/?[A-Za-z][A-Za-z0-9_]*(/[A-Za-z][A-Za-z0-9_]*)*")


def dds_topic(ros_topic: str) -> str:
    """The DDS topic of an absolute or root-relative ROS 2 topic name: ``/cmd_vel`` -> ``rt/cmd_vel``.

    Raises:
        DeployError: not a valid ROS 2 topic name (letters, digits, ``_``, tokens split by ``/``,
            each starting with a letter; ``~`` and substitutions are not resolved here).
    """
    if not _ROS_NAME.fullmatch(ros_topic) or "__" in ros_topic:
        raise DeployError(f"{ros_topic!r} is not a ROS 2 topic name this node can map to DDS "
                          f"(e.g. /camera/depth/image_raw)")
    return f"{ROS_TOPIC_PREFIX}/{ros_topic.lstrip('/')}"


@dataclass
class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    """``builtin_interfaces/msg/Time``."""

    sec: int32
    nanosec: uint32


@dataclass
class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    """``std_msgs/msg/Header``."""

    stamp: Time
    frame_id: str


@dataclass
class Image(IdlStruct, typename="sensor_msgs::msg::dds_::Image_"):
    """``sensor_msgs/msg/Image``."""

    header: Header
    height: uint32
    width: uint32
    encoding: str
    is_bigendian: uint8
    step: uint32
    data: sequence[uint8]


@dataclass
class Vector3(IdlStruct, typename="geometry_msgs::msg::dds_::Vector3_"):
    """``geometry_msgs/msg/Vector3``."""

    x: float64
    y: float64
    z: float64


@dataclass
class Twist(IdlStruct, typename="geometry_msgs::msg::dds_::Twist_"):
    """``geometry_msgs/msg/Twist``."""

    linear: Vector3
    angular: Vector3


@dataclass
class TwistStamped(IdlStruct, typename="geometry_msgs::msg::dds_::TwistStamped_"):
    """``geometry_msgs/msg/TwistStamped``."""

    header: Header
    twist: Twist


def uint8_sequence_as_bytes(struct: type, field: str) -> bool:
    """(De)serialise the ``sequence[uint8]`` field of an IDL struct straight from / to ``bytes``.

    cyclonedds packs a ``sequence[uint8]`` element by element (``struct.pack`` of 614,400 ints:
    about 45 ms for one 640 x 480 ``16UC1`` frame here, and 9 ms to unpack it into a list). Its
    ``bytes`` serialiser writes the same CDR (a uint32 count, then the bytes) in 0.2 ms, but a
    field declared ``bytes`` has no XTypes type object, so the field keeps its declared type
    (which is what discovery announces) and only its serialiser is swapped. This reaches into
    cyclonedds' internals (``__idl__``, ``idl._machinery``, checked on cyclonedds 11.0), so it
    is verified on a sample and undone when they differ: then the slow path stays, still correct.

    Returns:
        Whether the fast path is in place.
    """
    try:
        from cyclonedds.idl._machinery import BytesMachine

        idl = struct.__idl__
        idl.populate()
        machines = (idl.v1_machine, idl.v2_machine)
        original = [m.members_machines[field] for m in machines]
        sample = idl.v1_machine.default_initialize()
    except (ImportError, AttributeError, KeyError, TypeError):
        return False
    setattr(sample, field, [1, 2, 3])
    expected = sample.serialize()
    for m in machines:
        m.members_machines[field] = BytesMachine()
    try:
        setattr(sample, field, b"\x01\x02\x03")
        if sample.serialize() == expected and getattr(struct.deserialize(expected), field) == b"\x01\x02\x03":
            return True
    except Exception:  # whichever way the swapped serialiser fails, the declared one comes back
        pass
    for m, machine in zip(machines, original):
        m.members_machines[field] = machine
    return False

#: Whether :class:`Image` frames (de)serialise at memory speed (see :func:`uint8_sequence_as_bytes`).
FAST_IMAGES = uint8_sequence_as_bytes(Image, "data")


def take_valid(reader, n: int = 16) -> list:
    """Take up to ``n`` samples from a reader, leaving out the "invalid" ones DDS delivers to say
    that a writer went away (a disposed or unregistered instance carries no data)."""
    return [s for s in reader.take(N=n) if not isinstance(s, InvalidSample)]


def time_of(stamp_ns: int) -> Time:
    """A ``Time`` of nanoseconds."""
    return Time(stamp_ns // 1_000_000_000, stamp_ns % 1_000_000_000)


def twist_sample(linear: float, angular: float) -> Twist:
    """A planar ``Twist``: forward speed (m/s), turn rate (rad/s, + = left)."""
    return Twist(Vector3(float(linear), 0.0, 0.0), Vector3(0.0, 0.0, float(angular)))


def twist_stamped_sample(linear: float, angular: float, stamp_ns: int, frame_id: str) -> TwistStamped:
    """A planar ``TwistStamped`` at ``stamp_ns`` in ``frame_id``."""
    return TwistStamped(Header(time_of(stamp_ns), frame_id), twist_sample(linear, angular))


def sensor_qos() -> Qos:
    """ROS 2's sensor-data profile: best effort, volatile, keep last 5."""
    return Qos(Policy.Reliability.BestEffort, Policy.Durability.Volatile, Policy.History.KeepLast(5))


def command_qos() -> Qos:
    """ROS 2's default profile: reliable, volatile, keep last 10."""
    return Qos(Policy.Reliability.Reliable(duration(milliseconds=100)), Policy.Durability.Volatile,
               Policy.History.KeepLast(10))


__all__ = [
    "DDSException", "DataReader", "DataWriter", "DomainParticipant", "FAST_IMAGES", "Header", "Image", "InstanceState", "LOOPBACK_CONFIG",
    "ROS_TOPIC_PREFIX", "ReadCondition", "SampleState", "Time", "Topic", "Twist", "TwistStamped", "Vector3",
    "ViewState", "WaitSet", "command_qos", "dds_topic", "duration", "sensor_qos", "time_of", "twist_sample",
    "take_valid", "twist_stamped_sample", "uint8_sequence_as_bytes",
]
