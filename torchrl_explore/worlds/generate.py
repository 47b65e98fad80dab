"""Random ring-corridor worlds: training variety for policies that must work in unseen worlds.

A world is drawn as a closed centre line (a rectangle, a chamfered rectangle or an L shape, of
random size), a random corridor width, and optionally obstacles set against the walls with the
route weaving through the free gap beside each. Walls are the centre line offset by half the
width to each side, so the route is the corridor's centre line as the format requires.
"""

from __future__ import annotations

import math

import numpy as np

from .world import Obstacle, Wall, World, parse_world

SHAPES = ("rectangle", "chamfered", "L")
WALL_THICKNESS = 0.1


def random_world(rng: np.random.Generator, obstacles: bool | None = None, name: str = "random") -> World:
    """A random closed corridor world.

    Args:
        rng: the generator to draw from (the env's ``np_random`` keeps worlds seedable).
        obstacles: force obstacles on or off; ``None`` draws it (half the worlds have some).
        name: the world's name.
    """
    shape = SHAPES[int(rng.integers(len(SHAPES)))]
    width = float(rng.uniform(1.6, 2.6))
    lx, ly = float(rng.uniform(4.5, 9.0)), float(rng.uniform(3.5, 7.0))
    centre = _centre_line(shape, lx, ly, width, rng)
    walls = _walls(centre, width)
    if obstacles is None:
        obstacles = bool(rng.random() < 0.5)
    route, obs = _obstacles_and_route(centre, width, rng) if obstacles and width >= 2.0 else (centre, [])
    start = route[0] + 0.4 * (route[1] - route[0]) / np.linalg.norm(route[1] - route[0])
    heading = math.atan2(*(route[1] - route[0])[::-1])
    data = World(
        name=name,
        walls=tuple(walls),
        start_poses=((float(start[0]), float(start[1]), heading),),
        route=tuple((float(x), float(y)) for x, y in route),
        loop=True,
        obstacles=tuple(obs),
        description=f"random {shape} ring, {width:.2f} m wide, {len(obs)} obstacles",
    ).to_dict()
    return parse_world(data, source=f"<random world {name}>")  # the same validation as a file


def _centre_line(shape: str, lx: float, ly: float, width: float, rng) -> np.ndarray:
    """Counter-clockwise vertices of the closed centre line."""
    if shape == "rectangle":
        pts = [(0, 0), (lx, 0), (lx, ly), (0, ly)]
    elif shape == "chamfered":
        c = float(rng.uniform(0.8, min(lx, ly) / 3))
        pts = [(c, 0), (lx - c, 0), (lx, c), (lx, ly - c), (lx - c, ly), (c, ly), (0, ly - c), (0, c)]
    else:  # an L: a rectangle with its top-right corner cut out, leaving arms >= 2 widths wide
        cx = float(rng.uniform(0.45, 0.65)) * lx
        cy = float(rng.uniform(0.45, 0.65)) * ly
        cx, cy = max(cx, 2.2 * width), max(cy, 2.2 * width)
        lx, ly = max(lx, cx + 2.2 * width), max(ly, cy + 2.2 * width)
        pts = [(0, 0), (lx, 0), (lx, cy), (cx, cy), (cx, ly), (0, ly)]
    return np.asarray(pts, dtype=np.float64)


def _offset(poly: np.ndarray, distance: float) -> np.ndarray:
    """The polygon offset by ``distance`` to the left of its edges (outwards is negative for CCW)."""
    n = len(poly)
    lines = []
    for i in range(n):
        a, b = poly[i], poly[(i + 1) % n]
        d = (b - a) / np.linalg.norm(b - a)
        normal = np.array([-d[1], d[0]])
        lines.append((a + distance * normal, d))
    out = []
    for i in range(n):
        (p1, d1), (p2, d2) = lines[i - 1], lines[i]
        # intersection of p1 + t d1 and p2 + s d2
        t = _cross(p2 - p1, d2) / _cross(d1, d2)
        out.append(p1 + t * d1)
    return np.asarray(out)


def _cross(a: np.ndarray, b: np.ndarray) -> float:
    return float(a[0] * b[1] - a[1] * b[0])


def _walls(centre: np.ndarray, width: float) -> list[Wall]:
    """Outer and inner walls whose faces are ``width / 2`` from the centre line."""
    walls = []
    offset = width / 2 + WALL_THICKNESS / 2
    for poly in (_offset(centre, -offset), _offset(centre, offset)):
        for i in range(len(poly)):
            a, b = poly[i], poly[(i + 1) % len(poly)]
            walls.append(Wall((float(a[0]), float(a[1])), (float(b[0]), float(b[1])), WALL_THICKNESS, 1.0))
    return walls


def _obstacles_and_route(centre: np.ndarray, width: float, rng) -> tuple[np.ndarray, list[Obstacle]]:
    """Put an obstacle against a wall on each long enough edge; the route steps aside for it."""
    route, obstacles = [], []
    n = len(centre)
    for i in range(n):
        a, b = centre[i], centre[(i + 1) % n]
        route.append(a)
        length = float(np.linalg.norm(b - a))
        if length < 3.0:
            continue
        d = (b - a) / length
        normal = np.array([-d[1], d[0]])
        side = 1.0 if rng.random() < 0.5 else -1.0
        size = float(rng.uniform(0.35, min(0.6, width - 1.5)))
        t = float(rng.uniform(0.4, 0.6)) * length
        centre_xy = a + t * d + side * (width / 2 - size / 2) * normal
        if rng.random() < 0.5:
            obstacles.append(Obstacle("cylinder", (float(centre_xy[0]), float(centre_xy[1])), 0.5, radius=size / 2))
        else:
            obstacles.append(Obstacle("box", (float(centre_xy[0]), float(centre_xy[1])), 0.5, size=(size, size),
                                      yaw=float(rng.uniform(0, math.pi / 2))))
        lateral = -side * size / 2  # the middle of the free gap beside the obstacle
        for u in (t - 1.0, t + 1.0):
            route.append(a + u * d + lateral * normal)
    return np.asarray(route), obstacles
