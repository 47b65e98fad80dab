"""Teleop: the expert's recording (checked with the independent rosbags reader) and headless keyboard teleop."""

from __future__ import annotations

import io
import os
import pty
import termios
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from torchrl_explore.datasets import read_recording
from torchrl_explore.envs import CorridorEnv
from torchrl_explore.teleop import Expert, ExpertConfig, run_teleop
from torchrl_explore.teleop.keyboard import HELP, depth_profile
from torchrl_explore.worlds import load_world

DEPTH, CMD_VEL, COMMAND, ODOM = "/camera/depth/image_raw", "/cmd_vel", "/teleop/command", "/odom"
STEPS = 500


@pytest.fixture(scope="module")
def expert_recording(tmp_path_factory):
    out = tmp_path_factory.mktemp("teleop") / "circular.mcap"
    summary = run_teleop("circular_corridor", "expert", steps=STEPS, out=out, seed=0, progress=False)
    return out, summary


def replay(world: str, labels, seed: int = 0, n: int | None = None):
    """Drive a fresh env with the recorded commands; return the frames and poses it produced."""
    env = CorridorEnv(world)
    try:
        obs, info = env.reset(seed=seed)
        frames, poses = [], []
        for label in labels[:n]:
            frames.append(obs["depth"])
            poses.append(info["pose"])
            obs, _, terminated, truncated, info = env.step(int(label))
            assert not (terminated or truncated), "the replay diverged from the recording"
        return np.stack(frames), np.stack(poses)
    finally:
        env.close()


def test_expert_recording_in_circular_corridor_has_no_collision_and_all_three_commands(expert_recording):
    path, summary = expert_recording
    assert summary["crashes"] == 0 and summary["ends"] == {"recording_end": 1}
    rec = read_recording(path)
    assert len(rec.labels) == STEPS and rec.complete and set(rec.episodes.tolist()) == {0}
    shares = {name: n / STEPS for name, n in rec.label_counts().items()}
    # A loop with four corners, driven anticlockwise: mostly forward, left turns at every corner
    # (each ~90 degrees is at least 5 turn steps of 0.3 rad), right turns as occasional
    # corrections (the expert's dead band keeps it from zig-zagging).
    assert 0.3 < shares["forward"] < 0.9 and shares["left"] > 0.1 and rec.label_counts()["right"] >= 2, shares
    # Turns happen at corners: left commands are given near a corner of the route, forward ones
    # mostly along the straights.
    corners = np.asarray(load_world("circular_corridor").route)
    near = np.linalg.norm(rec.poses[:, None, :2] - corners[None], axis=-1).min(axis=1) < 1.0
    left, forward = near[rec.labels == 0].mean(), near[rec.labels == 1].mean()
    assert left > 0.8 and forward < 0.5, (left, forward)
    assert rec.metadata["labeller"]["kind"] == "expert"
    assert rec.metadata["worlds"]["circular_corridor"]["loop"] is True
    assert {"robot", "camera", "sim", "env", "package_version"} <= set(rec.metadata)


def test_recording_opens_with_rosbags_and_depth_equals_the_env_to_1mm(expert_recording):
    path, _ = expert_recording
    with AnyReader([Path(path)]) as bag:
        found = {c.topic: (c.msgtype, c.msgcount) for c in bag.connections}
        assert found == {DEPTH: ("sensor_msgs/msg/Image", STEPS), CMD_VEL: ("geometry_msgs/msg/Twist", STEPS),
                         COMMAND: ("std_msgs/msg/UInt8", STEPS), ODOM: ("nav_msgs/msg/Odometry", STEPS)}
        msgs = {topic: [] for topic in found}
        for connection, _, raw in bag.messages():
            msgs[connection.topic].append(bag.deserialize(raw, connection.msgtype))
    images, labels = msgs[DEPTH], np.array([m.data for m in msgs[COMMAND]])
    assert {(m.encoding, m.width, m.height, m.step, m.is_bigendian) for m in images} == {("16UC1", 160, 120, 320, 0)}
    frames, poses = replay("circular_corridor", labels, n=120)
    mm = np.stack([np.frombuffer(m.data.tobytes(), "<u2").reshape(120, 160) for m in images[:120]])
    assert np.abs(mm / 1000.0 - frames).max() <= 0.001
    # The twist is the command's (+angular.z = left) and the odometry is the env's pose.
    turn = np.sign([m.angular.z for m in msgs[CMD_VEL]])
    assert np.array_equal(turn, np.select([labels == 0, labels == 2], [1.0, -1.0], 0.0))
    xy = np.array([[m.pose.pose.position.x, m.pose.pose.position.y] for m in msgs[ODOM][:120]])
    assert np.allclose(xy, poses[:, :2], atol=1e-9)
    # Our own reader gives the same frames, in metres.
    rec = read_recording(path)
    assert np.abs(rec.frames[:120] - frames).max() <= 0.0005 + 1e-6
    assert np.allclose(rec.poses[:120], poses, atol=1e-9)


def test_expert_drives_complex_world_1000_steps_without_collision():
    env = CorridorEnv("complex_world", max_episode_steps=1000)
    expert = Expert(env.world)
    try:
        _, info = env.reset(seed=0)
        for _ in range(1000):
            _, _, terminated, truncated, info = env.step(expert.act(info["pose"]))
            assert not terminated, info["cause"]
        assert truncated and info["laps"] >= 1
    finally:
        env.close()


# Keys: w, a, d, arrows, an ignored key (x, s, down arrow) and q.
KEYS = b"wwa\x1b[Dxd\x1b[Cs\x1b[Bwq"
EXPECTED = [1, 1, 0, 0, 2, 2, 1]


def _keyboard_session(tmp_path, keys, status):
    out = tmp_path / "keys.mcap"
    summary = run_teleop("circular_corridor", "keyboard", steps=100, out=out, keys=keys, status=status)
    return summary, read_recording(out)


def test_keyboard_teleop_from_a_pipe(tmp_path):
    read_fd, write_fd = os.pipe()
    os.write(write_fd, KEYS)
    os.close(write_fd)
    status = io.StringIO()
    try:
        summary, rec = _keyboard_session(tmp_path, read_fd, status)
    finally:
        os.close(read_fd)
    assert rec.labels.tolist() == EXPECTED and summary["quit"] and summary["ends"] == {"quit": 1}
    assert rec.metadata["labeller"]["kind"] == "keyboard"
    text = status.getvalue()
    assert text.count("step ") == len(EXPECTED) + 1 and HELP in text and "last right" in text


def test_keyboard_teleop_on_a_pty_restores_the_terminal_and_stops_at_end_of_input(tmp_path):
    master, slave = pty.openpty()
    before = termios.tcgetattr(slave)

    def type_keys():
        # Type once the session has put the terminal in cbreak mode, as a person would (entering
        # it flushes earlier input).
        deadline = time.monotonic() + 30
        while termios.tcgetattr(slave)[3] & termios.ICANON and time.monotonic() < deadline:
            time.sleep(0.01)
        os.write(master, b"dwa\x04")  # Ctrl-D ends the session like q

    typist = threading.Thread(target=type_keys, daemon=True)
    typist.start()
    try:
        summary, rec = _keyboard_session(tmp_path, slave, None)
        assert termios.tcgetattr(slave) == before
    finally:
        typist.join(timeout=5)
        os.close(master)
        os.close(slave)
    assert rec.labels.tolist() == [2, 1, 0] and summary["quit"]


def test_depth_profile_shows_near_readings_dense():
    depth = np.full((120, 160), 4.5, np.float32)
    depth[:, :10] = 0.3
    line = depth_profile(depth, bands=16)
    assert len(line) == 16 and line[0] == "@" and set(line[1:]) == {" "}


def test_expert_label_noise_changes_about_its_share_of_commands(tmp_path):
    out = tmp_path / "noisy.mcap"
    summary = run_teleop("circular_corridor", steps=200, out=out, expert=ExpertConfig(label_noise=0.2), seed=1,
                         progress=False)
    rec = read_recording(out)
    clean = Expert(load_world("circular_corridor"))
    changed = np.mean([clean.act(pose) != label for pose, label in zip(rec.poses, rec.labels)])
    assert 0.1 < changed < 0.3 and summary["frames"] == 200
    assert set(rec.labels.tolist()) == {0, 1, 2}


def test_expert_records_random_worlds_with_each_episodes_map(tmp_path):
    from torchrl_explore.datasets.reader import read_recording
    from torchrl_explore.envs import EnvConfig
    from torchrl_explore.worlds import parse_world

    out = tmp_path / "random.mcap"
    summary = run_teleop("random", "expert", steps=90, out=out, seed=2, env=EnvConfig(max_episode_steps=30),
                         progress=False)
    assert summary["worlds"] == ["random"] and summary["crashes"] == 0 and summary["episodes"] == 3
    records = read_recording(out).episode_records
    maps = [parse_world(r["world_map"]) for r in records]
    assert len({m.description for m in maps}) == 3  # a new world each episode, kept for provenance


def test_drive_noise_executes_other_commands_but_labels_stay_the_experts(tmp_path):
    from torchrl_explore.worlds import load_world

    out = tmp_path / "dagger.mcap"
    run_teleop("circular_corridor", "expert", steps=80, out=out, seed=3, drive_noise=0.3, progress=False)
    rec = read_recording(out)
    expert = Expert(load_world("circular_corridor"))
    # every label is what the expert says for the pose it was recorded at ...
    assert [expert.act(tuple(p)) for p in rec.poses] == rec.labels.tolist()
    # ... yet the robot did not follow them all: the headings wander more than the expert's own
    clean = tmp_path / "clean.mcap"
    run_teleop("circular_corridor", "expert", steps=80, out=clean, seed=3, progress=False)
    assert not np.allclose(read_recording(clean).poses, rec.poses)
    with pytest.raises(ValueError, match="drive_noise"):
        run_teleop("circular_corridor", "expert", steps=5, out=tmp_path / "x.mcap", drive_noise=1.0)
