"""The route: a world's corridor centre line as a polyline with arc length.

The expert teleoperator steers along it and the env measures progress and laps along it, so both
use this one projection.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .world import World


def wrap_angle(angle):
    """``angle`` wrapped to [-pi, pi), radians: a float, a numpy array or a torch tensor alike
    (Python's ``%`` is a floor remainder for all three), so the numpy and batched twins share it."""
    return (angle + math.pi) % (2 * math.pi) - math.pi


@dataclass(frozen=True)
class RoutePoint:
    """Where a position projects onto the route."""

    s: float  #: arc length of the projection from the route's first point, metres
    lateral: float  #: signed offset from the centre line, metres, + = left of the direction of travel
    heading: float  #: direction of the route at the projection, radians


class Route:
    """A polyline (closed when ``loop``) with arc-length parametrisation.

    Args:
        points: the route's points, at least two, no two in a row equal (a loop's last point is
            joined to its first: do not repeat it; :func:`~.world.parse_world` drops such a repeat).
        loop: whether the last point connects back to the first.

    Raises:
        ValueError: two consecutive points are equal (a zero-length segment has no direction).
    """

    def __init__(self, points, loop: bool):
        pts = np.asarray(points, dtype=np.float64)
        if loop:
            pts = np.vstack([pts, pts[:1]])
        self.loop = loop
        self.points = pts
        seg = np.diff(pts, axis=0)
        self.seg_len = np.linalg.norm(seg, axis=1)
        if not self.seg_len.all():
            i = int(np.argmin(self.seg_len))
            raise ValueError(f"route point {i + 1 if i + 1 < len(points) else 0} equals point {i}: a zero-length "
                             f"segment")
        self.seg_dir = seg / self.seg_len[:, None]
        self.cum = np.concatenate([[0.0], np.cumsum(self.seg_len)])
        self.length = float(self.cum[-1])

    @classmethod
    def of(cls, world: World) -> "Route":
        return cls(world.route, world.loop)

    def project(self, xy) -> RoutePoint:
        """Nearest point of the route to ``xy``."""
        p = np.asarray(xy, dtype=np.float64)
        rel = p - self.points[:-1]
        t = np.clip(np.einsum("ij,ij->i", rel, self.seg_dir), 0.0, self.seg_len)
        foot = self.points[:-1] + t[:, None] * self.seg_dir
        d = np.linalg.norm(p - foot, axis=1)
        i = int(np.argmin(d))
        dx, dy = self.seg_dir[i]
        cross = dx * rel[i, 1] - dy * rel[i, 0]
        return RoutePoint(float(self.cum[i] + t[i]), float(math.copysign(d[i], cross)), math.atan2(dy, dx))

    def point_at(self, s: float) -> tuple[float, float, float]:
        """(x, y, heading) at arc length ``s`` (wrapped on a loop, clamped otherwise)."""
        s = s % self.length if self.loop else min(max(s, 0.0), self.length)
        i = min(int(np.searchsorted(self.cum, s, side="right")) - 1, len(self.seg_len) - 1)
        x, y = self.points[i] + (s - self.cum[i]) * self.seg_dir[i]
        return float(x), float(y), math.atan2(self.seg_dir[i, 1], self.seg_dir[i, 0])

    def advance(self, s_prev: float, s_new: float) -> float:
        """Signed arc length travelled from ``s_prev`` to ``s_new`` (the short way round on a loop)."""
        ds = s_new - s_prev
        if self.loop:
            ds = (ds + self.length / 2) % self.length - self.length / 2
        return ds
