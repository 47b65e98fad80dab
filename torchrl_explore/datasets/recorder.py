"""Streaming MCAP recorder of teleop steps (ROS 2 messages, zstd chunks, crash-safe prefix).

Each recorded step is one depth frame with the command chosen for it, all at one timestamp:
``/camera/depth/image_raw`` (16UC1 mm), ``/cmd_vel``, ``/teleop/command`` and, when the pose is
known, ``/odom``. The file is written as it goes with ``mcap_ros2.writer.Writer``; chunks are
small and the file is flushed after every step, so a recorder killed with SIGKILL leaves every
finished chunk on disk, which the reader recovers with a warning. Metadata records:

- ``torchrl_explore`` (first): provenance, ``{key: JSON text}`` (worlds, robot / camera / sim /
  env settings, labeller, package version, topics, format version, start time);
- ``torchrl_explore.episode`` (one per episode, when it ends): ``episode``, ``first_frame``,
  ``frames``, ``world``, ``end`` (the env's cause, ``"recording_end"`` when the recording
  stopped first) — the episode boundaries;
- any further records the caller adds (the bag importer's counts).

This file is not written through :func:`torchrl_explore.fileio.atomic_path`: a streaming
recording must leave a readable prefix when killed, which a rename at the end cannot give.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Any

import numpy as np
from mcap.writer import CompressionType
from mcap_ros2.writer import Writer

from .messages import SCHEMAS, Topics, image_message, odometry_message, twist_message

#: Version of the layout described above; the reader checks it.
FORMAT_VERSION = 1
METADATA_NAME = "torchrl_explore"
EPISODE_METADATA_NAME = "torchrl_explore.episode"
#: Uncompressed chunk size, bytes: about 6 frames of 160 x 120, so a kill loses at most a few
#: steps while zstd still sees enough data per chunk to compress depth well.
DEFAULT_CHUNK_SIZE = 256 * 1024


class Recorder:
    """Writes teleop steps to an MCAP file as they happen.

    Args:
        path: the ``.mcap`` file to create (parent folders are made; an existing file is replaced).
        metadata: provenance stored in the ``torchrl_explore`` record, one JSON text per key
            (the recorder adds ``format_version``, ``package_version``, ``topics`` and ``created``).
        topics: topic names to write.
        chunk_size: uncompressed chunk size, bytes; smaller loses less on a kill, compresses worse.

    Example::

        with Recorder("run.mcap", {"labeller": {"kind": "expert"}}) as rec:
            rec.write(stamp_ns, depth, label=1, linear=0.25, angular=0.0, pose=(x, y, yaw))
            rec.end_episode("circular_corridor", "time_limit")
    """

    def __init__(self, path: str | os.PathLike, metadata: dict[str, Any], topics: Topics = Topics(),
                 chunk_size: int = DEFAULT_CHUNK_SIZE):
        from .. import __version__

        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.topics = topics
        self.frames = 0
        self.episodes = 0
        self._episode_start = 0
        self._file = open(self.path, "wb")  # buffered: flushed after every step (see write)
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._schemas = {topic: self._writer.register_msgdef(kind, SCHEMAS[kind])
                         for topic, kind in topics.types().items()}
        provenance = {"format_version": FORMAT_VERSION, "package_version": __version__,
                      "topics": topics.types(), "created": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
        self.add_metadata(METADATA_NAME, provenance | metadata)

    def add_metadata(self, name: str, values: dict[str, Any]) -> None:
        """Write a metadata record now; values are stored as JSON texts (MCAP metadata is strings)."""
        self._writer.add_metadata(name, {k: json.dumps(v) for k, v in values.items()})
        self._file.flush()

    def write(self, stamp_ns: int, depth: np.ndarray, label: int, linear: float | None = None,
              angular: float | None = None, pose=None) -> None:
        """Record one step: a depth frame and the command chosen for it, all stamped ``stamp_ns``.

        Args:
            stamp_ns: log time and header stamp, nanoseconds; must increase from step to step.
            depth: (H, W) metres, NaN = no reading; stored as 16UC1 millimetres (rounded).
            label: the command, 0 left / 1 forward / 2 right.
            linear: commanded forward speed, m/s; with ``angular``, written to ``/cmd_vel``
                (both None: no ``/cmd_vel`` message, e.g. an imported bag labelled by command).
            angular: commanded turn rate, rad/s, + = left.
            pose: (x, y, yaw) at the frame, written to ``/odom``; None writes no odometry.
        """
        t = self.topics
        self._writer.write_message(t.depth, self._schemas[t.depth], image_message(depth, stamp_ns), stamp_ns)
        if linear is not None:
            self._writer.write_message(t.cmd_vel, self._schemas[t.cmd_vel], twist_message(linear, angular), stamp_ns)
        self._writer.write_message(t.command, self._schemas[t.command], {"data": int(label)}, stamp_ns)
        if pose is not None:
            odom = odometry_message(pose, stamp_ns, linear or 0.0, angular or 0.0)
            self._writer.write_message(t.odom, self._schemas[t.odom], odom, stamp_ns)
        self.frames += 1
        # Finished chunks sit in the file object's buffer until flushed; a SIGKILL loses that
        # buffer, so push it to the OS every step (a no-op while the chunk is still building).
        self._file.flush()

    def end_episode(self, world: str | None, end: str, **extra) -> bool:
        """Close the running episode (the frames since the last call) with its world and cause.

        Args:
            world: the world's name (None for an imported bag).
            end: why it ended: the env's cause, or e.g. ``"recording_end"``.
            extra: more JSON-able values for the episode record (laps, distance).

        Returns False (and writes nothing) when no frame was written since the last episode ended.
        """
        frames = self.frames - self._episode_start
        if frames == 0:
            return False
        self.add_metadata(EPISODE_METADATA_NAME, {"episode": self.episodes, "first_frame": self._episode_start,
                                                  "frames": frames, "world": world, "end": end} | extra)
        self.episodes += 1
        self._episode_start = self.frames
        return True

    def close(self) -> None:
        """Write the summary and footer (indexes, statistics) and close the file."""
        if self._file.closed:
            return
        try:
            self._writer.finish()
        finally:
            self._file.close()

    def __enter__(self) -> "Recorder":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


__all__ = ["DEFAULT_CHUNK_SIZE", "EPISODE_METADATA_NAME", "FORMAT_VERSION", "METADATA_NAME", "Recorder"]
