"""Import of a real robot's ROS 2 bag (MCAP storage: a ``ros2 bag record`` folder or one ``.mcap`` file)
into a teleop dataset.

The bag needs a depth image topic and either labels (``/teleop/command``, UInt8) or velocity
commands (``/cmd_vel``, Twist). Each depth frame is

1. decoded (``16UC1`` millimetres with 0 = no reading, or ``32FC1`` metres with NaN = no
   reading), reduced to the CNN's input size by averaging the valid readings of each block
   (a block with no valid reading stays invalid), and clamped to the env's far range;
2. labelled by the nearest command at or before its log time: ``/teleop/command`` when the bag
   has it, else the sign of ``/cmd_vel``'s angular z with a dead band (+ = left). A command older
   than ``max_age``, no command yet, or a stopped robot (no turn, speed below ``min_speed``)
   drops the frame; drops are counted;
3. written with the recorder, so the output reads like any recording. The settings and counts go
   in its metadata (``torchrl_explore`` and ``torchrl_explore.import``). The output appears
   only when the import succeeded (written beside it, then renamed).

The bag is scanned twice (commands first, then frames) so that frames stream through without
being held in memory, whatever the order of topics in the file.
"""

from __future__ import annotations

import os
from bisect import bisect_right
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ..commands import FORWARD, LEFT, RIGHT
from ..fileio import atomic_path
from .errors import DatasetError
from .messages import IMAGE, LABEL_NAMES, ODOMETRY, TWIST, UINT8, Topics, depth_from_image, pose_from_odometry
from .reader import McapScan
from .recorder import Recorder

IMPORT_METADATA_NAME = "torchrl_explore.import"


@dataclass(frozen=True)
class ImportConfig:
    """How a bag is read and labelled; stored in the output's metadata."""

    topics: Topics = field(default_factory=Topics)
    """Topic names in the bag (the output always uses the default names)."""
    dead_band: float = 0.1
    """``|angular.z|`` at or below this is "forward", rad/s (the sim's turns are 0.6 rad/s)."""
    max_age: float = 0.5
    """A command older than this at a frame's time is stale and the frame is dropped, seconds
    (one control period of the sim; teleop nodes publish at 10 Hz or more)."""
    min_speed: float = 0.01
    """A command with no turn and ``|linear.x|`` below this means "stopped": the frame is dropped,
    m/s (the exploring robot never stops, so such frames carry no label)."""
    width: int = 160
    """Output width, pixels (the CNN's input)."""
    height: int = 120
    """Output height, pixels."""
    max_range: float = 4.5
    """Readings farther than this are clamped to it, metres, as the env clamps its frames."""


def reduce_depth(depth: np.ndarray, height: int, width: int) -> np.ndarray:
    """Shrink a depth frame by block means of its valid (finite) readings.

    Blocks are the nearest whole-pixel split of the frame (exact 4 x 4 blocks for 640 x 480 ->
    160 x 120); a block without a valid reading is NaN.

    Raises:
        ValueError: the frame is smaller than the output in either direction.
    """
    h, w = depth.shape
    if h < height or w < width:
        raise ValueError(f"cannot enlarge a {w}x{h} depth frame to {width}x{height}")
    valid = np.isfinite(depth)
    values, ones = np.where(valid, depth, np.float32(0)), valid.astype(np.float32)
    if h % height == 0 and w % width == 0:  # whole blocks (640 x 480, 320 x 240): strided sums, 4x faster
        total, count = (_whole_block_sums(a, h // height, w // width) for a in (values, ones))
    else:
        rows, cols = (np.arange(height) * h) // height, (np.arange(width) * w) // width
        total, count = (np.add.reduceat(np.add.reduceat(a, rows, axis=0), cols, axis=1) for a in (values, ones))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, total / count, np.nan).astype(np.float32)


def _whole_block_sums(a: np.ndarray, rows: int, cols: int) -> np.ndarray:
    """Sums over ``rows`` x ``cols`` blocks of an array whose shape they divide (one strided add per
    row and column offset, which numpy vectorises; ``reduceat`` along rows does not)."""
    by_rows = sum(a[i::rows] for i in range(rows))
    return sum(by_rows[:, j::cols] for j in range(cols))


def label_of_twist(linear: float, angular: float, config: ImportConfig) -> int | None:
    """The command a Twist means: left / right beyond the dead band, forward, or None (stopped)."""
    if angular > config.dead_band:
        return LEFT
    if angular < -config.dead_band:
        return RIGHT
    return FORWARD if abs(linear) >= config.min_speed else None


@dataclass
class _Timeline:
    """Stamped values of one topic, for "nearest at or before" look-ups."""

    stamps: list[int] = field(default_factory=list)
    values: list = field(default_factory=list)

    def latest(self, stamp: int, max_age_ns: int):
        i = bisect_right(self.stamps, stamp) - 1
        if i < 0 or stamp - self.stamps[i] > max_age_ns:
            return None
        return self.values[i]

    def sort(self) -> None:
        order = np.argsort(self.stamps, kind="stable")
        self.stamps = [self.stamps[i] for i in order]
        self.values = [self.values[i] for i in order]


def import_bag(bag: str | os.PathLike, out: str | os.PathLike, config: ImportConfig = ImportConfig(),
               progress: bool = True) -> dict:
    """Convert a ROS 2 bag into a labelled teleop dataset at ``out``.

    Args:
        bag: a ``ros2 bag record`` folder (``metadata.yaml`` and its ``.mcap`` storage files, read in
            the order it lists them as one recording) or one ``.mcap`` file.
        out: the ``.mcap`` dataset to write.
        config: topics, labelling and resizing settings.
        progress: show a tqdm bar over the frames.

    Returns:
        A summary: ``out``, ``frames_in``, ``frames``, ``dropped`` (reason -> count),
        ``label_source`` (the topic the labels came from), ``labels`` (name -> count).

    Raises:
        DatasetError: the bag is not MCAP or is corrupt, is a folder that is not a readable bag (see
            :func:`~.bag_folder.bag_storage_files`), lacks the depth topic or any command
            topic, has a topic of the wrong type, a depth encoding other than 16UC1 / 32FC1,
            frames smaller than the output, or no frame with a fresh command. ``out`` is then
            left as it was.
    """
    bag, t = Path(bag), config.topics
    commands, twists, poses, first = _read_commands(bag, config)
    source = t.command if commands.stamps else t.cmd_vel
    if first is None:
        raise DatasetError(f"{bag}: no {t.depth} topic with frames")
    if not commands.stamps and not twists.stamps:
        raise DatasetError(f"{bag}: no {t.command} or {t.cmd_vel} messages to label the frames with")
    src_h, src_w, src_encoding, frames_in = first
    metadata = {
        "source": {"bag": str(bag), "width": src_w, "height": src_h, "encoding": src_encoding},
        "import": asdict(config), "labeller": {"kind": "import", "label_source": source},
        "camera": {"width": config.width, "height": config.height, "max_range": config.max_range},
    }
    max_age_ns = round(config.max_age * 1e9)
    dropped, labels = Counter(), Counter()
    last_stamp = None
    scan = McapScan(bag)
    # Unlike a live recording, an import can be rerun: write it whole or not at all.
    with atomic_path(out) as tmp, Recorder(tmp, metadata) as rec, \
            tqdm(total=frames_in, desc=f"import {bag.name}", unit="frame", disable=not progress) as bar:
        for channel, message in scan:
            if channel.topic != t.depth:
                continue
            bar.update()
            stamp, twist = message.log_time, twists.latest(message.log_time, max_age_ns)
            if last_stamp is not None and stamp <= last_stamp:
                label, reason = None, "out_of_order"
            elif source == t.command:
                label = commands.latest(stamp, max_age_ns)
                reason = "no_fresh_command" if label is None else None
            elif twist is None:
                label, reason = None, "no_fresh_command"
            else:
                label = label_of_twist(*twist, config)
                reason = "stopped" if label is None else None
            if reason:
                dropped[reason] += 1
                continue
            depth = depth_from_image(scan.decode(channel, message), where=f"{bag}: {t.depth}")
            try:
                small = reduce_depth(depth, config.height, config.width)
            except ValueError as exc:
                raise DatasetError(f"{bag}: {t.depth}: {exc}") from None
            rec.write(stamp, np.minimum(small, config.max_range), label, *(twist or (None, None)),
                      pose=poses.latest(stamp, max_age_ns))
            labels[LABEL_NAMES[label]] += 1
            last_stamp = stamp
        if rec.frames == 0:
            raise DatasetError(f"{bag}: none of its {frames_in} frames has a fresh command to label it "
                               f"(dropped: {dict(dropped)}; see --max-age and the topic options)")
        rec.end_episode(None, "bag_end")
        summary = {"out": str(out), "frames_in": frames_in, "frames": rec.frames, "dropped": dict(dropped),
                   "label_source": source, "labels": {name: labels[name] for name in LABEL_NAMES}}
        rec.add_metadata(IMPORT_METADATA_NAME, summary)
    scan.warn_if_truncated(f"imported the {rec.frames} frames before the end")
    print(f"import: {rec.frames} of {frames_in} frames labelled from {source} "
          f"(dropped {dict(dropped) or 'none'}), labels {summary['labels']}; wrote {out}")
    return summary


def _read_commands(bag: Path, config: ImportConfig):
    """First pass: the command, twist and pose timelines, and the first frame's size / encoding / count."""
    t = config.topics
    expected = {t.depth: IMAGE, t.command: UINT8, t.cmd_vel: TWIST, t.odom: ODOMETRY}
    commands, twists, poses = _Timeline(), _Timeline(), _Timeline()
    first, frames = None, 0
    scan = McapScan(bag)
    for channel, message in scan.typed(expected):
        if channel.topic == t.depth:
            frames += 1
            if first is None:
                msg = scan.decode(channel, message)
                depth_from_image(msg, where=f"{bag}: {t.depth}")  # rejects a wrong encoding up front
                first = (msg.height, msg.width, msg.encoding)
            continue
        msg = scan.decode(channel, message)
        if channel.topic == t.command:
            if not 0 <= msg.data < len(LABEL_NAMES):
                raise DatasetError(f"{bag}: {t.command} value {msg.data} at {message.log_time} ns is not a label")
            timeline, value = commands, int(msg.data)
        elif channel.topic == t.cmd_vel:
            timeline, value = twists, (msg.linear.x, msg.angular.z)
        else:
            timeline, value = poses, pose_from_odometry(msg)
        timeline.stamps.append(message.log_time)
        timeline.values.append(value)
    if t.depth not in scan.topic_types():
        raise DatasetError(f"{bag}: no {t.depth} topic (topics: {', '.join(sorted(scan.topic_types())) or 'none'})")
    for timeline in (commands, twists, poses):
        timeline.sort()
    return commands, twists, poses, None if first is None else (*first, frames)


__all__ = ["IMPORT_METADATA_NAME", "ImportConfig", "import_bag", "label_of_twist", "reduce_depth"]
