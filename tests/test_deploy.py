"""Deploy without DDS: DepthPolicy on REP 118 frames, the stop rules, and drive-bag on bags written by rosbags."""

from __future__ import annotations

import json
import math
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Rosbag2Writer
from rosbags.typesys import Stores, get_typestore

from torchrl_explore.cli import main
from torchrl_explore.control.evaluation import GreedyPolicy
from torchrl_explore.control.run_folder import RunFolderError, load_policy
from torchrl_explore.control.shipped import SHIPPED_POLICIES
from torchrl_explore.datasets import DatasetError
from torchrl_explore.datasets.bag_import import reduce_depth
from torchrl_explore.datasets.messages import depth_to_mm
from torchrl_explore.deploy import STOP, DeployError, DepthPolicy, DriveConfig, SafetyConfig
from torchrl_explore.deploy.policy import image_of_array
from torchrl_explore.deploy.safety import NEAR_OBSTACLE, NO_READING, frame_stop
from torchrl_explore.envs import CorridorEnv

POLICY = SHIPPED_POLICIES / "circular_corridor.pt"
TYPESTORE = get_typestore(Stores.ROS2_HUMBLE)
DEPTH, CMD_VEL = "/camera/depth/image_raw", "/cmd_vel"
SECOND = 1_000_000_000


@pytest.fixture(scope="module")
def policy():
    return DepthPolicy(POLICY)


def route_frames(n: int, seed: int = 0, world: str = "circular_corridor") -> np.ndarray:
    """``n`` simulator frames (120 x 160 metres) from random points of the route, headings +-0.5 rad off it."""
    env = CorridorEnv(world)
    rng = np.random.default_rng(seed)
    try:
        frames = []
        for _ in range(n):
            x, y, yaw = env.route.point_at(float(rng.uniform(0, env.route.length)))
            obs, _ = env.reset(options={"pose": (x, y, yaw + float(rng.uniform(-0.5, 0.5)))})
            frames.append(obs["depth"])
        return np.stack(frames)
    finally:
        env.close()


@pytest.fixture(scope="module")
def frames():
    return route_frames(12)


def enlarge(depth: np.ndarray, k: int) -> np.ndarray:
    """Each pixel as a k x k block: a camera of k times the resolution seeing the same scene."""
    return np.repeat(np.repeat(depth, k, axis=0), k, axis=1)


# -- DepthPolicy ---------------------------------------------------------------------------------

def test_depth_policy_gives_the_evaluated_policy_s_command_at_every_supported_size_and_encoding(policy, frames):
    greedy = GreedyPolicy(*load_policy(POLICY)[:2])
    commands = []
    for depth in frames:
        mm = depth_to_mm(depth)  # what a Kinect sends: 1 mm steps
        metres = mm.astype(np.float32) / 1000
        expected = greedy(metres)
        command, q, twist = policy(mm)
        assert command == expected == int(np.argmax(q)) and q.shape == (3,) and q.dtype == np.float32
        assert twist == (0.25, {0: 0.6, 1: 0.0, 2: -0.6}[command])
        for k in (2, 4):  # 320 x 240 and 640 x 480, 16UC1 and 32FC1
            for image in (enlarge(mm, k), enlarge(metres, k)):
                other = policy(image)
                assert other.command == command and np.allclose(other.q_values, q, atol=1e-5)
        commands.append(command)
    assert len(set(commands)) >= 2, commands  # the frames are not all alike


def test_no_reading_is_0_in_16uc1_and_nan_in_32fc1_and_both_give_the_same_command(policy, frames):
    mm = enlarge(depth_to_mm(frames[0]), 4)
    mm[::5, ::3] = 0
    mm[:40, :40] = 0  # whole blocks without a reading
    metres = np.where(mm == 0, np.nan, mm / 1000).astype(np.float32)
    a, b = policy(mm), policy(metres)
    assert a.command == b.command and np.allclose(a.q_values, b.q_values, atol=1e-6)
    assert np.isnan(policy.frame(mm)[:10, :10]).all() and np.isnan(policy.frame(metres)[:10, :10]).all()
    metres[0, 0], metres[0, 1] = np.inf, -1.0  # also "no reading" in 32FC1
    assert np.allclose(policy(metres).q_values, b.q_values, atol=1e-6)


def test_a_wider_camera_is_cropped_to_57_degrees_and_a_narrower_one_refused(frames):
    # At this FOV the central half of the width spans 57 degrees: its centre 320 x 240 of a
    # 640 x 480 frame is the trained view (drawn 2x), the rest is beyond it (noise here).
    fov = math.degrees(2 * math.atan(2 * math.tan(math.radians(57 / 2))))
    wide = DepthPolicy(POLICY, DriveConfig(horizontal_fov_deg=fov))
    assert wide.config.crop_fraction == pytest.approx(0.5)
    mm = np.random.default_rng(0).integers(300, 5000, (480, 640)).astype(np.uint16)
    mm[120:360, 160:480] = enlarge(depth_to_mm(frames[1]), 2)
    expected = DepthPolicy(POLICY)(depth_to_mm(frames[1]))
    got = wide(mm)
    assert got.command == expected.command and np.allclose(got.q_values, expected.q_values, atol=1e-5)
    assert DepthPolicy(POLICY, DriveConfig(horizontal_fov_deg=57.4)).config.crop_fraction == 1.0
    with pytest.raises(DeployError, match="50 degree horizontal field of view sees less than the 57 degrees"):
        DriveConfig(horizontal_fov_deg=50)


def test_the_twist_speeds_are_configurable(frames):
    policy = DepthPolicy(POLICY, DriveConfig(linear_speed=0.1, angular_speed=0.3))
    for depth in frames:
        command, _, twist = policy(depth_to_mm(depth))
        assert twist == (0.1, {0: 0.3, 1: 0.0, 2: -0.3}[command])


def test_bad_frames_and_files_are_one_clear_error(policy, tmp_path):
    with pytest.raises(DeployError, match=r"cam: 848x480 frames are not supported \(expected 640x480, 320x240"):
        policy(np.zeros((480, 848), np.uint16), where="cam")
    rgb = image_of_array(np.zeros((480, 640), np.uint16))._replace(encoding="rgb8")
    with pytest.raises(DatasetError, match=r"depth encoding 'rgb8' is not a depth image \(expected one of 16UC1"):
        policy(rgb)
    with pytest.raises(DeployError, match="uint16 millimetres .* or float32 metres"):
        policy(np.zeros((480, 640), np.float64))
    not_policy = tmp_path / "weights.pt"
    not_policy.write_bytes(b"not a checkpoint")
    with pytest.raises(RunFolderError, match="weights.pt is not a readable policy file"):
        DepthPolicy(not_policy)


def test_reduce_depth_whole_blocks_equal_block_means_and_the_general_split():
    rng = np.random.default_rng(1)
    depth = rng.uniform(0.4, 5, (480, 640)).astype(np.float32)
    depth[rng.random(depth.shape) < 0.3] = np.nan
    depth[:4, :4] = np.nan
    blocks = depth.reshape(120, 4, 160, 4).transpose(0, 2, 1, 3).reshape(120, 160, 16)
    with np.errstate(invalid="ignore"), pytest.warns(RuntimeWarning, match="Mean of empty slice"):
        expected = np.nanmean(blocks, axis=2)
    fast = reduce_depth(depth, 120, 160)
    assert np.isnan(fast[0, 0]) and np.allclose(fast, expected, equal_nan=True, atol=1e-5)
    # A frame one pixel wider is split unevenly (reduceat); on its first 640 columns it agrees.
    wider = np.concatenate([depth, depth[:, :1]], axis=1)
    assert np.allclose(reduce_depth(wider, 120, 160)[:, :-1], fast[:, :-1], equal_nan=True, atol=1e-5)


def test_frame_stop_rules():
    config = SafetyConfig()
    frame = np.full((120, 160), 2.0, np.float32)
    assert frame_stop(frame, config) is None
    frame[60, 80] = 0.59
    assert frame_stop(frame, config) == NEAR_OBSTACLE
    frame[60, 80] = np.nan  # a hole is not an obstacle
    assert frame_stop(frame, config) is None
    assert frame_stop(np.full((120, 160), np.nan, np.float32), config) == NO_READING


# -- drive-bag -----------------------------------------------------------------------------------

def write_rosbags_bag(folder: Path, images, twists=(), encoding="16UC1", depth_topic=DEPTH):
    """A ``ros2 bag record``-style folder written by rosbags: ``images`` as (log time, pixels) in
    ``encoding`` and ``twists`` as (log time, linear, angular) on /cmd_vel."""
    image_t, twist_t = TYPESTORE.types["sensor_msgs/msg/Image"], TYPESTORE.types["geometry_msgs/msg/Twist"]
    vector, header = TYPESTORE.types["geometry_msgs/msg/Vector3"], TYPESTORE.types["std_msgs/msg/Header"]
    stamp_t = TYPESTORE.types["builtin_interfaces/msg/Time"]
    with Rosbag2Writer(folder, version=8, storage_plugin=StoragePlugin.MCAP) as writer:
        image_c = writer.add_connection(depth_topic, "sensor_msgs/msg/Image", typestore=TYPESTORE)
        twist_c = writer.add_connection(CMD_VEL, "geometry_msgs/msg/Twist", typestore=TYPESTORE)
        events = [(t, 0, pixels) for t, pixels in images] + [(t, 1, (v, w)) for t, v, w in twists]
        for t, kind, value in sorted(events, key=lambda e: (e[0], -e[1])):  # a command before its frame
            if kind == 1:
                msg = twist_t(linear=vector(x=value[0], y=0.0, z=0.0), angular=vector(x=0.0, y=0.0, z=value[1]))
                writer.write(twist_c, t, TYPESTORE.serialize_cdr(msg, twist_c.msgtype))
                continue
            data = value.astype({"16UC1": "<u2", "32FC1": "<f4"}.get(encoding, "u1")).tobytes()
            h, w = value.shape[:2]
            msg = image_t(header=header(stamp=stamp_t(sec=t // SECOND, nanosec=t % SECOND), frame_id="camera"),
                          height=h, width=w, encoding=encoding, is_bigendian=0, step=len(data) // h,
                          data=np.frombuffer(data, np.uint8))
            writer.write(image_c, t, TYPESTORE.serialize_cdr(msg, image_c.msgtype))
    return folder


def read_back(path: Path) -> dict:
    """topic -> [(log time, message)] of a bag, read by rosbags."""
    out = {}
    with AnyReader([path], default_typestore=TYPESTORE) as reader:
        for conn, t, raw in reader.messages():
            out.setdefault(conn.topic, []).append((t, reader.deserialize(raw, conn.msgtype)))
        out["types"] = {c.topic: c.msgtype for c in reader.connections}
    return out


def test_drive_bag_on_a_rosbags_folder_writes_one_command_per_frame_that_rosbags_reads(tmp_path, frames, policy,
                                                                                      capsys):
    mm = [enlarge(depth_to_mm(d), 4) for d in frames]  # 640 x 480 16UC1
    stamps = [k * SECOND // 10 for k in range(len(mm))]
    expected = [policy(image) for image in mm]
    # The teleop turned where the policy turns except on frames 0 and 1 (recorded as the wrong way).
    sign = {0: 0.5, 1: 0.0, 2: -0.5}
    recorded = [sign[a.command] for a in expected]
    recorded[0], recorded[1] = -recorded[0] or 0.5, -recorded[1] or 0.5
    bag = write_rosbags_bag(tmp_path / "robot_bag", zip(stamps, mm), [(t, 0.2, w) for t, w in zip(stamps, recorded)])
    out = tmp_path / "driven.mcap"
    assert main(["drive-bag", str(bag), "--policy", str(POLICY), "--out", str(out), "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert f"agrees with the recorded /cmd_vel on {100 * 10 / 12:.1f}% of 12 frames" in printed
    back = read_back(out)
    assert back["types"] == {DEPTH: "sensor_msgs/msg/Image", CMD_VEL: "geometry_msgs/msg/Twist",
                             "/policy/q_values": "std_msgs/msg/Float32MultiArray"}
    assert [t for t, _ in back[CMD_VEL]] == [t for t, _ in back[DEPTH]] == stamps
    for (_, twist), (_, q), action in zip(back[CMD_VEL], back["/policy/q_values"], expected):
        assert (twist.linear.x, twist.angular.z) == action.twist
        assert np.allclose(q.data, action.q_values) and q.layout.dim[0].label == "command"
    assert np.array_equal(back[DEPTH][3][1].data.view("<u2").reshape(480, 640), mm[3])  # the depth as recorded


def test_drive_bag_stamped_on_one_32fc1_mcap_file_with_nan_and_a_near_wall(tmp_path, frames, policy):
    metres = [enlarge(np.where(d > 3.0, np.nan, d), 2).astype(np.float32) for d in frames[:4]]  # NaN: no reading
    metres.append(np.full((240, 320), 0.45, np.float32))  # a wall at 0.45 m: a stop
    stamps = [SECOND + k * SECOND // 15 for k in range(len(metres))]
    bag = write_rosbags_bag(tmp_path / "nan_bag", zip(stamps, metres), encoding="32FC1")
    mcap_file = next(bag.glob("*.mcap"))
    out = tmp_path / "driven.mcap"
    assert main(["drive-bag", str(mcap_file), "--policy", str(POLICY), "--out", str(out), "--stamped",
                 "--no-progress"]) == 0
    back = read_back(out)
    assert back["types"][CMD_VEL] == "geometry_msgs/msg/TwistStamped"
    commands = back[CMD_VEL]
    assert len(commands) == len(metres) == len(back["/policy/q_values"])
    for (t, msg), stamp, image in zip(commands, stamps, metres):
        assert t == stamp and msg.header.stamp.sec * SECOND + msg.header.stamp.nanosec == stamp
        assert msg.header.frame_id == "base_link"
    for (_, msg), image in zip(commands[:4], metres[:4]):
        assert (msg.twist.linear.x, msg.twist.angular.z) == policy(image).twist
    last = commands[-1][1].twist
    assert (last.linear.x, last.angular.z) == STOP


def test_drive_bag_bad_input_is_one_line_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "out.mcap"
    frame = np.full((480, 640), 1500, np.uint16)
    cases = {
        "no depth": (write_rosbags_bag(tmp_path / "no_depth", [(0, frame)], [(0, 0.2, 0.0)], depth_topic="/other"),
                     [str(POLICY)], r"no /camera/depth/image_raw frames to drive with \(topics: /cmd_vel, /other"),
        "rgb8": (write_rosbags_bag(tmp_path / "rgb", [(0, np.zeros((480, 640, 3), np.uint8))], encoding="rgb8"),
                 [str(POLICY)], r"/camera/depth/image_raw: depth encoding 'rgb8' is not a depth image"),
        "not a policy": (write_rosbags_bag(tmp_path / "fine", [(0, frame)]), [str(tmp_path / "fine" / "metadata.yaml")],
                         r"metadata.yaml is not a readable policy file"),
    }
    for name, (bag, policy_args, message) in cases.items():
        assert main(["drive-bag", str(bag), "--policy", *policy_args, "--out", str(out), "--no-progress"]) == 2, name
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("torchrl-explore: error: "), (name, err)
        assert re.search(message, err[0]), (name, err[0])
        assert not out.exists(), name


# -- benchmark -----------------------------------------------------------------------------------

def run_bench_deploy(*args: str) -> dict:
    done = subprocess.run([sys.executable, str(Path(__file__).resolve().parents[1] / "benchmarks" / "bench_deploy.py"),
                           "--frames", "3", "--rounds", "1", *args], capture_output=True, text=True, timeout=300,
                          env=os.environ | {"OMP_NUM_THREADS": "1"})
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    assert set(report["depth_policy_ms"]) >= {"640x480_16UC1", "640x480_32FC1", "640x480_16UC1_act"}
    assert report["depth_policy_ms"]["640x480_16UC1"]["n"] == 3 and report["depth_policy_ms"]["640x480_16UC1"]["median"] > 0
    return report


def test_bench_deploy_smoke_depth_policy():
    assert "node" not in run_bench_deploy("--node-frames", "0")



def test_a_policy_that_reads_its_last_command_starts_from_rest_after_each_stop(tmp_path, frames):
    """The robot does not move on a stop, so the command after it follows none (drive-bag; the
    node's stops call the same ``rest``)."""
    from conftest import last_action_policy

    policy_file = last_action_policy(tmp_path)  # from rest left, after left forward, after forward right
    metres = [frames[0], np.full((120, 160), 0.45, np.float32), frames[1], frames[2]]  # a stop second
    bag = write_rosbags_bag(tmp_path / "bag", [(SECOND + k * SECOND // 15, m.astype(np.float32)) for k, m in
                                               enumerate(metres)], encoding="32FC1")
    out = tmp_path / "driven.mcap"
    assert main(["drive-bag", str(bag), "--policy", str(policy_file), "--out", str(out), "--no-progress"]) == 0
    turns = [msg.angular.z for _, msg in read_back(out)[CMD_VEL]]
    # left; the stop (its command was forward); left again from rest, not right after forward; forward.
    assert turns == [0.6, 0.0, 0.6, 0.0]
    policy = DepthPolicy(policy_file)
    assert [policy.act(m).command for m in metres] == [0, 1, 2, 0]  # without the stop's rest
    policy.rest()
    assert policy.act(metres[0]).command == 0
