"""Replay a robot's recorded ROS 2 bag through a policy: what it would have commanded, frame by frame.

This is the check to run before the robot moves. Every depth frame of the bag goes through
:class:`~torchrl_explore.deploy.policy.DepthPolicy` and the frame stop rules of
:mod:`~torchrl_explore.deploy.safety`, and the output bag (MCAP, ROS 2 messages, readable by
``ros2 bag``, ``rosbags`` and Foxglove) holds, all at the frame's log time:

- the depth frame, as it was (same topic, re-encoded unchanged);
- the policy's velocity command on the cmd_vel topic: ``geometry_msgs/msg/Twist``, or with
  ``stamped`` ``geometry_msgs/msg/TwistStamped`` stamped like the frame (ROS 2 Jazzy's
  Turtlebot stack); the zero Twist where a stop rule fired;
- its Q-values on ``/policy/q_values`` (``std_msgs/msg/Float32MultiArray``: left, forward, right);
- a ``torchrl_explore.drive`` metadata record: the policy, the settings and the counts.

When the bag holds teleop commands (``/teleop/command`` labels, else the ``/cmd_vel`` Twists
labelled as the bag import labels them), the summary says how often the policy's command agrees
with the recorded one at each frame (the nearest command at or before it, no older than
``max_age``). The output appears only when the whole bag was read (written beside it, renamed).
"""

from __future__ import annotations

import json
import os
from collections import Counter
from dataclasses import asdict
from pathlib import Path

from mcap.writer import CompressionType
from mcap_ros2.writer import Writer
from tqdm import tqdm

from ..datasets.bag_import import ImportConfig, _Timeline, label_of_twist
from ..datasets.errors import DatasetError
from ..datasets.messages import (
    FLOAT32_MULTI_ARRAY, IMAGE, LABEL_NAMES, SCHEMAS, TWIST, TWIST_STAMPED, UINT8, stamp_message, stamp_ns_of,
    twist_message,
)
from ..datasets.reader import McapScan, check_type
from ..fileio import atomic_path
from .policy import STOP, DepthPolicy, Twist
from .safety import SafetyConfig, frame_stop

Q_VALUES_TOPIC = "/policy/q_values"
DRIVE_METADATA_NAME = "torchrl_explore.drive"
#: ``header.frame_id`` of a TwistStamped command: the robot's body frame (REP 105).
BASE_FRAME = "base_link"


def twist_stamped_message(twist: Twist, stamp_ns: int) -> dict:
    """A ``geometry_msgs/msg/TwistStamped`` of a planar command in the robot's body frame."""
    return {"header": {"stamp": stamp_message(stamp_ns), "frame_id": BASE_FRAME},
            "twist": twist_message(twist.linear, twist.angular)}


def q_values_message(q_values) -> dict:
    """A ``std_msgs/msg/Float32MultiArray`` of the three Q-values (left, forward, right)."""
    n = len(q_values)
    return {"layout": {"dim": [{"label": "command", "size": n, "stride": n}], "data_offset": 0},
            "data": [float(q) for q in q_values]}


def drive_bag(bag: str | os.PathLike, policy: DepthPolicy, out: str | os.PathLike, *, stamped: bool = False,
              labelling: ImportConfig = ImportConfig(), safety: SafetyConfig = SafetyConfig(),
              progress: bool = True) -> dict:
    """Write the policy's commands for every depth frame of a bag, and compare them with the teleop's.

    Args:
        bag: a ``ros2 bag record`` folder or one ``.mcap`` file.
        policy: the policy and its camera / speed settings.
        out: the ``.mcap`` bag to write.
        stamped: write ``TwistStamped`` instead of ``Twist``.
        labelling: topic names of the bag, and how recorded Twists become commands (dead band,
            ``max_age``, ``min_speed``), as for the bag import.
        safety: the frame stop rules' thresholds.
        progress: show a tqdm bar over the frames.

    Returns:
        A summary: ``out``, ``frames``, ``commands`` (name -> count), ``stops`` (reason -> count)
        and ``agreement`` (None without teleop commands, else ``source``, ``frames`` compared,
        ``agree``, ``rate`` and ``confusion`` [recorded][policy] counts).

    Raises:
        DatasetError: the bag cannot be read, has no depth frames, a topic of the wrong type, or a
            depth encoding other than 16UC1 / 32FC1. ``out`` is then left as it was.
        DeployError: a frame size that is not supported.
    """
    bag, t = Path(bag), labelling.topics
    twist_type = TWIST_STAMPED if stamped else TWIST
    scan = McapScan(bag)
    recorded = {t.command: _Timeline(), t.cmd_vel: _Timeline()}
    decisions: list[tuple[int, int]] = []  # (log time, policy command) of each frame
    stops, checked = Counter(), set()
    where = f"{bag}: {t.depth}"
    with atomic_path(out) as tmp, open(tmp, "wb") as f, \
            tqdm(desc=f"drive-bag {bag.name}", unit="frame", disable=not progress) as bar:
        writer = Writer(f, compression=CompressionType.ZSTD)
        schema = {kind: writer.register_msgdef(kind, SCHEMAS[kind]) for kind in (IMAGE, twist_type, FLOAT32_MULTI_ARRAY)}
        for channel, message in scan:
            if channel.topic not in (t.depth, t.command, t.cmd_vel):
                continue
            if channel.id not in checked:
                _check_channel(scan, channel, t)
                checked.add(channel.id)
            msg = scan.decode(channel, message)
            stamp = message.log_time
            if channel.topic == t.depth:
                frame = policy.frame(msg, where)
                action = policy.act(frame, stamp / 1e9)
                reason = frame_stop(frame, safety)
                if reason:  # the node stops here instead: its next command follows a stop
                    policy.rest()
                stops.update([reason] if reason else [])
                twist = STOP if reason else action.twist
                writer.write_message(t.depth, schema[IMAGE], msg, stamp)
                writer.write_message(t.cmd_vel, schema[twist_type],
                                     twist_stamped_message(twist, stamp_ns_of(msg.header.stamp)) if stamped
                                     else twist_message(*twist), stamp)
                writer.write_message(Q_VALUES_TOPIC, schema[FLOAT32_MULTI_ARRAY], q_values_message(action.q_values),
                                     stamp)
                decisions.append((stamp, action.command))
                bar.update()
            elif channel.topic == t.command:
                recorded[t.command].stamps.append(stamp)
                recorded[t.command].values.append(int(msg.data))
            else:
                velocity = msg.twist if scan.type_of(channel) == TWIST_STAMPED else msg
                recorded[t.cmd_vel].stamps.append(stamp)
                recorded[t.cmd_vel].values.append((velocity.linear.x, velocity.angular.z))
        if not decisions:
            types = scan.topic_types()
            raise DatasetError(f"{bag}: no {t.depth} frames to drive with (topics: "
                               f"{', '.join(sorted(types)) or 'none'}; see --depth-topic)")
        agreement = _agreement(decisions, recorded, labelling)
        counts = Counter(command for _, command in decisions)
        summary = {"out": str(out), "frames": len(decisions),
                   "commands": {name: counts[i] for i, name in enumerate(LABEL_NAMES)},
                   "stops": dict(stops), "agreement": agreement}
        settings = {"policy": str(policy.policy_file), "bag": str(bag), "stamped": stamped,
                    "drive": asdict(policy.config), "safety": asdict(safety), "labelling": asdict(labelling)}
        writer.add_metadata(DRIVE_METADATA_NAME, {k: json.dumps(v) for k, v in (settings | summary).items()})
        writer.finish()
    scan.warn_if_truncated(f"drove the {len(decisions)} frames before the end")
    print(format_summary(summary))
    return summary


def _check_channel(scan: McapScan, channel, t) -> None:
    """The depth topic is an Image, the labels UInt8, the recorded commands Twist or TwistStamped."""
    if channel.topic == t.cmd_vel:
        if (found := scan.type_of(channel)) not in (TWIST, TWIST_STAMPED):
            raise DatasetError(f"{scan.path}: topic {channel.topic} has type {found!r}, expected {TWIST} or "
                               f"{TWIST_STAMPED}")
    else:
        check_type(scan, channel, IMAGE if channel.topic == t.depth else UINT8)


def _agreement(decisions, recorded: dict, labelling: ImportConfig) -> dict | None:
    """How often the policy's command equals the recorded teleop command at the same frame."""
    t = labelling.topics
    source = next((topic for topic in (t.command, t.cmd_vel) if recorded[topic].stamps), None)
    if source is None:
        return None
    timeline = recorded[source]
    timeline.sort()
    max_age_ns = round(labelling.max_age * 1e9)
    confusion = [[0] * len(LABEL_NAMES) for _ in LABEL_NAMES]
    for stamp, command in decisions:
        value = timeline.latest(stamp, max_age_ns)
        label = value if source == t.command or value is None else label_of_twist(*value, labelling)
        if label is not None and 0 <= label < len(LABEL_NAMES):
            confusion[label][command] += 1
    compared = sum(map(sum, confusion))
    agree = sum(confusion[i][i] for i in range(len(LABEL_NAMES)))
    return {"source": source, "frames": compared, "agree": agree, "rate": agree / compared if compared else None,
            "confusion": confusion}


def format_summary(summary: dict) -> str:
    """The one-line summary ``drive-bag`` prints."""
    stops = ", ".join(f"{n} {reason}" for reason, n in summary["stops"].items()) or "none"
    line = (f"drive-bag: {summary['frames']} frames, commands {summary['commands']}, stops: {stops}; ")
    a = summary["agreement"]
    if a is None:
        line += "no teleop commands in the bag to compare with; "
    elif a["rate"] is None:
        line += f"no frame has a fresh {a['source']} command to compare with; "
    else:
        line += f"agrees with the recorded {a['source']} on {100 * a['rate']:.1f}% of {a['frames']} frames; "
    return line + f"wrote {summary['out']}"


__all__ = ["BASE_FRAME", "DRIVE_METADATA_NAME", "Q_VALUES_TOPIC", "drive_bag", "format_summary", "q_values_message",
           "twist_stamped_message"]
