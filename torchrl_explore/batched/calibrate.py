"""Measures what the pybullet robot does per command, for the batched backend's motion table.

Each command (left, forward, right) moves the robot by a body-frame displacement that depends on
the command before it: the wheel motors take a moment to reach a new speed, and the first step
from rest is shorter. ``measure_command_response`` drives the pybullet robot on an open floor
through random command sequences and averages the displacement of each (previous command,
command) pair; ``motion.COMMAND_RESPONSE`` holds the result (tests re-measure and compare).
pybullet is imported here only, so the batched env itself does not need it.
"""

from __future__ import annotations

import math

import numpy as np

from ..commands import REST, TURN_SIGN
from ..sim import RobotConfig, SimConfig
from ..worlds import wrap_angle

#: An open floor: one wall far out of reach, so no contact ever shapes the motion.
OPEN_FLOOR = {"name": "open_floor", "walls": [{"from": [80.0, 80.0], "to": [81.0, 80.0]}],
              "start_poses": [[0.0, 0.0, 0.0]], "route": [[0.0, 0.0], [1.0, 0.0]]}


def body_displacement(p0, p1) -> tuple[float, float, float]:
    """(forward, left, turn) from pose ``p0`` to ``p1``, in ``p0``'s frame; turn wrapped to [-pi, pi)."""
    dx, dy = p1[0] - p0[0], p1[1] - p0[1]
    c, s = math.cos(p0[2]), math.sin(p0[2])
    turn = wrap_angle(p1[2] - p0[2])
    return c * dx + s * dy, -s * dx + c * dy, turn


def measure_command_response(episodes: int = 300, steps: int = 30, seed: int = 0, robot: RobotConfig = RobotConfig(),
                             sim: SimConfig = SimConfig()) -> dict:
    """Mean and spread of the pybullet robot's displacement per (previous command, command).

    Episodes start at rest at random poses; half the commands repeat the previous one (so long
    straight runs and turns are measured), half are drawn uniformly.

    Returns:
        ``{"mean": (4, 3, 3), "std": (4, 3, 3), "count": (4, 3)}`` numpy arrays indexed by
        previous command (0 left, 1 forward, 2 right, 3 = at rest), command, and (forward metres,
        left metres, turn radians).
    """
    from ..sim import Simulation
    from ..worlds import parse_world

    simulation = Simulation(parse_world(OPEN_FLOOR, source="<open floor>"), robot, sim=sim)
    rng = np.random.default_rng(seed)
    samples = {(p, a): [] for p in range(4) for a in range(3)}
    try:
        for _ in range(episodes):
            simulation.reset(float(rng.uniform(-3, 3)), float(rng.uniform(-3, 3)), float(rng.uniform(-math.pi, math.pi)))
            previous, pose = REST, simulation.pose()
            for _ in range(steps):
                same = previous != REST and rng.random() < 0.5
                action = previous if same else int(rng.integers(3))
                simulation.step(robot.linear_speed, TURN_SIGN[action] * robot.angular_speed)
                new = simulation.pose()
                samples[(previous, action)].append(body_displacement(pose, new))
                previous, pose = action, new
    finally:
        simulation.close()
    mean, std, count = np.zeros((4, 3, 3)), np.zeros((4, 3, 3)), np.zeros((4, 3), dtype=int)
    for (p, a), values in samples.items():
        v = np.asarray(values).reshape(-1, 3)
        count[p, a] = len(v)
        if len(v):
            mean[p, a], std[p, a] = v.mean(0), v.std(0)
    return {"mean": mean, "std": std, "count": count}
