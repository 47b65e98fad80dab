"""The batched backend's motion and contact against the pybullet robot."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from torchrl_explore.batched import motion, progress
from torchrl_explore.batched.calibrate import OPEN_FLOOR, measure_command_response
from torchrl_explore.batched.pack import pack_worlds
from torchrl_explore.commands import REST, TURN_SIGN
from torchrl_explore.sim import RobotConfig, Simulation
from torchrl_explore.worlds import Route, builtin_worlds, clearance, load_world, parse_world

RESPONSE = torch.tensor(motion.COMMAND_RESPONSE)


def test_command_response_table_is_what_pybullet_does():
    """A fresh, smaller measurement agrees with the table within its sampling error."""
    fresh = measure_command_response(episodes=40, steps=15, seed=11)
    table = np.asarray(motion.COMMAND_RESPONSE)
    seen = fresh["count"] > 0
    stderr = fresh["std"] / np.sqrt(np.maximum(fresh["count"], 1))[..., None]
    gap = np.abs(fresh["mean"] - table)[seen]
    assert (gap <= 5 * stderr[seen] + np.array([5e-4, 5e-4, 2e-3])).all(), gap


def _pybullet_end(sim, start, action, steps, robot=RobotConfig()):
    sim.reset(*start)
    for _ in range(steps):
        sim.step(robot.linear_speed, TURN_SIGN[action] * robot.angular_speed)
    return sim.pose()


def _error(a, b) -> tuple[float, float]:
    """Position (m) and heading (degrees) apart."""
    return math.dist(a[:2], b[:2]), abs(math.degrees((a[2] - b[2] + math.pi) % (2 * math.pi) - math.pi))


def test_twenty_identical_commands_end_where_pybullets_do():
    """20 x left / forward / right from 12 starts each: the table's end pose against pybullet's.

    pybullet's own trajectories scatter (its wheel contacts make them sensitive to the start:
    moving the start by 1 micrometre moves the end by up to 4 cm and 2 degrees), so the figures
    are the median over starts and the bias of the mean; both are held to 2 cm and 1 degree.
    """
    sim = Simulation(parse_world(OPEN_FLOOR))
    rng = np.random.default_rng(5)
    starts = [(rng.uniform(-3, 3), rng.uniform(-3, 3), rng.uniform(-math.pi, math.pi)) for _ in range(12)]
    try:
        for action in range(3):
            pose = torch.tensor(starts, dtype=torch.float32)
            previous = torch.full((len(starts),), REST)
            for _ in range(20):
                pose = motion.step_poses(pose, previous, torch.full_like(previous, action), RESPONSE)
                previous = torch.full_like(previous, action)
            ours = pose.tolist()
            ref = [_pybullet_end(sim, s, action, 20) for s in starts]
            err = np.array([_error(o, r) for o, r in zip(ours, ref)])
            # the bias: mean end point in each start's frame
            local = np.array([_local(s, o) - _local(s, r) for s, o, r in zip(starts, ours, ref)]).mean(0)
            print(f"command {action}: median {np.median(err[:, 0]) * 100:.2f} cm {np.median(err[:, 1]):.2f} deg, "
                  f"max {err[:, 0].max() * 100:.2f} cm {err[:, 1].max():.2f} deg, "
                  f"mean offset {math.hypot(*local[:2]) * 100:.2f} cm {math.degrees(local[2]):.2f} deg")
            assert np.median(err[:, 0]) <= 0.02 and np.median(err[:, 1]) <= 1.0
            assert math.hypot(*local[:2]) <= 0.02 and abs(math.degrees(local[2])) <= 1.0
    finally:
        sim.close()


def _local(start, pose) -> np.ndarray:
    c, s = math.cos(start[2]), math.sin(start[2])
    dx, dy = pose[0] - start[0], pose[1] - start[1]
    return np.array([c * dx + s * dy, -s * dx + c * dy, (pose[2] - start[2] + math.pi) % (2 * math.pi) - math.pi])


def test_first_step_from_rest_is_shorter():
    """The measured table, not a unicycle: from rest the robot covers less than at speed."""
    assert RESPONSE[REST, 1, 0] < RESPONSE[1, 1, 0] - 0.004
    assert abs(RESPONSE[1, 1, 2]) < 0.002 and RESPONSE[0, 0, 2] > 0.29 and RESPONSE[2, 2, 2] < -0.29


def test_clearance_is_the_worlds_clearance():
    worlds = [load_world(w) for w in builtin_worlds()]
    packed = pack_worlds(worlds)
    rng = np.random.default_rng(0)
    for i, world in enumerate(worlds):
        x0, y0, x1, y1 = world.bounds()
        points = np.column_stack([rng.uniform(x0, x1, 200), rng.uniform(y0, y1, 200)])
        ours = motion.clearance(packed, torch.full((200,), i), torch.tensor(points, dtype=torch.float32))
        ref = [clearance(world, tuple(p)) for p in points]
        assert np.allclose(ours.numpy(), ref, atol=1e-5)


def test_contact_kind_and_distance():
    world = load_world("complex_world")  # box 0 centred (2.2, -0.55), 0.5 x 0.5; outer wall face y = -1.2
    packed = pack_worlds([world])
    r = RobotConfig().base_radius
    xy = torch.tensor([[2.2, -0.3 + r + 0.002], [2.2, -0.3 + r + 0.004], [0.0, -1.2 + r + 0.001], [0.0, 0.0]])
    kind = motion.contact(packed, torch.zeros(4, dtype=torch.long), xy, r)
    assert kind.tolist() == [2, 0, 1, 0]


def test_pybullet_reports_contact_at_the_same_gap():
    """The contact distance is pybullet's: a base 2 mm from a wall after a step touches, 4 mm does not."""
    world = parse_world({"name": "wall", "walls": [{"from": [-5, 1], "to": [5, 1]}],
                         "start_poses": [[0, 0, 0]], "route": [[0, 0], [1, 0]]})
    sim = Simulation(world)
    packed = pack_worlds([world])
    r = RobotConfig()
    try:
        for gap, touches in ((0.001, True), (0.0022, True), (0.005, False), (0.02, False)):
            sim.reset(0.0, 0.95 - r.base_radius - gap, 0.0)
            sim.step(r.linear_speed, 0.0)
            assert (sim.contact() is not None) == touches, gap
            x, y, _ = sim.pose()
            ours = motion.contact(packed, torch.zeros(1, dtype=torch.long), torch.tensor([[x, y]]), r.base_radius)
            assert bool(ours.item()) == touches, (gap, 0.95 - r.base_radius - y)
    finally:
        sim.close()


@pytest.mark.parametrize("name", ["straight_corridor", "circular_corridor", "complex_world"])
def test_route_projection_matches_route(name):
    world = load_world(name)
    route, packed = Route.of(world), pack_worlds([world, load_world("straight_corridor")])
    rng = np.random.default_rng(1)
    x0, y0, x1, y1 = world.bounds()
    points = np.column_stack([rng.uniform(x0, x1, 300), rng.uniform(y0, y1, 300)])
    index = torch.zeros(300, dtype=torch.long)
    s = progress.project(packed, index, torch.tensor(points, dtype=torch.float32)).numpy()
    gap = np.abs(s - [route.project(p).s for p in points])
    if world.loop:  # a point nearest the closing vertex is at 0 or the full length: the same place
        gap = np.minimum(gap, route.length - gap)
    assert gap.max() <= 1e-4
    arc = rng.uniform(-2, route.length + 2, 300)
    ours = progress.point_at(packed, index, torch.tensor(arc, dtype=torch.float32)).numpy()
    ref = np.array([route.point_at(a) for a in arc])
    assert np.allclose(ours[:, :2], ref[:, :2], atol=1e-4)
    assert np.allclose(np.cos(ours[:, 2] - ref[:, 2]), 1.0, atol=1e-6)
    a, b = rng.uniform(0, route.length, 300), rng.uniform(0, route.length, 300)
    ours = progress.advance(packed, index, torch.tensor(a, dtype=torch.float32), torch.tensor(b, dtype=torch.float32))
    assert np.allclose(ours.numpy(), [route.advance(x, y) for x, y in zip(a, b)], atol=1e-4)
