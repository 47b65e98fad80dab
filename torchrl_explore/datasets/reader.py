"""Reading recordings: a linear scan of MCAP records that survives a killed recorder.

The scan reads records in file order with ``mcap``'s ``StreamReader`` and decodes messages with
``mcap_ros2``'s ``DecoderFactory``. It never needs the summary section: training reads every
frame once anyway (so an indexed read saves nothing), and a file whose recorder was killed has
no summary or footer. Such a file reads as its prefix of complete steps, with a
:class:`TruncatedRecordingWarning`; anything that cannot be a teleop recording raises one
:class:`DatasetError` naming the file and the problem.
"""

from __future__ import annotations

import json
import os
import struct
import warnings
from bisect import bisect_right
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import zstandard
from mcap.exceptions import EndOfFile, InvalidMagic, McapError
from mcap.records import Channel, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap_ros2.decoder import DecoderFactory

from .bag_folder import bag_storage_files
from .errors import DatasetError, TruncatedRecordingWarning
from .messages import IMAGE, LABEL_NAMES, ODOMETRY, UINT8, Topics, depth_from_image, pose_from_odometry
from .recorder import EPISODE_METADATA_NAME, FORMAT_VERSION, METADATA_NAME

#: Largest record the scan accepts, bytes; a garbage length field beyond it is reported as
#: corruption instead of an attempt to read gigabytes.
RECORD_SIZE_LIMIT = 1 << 30
#: What a damaged file raises inside mcap / zstandard / struct while being parsed.
_CORRUPTION = (McapError, ValueError, struct.error, zstandard.ZstdError)


class _WholeReads:
    """A file whose reads return all the bytes asked for, or raise :class:`EndOfFile`.

    ``mcap``'s reader only notices the end of a file when a read returns nothing; a file cut inside a
    record returns fewer bytes than asked and then fails to parse (a ``struct.error``, a short chunk)
    as if it were corrupt. A cut file is a truncated one, so a short read is the end of the file.
    """

    def __init__(self, f):
        self._f = f

    def read(self, n: int = -1) -> bytes:
        data = self._f.read(n)
        if 0 <= n != len(data):
            raise EndOfFile()
        return data


class McapScan:
    """Iterates the messages of an MCAP file or ROS 2 bag folder in file order, keeping what else it passes.

    A bag folder's storage files (:func:`~.bag_folder.bag_storage_files`) are read in turn as one
    stream; their channel and schema ids are renumbered so that they stay unique across the files.
    While (and after) iterating: ``channels`` (id -> Channel), ``schemas`` (id -> Schema),
    ``metadata`` (list of ``(name, dict)`` in file order), ``counts`` (topic -> messages seen),
    ``complete`` (every file's footer was reached), ``truncated`` (the files whose footer was not).

    Args:
        path: the ``.mcap`` file, or a ``ros2 bag record`` folder of them.

    Raises:
        DatasetError: there is no such file, or the folder is not a readable bag (see
            :func:`~.bag_folder.bag_storage_files`).
    """

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        if not self.path.exists():
            raise DatasetError(f"{self.path}: no such file")
        self.files = bag_storage_files(self.path)
        self.channels: dict[int, Channel] = {}
        self.schemas: dict[int, Schema] = {}
        self.metadata: list[tuple[str, dict[str, str]]] = []
        self.counts: Counter[str] = Counter()
        self.truncated: list[Path] = []
        self._scanned = False
        self._decoders = DecoderFactory()
        self._decoder_of: dict[int, Any] = {}

    @property
    def complete(self) -> bool:
        """Whether every file's footer was reached (so far: False until the scan ends)."""
        return self._scanned and not self.truncated

    def __iter__(self) -> Iterator[tuple[Channel, Message]]:
        self._scanned = False
        self.truncated = []
        for path in self.files:
            yield from self._scan_file(path)
        self._scanned = True

    def _scan_file(self, path: Path) -> Iterator[tuple[Channel, Message]]:
        header_seen = footer_seen = False
        one_file = len(self.files) == 1
        schema_id: dict[int, int] = {0: 0}  # this file's ids -> the scan's; 0 is "no schema"
        channel_of: dict[int, Channel] = {}
        with open(path, "rb") as f:
            records = StreamReader(_WholeReads(f), validate_crcs=True, record_size_limit=RECORD_SIZE_LIMIT).records
            try:
                for record in records:
                    if isinstance(record, Header):
                        header_seen = True
                    elif isinstance(record, Schema):
                        schema_id[record.id] = record.id if one_file else len(self.schemas) + 1
                        self.schemas[schema_id[record.id]] = replace(record, id=schema_id[record.id])
                    elif isinstance(record, Channel):
                        new_id = record.id if one_file else len(self.channels) + 1
                        channel_of[record.id] = replace(record, id=new_id,
                                                        schema_id=schema_id.get(record.schema_id, -1))
                        self.channels[new_id] = channel_of[record.id]
                    elif isinstance(record, Metadata):
                        self.metadata.append((record.name, dict(record.metadata)))
                    elif isinstance(record, Footer):
                        footer_seen = True
                    elif isinstance(record, Message):
                        channel = channel_of.get(record.channel_id)
                        if channel is None:
                            raise DatasetError(f"{path}: corrupt MCAP: message on unknown channel "
                                               f"{record.channel_id} near byte {f.tell()}")
                        self.counts[channel.topic] += 1
                        yield channel, record
            except EndOfFile:
                if not header_seen:
                    raise DatasetError(f"{path}: not an MCAP file (too short for its header)") from None
                if not footer_seen:  # ends mid-record: a killed recorder; the caller warns
                    self.truncated.append(path)
            except InvalidMagic as exc:
                if not footer_seen:  # else only the closing magic after the footer is damaged: nothing is lost
                    raise DatasetError(f"{path}: not an MCAP file ({exc})") from None
            except _CORRUPTION as exc:
                raise DatasetError(f"{path}: corrupt MCAP data near byte {f.tell()}: {exc}") from None

    def decode(self, channel: Channel, message: Message):
        """Decode a message of ``channel`` (CDR with a ros2msg schema) to an object with attributes."""
        decoder = self._decoder_of.get(channel.id)
        if decoder is None:
            schema = self.schemas.get(channel.schema_id)
            try:
                decoder = self._decoders.decoder_for(channel.message_encoding, schema)
            except McapError as exc:
                raise DatasetError(f"{self.path}: topic {channel.topic}: unusable schema ({exc})") from None
            if decoder is None:
                raise DatasetError(f"{self.path}: topic {channel.topic} is not ROS 2 CDR with a ros2msg schema "
                                   f"(message encoding {channel.message_encoding!r}, schema "
                                   f"{getattr(schema, 'encoding', None)!r})")
            self._decoder_of[channel.id] = decoder
        try:
            return decoder(message.data)
        except _CORRUPTION + (IndexError, UnicodeDecodeError) as exc:
            raise DatasetError(f"{self.path}: topic {channel.topic}: undecodable message at "
                               f"{message.log_time} ns ({exc})") from None

    def warn_if_truncated(self, detail: str) -> None:
        """Warn (:class:`TruncatedRecordingWarning`) when the scan ended without reaching the footer."""
        if not self.complete:
            where = self.path if self.files == [self.path] else ", ".join(map(str, self.truncated))
            warnings.warn(f"{where}: no footer (the recorder was killed or the file is truncated); {detail}",
                          TruncatedRecordingWarning, stacklevel=3)

    def typed(self, expected: dict[str, str]) -> Iterator[tuple[Channel, Message]]:
        """The messages of the ``expected`` topics (topic -> message type), in file order; each
        channel's type is checked the first time it appears (:func:`check_type`)."""
        checked: set[int] = set()
        for channel, message in self:
            if channel.topic not in expected:
                continue
            if channel.id not in checked:
                check_type(self, channel, expected[channel.topic])
                checked.add(channel.id)
            yield channel, message

    def type_of(self, channel: Channel) -> str:
        """The message type (schema name) of a channel, '' when it has no schema."""
        schema = self.schemas.get(channel.schema_id)
        return schema.name if schema else ""

    def topic_types(self) -> dict[str, str]:
        """Topic -> message type of every channel seen so far."""
        return {c.topic: self.type_of(c) for c in self.channels.values()}


def check_type(scan: McapScan, channel: Channel, expected: str) -> None:
    """Raise :class:`DatasetError` unless ``channel`` carries ``expected`` messages."""
    if (found := scan.type_of(channel)) != expected:
        raise DatasetError(f"{scan.path}: topic {channel.topic} has type {found!r}, expected {expected}")


def parse_metadata(values: dict[str, str]) -> dict[str, Any]:
    """Decode a metadata record written by the recorder (JSON values); other text stays a string."""
    out = {}
    for key, text in values.items():
        try:
            out[key] = json.loads(text)
        except json.JSONDecodeError:
            out[key] = text
    return out


@dataclass
class Sample:
    """One labelled frame of a recording."""

    stamp_ns: int
    depth: np.ndarray
    """(H, W) float32 metres, NaN = no reading."""
    label: int
    """0 left, 1 forward, 2 right."""
    pose: tuple[float, float, float] | None
    """(x, y, yaw) from ``/odom`` at the frame's stamp, None without odometry."""
    episode: int
    """Episode index within the file, from 0."""


class RecordingReader:
    """Streams the labelled frames of one recording (a teleop recording or an imported bag).

    A step is the messages sharing one log time: the depth frame, its ``/teleop/command`` label
    and optionally ``/odom``. Iterating yields :class:`Sample` s; afterwards ``metadata`` (the
    ``torchrl_explore`` record), ``episode_records``, ``topics`` (topic -> (type, count)),
    ``complete`` and ``dropped`` (incomplete steps at the end of a truncated file) are set.

    Args:
        path: the ``.mcap`` file.
        topics: topic names to read.

    Raises:
        DatasetError: (while iterating) not MCAP, corrupt, a missing depth or command topic, a
            wrong message type or depth encoding, a frame without label, a label out of range.
    """

    def __init__(self, path: str | os.PathLike, topics: Topics = Topics()):
        self.path = Path(path)
        self.topics = topics
        self._clear()

    def _clear(self) -> None:
        self.metadata: dict[str, Any] = {}
        self.episode_records: list[dict[str, Any]] = []
        self.topic_info: dict[str, tuple[str, int]] = {}
        self.complete = False
        self.dropped = 0
        self._ends: list[int] = []
        self._metadata_taken = 0

    def __iter__(self) -> Iterator[Sample]:
        self._clear()
        t = self.topics
        expected = {t.depth: IMAGE, t.command: UINT8, t.odom: ODOMETRY}
        scan = McapScan(self.path)
        stamp, group, frames = None, {}, 0
        for channel, message in scan.typed(expected):
            if message.log_time != stamp and group:
                yield self._sample(scan, stamp, group, frames)
                frames += 1
                group = {}
            stamp = message.log_time
            group[channel.topic] = (channel, message)
        self.complete = scan.complete
        if group and (scan.complete or self._has_frame_and_label(group)):
            yield self._sample(scan, stamp, group, frames)
            frames += 1
        elif group:
            self.dropped = 1  # the step being written when the recorder died
        self._finish(scan, frames)

    def _has_frame_and_label(self, group) -> bool:
        return self.topics.depth in group and self.topics.command in group

    def _sample(self, scan: McapScan, stamp: int, group: dict, index: int) -> Sample:
        t = self.topics
        if not self._has_frame_and_label(group):
            missing = [topic for topic in (t.depth, t.command) if topic not in group]
            types = scan.topic_types()
            if absent := [topic for topic in missing if topic not in types]:
                raise DatasetError(f"{self.path}: no {absent[0]} topic (topics: {', '.join(sorted(types))})"
                                   + ("; a bag without labels must be imported first (torchrl-explore dataset "
                                      "import)" if absent[0] == t.command else ""))
            raise DatasetError(f"{self.path}: the step at {stamp} ns has {', '.join(group)} but no "
                               f"{', '.join(missing)} with the same stamp (not a teleop recording? import it "
                               f"with torchrl-explore dataset import)")
        label = int(scan.decode(*group[t.command]).data)
        if not 0 <= label < len(LABEL_NAMES):
            raise DatasetError(f"{self.path}: {t.command} value {label} at {stamp} ns is not a label (0, 1, 2)")
        depth = depth_from_image(scan.decode(*group[t.depth]), where=f"{self.path}: {t.depth}")
        pose = pose_from_odometry(scan.decode(*group[t.odom])) if t.odom in group else None
        self._take_metadata(scan)
        # Episode k's record is written when it ends, straight to the file, while its last frames
        # may still wait in the chunk being built; so a frame's own record may come before or
        # after it, but every earlier episode's record comes before it. Its episode is therefore
        # the number of records seen so far that end at or before it.
        return Sample(stamp, depth, label, pose, bisect_right(self._ends, index))

    def _take_metadata(self, scan: McapScan) -> None:
        """Parse the metadata records the scan passed since the last call."""
        for name, values in scan.metadata[self._metadata_taken:]:
            if name == EPISODE_METADATA_NAME:
                record = parse_metadata(values)
                self.episode_records.append(record)
                self._ends.append(record["first_frame"] + record["frames"])  # episodes come in order
            elif name == METADATA_NAME and not self.metadata:
                self.metadata = parse_metadata(values)
                version = self.metadata.get("format_version", FORMAT_VERSION)
                if isinstance(version, int) and version > FORMAT_VERSION:
                    raise DatasetError(f"{self.path}: dataset format version {version} is newer than this "
                                       f"package reads ({FORMAT_VERSION}); upgrade torchrl_explore")
        self._metadata_taken = len(scan.metadata)

    def _finish(self, scan: McapScan, frames: int) -> None:
        self._take_metadata(scan)
        self.topic_info = {topic: (kind, scan.counts[topic]) for topic, kind in scan.topic_types().items()}
        types = scan.topic_types()
        if frames == 0 and not scan.complete:
            raise DatasetError(f"{self.path}: no complete frame (the file is truncated before its first "
                               f"complete chunk)")
        for topic in (self.topics.depth, self.topics.command):
            if topic not in types:
                raise DatasetError(f"{self.path}: no {topic} topic (topics: {', '.join(sorted(types)) or 'none'})")
        if frames == 0:
            raise DatasetError(f"{self.path}: no frames")
        scan.warn_if_truncated(f"read {frames} frames by a linear scan, dropped {self.dropped} incomplete "
                               f"step(s) at the end")


@dataclass
class Recording:
    """A whole recording in memory (see :func:`read_recording`)."""

    path: Path
    frames: np.ndarray
    """(N, H, W) float32 metres, NaN = no reading."""
    labels: np.ndarray
    """(N,) int64: 0 left, 1 forward, 2 right."""
    poses: np.ndarray
    """(N, 3) float64 (x, y, yaw); NaN rows where the file has no odometry."""
    stamps: np.ndarray
    """(N,) int64 nanoseconds."""
    episodes: np.ndarray
    """(N,) int64 episode index within the file, from 0."""
    metadata: dict[str, Any] = field(default_factory=dict)
    episode_records: list[dict[str, Any]] = field(default_factory=list)
    topics: dict[str, tuple[str, int]] = field(default_factory=dict)
    """topic -> (message type, message count)."""
    complete: bool = True

    def label_counts(self) -> dict[str, int]:
        """Frames per label name."""
        counts = np.bincount(self.labels, minlength=len(LABEL_NAMES))
        return {name: int(n) for name, n in zip(LABEL_NAMES, counts)}


def read_recording(path: str | os.PathLike, topics: Topics = Topics()) -> Recording:
    """Read every labelled frame of a recording into arrays.

    Args:
        path: the ``.mcap`` file (a teleop recording or an imported bag).
        topics: topic names to read.

    Raises:
        DatasetError: see :class:`RecordingReader`. A truncated file warns instead and returns
            its prefix.
    """
    reader = RecordingReader(path, topics)
    samples = list(reader)
    nan_pose = (np.nan, np.nan, np.nan)
    return Recording(
        path=reader.path,
        frames=np.stack([s.depth for s in samples]),
        labels=np.array([s.label for s in samples], dtype=np.int64),
        poses=np.array([s.pose or nan_pose for s in samples], dtype=np.float64),
        stamps=np.array([s.stamp_ns for s in samples], dtype=np.int64),
        episodes=np.array([s.episode for s in samples], dtype=np.int64),
        metadata=reader.metadata,
        episode_records=reader.episode_records,
        topics=reader.topic_info,
        complete=reader.complete,
    )


__all__ = ["McapScan", "Recording", "RecordingReader", "Sample", "check_type", "parse_metadata", "read_recording"]
