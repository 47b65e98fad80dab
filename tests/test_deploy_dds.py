"""The driving node over DDS, without ROS: loopback only, a random domain per test, every wait bounded.

The simulator plays the robot (``deploy.sim_robot``): it publishes depth frames and reads the node's
commands, the node runs as ``torchrl-explore drive`` in a subprocess (so that SIGTERM reaches it as
it would on a robot) or in a thread for the closed loop. The ROS 2 message mapping is checked
byte for byte against rosbags' CDR of the ROS 2 definitions.
"""

from __future__ import annotations

import contextlib
import os
import random
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

pytest.importorskip("cyclonedds", reason="the [ros2] extra (cyclonedds) is not installed")

from rosbags.typesys import Stores, get_typestore  # noqa: E402
from test_deploy import POLICY, route_frames, run_bench_deploy  # noqa: E402

from torchrl_explore.cli import main  # noqa: E402
from torchrl_explore.deploy import STOP, DepthPolicy  # noqa: E402
from torchrl_explore.deploy import dds  # noqa: E402
from torchrl_explore.deploy.node import DriveNode  # noqa: E402
from torchrl_explore.deploy.sim_robot import RobotLink, SimulatedRobot, depth_image  # noqa: E402
from torchrl_explore.worlds import Route  # noqa: E402

#: Generous bounds for a shared 2-core machine; each wait ends as soon as its event happens.
START_TIMEOUT, REPLY_TIMEOUT = 90.0, 5.0


@pytest.fixture(autouse=True)
def loopback(monkeypatch):
    """All DDS traffic on the loopback interface, for this process and the nodes it starts."""
    monkeypatch.setenv("CYCLONEDDS_URI", dds.LOOPBACK_CONFIG)


def domain_id() -> int:
    """A random domain, away from ROS's default 0, so that concurrent runs do not meet."""
    return random.SystemRandom().randint(100, 232)


def start_node(domain: int, *args: str) -> subprocess.Popen:
    env = os.environ | {"OMP_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}
    return subprocess.Popen([sys.executable, "-m", "torchrl_explore.cli", "drive", "--policy", str(POLICY),
                             "--domain-id", str(domain), *args], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def finish(proc: subprocess.Popen, timeout: float = 20.0) -> tuple[int, str]:
    try:
        _, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        _, err = proc.communicate()
        pytest.fail(f"the node did not exit in {timeout} s:\n{err}")
    return proc.returncode, err


def command_for(link: RobotLink, image, timeout: float = REPLY_TIMEOUT):
    """Publish a stamped frame (again, should the best-effort topic lose it) and return its command."""
    stamp = image.header.stamp.sec * 1_000_000_000 + image.header.stamp.nanosec
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        link.publish(image)
        for command, got in link.commands(timeout=0.5, count=1):
            if got == stamp:
                return command
    pytest.fail(f"no command for the frame stamped {stamp} within {timeout} s")


# -- the ROS 2 mapping ---------------------------------------------------------------------------

@pytest.mark.parametrize("store", [Stores.ROS2_HUMBLE, Stores.ROS2_JAZZY])
def test_dds_samples_are_the_cdr_bytes_of_the_ros2_messages(store):
    ts = get_typestore(store)
    T = ts.types
    stamp = T["builtin_interfaces/msg/Time"](sec=7, nanosec=123)
    header = T["std_msgs/msg/Header"](stamp=stamp, frame_id="camera_depth_optical_frame")
    mm = np.arange(12, dtype="<u2").reshape(3, 4)
    ros_image = T["sensor_msgs/msg/Image"](header=header, height=3, width=4, encoding="16UC1", is_bigendian=0,
                                           step=8, data=np.frombuffer(mm.tobytes(), np.uint8))
    ours = depth_image(mm.astype(np.float32) / 1000, 7_000_000_123)
    assert ours.serialize() == bytes(ts.serialize_cdr(ros_image, "sensor_msgs/msg/Image"))
    vector = T["geometry_msgs/msg/Vector3"]
    ros_twist = T["geometry_msgs/msg/Twist"](linear=vector(x=0.25, y=0.0, z=0.0), angular=vector(x=0.0, y=0.0, z=-0.6))
    assert dds.twist_sample(0.25, -0.6).serialize() == bytes(ts.serialize_cdr(ros_twist, "geometry_msgs/msg/Twist"))
    ros_stamped = T["geometry_msgs/msg/TwistStamped"](header=T["std_msgs/msg/Header"](stamp=stamp, frame_id="base_link"),
                                                      twist=ros_twist)
    assert (dds.twist_stamped_sample(0.25, -0.6, 7_000_000_123, "base_link").serialize()
            == bytes(ts.serialize_cdr(ros_stamped, "geometry_msgs/msg/TwistStamped")))
    back = dds.Image.deserialize(bytes(ts.serialize_cdr(ros_image, "sensor_msgs/msg/Image")))
    assert back == ours and isinstance(back.data, bytes) and dds.FAST_IMAGES
    assert not dds.uint8_sequence_as_bytes(dds.Image, "no_such_field")  # refused, and nothing changed:
    assert dds.Image.deserialize(ours.serialize()) == ours


def test_ros2_topic_and_type_names():
    assert dds.dds_topic("/cmd_vel") == dds.dds_topic("cmd_vel") == "rt/cmd_vel"
    assert dds.dds_topic("/camera/depth/image_raw") == "rt/camera/depth/image_raw"
    assert {t.__idl_typename__ for t in (dds.Image, dds.Twist, dds.TwistStamped, dds.Header, dds.Time)} == {
        "sensor_msgs::msg::dds_::Image_", "geometry_msgs::msg::dds_::Twist_",
        "geometry_msgs::msg::dds_::TwistStamped_", "std_msgs::msg::dds_::Header_", "builtin_interfaces::msg::dds_::Time_"}
    for bad in ("", "/", "cmd vel", "/2d", "~/cmd_vel", "/a//b", "a__b"):
        with pytest.raises(dds.DeployError, match="is not a ROS 2 topic name"):
            dds.dds_topic(bad)
    qos = {p.__scope__: p for p in dds.sensor_qos()}
    assert qos["Reliability"] == dds.Policy.Reliability.BestEffort
    assert isinstance({p.__scope__: p for p in dds.command_qos()}["Reliability"], dds.Policy.Reliability.Reliable)


# -- the node ------------------------------------------------------------------------------------

def test_the_node_commands_what_depth_policy_does_and_stops_on_a_near_wall_a_stale_stream_and_sigterm():
    domain = domain_id()
    proc = start_node(domain, "--stamped")
    try:
        link = RobotLink(domain, stamped=True)
        assert link.connected(START_TIMEOUT), "the node did not appear on the domain"
        policy = DepthPolicy(POLICY)
        frames = route_frames(8, seed=3)
        expected = [policy(depth_image(d, 1)).twist for d in frames]
        assert len(set(expected)) >= 2, expected
        for k, depth in enumerate(frames, start=1):
            assert command_for(link, depth_image(depth, k * 1000)) == expected[k - 1]
        wide = np.repeat(np.repeat(frames[0], 4, axis=0), 4, axis=1)  # 640 x 480 32FC1
        assert command_for(link, depth_image(wide, 50_000, encoding="32FC1")) == expected[0]
        assert command_for(link, depth_image(np.full((120, 160), 0.45, np.float32), 60_000)) == STOP
        assert command_for(link, depth_image(np.full((120, 160), np.nan, np.float32), 61_000)) == STOP
        assert command_for(link, depth_image(frames[0], 62_000)) == expected[0]  # driving again
        quiet = time.monotonic()
        stale = link.commands(timeout=REPLY_TIMEOUT)
        assert [c for c, _ in stale] == [STOP] and time.monotonic() - quiet >= 0.45
        assert command_for(link, depth_image(frames[0], 63_000)) == expected[0] != STOP
        proc.send_signal(signal.SIGTERM)
        rc, err = finish(proc)
        after = link.commands(timeout=1.0, count=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert rc == 0, err
    assert [c for c, _ in after] == [STOP], after  # one last message, a stop
    for line in ("stop (near_obstacle): nearest valid reading 0.45 m", "stop (no_reading)",
                 "stop (stale): no depth frame on /camera/depth/image_raw", "stop (signal): SIGTERM"):
        assert line in err, err


def test_a_frame_it_cannot_read_gives_a_stop_and_one_error_line():
    domain = domain_id()
    proc = start_node(domain)
    try:
        link = RobotLink(domain)
        assert link.connected(START_TIMEOUT)
        rgb = depth_image(np.ones((480, 640), np.float32), 1)
        rgb.encoding, rgb.step = "rgb8", 1280
        got, deadline = [], time.monotonic() + REPLY_TIMEOUT
        while proc.poll() is None and time.monotonic() < deadline:
            link.publish(rgb)
            got += link.commands(timeout=0.3, count=1)
        rc, err = finish(proc)
        got += link.commands(timeout=0.5, count=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert rc == 2 and got and all(c == STOP for c, _ in got), (rc, got, err)
    errors = [line for line in err.splitlines() if line.startswith("torchrl-explore: error:")]
    assert errors == ["torchrl-explore: error: /camera/depth/image_raw: depth encoding 'rgb8' is not a depth image "
                      "(expected one of 16UC1, 32FC1)"], err
    assert "Traceback" not in err and "stop (bad_frame)" in err


def test_a_file_that_is_not_a_policy_is_one_line_and_the_node_never_joins_the_domain(tmp_path, capsys):
    domain, bad = domain_id(), tmp_path / "policy.pt"
    bad.write_bytes(b"PK\x03\x04 not a torch file")
    link = RobotLink(domain)
    assert main(["drive", "--policy", str(bad), "--domain-id", str(domain)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"torchrl-explore: error: {bad} is not a readable policy file"), err
    assert not link.connected(1.0) and link.commands(timeout=0.2) == []


def test_without_cyclonedds_drive_is_one_line_and_publishes_nothing():
    hide = ("import sys\n"
            "class Hide:\n"
            "    def find_spec(self, name, path=None, target=None):\n"
            "        if name.split('.')[0] == 'cyclonedds': raise ImportError(f'No module named {name!r}')\n"
            "sys.meta_path.insert(0, Hide())\n"
            "from torchrl_explore.cli import main\n"
            f"sys.exit(main(['drive', '--policy', {str(POLICY)!r}]))\n")
    done = subprocess.run([sys.executable, "-c", hide], capture_output=True, text=True, timeout=120)
    lines = [line for line in done.stderr.splitlines() if not line.startswith("pybullet build time")]
    assert done.returncode == 2 and lines == [
        "torchrl-explore: error: driving over DDS needs Cyclone DDS, which is not installed (No module named "
        "'cyclonedds'); pip install 'torchrl_explore[ros2]' (or pip install cyclonedds)"], done.stderr


# -- closed loop ---------------------------------------------------------------------------------

@contextlib.contextmanager
def node_thread(domain: int):
    """The node driving the shipped circular-corridor policy in a thread of this process."""
    node = DriveNode(DepthPolicy(POLICY), domain_id=domain)
    stop = threading.Event()
    thread = threading.Thread(target=node.run, args=(stop,), daemon=True)
    thread.start()
    try:
        yield node
    finally:
        stop.set()
        thread.join(timeout=10)
    assert not thread.is_alive() and node.stats.stops.get("signal") == 1


def drive(robot: SimulatedRobot, steps: int) -> dict:
    """``steps`` control periods of the simulated robot obeying the node; route progress, nearest reading."""
    route = Route.of(robot.sim.world)
    s = route.project(robot.sim.pose()[:2]).s
    progress, commands, nearest = 0.0, [], []
    assert robot.link.connected(START_TIMEOUT)
    for _ in range(steps):
        nearest.append(float(np.nanmin(robot.sim.depth())))
        command = robot.step(timeout=REPLY_TIMEOUT)
        assert command is not None, "the node stopped answering"
        assert robot.sim.contact() is None, f"the robot touched a wall at {robot.sim.pose()}"
        commands.append(command)
        new_s = route.project(robot.sim.pose()[:2]).s
        progress, s = progress + route.advance(s, new_s), new_s
    return {"commands": commands, "progress": progress, "nearest": min(nearest), "lap": route.length}


def test_closed_loop_over_dds_a_short_drive_and_a_camera_that_goes_away_and_comes_back():
    domain = domain_id()
    with node_thread(domain) as node:
        robot = SimulatedRobot(RobotLink(domain), "circular_corridor")
        first = drive(robot, 20)
        pose = robot.sim.pose()
        robot.close()
        del robot  # its participant leaves: DDS tells the node with a sample without data
        deadline = time.monotonic() + REPLY_TIMEOUT
        while not node.stats.stops.get("stale") and time.monotonic() < deadline:
            time.sleep(0.05)
        assert node.stats.stops.get("stale"), "no stop when the camera went away"
        robot = SimulatedRobot(RobotLink(domain), "circular_corridor", pose=pose)
        then = drive(robot, 20)
        robot.close()
    for run in (first, then):
        assert STOP not in run["commands"] and run["nearest"] >= 0.6 and run["progress"] > 0.8 * 20 * 0.125, run
    assert node.stats.frames >= 40


def test_closed_loop_over_dds_the_circular_corridor_policy_drives_300_steps_without_a_crash():
    # About 12 s on a busy 2-core machine: in the default run.
    domain = domain_id()
    with node_thread(domain):
        robot = SimulatedRobot(RobotLink(domain), "circular_corridor")
        try:
            run = drive(robot, 300)
        finally:
            robot.close()
    assert STOP not in run["commands"] and run["nearest"] >= 0.6, run
    assert run["progress"] > 1.5 * run["lap"], run  # round the loop, not circling on the spot



@pytest.mark.slow
def test_bench_deploy_smoke_with_the_node():  # about 20 s: a second process starts the node
    node = run_bench_deploy("--node-frames", "3")["node"]
    assert node["round_trip_ms"]["n"] + node["frames_lost_or_late"] >= 3 and node["in_node_ms"]["median"] > 0
