"""The expert teleoperator: privileged route following, as a careful person would steer.

It sees the true pose and the world's route (the corridor's centre line, which in worlds with
obstacles weaves through the gaps) and steers towards a point a little ahead on the route
(pure pursuit), so it turns early for corners and stays near the centre line. Where the route
ahead squeezes through a narrow gap it steers finer, as a careful driver does. With
``wide_corners`` it takes bends on their outer side, as a driver who cannot see round them does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..commands import FORWARD, LEFT, RIGHT
from ..worlds import Route, World, clearance, wrap_angle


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
    tight_clearance: float = 0.525
    """Where the route passes closer than this to a wall or obstacle (a gap under 1.05 m) within
    the lookahead, metres, the dead band is ``tight_dead_band`` instead. No built-in world has
    such a gap; generated ones do (down to 0.9 m)."""
    tight_dead_band: float = 0.12
    """Dead band in narrow gaps, radians. Between walls 0.45 m away, a heading error of 0.2 rad
    drifts the camera's view onto a wall nearer than 0.6 m within a metre: 1-3 of 8 passes of a
    0.9 m gap succeeded with 0.2, 8 of 8 with 0.12."""
    wide_corners: float = 0.0
    """Take bends on their outer side: where the route turns within ``corner_view`` ahead, the
    pursuit point moves towards the outside of the bend by this share of its room (its clearance
    less ``tight_clearance``), scaled by the bend's angle up to a right angle; 0 = the centre line.
    The centre line's pursuit turns in about a metre before a corner, on what the route knows and
    a frame cannot show (what stands past the corner): labels a driver that sees only the frames
    could not give. From the outer side the turn starts later, with more of the next leg in view."""
    corner_view: float = 2.0
    """How far ahead, metres, a bend of the route makes ``wide_corners`` move the pursuit point."""
    label_noise: float = 0.0
    """Probability of replacing the command by a random other one (human-like slips)."""

    def __post_init__(self):
        if not 0.0 <= self.wide_corners <= 1.0:
            raise ValueError(f"ExpertConfig.wide_corners is a share of the room beside the route, from 0 to 1; "
                             f"got {self.wide_corners!r}")
        if self.corner_view <= 0:
            raise ValueError(f"ExpertConfig.corner_view must be > 0 metres, got {self.corner_view!r}")


class Expert:
    """Chooses left / forward / right from the true pose.

    Args:
        world: the world whose route to follow.
        config: pure-pursuit settings and label noise.
        seed: seeds the label-noise generator.
    """

    def __init__(self, world: World, config: ExpertConfig = ExpertConfig(), seed: int | None = None):
        self.config = config
        self.rng = np.random.default_rng(seed)
        self.set_world(world)

    def set_world(self, world: World) -> None:
        """Follow another world's route (an env drawing random worlds changes it every episode)."""
        self.world = world
        self.route = Route.of(world)
        # Arc lengths (every 0.1 m) where the route is narrow: there the expert steers finer.
        s = np.arange(0.0, self.route.length, 0.1)
        self._tight = s[[clearance(world, self.route.point_at(x)[:2]) < self.config.tight_clearance for x in s]]

    def heading_error(self, pose) -> float:
        """Signed angle from the robot's heading to the pursuit point, radians (+ = to the left)."""
        x, y, yaw = pose
        s = self.route.project((x, y)).s
        tx, ty, heading = self.route.point_at(s + self.config.lookahead)
        if self.config.wide_corners:
            turn = wrap_angle(self.route.point_at(s + self.config.corner_view)[2] - self.route.point_at(s)[2])
            room = max(clearance(self.world, (tx, ty)) - self.config.tight_clearance, 0.0)
            shift = -math.copysign(self.config.wide_corners * min(abs(turn) / (math.pi / 2), 1.0) * room, turn)
            tx, ty = tx - shift * math.sin(heading), ty + shift * math.cos(heading)  # + = left of the route
        return wrap_angle(math.atan2(ty - y, tx - x) - yaw)

    def _in_gap(self, pose) -> bool:
        """Whether a narrow stretch of the route lies within the lookahead behind or ahead of ``pose``."""
        if not len(self._tight):
            return False
        ahead = self._tight - self.route.project(pose[:2]).s
        if self.route.loop:
            ahead = (ahead + self.route.length / 2) % self.route.length - self.route.length / 2
        return bool((np.abs(ahead) <= self.config.lookahead).any())

    def act(self, pose) -> int:
        """The command for ``pose`` (x, y, yaw): 0 left, 1 forward, 2 right."""
        err = self.heading_error(pose)
        band = self.config.tight_dead_band if self._in_gap(pose) else self.config.dead_band
        action = LEFT if err > band else RIGHT if err < -band else FORWARD
        if self.config.label_noise and self.rng.random() < self.config.label_noise:
            action = int(self.rng.choice([a for a in (LEFT, FORWARD, RIGHT) if a != action]))
        return action
