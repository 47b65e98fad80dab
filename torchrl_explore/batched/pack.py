"""Worlds as padded tensors: what the batched ray caster, contact test and route rules read.

Every world of a batch becomes rows of the same tensors, padded to the largest world: walls and
box obstacles are rectangles, cylinders are circles (for contact) and the convex polygons that
pybullet's TinyRenderer draws for them (for depth). Each sub-env indexes its world by number, so
one batch can hold built-in worlds, world files and a pool of random worlds at once.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np
import torch

from ..worlds import World, WorldError
from .render import Boxes, Solids

#: pybullet draws a cylinder as the convex hull of a 32-sided prism ...
CYLINDER_PRISM_SIDES = 32
#: ... whose vertices it finds as the support points of the prism in a fixed set of directions
#: (an icosahedron's 12 vertices and 30 edge midpoints), each pushed out by the 1 mm margin of the
#: visual shape: a 20-gon at the top and an 11-gon at the bottom, so the sides lean by up to a
#: centimetre. A true circle would be up to 1.2 cm off it.
CYLINDER_VISUAL_MARGIN = 0.001
#: The margin also lifts the drawn top's corners by 0 to 1 mm; drawn as a flat top this much higher
#: (fitted to pybullet's frames: it matters only where a low cylinder's top is seen at a grazing angle).
CYLINDER_TOP_RISE = 0.0006
KIND_WALL, KIND_OBSTACLE = 0, 1


class PackError(WorldError):
    """A world the batched backend cannot represent; the message names the world, the key and why."""


@dataclass
class PackedWorlds:
    """W worlds as tensors padded to the largest one (``*_valid`` marks the real entries).

    Rectangles (walls, extended by half their thickness past each end as pybullet builds them,
    and box obstacles) and cylinders are kept twice: as exact shapes for contact and clearance,
    and as convex polygons (outward edge normals and offsets, ``normal . p <= offset`` inside) for
    the ray caster. Routes are closed polylines for loops.
    """

    rect_center: torch.Tensor  #: (W, R, 2)
    rect_half: torch.Tensor  #: (W, R, 2) half extents along the rectangle's own axes
    rect_axis: torch.Tensor  #: (W, R, 2) (cos, sin) of the rectangle's yaw
    rect_height: torch.Tensor  #: (W, R)
    rect_kind: torch.Tensor  #: (W, R) int64, KIND_WALL or KIND_OBSTACLE
    rect_valid: torch.Tensor  #: (W, R) bool
    cyl_center: torch.Tensor  #: (W, C, 2)
    cyl_radius: torch.Tensor  #: (W, C)
    cyl_height: torch.Tensor  #: (W, C)
    cyl_valid: torch.Tensor  #: (W, C) bool
    cyl_normals: torch.Tensor  #: (W, C, Vb, 2) edges of the drawn solid's bottom outline
    cyl_offsets: torch.Tensor  #: (W, C, Vb)
    cyl_lift: torch.Tensor  #: (W, C, Vb) top support minus bottom support along each bottom edge's normal
    cyl_top_normals: torch.Tensor  #: (W, C, Vt, 2) edges of its top outline
    cyl_top_offsets: torch.Tensor  #: (W, C, Vt)
    cyl_top_lift: torch.Tensor  #: (W, C, Vt) the same along each top edge's normal
    route_start: torch.Tensor  #: (W, P, 2) start point of each route segment
    route_dir: torch.Tensor  #: (W, P, 2) unit direction of each segment
    route_seg_len: torch.Tensor  #: (W, P)
    route_cum: torch.Tensor  #: (W, P) arc length at each segment's start
    route_valid: torch.Tensor  #: (W, P) bool
    route_length: torch.Tensor  #: (W,)
    loop: torch.Tensor  #: (W,) bool
    start_poses: torch.Tensor  #: (W, K, 3)
    start_count: torch.Tensor  #: (W,) int64
    names: tuple[str, ...]

    @property
    def num_worlds(self) -> int:
        return len(self.names)

    @property
    def device(self) -> torch.device:
        return self.rect_center.device

    def to(self, device) -> "PackedWorlds":
        return PackedWorlds(**{f.name: _move(getattr(self, f.name), device) for f in fields(self)})

    def render_shapes(self, index: torch.Tensor) -> tuple[Boxes, Solids]:
        """What the ray caster draws for worlds ``index`` (N,): walls and boxes, and cylinders as
        the solids pybullet draws for them."""
        i = index
        boxes = Boxes(self.rect_center[i], self.rect_half[i], self.rect_axis[i], self.rect_height[i], self.rect_valid[i])
        solids = Solids(self.cyl_normals[i], self.cyl_offsets[i], self.cyl_lift[i], self.cyl_top_normals[i],
                        self.cyl_top_offsets[i], self.cyl_top_lift[i], self.cyl_height[i] + CYLINDER_TOP_RISE,
                        self.cyl_valid[i],
                        self.cyl_center[i], self.cyl_radius[i] + 2 * CYLINDER_VISUAL_MARGIN)
        return boxes, solids


def _move(value, device):
    return value.to(device) if isinstance(value, torch.Tensor) else value


def pack_worlds(worlds: list[World], device="cpu") -> PackedWorlds:
    """Pack validated worlds into one :class:`PackedWorlds` on ``device``.

    Raises:
        PackError: a world has a shape the backend cannot draw (an obstacle type other than box or
            cylinder), a non-finite or non-positive size, or no route segment.
    """
    if not worlds:
        raise ValueError("pack_worlds needs at least one world")
    rects = [_rectangles(w) for w in worlds]
    cyls = [_cylinders(w) for w in worlds]
    routes = [_route(w) for w in worlds]
    R = max(1, max(len(r) for r in rects))
    C = max(len(c) for c in cyls)
    P = max(len(r[0]) for r in routes)
    K = max(len(w.start_poses) for w in worlds)
    W = len(worlds)
    (bottom_normals, _, _), (top_normals, _, _) = _cylinder_polygons(1.0)

    f64 = np.float64
    rect = np.zeros((W, R, 7), f64)  # cx, cy, hx, hy, cos, sin, height
    rect_kind = np.zeros((W, R), np.int64)
    rect_valid = np.zeros((W, R), bool)
    cyl = np.zeros((W, C, 4), f64)  # cx, cy, r, height
    cyl_valid = np.zeros((W, C), bool)
    cyl_normals = np.tile(bottom_normals, (W, C, 1, 1))
    cyl_offsets = np.zeros(cyl_normals.shape[:-1], f64)
    cyl_top_normals = np.tile(top_normals, (W, C, 1, 1))
    cyl_top_offsets = np.zeros(cyl_top_normals.shape[:-1], f64)
    cyl_lift, cyl_top_lift = np.zeros_like(cyl_offsets), np.zeros_like(cyl_top_offsets)
    route = np.zeros((W, P, 6), f64)  # start x, y, dir x, y, length, cumulative
    route_valid = np.zeros((W, P), bool)
    starts = np.zeros((W, K, 3), f64)
    for i, w in enumerate(worlds):
        for j, (row, kind) in enumerate(rects[i]):
            rect[i, j], rect_kind[i, j], rect_valid[i, j] = row, kind, True
        for j, row in enumerate(cyls[i]):
            cyl[i, j], cyl_valid[i, j] = row, True
            (bn, bo, bl), (tn, to, tl) = _cylinder_polygons(row[2])
            cyl_normals[i, j], cyl_offsets[i, j], cyl_lift[i, j] = bn, bo + bn @ row[:2], bl
            cyl_top_normals[i, j], cyl_top_offsets[i, j], cyl_top_lift[i, j] = tn, to + tn @ row[:2], tl
        segs = routes[i][0]
        route[i, : len(segs)], route_valid[i, : len(segs)] = segs, True
        starts[i, : len(w.start_poses)] = w.start_poses

    def t(a, dtype=torch.float32):
        return torch.as_tensor(a, dtype=dtype, device=device)

    return PackedWorlds(
        rect_center=t(rect[..., 0:2]), rect_half=t(rect[..., 2:4]), rect_axis=t(rect[..., 4:6]),
        rect_height=t(rect[..., 6]), rect_kind=t(rect_kind, torch.int64), rect_valid=t(rect_valid, torch.bool),
        cyl_center=t(cyl[..., 0:2]), cyl_radius=t(cyl[..., 2]), cyl_height=t(cyl[..., 3]),
        cyl_valid=t(cyl_valid, torch.bool), cyl_normals=t(cyl_normals), cyl_offsets=t(cyl_offsets),
        cyl_lift=t(cyl_lift), cyl_top_normals=t(cyl_top_normals), cyl_top_offsets=t(cyl_top_offsets),
        cyl_top_lift=t(cyl_top_lift),
        route_start=t(route[..., 0:2]), route_dir=t(route[..., 2:4]), route_seg_len=t(route[..., 4]),
        route_cum=t(route[..., 5]), route_valid=t(route_valid, torch.bool),
        route_length=t([r[1] for r in routes]), loop=t([w.loop for w in worlds], torch.bool),
        start_poses=t(starts), start_count=t([len(w.start_poses) for w in worlds], torch.int64),
        names=tuple(w.name for w in worlds),
    )


def _fail(world: World, key: str, problem: str):
    raise PackError(f"{world.source}: key '{key}': {problem} (the batched backend cannot represent it)")


def _finite(world: World, key: str, values, positive: tuple = ()) -> None:
    for i, v in enumerate(values):
        if not isinstance(v, (int, float)) or not math.isfinite(v):
            _fail(world, key, f"value {v!r} is not a finite number")
        if i in positive and v <= 0:
            _fail(world, key, f"value {v!r} must be > 0")


def _rectangles(world: World) -> list[tuple[list[float], int]]:
    """(cx, cy, hx, hy, cos, sin, height) of every wall and box, with its kind."""
    out = []
    for i, w in enumerate(world.walls):
        _finite(world, f"walls[{i}]", [*w.start, *w.end, w.thickness, w.height], positive=(4, 5))
        (x0, y0), (x1, y1) = w.start, w.end
        length = math.dist(w.start, w.end)
        if length == 0:
            _fail(world, f"walls[{i}]", "zero length")
        yaw = math.atan2(y1 - y0, x1 - x0)
        out.append(([(x0 + x1) / 2, (y0 + y1) / 2, length / 2 + w.thickness / 2, w.thickness / 2,
                     math.cos(yaw), math.sin(yaw), w.height], KIND_WALL))
    for i, o in enumerate(world.obstacles):
        if o.type == "cylinder":
            continue
        if o.type != "box":
            _fail(world, f"obstacles[{i}].type", f"{o.type!r} is not 'box' or 'cylinder'")
        _finite(world, f"obstacles[{i}]", [*o.center, *o.size, o.height, o.yaw], positive=(2, 3, 4))
        out.append(([o.center[0], o.center[1], o.size[0] / 2, o.size[1] / 2, math.cos(o.yaw), math.sin(o.yaw),
                     o.height], KIND_OBSTACLE))
    return out


def _cylinders(world: World) -> list[list[float]]:
    out = []
    for i, o in enumerate(world.obstacles):
        if o.type == "cylinder":
            _finite(world, f"obstacles[{i}]", [*o.center, o.radius, o.height], positive=(2, 3))
            out.append([o.center[0], o.center[1], o.radius, o.height])
    return out


def _route(world: World) -> tuple[np.ndarray, float]:
    """Segments (start x, y, unit dir x, y, length, cumulative length) and the total length."""
    pts = np.asarray(world.route, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[0] < 2 or pts.shape[1] != 2 or not np.isfinite(pts).all():
        _fail(world, "route", "needs at least 2 finite (x, y) points")
    if world.loop:
        pts = np.vstack([pts, pts[:1]])
    seg = np.diff(pts, axis=0)
    length = np.linalg.norm(seg, axis=1)
    keep = length > 0  # a loop whose last point repeats its first closes with a zero-length segment
    if not keep.any():
        _fail(world, "route", "has no segment of non-zero length")
    start, seg, length = pts[:-1][keep], seg[keep], length[keep]
    cum = np.concatenate([[0.0], np.cumsum(length)[:-1]])
    return np.column_stack([start, seg / length[:, None], length, cum]), float(length.sum())


def _sample_directions() -> np.ndarray:
    """The 42 unit directions: an icosahedron with poles on z (its vertices and edge midpoints)."""
    z, r = 1 / math.sqrt(5), 2 / math.sqrt(5)
    verts = [(0.0, 0.0, 1.0), (0.0, 0.0, -1.0)]
    verts += [(r * math.cos(math.radians(72 * k)), r * math.sin(math.radians(72 * k)), z) for k in range(5)]
    verts += [(r * math.cos(math.radians(36 + 72 * k)), r * math.sin(math.radians(36 + 72 * k)), -z) for k in range(5)]
    v = np.asarray(verts)
    dist = np.linalg.norm(v[:, None] - v[None], axis=-1)
    edge = dist[0, 2]  # the icosahedron's edge length: pole to ring
    i, j = np.nonzero(np.triu(np.isclose(dist, edge, rtol=1e-6), 1))
    mids = v[i] + v[j]
    return np.vstack([v, mids / np.linalg.norm(mids, axis=1, keepdims=True)])


def _cylinder_polygons(radius: float) -> tuple[tuple[np.ndarray, ...], tuple[np.ndarray, ...]]:
    """Bottom and top outlines of the solid pybullet draws for a cylinder at the origin, each as
    (outward normals (V, 2), offsets (V,), lift (V,)): ``lift`` is how much further along each
    normal the top outline reaches than the bottom one.

    The prism's vertex ``i`` lies at ``radius * (sin a_i, cos a_i)``, ``a_i = 2 pi i / 32``, once on
    the bottom and once on the top face. The drawn hull's vertices are, for each sample direction
    ``d``, the prism vertex furthest along ``d`` plus the margin times ``d``: a bottom vertex when
    ``d`` points down, a top one when it points up or level (the first of a tie, and the top
    vertex comes first). So the top outline has 20 corners and the bottom one 11, and the sides
    between them lean by up to a centimetre.
    """
    a = 2 * math.pi * np.arange(CYLINDER_PRISM_SIDES) / CYLINDER_PRISM_SIDES
    prism = radius * np.stack([np.sin(a), np.cos(a)], -1)
    bottom, top = [], []
    for d in _sample_directions():
        dxy = d[:2]
        best = prism[int(np.argmax(prism @ dxy))] if np.linalg.norm(dxy) > 1e-9 else prism[0]
        (bottom if d[2] < 0 else top).append(best + CYLINDER_VISUAL_MARGIN * dxy)
    bottom, top = _convex_hull(np.asarray(bottom)), _convex_hull(np.asarray(top))
    (bn, bo), (tn, to) = _edges(bottom), _edges(top)
    return (bn, bo, (bn @ top.T).max(1) - bo), (tn, to, to - (tn @ bottom.T).max(1))


def _edges(hull: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Outward normals and offsets of a counter-clockwise convex polygon's edges."""
    edges = np.roll(hull, -1, axis=0) - hull
    normals = np.stack([edges[:, 1], -edges[:, 0]], -1)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    return normals, np.einsum("ij,ij->i", normals, hull)


def _convex_hull(points: np.ndarray) -> np.ndarray:
    """Counter-clockwise convex hull (Andrew's monotone chain), collinear points dropped."""
    pts = sorted(set(map(tuple, np.round(points, 12))))

    def half(seq):
        out = []
        for p in seq:
            while len(out) >= 2 and _cross(out[-2], out[-1], p) <= 1e-15:
                out.pop()
            out.append(p)
        return out

    lower, upper = half(pts), half(reversed(pts))
    return np.asarray(lower[:-1] + upper[:-1])


def _cross(o, a, b) -> float:
    return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
