"""Datasets: killed and damaged recordings, foreign ROS 2 bag import, the torch Dataset and info."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
from mcap_ros2.writer import Writer
from rosbags.typesys import Stores, get_typestore

from torchrl_explore.datasets import (
    DatasetError, ImportConfig, Recorder, TeleopDataset, Topics, TruncatedRecordingWarning, dataset_info,
    format_dataset_info, import_bag, read_recording,
)
from torchrl_explore.datasets.bag_import import reduce_depth
from torchrl_explore.datasets.bag_folder import bag_storage_files
from torchrl_explore.envs import CorridorEnv
from torchrl_explore.teleop import run_teleop

TYPESTORE = get_typestore(Stores.ROS2_HUMBLE)  # message definitions from another tool than ours
SECOND = 1_000_000_000


@pytest.fixture(scope="module")
def short_recording(tmp_path_factory):
    out = tmp_path_factory.mktemp("rec") / "short.mcap"
    run_teleop("circular_corridor", steps=60, out=out, seed=0, progress=False)
    return out


def env_frames(labels, world="circular_corridor", seed=0):
    env = CorridorEnv(world)
    try:
        obs, _ = env.reset(seed=seed)
        frames = []
        for label in labels:
            frames.append(obs["depth"])
            obs, *_ = env.step(int(label))
        return np.stack(frames)
    finally:
        env.close()


class ForeignBag:
    """A ROS 2 bag written straight with mcap_ros2 and rosbags' Humble message definitions."""

    def __init__(self, path):
        self.file = open(path, "wb")
        self.writer = Writer(self.file)
        self.schemas = {}

    def write(self, topic, msgtype, msg, t_ns):
        if msgtype not in self.schemas:
            self.schemas[msgtype] = self.writer.register_msgdef(msgtype, TYPESTORE.generate_msgdef(msgtype, 2)[0])
        self.writer.write_message(topic, self.schemas[msgtype], msg, log_time=t_ns)

    def image(self, t_ns, pixels: np.ndarray, encoding="16UC1", topic="/camera/depth/image_raw"):
        h, w = pixels.shape
        data = pixels.astype("<u2" if encoding == "16UC1" else "<f4").tobytes() if encoding != "rgb8" else \
            np.zeros((h, w, 3), np.uint8).tobytes()
        self.write(topic, "sensor_msgs/msg/Image", {
            "header": {"stamp": {"sec": t_ns // SECOND, "nanosec": t_ns % SECOND}, "frame_id": "camera"},
            "height": h, "width": w, "encoding": encoding, "is_bigendian": 0, "step": len(data) // h, "data": data,
        }, t_ns)

    def twist(self, t_ns, linear, angular):
        self.write("/cmd_vel", "geometry_msgs/msg/Twist", {"linear": {"x": linear, "y": 0.0, "z": 0.0},
                                                          "angular": {"x": 0.0, "y": 0.0, "z": angular}}, t_ns)

    def close(self):
        self.writer.finish()
        self.file.close()


def real_robot_frame(k: int) -> np.ndarray:
    """640 x 480 16UC1: a ramp in mm, with scattered invalid pixels and one fully invalid 4x4 block."""
    mm = (800 + 5 * k + np.arange(640)[None, :] + np.zeros((480, 1))).astype(np.uint16)
    mm[::7, ::3] = 0
    mm[0:4, 0:4] = 0
    return mm


# -- killed and damaged files --------------------------------------------------------------------

KILL_SCRIPT = """
import sys
from torchrl_explore.teleop import run_teleop
run_teleop("circular_corridor", steps=100000, out=sys.argv[1], seed=0, progress=False)
"""


def test_a_recorder_killed_mid_run_reads_back_as_its_prefix_with_a_warning(tmp_path):
    out = tmp_path / "killed.mcap"
    proc = subprocess.Popen([sys.executable, "-c", KILL_SCRIPT, str(out)], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 60
        while (not out.exists() or out.stat().st_size < 30_000) and time.monotonic() < deadline:
            assert proc.poll() is None, "the recorder exited early"
            time.sleep(0.05)
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.wait()
    assert proc.returncode == -signal.SIGKILL
    with pytest.warns(TruncatedRecordingWarning, match="no footer"):
        rec = read_recording(out)
    assert not rec.complete and 20 < len(rec.labels) < 100000
    # It is exactly the beginning of what the recorder saw: the same env replayed gives the same frames.
    assert np.abs(rec.frames - env_frames(rec.labels)).max() <= 0.0005 + 1e-6
    assert np.all(np.diff(rec.stamps) == SECOND // 2) and set(rec.episodes.tolist()) == {0}


def test_a_file_cut_in_half_reads_its_prefix_and_one_cut_before_any_frame_is_an_error(tmp_path, short_recording):
    data = short_recording.read_bytes()
    half, stub = tmp_path / "half.mcap", tmp_path / "stub.mcap"
    half.write_bytes(data[: len(data) // 2])
    stub.write_bytes(data[:200])
    with pytest.warns(TruncatedRecordingWarning):
        rec = read_recording(half)
    full = read_recording(short_recording)
    assert 0 < len(rec.labels) < len(full.labels)
    assert np.array_equal(rec.frames, full.frames[: len(rec.labels)])
    with pytest.raises(DatasetError, match=r"stub\.mcap: no complete frame .*truncated"):
        read_recording(stub)


def test_a_recording_cut_at_any_byte_reads_as_its_prefix_or_says_it_is_too_short(tmp_path):
    """Cuts of a small recording (every byte of its head and its last 400 bytes: the summary, footer and
    closing magic; every 7th byte between): a prefix of its frames, or, before the first complete chunk, an
    error that says so; never "corrupt" (a cut ending inside a fixed-size field included)."""
    whole, cut = tmp_path / "whole.mcap", tmp_path / "cut.mcap"
    with Recorder(whole, {"labeller": {"kind": "test"}}, chunk_size=1) as rec:  # a chunk per message
        for k in range(3):
            rec.write(k * SECOND // 2, np.full((120, 160), 1.0 + k, np.float32), label=k, linear=0.25,
                      angular=0.0, pose=(k, 0.0, 0.0))
        rec.end_episode("test", "recording_end")
    data, full = whole.read_bytes(), read_recording(whole)
    prefixes = set()
    for n in sorted({*range(100), *range(100, len(data) - 400, 7), *range(len(data) - 400, len(data))}):
        cut.write_bytes(data[:n])
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", TruncatedRecordingWarning)
                rec = read_recording(cut)
        except DatasetError as exc:
            assert re.search(r"cut\.mcap: (not an MCAP file \(too short for its header\)|no complete frame)",
                             str(exc)), f"cut at byte {n} of {len(data)}: {exc}"
            continue
        k = len(rec.labels)
        assert np.array_equal(rec.frames, full.frames[:k]) and rec.labels.tolist() == full.labels[:k].tolist(), n
        prefixes.add(k)
    assert prefixes == {1, 2, 3}  # the last byte's cut included: all 3 frames (only the closing magic is lost)


@pytest.mark.parametrize("content, message", [
    (b"", "not an MCAP file"),
    (b"this is not a bag\n" * 20, "not an MCAP file"),
    (bytes(np.random.default_rng(0).integers(0, 256, 5000, dtype=np.uint8)), "not an MCAP file"),
])
def test_garbage_is_one_clear_error_naming_the_file(tmp_path, content, message):
    path = tmp_path / "garbage.mcap"
    path.write_bytes(content)
    with pytest.raises(DatasetError, match=rf"garbage\.mcap: {message}"):
        read_recording(path)


def test_a_corrupt_chunk_is_an_error_not_a_silent_loss(tmp_path, short_recording):
    data = bytearray(short_recording.read_bytes())
    mid = len(data) // 2
    data[mid: mid + 64] = bytes(64)
    path = tmp_path / "corrupt.mcap"
    path.write_bytes(bytes(data))
    with pytest.raises(DatasetError, match=r"corrupt\.mcap: corrupt MCAP"):
        read_recording(path)


def test_a_missing_file_is_an_error(tmp_path):
    with pytest.raises(DatasetError, match="nothere.mcap: no such file"):
        read_recording(tmp_path / "nothere.mcap")


def test_wrong_depth_encoding_is_one_clear_error(tmp_path):
    path = tmp_path / "rgb.mcap"
    bag = ForeignBag(path)
    bag.image(SECOND, np.zeros((120, 160)), encoding="rgb8")
    bag.write("/teleop/command", "std_msgs/msg/UInt8", {"data": 1}, SECOND)
    bag.close()
    with pytest.raises(DatasetError, match=r"rgb\.mcap: /camera/depth/image_raw: depth encoding 'rgb8'"):
        read_recording(path)
    bag_path = tmp_path / "rgb_bag.mcap"
    bag = ForeignBag(bag_path)
    bag.twist(0, 0.2, 0.0)
    bag.image(SECOND // 10, np.zeros((480, 640)), encoding="rgb8")
    bag.close()
    with pytest.raises(DatasetError, match="depth encoding 'rgb8'"):
        import_bag(bag_path, tmp_path / "out.mcap", progress=False)


def test_missing_topics_are_one_clear_error_each(tmp_path):
    unlabelled = tmp_path / "unlabelled.mcap"
    bag = ForeignBag(unlabelled)
    bag.image(SECOND, np.full((120, 160), 1000))
    bag.twist(SECOND, 0.2, 0.0)
    bag.close()
    with pytest.raises(DatasetError, match=r"unlabelled\.mcap: no /teleop/command topic .*dataset import"):
        read_recording(unlabelled)
    no_depth = tmp_path / "nodepth.mcap"
    bag = ForeignBag(no_depth)
    bag.twist(SECOND, 0.2, 0.0)
    bag.close()
    with pytest.raises(DatasetError, match=r"nodepth\.mcap: no /camera/depth/image_raw topic \(topics: /cmd_vel\)"):
        import_bag(no_depth, tmp_path / "out.mcap", progress=False)
    with pytest.raises(DatasetError, match=r"nodepth\.mcap: no /camera/depth/image_raw topic"):
        read_recording(no_depth)
    no_commands = tmp_path / "nocmd.mcap"
    bag = ForeignBag(no_commands)
    bag.image(SECOND, np.full((480, 640), 1000))
    bag.close()
    with pytest.raises(DatasetError, match=r"nocmd\.mcap: no /teleop/command or /cmd_vel messages"):
        import_bag(no_commands, tmp_path / "out.mcap", progress=False)


def test_a_topic_with_the_wrong_type_is_an_error(tmp_path):
    path = tmp_path / "wrongtype.mcap"
    bag = ForeignBag(path)
    bag.write("/camera/depth/image_raw", "std_msgs/msg/UInt8", {"data": 3}, SECOND)
    bag.close()
    with pytest.raises(DatasetError, match="topic /camera/depth/image_raw has type 'std_msgs/msg/UInt8'"):
        read_recording(path)


# -- foreign bag import --------------------------------------------------------------------------

def robot_bag_events(encoding="16UC1"):
    """10 Hz 640x480 depth and 20 Hz /cmd_vel from t = 0.25 s, with a pause and a stop, in log-time order:
    ``(t_ns, "twist", (linear, angular))`` and ``(t_ns, "image", pixels)``.

    Frame k is at 0.1 k s. Commands: left (0.25-1.0 s), forward inside the dead band (1.0-1.5 s),
    right (1.5-2.0 s), silence (2.0-3.0 s), stopped (3.0-3.5 s), forward (3.5-4.0 s).
    """
    plan = [(0.25, 1.0, 0.2, 0.5), (1.0, 1.5, 0.2, 0.05), (1.5, 2.0, 0.2, -0.5), (3.0, 3.5, 0.0, 0.0),
            (3.5, 4.0, 0.2, 0.0)]
    events = []
    for start, end, linear, angular in plan:
        for t in np.arange(start, end - 1e-9, 0.05):
            events.append((round(t * SECOND), "twist", (linear, angular)))
    for k in range(40):
        mm = real_robot_frame(k)
        pixels = mm if encoding == "16UC1" else np.where(mm == 0, np.nan, mm / 1000.0)
        events.append((k * SECOND // 10, "image", pixels))
    return sorted(events, key=lambda e: (e[0], e[1] == "image"))  # a command before a frame


def write_robot_bag(path, encoding="16UC1"):
    """The events of :func:`robot_bag_events` in one ``.mcap`` file."""
    bag = ForeignBag(path)
    for t, kind, value in robot_bag_events(encoding):
        if kind == "twist":
            bag.twist(t, *value)
        else:
            bag.image(t, value, encoding)
    bag.close()


def write_rosbag2_folder(folder, events, storage_files=1):
    """``events`` as ``ros2 bag record`` leaves them: a folder of ``metadata.yaml`` and MCAP storage files
    named ``<folder>_<i>.mcap``, written by rosbags' rosbag2 writer and split in log time into
    ``storage_files`` files (rosbags writes one file per bag: each part is its own bag, then the files
    are moved into the first folder and listed in its metadata.yaml in order, as rosbag2 does on a split)."""
    from rosbags.rosbag2 import StoragePlugin
    from rosbags.rosbag2 import Writer as Rosbag2Writer
    from ruamel.yaml import YAML

    image_t, twist_t = TYPESTORE.types["sensor_msgs/msg/Image"], TYPESTORE.types["geometry_msgs/msg/Twist"]
    vector, header = TYPESTORE.types["geometry_msgs/msg/Vector3"], TYPESTORE.types["std_msgs/msg/Header"]
    stamp_t = TYPESTORE.types["builtin_interfaces/msg/Time"]
    parts = np.array_split(np.arange(len(events)), storage_files)
    yaml, names, entries = YAML(typ="safe"), [], []
    for i, part in enumerate(parts):
        bag = folder if i == 0 else folder.with_name(f"{folder.name}.part{i}")
        with Rosbag2Writer(bag, version=8, storage_plugin=StoragePlugin.MCAP) as writer:
            image_c = writer.add_connection("/camera/depth/image_raw", "sensor_msgs/msg/Image", typestore=TYPESTORE)
            twist_c = writer.add_connection("/cmd_vel", "geometry_msgs/msg/Twist", typestore=TYPESTORE)
            for k in part:
                t, kind, value = events[k]
                if kind == "twist":
                    msg, conn = twist_t(linear=vector(x=value[0], y=0.0, z=0.0),
                                        angular=vector(x=0.0, y=0.0, z=value[1])), twist_c
                else:
                    data = np.frombuffer(value.astype("<u2").tobytes(), np.uint8)
                    msg = image_t(header=header(stamp=stamp_t(sec=t // SECOND, nanosec=t % SECOND), frame_id="camera"),
                                  height=value.shape[0], width=value.shape[1], encoding="16UC1", is_bigendian=0,
                                  step=2 * value.shape[1], data=data)
                    conn = image_c
                writer.write(conn, t, TYPESTORE.serialize_cdr(msg, conn.msgtype))
        (storage,) = bag.glob("*.mcap")
        names.append(f"{folder.name}_{i}.mcap")
        storage.rename(folder / names[-1])
        entries.append(dict(yaml.load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
                            ["files"][0], path=names[-1]))
        if i:
            for leftover in bag.iterdir():
                leftover.unlink()
            bag.rmdir()
    meta = yaml.load((folder / "metadata.yaml").read_text())
    info = meta["rosbag2_bagfile_information"]
    info["relative_file_paths"], info["files"] = names, entries
    with open(folder / "metadata.yaml", "w") as f:
        yaml.dump(meta, f)
    return [folder / name for name in names]


def expected_labels():
    """What frame k = 0..39 should get (None = dropped): nearest earlier twist within 0.5 s."""
    labels = []
    for k in range(40):
        t = k / 10
        if t < 0.25:
            labels.append(None)      # no command yet
        elif t < 1.0:
            labels.append(0)
        elif t < 1.5:
            labels.append(1)         # |0.05| is inside the 0.1 rad/s dead band
        elif t < 2.0:
            labels.append(2)
        elif t <= 2.45 + 1e-9:
            labels.append(2)         # the last right command (1.95 s) is still fresh
        elif t < 3.0:
            labels.append(None)      # stale: older than 0.5 s
        elif t < 3.5:
            labels.append(None)      # stopped
        else:
            labels.append(1)
    return labels


@pytest.mark.parametrize("encoding", ["16UC1", "32FC1"])
def test_a_robot_bag_with_only_depth_and_cmd_vel_imports_with_derived_labels(tmp_path, encoding):
    bag, out = tmp_path / "robot.mcap", tmp_path / "imported.mcap"
    write_robot_bag(bag, encoding)
    summary = import_bag(bag, out, progress=False)
    expected = expected_labels()
    kept = [k for k, label in enumerate(expected) if label is not None]
    assert summary["label_source"] == "/cmd_vel" and summary["frames_in"] == 40
    assert summary["dropped"] == {"no_fresh_command": sum(1 for k, x in enumerate(expected) if x is None and
                                                          not 3.0 <= k / 10 < 3.5),
                                  "stopped": 5}
    rec = read_recording(out)
    assert rec.labels.tolist() == [expected[k] for k in kept]
    assert rec.stamps.tolist() == [k * SECOND // 10 for k in kept]
    assert rec.frames.shape == (len(kept), 120, 160)
    # Block means of the valid readings; the fully invalid corner block stays invalid.
    first = kept[0]
    mm = real_robot_frame(first).astype(float)
    block = mm[4:8, 8:12]
    assert rec.frames[0, 1, 2] == pytest.approx(block[block > 0].mean() / 1000, abs=0.0005)
    assert np.isnan(rec.frames[0, 0, 0]) and np.isnan(rec.frames).sum() == len(kept)
    meta = rec.metadata
    assert meta["import"]["dead_band"] == 0.1 and meta["import"]["max_age"] == 0.5
    assert meta["source"] == {"bag": str(bag), "width": 640, "height": 480, "encoding": encoding}
    assert "/cmd_vel" in rec.topics and "/odom" not in rec.topics


def test_import_prefers_teleop_command_and_honours_topic_options(tmp_path):
    bag, out = tmp_path / "labelled.mcap", tmp_path / "out.mcap"
    fb = ForeignBag(bag)
    for k in range(6):
        t = k * SECOND // 10
        fb.write("/joy_teleop/label", "std_msgs/msg/UInt8", {"data": k % 3}, t)
        fb.twist(t, 0.2, 0.9)  # would say "left": the labels win
        fb.image(t, real_robot_frame(k)[:240, :320], topic="/kinect/depth")
    fb.close()
    config = ImportConfig(topics=Topics(depth="/kinect/depth", command="/joy_teleop/label"), dead_band=0.2)
    summary = import_bag(bag, out, config, progress=False)
    assert summary["label_source"] == "/joy_teleop/label" and summary["dropped"] == {}
    rec = read_recording(out)
    assert rec.labels.tolist() == [0, 1, 2, 0, 1, 2] and rec.frames.shape == (6, 120, 160)
    assert rec.metadata["import"]["topics"]["depth"] == "/kinect/depth"


def test_a_ros2_bag_folder_imports_all_its_storage_files_in_the_order_of_its_metadata(tmp_path):
    single, folder = tmp_path / "robot.mcap", tmp_path / "robot_bag"
    write_robot_bag(single)
    # 12 files: robot_bag_10.mcap sorts before robot_bag_2.mcap by name, so only metadata.yaml's order is right.
    files = write_rosbag2_folder(folder, robot_bag_events(), storage_files=12)
    assert bag_storage_files(folder) == files and bag_storage_files(single) == [single]
    expected = import_bag(single, tmp_path / "from_file.mcap", progress=False)
    summary = import_bag(folder, tmp_path / "from_folder.mcap", progress=False)
    assert summary["frames_in"] == 40 and summary["dropped"] == expected["dropped"]
    a, b = read_recording(tmp_path / "from_file.mcap"), read_recording(tmp_path / "from_folder.mcap")
    assert b.labels.tolist() == a.labels.tolist() and b.stamps.tolist() == a.stamps.tolist()
    assert np.array_equal(a.frames, b.frames, equal_nan=True)
    assert b.metadata["source"]["bag"] == str(folder)


def test_a_bag_folder_that_cannot_be_read_is_one_error_naming_it(tmp_path):
    folder = tmp_path / "robot_bag"
    files = write_rosbag2_folder(folder, robot_bag_events()[:30], storage_files=2)
    meta = folder / "metadata.yaml"
    text = meta.read_text()
    files[1].unlink()
    with pytest.raises(DatasetError, match=r"robot_bag/metadata\.yaml: storage file robot_bag_1\.mcap .*missing"):
        import_bag(folder, tmp_path / "out.mcap", progress=False)
    meta.write_text(text.replace("storage_identifier: mcap", "storage_identifier: sqlite3"))
    with pytest.raises(DatasetError, match=r"metadata\.yaml: storage_identifier 'sqlite3'.*only MCAP"):
        import_bag(folder, tmp_path / "out.mcap", progress=False)
    meta.write_text(text.replace("compression_mode: ''", "compression_mode: file")
                    .replace("compression_format: ''", "compression_format: zstd"))
    with pytest.raises(DatasetError, match=r"metadata\.yaml: compression_mode 'file'.*ros2 bag convert"):
        import_bag(folder, tmp_path / "out.mcap", progress=False)
    meta.write_text("rosbag2_bagfile_information: [")
    with pytest.raises(DatasetError, match=r"metadata\.yaml: not YAML"):
        import_bag(folder, tmp_path / "out.mcap", progress=False)
    meta.unlink()
    with pytest.raises(DatasetError, match=r"robot_bag: a folder without metadata\.yaml .*ros2 bag reindex"):
        import_bag(folder, tmp_path / "out.mcap", progress=False)
    assert not (tmp_path / "out.mcap").exists()


def test_a_failed_import_leaves_no_output(tmp_path):
    small, stale, out = tmp_path / "small.mcap", tmp_path / "stale.mcap", tmp_path / "out.mcap"
    bag = ForeignBag(small)
    bag.twist(0, 0.2, 0.0)
    bag.image(SECOND // 10, np.full((60, 80), 1000))
    bag.close()
    with pytest.raises(DatasetError, match=r"small\.mcap: /camera/depth/image_raw: cannot enlarge a 80x60"):
        import_bag(small, out, progress=False)
    bag = ForeignBag(stale)
    bag.twist(0, 0.2, 0.0)
    bag.image(2 * SECOND, np.full((480, 640), 1000))
    bag.close()
    with pytest.raises(DatasetError, match=r"stale\.mcap: none of its 1 frames has a fresh command"):
        import_bag(stale, out, progress=False)
    assert sorted(tmp_path.iterdir()) == sorted([small, stale])


def test_reduce_depth_averages_valid_readings_for_any_shrink():
    depth = np.arange(30, dtype=np.float32).reshape(5, 6)
    depth[0, 0] = np.nan
    small = reduce_depth(depth, 2, 3)
    assert small.shape == (2, 3)
    assert small[0, 0] == pytest.approx(np.nanmean(depth[0:2, 0:2]))
    assert small[1, 2] == pytest.approx(depth[2:5, 4:6].mean())
    with pytest.raises(ValueError, match="cannot enlarge"):
        reduce_depth(depth, 10, 6)


# -- torch Dataset and info ----------------------------------------------------------------------

def test_teleop_dataset_over_two_files_has_globally_unique_episodes(tmp_path, short_recording):
    other = tmp_path / "two_worlds.mcap"
    run_teleop(["straight_corridor", "complex_world"], steps=80, out=other, seed=2, progress=False)
    ds = TeleopDataset([short_recording, other])
    first, second = read_recording(short_recording), read_recording(other)
    assert len(ds) == 60 + 80 and ds.frames.shape == (140, 120, 160) and ds.frames.dtype.is_floating_point
    assert ds.labels.tolist() == first.labels.tolist() + second.labels.tolist()
    # straight_corridor's 40 steps end at its end wall at least once: several episodes in the second file.
    assert second.episodes.max() >= 2
    assert set(ds.episodes[:60].tolist()).isdisjoint(ds.episodes[60:].tolist())
    assert ds.episodes.tolist() == sorted(ds.episodes.tolist())
    assert sum(ds.label_counts().values()) == 140
    frame, label = ds[5]
    assert frame.shape == (120, 160) and int(label) == int(first.labels[5])
    worlds = [r["world"] for r in second.episode_records]
    assert worlds[0] == "straight_corridor" and worlds[-1] == "complex_world"


def test_teleop_dataset_fills_invalid_pixels(tmp_path):
    bag, out = tmp_path / "robot.mcap", tmp_path / "imported.mcap"
    write_robot_bag(bag)
    import_bag(bag, out, progress=False)
    ds = TeleopDataset(out, invalid_depth=4.5)
    assert not ds.frames.isnan().any() and float(ds.frames[0, 0, 0]) == 4.5


def test_dataset_info_counts_frames_labels_topics_and_episodes(short_recording):
    info = dataset_info([short_recording])
    f = info["files"][0]
    rec = read_recording(short_recording)
    assert f["frames"] == 60 and f["labels"] == rec.label_counts() and f["complete"]
    assert f["duration_s"] == pytest.approx(59 * 0.5)
    assert f["topics"]["/camera/depth/image_raw"] == {"type": "sensor_msgs/msg/Image", "count": 60}
    assert f["episodes"] == 1 and f["worlds"] == ["circular_corridor"] and f["labeller"] == "expert"
    text = format_dataset_info(info)
    assert "60 frames" in text and "/teleop/command" in text
    json.dumps(info)  # JSON-able as it is


def test_reading_a_complete_recording_gives_no_warning(short_recording):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert read_recording(short_recording).complete
    assert os.path.getsize(short_recording) < 60 * 5000  # zstd: a few kB per frame at most


def test_the_shipped_sample_dataset_reads_with_all_three_labels():
    sample = Path(__file__).resolve().parents[1] / "data" / "sample_expert.mcap"
    info = dataset_info(sample)["files"][0]
    # a careful expert in anticlockwise rings: mostly forward, left at corners, a few right corrections
    assert info["complete"] and info["frames"] >= 2000 and min(info["labels"].values()) > 0.02 * info["frames"]
    assert set(info["ends"]) <= {"time_limit", "recording_end"}  # the expert never crashed
    assert info["bytes"] < 5_000_000
