"""The expert teleoperator: privileged route following, as a careful person would steer.

It sees the true pose and the world's route (the corridor's centre line, which in worlds with
obstacles weaves through the gaps) and steers towards a point a little ahead on the route
(pure pursuit), so it turns early for corners and stays near the centre line.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..envs.corridor_env import FORWARD, LEFT, RIGHT
from ..worlds import Route, World


@dataclass(frozen=True)
class ExpertConfig:
    """Pure-pursuit settings of the expert."""

    lookahead: float = 1.0
    """How far ahead along the route the expert aims, metres."""
    dead_band: float = 0.2
    """Heading errors smaller than this keep the robot going forward, radians. A turn step is
    0.3 rad: a dead band under half of it makes every correction overshoot into the opposite
    one (0.12 rad switched command on 54% of steps, 0.2 rad on 25%), which no careful driver
    does and which a single depth frame cannot predict."""
    label_noise: float = 0.0
    """Probability of replacing the command by a random other one (human-like slips)."""


class Expert:
    """Chooses left / forward / right from the true pose.

    Args:
        world: the world whose route to follow.
        config: pure-pursuit settings and label noise.
        seed: seeds the label-noise generator.
    """

    def __init__(self, world: World, config: ExpertConfig = ExpertConfig(), seed: int | None = None):
        self.route = Route.of(world)
        self.config = config
        self.rng = np.random.default_rng(seed)

    def set_world(self, world: World) -> None:
        """Follow another world's route (an env drawing random worlds changes it every episode)."""
        self.route = Route.of(world)

    def heading_error(self, pose) -> float:
        """Signed angle from the robot's heading to the pursuit point, radians (+ = to the left)."""
        x, y, yaw = pose
        s = self.route.project((x, y)).s
        tx, ty, _ = self.route.point_at(s + self.config.lookahead)
        return (math.atan2(ty - y, tx - x) - yaw + math.pi) % (2 * math.pi) - math.pi

    def act(self, pose) -> int:
        """The command for ``pose`` (x, y, yaw): 0 left, 1 forward, 2 right."""
        err = self.heading_error(pose)
        action = LEFT if err > self.config.dead_band else RIGHT if err < -self.config.dead_band else FORWARD
        if self.config.label_noise and self.rng.random() < self.config.label_noise:
            action = int(self.rng.choice([a for a in (LEFT, FORWARD, RIGHT) if a != action]))
        return action
