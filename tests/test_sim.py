"""The pybullet layer: metric depth, the floor, the robot's motion, and no torch."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from conftest import box_room
from torchrl_explore.sim import CameraConfig, RobotConfig, SimConfig, Simulation, vertical_fov
from torchrl_explore.worlds import parse_world

EYE = CameraConfig().mount_forward  # the eye is this far ahead of the base centre


@pytest.mark.parametrize("distance", [0.8, 1.5, 2.75, 4.0])
def test_wall_at_known_distance_reads_within_1cm(distance):
    # A wall across a 10 m room whose near face is `distance` ahead of the eye (walls are 0.1 thick).
    world = parse_world(box_room(size=10.0, wall_x=EYE + distance + 0.05))
    sim = Simulation(world)
    try:
        sim.reset(0.0, 0.0, 0.0)
        depth = sim.depth()
        centre = depth[50:70, 40:120]  # around the horizon: only the wall is seen there
        assert np.abs(centre - distance).max() < 0.01
    finally:
        sim.close()


def test_open_floor_sees_only_the_floor_and_far_clamp():
    sim = Simulation(parse_world(box_room(size=30.0)))
    try:
        sim.reset(0.0, 0.0, 0.0)
        depth = sim.depth()
        cam = CameraConfig()
        half_v = math.radians(vertical_fov(cam.horizontal_fov_deg, cam.width, cam.height)) / 2
        floor_at_bottom = cam.mount_height / math.tan(half_v)
        # No pixel is nearer than the floor at the bottom edge: the robot never sees itself.
        assert depth.min() == pytest.approx(floor_at_bottom, abs=0.02)
        assert depth.min() > 0.6  # so the 0.6 m rule is not tripped by the floor
        assert depth[:40].max() == pytest.approx(cam.max_range)  # the walls are 15 m away: clamped
        assert depth.dtype == np.float32 and depth.shape == (120, 160)
    finally:
        sim.close()


def test_native_640x480_downsampled_matches_160x120():
    world = parse_world(box_room(size=10.0, wall_x=EYE + 2.0 + 0.05))
    frames = []
    for k in (1, 4):
        sim = Simulation(world, camera=CameraConfig(native_downsample=k))
        sim.reset(0.0, 0.0, 0.0)
        frames.append(sim.depth())
        sim.close()
    assert frames[1].shape == (120, 160)
    assert np.abs(frames[0][50:70] - frames[1][50:70]).max() < 0.01


def test_robot_drives_and_turns_as_commanded():
    sim = Simulation(parse_world(box_room(size=20.0)))
    robot = RobotConfig()
    try:
        sim.reset(0.0, 0.0, 0.0)
        for _ in range(8):
            sim.step(robot.linear_speed, 0.0)
        x, y, yaw = sim.pose()
        expected = 8 * robot.linear_speed * SimConfig().control_period
        assert x == pytest.approx(expected, rel=0.05) and abs(y) < 0.03 and abs(yaw) < 0.03
        sim.reset(0.0, 0.0, 0.0)
        for _ in range(4):
            sim.step(robot.linear_speed, robot.angular_speed)
        assert sim.pose()[2] == pytest.approx(4 * robot.angular_speed * SimConfig().control_period, rel=0.1)
    finally:
        sim.close()


def test_contact_is_reported_with_its_kind():
    world = parse_world(dict(box_room(size=6.0), obstacles=[{"type": "cylinder", "center": [0.5, 0], "radius": 0.2}],
                             start_poses=[[-1.0, 0.0, 0.0]]))
    sim = Simulation(world)
    try:
        sim.reset(-1.0, 0.0, 0.0)
        kinds = set()
        for _ in range(12):
            sim.step(0.25, 0.0)
            if (c := sim.contact()) is not None:
                kinds.add(c.kind)
        assert kinds == {"obstacle"}
    finally:
        sim.close()


def test_sim_config_rejects_fractional_substeps():
    with pytest.raises(ValueError, match="whole number"):
        SimConfig(control_period=0.5, sim_hz=45)


def test_sim_layer_does_not_import_torch():
    code = "import sys, torchrl_explore.sim, torchrl_explore.envs; sys.exit('torch' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0
