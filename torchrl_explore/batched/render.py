"""The depth camera as a 2.5D ray caster: one 2D ray per image column, a height test per row.

The worlds are vertical extrusions of convex shapes standing on a flat floor and the camera is
level, so every pixel of a column lies in one vertical plane, and the planar depth of a point in
it is its distance along the camera axis. Per column we intersect the 2D ray with every shape
(entry and exit depth), keep the shapes that some row can see (a nearer shape at least as tall
as both the camera and the farther one hides it from every row), and per row paint the nearest
shape whose side face the row's ray meets between the floor and the shape's top, the top face
of shapes lower than the camera, or the floor. Readings beyond ``max_range`` are clamped.

The pixel grid is pybullet's TinyRenderer's: column ``c`` samples the normalised device
coordinate ``x = 2 c / W - 1``, image row ``r`` samples ``y = 1 - 2 (r + 1) / H`` (TinyRenderer
samples integer screen positions and flips the image vertically), so the frames agree with the
pybullet env's pixel for pixel, not only on average.

Every step is a tensor operation over all N cameras, W columns and S shapes (or N x W x H
pixels); the only Python loops run over the few shapes a column can see at once. S is not the
world's count but the most any camera keeps: first each camera keeps only the shapes whose
bounding box overlaps its view (the triangle between the outer columns' rays out to
``max_range``, with a centimetre to spare). That is conservative: a shape outside it meets no
ray, or only beyond ``max_range``, where it reads no nearer than every pixel already does (the floor
and the empty view are clamped there), so the frames are the same to the bit and the cost grows
with the shapes in view rather than the world's. Boxes cover a run of rows per column, painted
through a lookup table of row masks; the columns that see a solid whose sides lean (pybullet's
cylinders) are gathered and traced row by row.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch

from ..sim.camera import vertical_fov
from ..sim.config import CameraConfig


#: A slot whose upright sides show in at most this share of the batch's columns is painted on
#: those columns only, gathered (cheaper than a pass over every pixel of the batch).
SPARSE = 0.3


#: How far (m) outside the view a shape may reach and still be drawn: far above the float32
#: rounding of the per-column intersections, so the view test never drops a shape a column meets.
VIEW_SLACK = 0.01


class Boxes(NamedTuple):
    """N x S upright boxes (walls, box obstacles): rectangles extruded from the floor."""

    center: torch.Tensor  #: (N, S, 2)
    half: torch.Tensor  #: (N, S, 2) half extents along the box's own axes
    axis: torch.Tensor  #: (N, S, 2) (cos, sin) of the box's yaw
    height: torch.Tensor  #: (N, S) metres
    valid: torch.Tensor  #: (N, S) bool: False for padding

    def bounds(self):
        """Centre, half extents and axis of a box around each shape (itself), for the view test."""
        return self.center, self.half, self.axis


class Solids(NamedTuple):
    """N x S convex solids between a bottom outline on the floor and a top outline at ``height``.

    Outlines are half-planes ``normal . p <= offset``. ``lift`` is, for each edge of an outline,
    how much further along that edge's normal the top outline reaches than the bottom one. The
    cross-section at a height in between is the blend of the two outlines, so the sides lean:
    this is how pybullet draws a cylinder (see ``pack.py``).
    """

    normals: torch.Tensor  #: (N, S, E, 2) bottom outline
    offsets: torch.Tensor  #: (N, S, E)
    lift: torch.Tensor  #: (N, S, E)
    top_normals: torch.Tensor  #: (N, S, E', 2) top outline
    top_offsets: torch.Tensor  #: (N, S, E')
    top_lift: torch.Tensor  #: (N, S, E')
    height: torch.Tensor  #: (N, S) metres
    valid: torch.Tensor  #: (N, S) bool: False for padding
    center: torch.Tensor  #: (N, S, 2) centre of a circle around both outlines
    radius: torch.Tensor  #: (N, S) its radius

    def bounds(self):
        """Centre, half extents and axis of a box around each shape (the square around its
        circle), for the view test."""
        one = torch.ones_like(self.radius)
        return self.center, torch.stack([self.radius, self.radius], -1), torch.stack([one, 0 * one], -1)


def column_lateral(camera: CameraConfig, k: int = 1) -> torch.Tensor:
    """(W k,) float32: the leftward offset per metre of depth of each column's ray, column 0 the
    image's left (TinyRenderer's sampling: normalised x = 2 c / W - 1), at k times the frame's width."""
    w = camera.width * k
    cols = torch.arange(w, dtype=torch.float64)
    tan_h = math.tan(math.radians(camera.horizontal_fov_deg) / 2)
    return (-(2 * cols / w - 1) * tan_h).to(torch.float32)


def row_slope(camera: CameraConfig, k: int = 1) -> torch.Tensor:
    """(H k,) float32: the upward slope per metre of depth of each row's ray, row 0 the image's top."""
    h = camera.height * k
    rows = torch.arange(h, dtype=torch.float64)
    tan_v = math.tan(math.radians(vertical_fov(camera.horizontal_fov_deg, camera.width, camera.height)) / 2)
    return ((1 - 2 * (rows + 1) / h) * tan_v).to(torch.float32)


def row_background(camera: CameraConfig, k: int = 1) -> torch.Tensor:
    """(H k,) float32: what each row of a level camera reads with nothing in the way: the floor
    (rows below the centre), clamped to ``max_range``, or ``max_range`` (rows above it)."""
    slope = row_slope(camera, k)
    floor = torch.where(slope < 0, -camera.mount_height / slope, torch.full_like(slope, math.inf))
    return floor.clamp(max=camera.max_range)


class DepthRaycaster:
    """Renders (N, H, W) float32 planar depth in metres for N camera poses at once.

    Args:
        camera: the pybullet env's camera settings (size, field of view, mount, range, and
            ``native_downsample``: render k times larger and block-average, as pybullet does).
        device: where the per-pixel constants live (the poses and shapes must be there too).
    """

    def __init__(self, camera: CameraConfig = CameraConfig(), device="cpu"):
        if camera.native_downsample < 1:
            raise ValueError(f"native_downsample must be >= 1, got {camera.native_downsample}")
        self.camera = camera
        self.device = torch.device(device)
        k = camera.native_downsample
        w, h = camera.width * k, camera.height * k
        self.tan_h = math.tan(math.radians(camera.horizontal_fov_deg) / 2)
        self.tan_v = math.tan(math.radians(vertical_fov(camera.horizontal_fov_deg, camera.width, camera.height)) / 2)
        #: leftward offset per metre of depth of each column's ray (column 0 is the image's left)
        self.lateral = column_lateral(camera, k).to(device)
        #: upward slope per metre of depth of each row's ray (row 0 is the image's top)
        self.slope = row_slope(camera, k).to(device)
        self.rows = torch.arange(h, device=device)
        #: what each row sees with nothing in the way: the floor, clamped, or nothing (max range)
        self.background = row_background(camera, k).to(device)
        r, cos, sin = camera.max_range, 1 / math.hypot(1, self.tan_h), self.tan_h / math.hypot(1, self.tan_h)
        #: the view's triangle (see :meth:`_in_view`): its corners and the normals of its edges
        #: (forward, out of either side), in the camera's (forward, left) frame
        self._view_corners = torch.tensor([[0.0, 0.0], [r, r * self.tan_h], [r, -r * self.tan_h]], device=device)
        self._view_edges = torch.tensor([[1.0, 0.0], [-sin, cos], [-sin, -cos]], device=device)
        # Row masks as lookup tables (0 on the rows a run covers, inf elsewhere): one table of every
        # run while it is small (7 MB at 120 rows), else "from row lo" plus "up to row hi".
        bound = torch.arange(-1, h + 1, device=device)[:, None]
        self._from_table = torch.where(self.rows[None, :] < bound, math.inf, 0.0)
        self._to_table = torch.where(self.rows[None, :] > bound, math.inf, 0.0)
        self._run_table = None
        if h <= 160:
            self._run_table = (self._from_table[:, None, :] + self._to_table[None, :, :]).reshape(-1, h)

    def eye(self, pose: torch.Tensor) -> torch.Tensor:
        """Eye (x, y) of base poses (N, 3): ``mount_forward`` ahead of the base centre."""
        f = self.camera.mount_forward
        return pose[:, :2] + f * torch.stack([torch.cos(pose[:, 2]), torch.sin(pose[:, 2])], -1)

    def render(self, pose: torch.Tensor, boxes: Boxes, solids: Solids | None = None) -> torch.Tensor:
        """Depth frames (N, H, W) of base poses (N, 3) among boxes and solids (N per-env copies)."""
        cam = self.camera
        h = cam.mount_height
        eye = self.eye(pose)
        fwd = torch.stack([torch.cos(pose[:, 2]), torch.sin(pose[:, 2])], -1)
        left = torch.stack([-fwd[:, 1], fwd[:, 0]], -1)
        culled = self._cull([boxes] if solids is None else [boxes, solids], eye, fwd, left)
        boxes, solids = culled[0], culled[1] if solids is not None else None
        parts = [_box_hits(boxes, eye, fwd, left, self.lateral)]
        planes = None  # per column and solid: the side planes that bound it, traced row by row
        if solids is not None and solids.valid.shape[1] > 0:
            *part, planes = _solid_hits(solids, eye, fwd, left, self.lateral, h, cam.max_range)
            parts.append(part)
        key, top_in, top_out, height, hides = (torch.cat(p, -1) for p in zip(*parts))
        shown, index, low = _visible(key, height, hides, eye_height=h, max_range=cam.max_range)
        height = height.expand_as(key)
        near, top_in, top_out, height = (v.gather(-1, index) for v in (key, top_in, top_out, height))
        solid = shown & (index >= boxes.valid.shape[1])
        # TinyRenderer clips at the near plane; nothing real is that close to the eye in any case
        near = near.clamp(min=cam.near)
        lo, hi = self._row_runs(shown & ~solid, near, height)
        # Painted column by column (N, W, H), then turned into an image: each pixel keeps the
        # nearest side that covers it, the floor, or the clamp.
        depth = self.background.expand(pose.shape[0], self.lateral.shape[0], -1)
        upright = shown & ~solid
        share = upright.flatten(0, 1).float().mean(0).tolist()  # of the columns, per slot
        depth = depth.clone()
        for k in range(near.shape[-1]):
            if share[k] > SPARSE:  # most columns: one pass over the whole batch
                torch.minimum(depth, self._runs(lo[..., k], hi[..., k]).add_(near[..., k, None]), out=depth)
            elif share[k] > 0:  # a few columns: gathered, painted, put back
                n, w = torch.nonzero(upright[..., k], as_tuple=True)
                side = self._runs(lo[n, w, k], hi[n, w, k]).add_(near[n, w, k, None])
                depth[n, w] = torch.minimum(depth[n, w], side)
            n, w = torch.nonzero(solid[..., k], as_tuple=True)
            if n.numel():
                side = _trace_side(planes[n, w, index[n, w, k] - boxes.valid.shape[1]], self.slope, h, height[n, w, k])
                depth[n, w] = torch.minimum(depth[n, w], side)
        for k in torch.nonzero(low)[:, 0].tolist():  # tops of shapes the camera looks down on: z = height
            d = (height[..., k, None] - h) / self.slope
            seen = shown[..., k, None] & (self.slope < 0) & (d >= top_in[..., k, None]) & (d <= top_out[..., k, None])
            torch.where(seen, torch.minimum(depth, d), depth, out=depth)
        depth = depth.transpose(1, 2)  # (N, H, W), a view: whoever stores it makes the copy once
        if cam.native_downsample > 1:
            depth = torch.nn.functional.avg_pool2d(depth[:, None], cam.native_downsample)[:, 0]
        return depth

    def _cull(self, shapes: list, eye, fwd, left) -> list:
        """Of each set of shapes (:class:`Boxes`, :class:`Solids`), only those that each camera
        can see (:meth:`_in_view`), moved to the front of their rows in their order and padded to
        the most any camera sees: the per-column work then grows with the shapes in view, not
        with the world."""
        bounds = (torch.cat(b, 1) for b in zip(*(s.bounds() for s in shapes)))
        keep = torch.cat([s.valid for s in shapes], 1) & self._in_view(*bounds, eye, fwd, left)
        keep = keep.split([s.valid.shape[1] for s in shapes], 1)
        sizes = torch.stack([k.sum(1).amax() for k in keep]).tolist()  # the one host sync
        # where some camera sees every slot, nothing is saved: the shapes stay as they are
        return [s if size == k.shape[1] else _compact(s, k, size) for s, k, size in zip(shapes, keep, sizes)]

    def _in_view(self, center, half, axis, eye, fwd, left) -> torch.Tensor:
        """Whether each box (N, S) overlaps its camera's view: the triangle from the eye between
        the outer columns' rays out to ``max_range`` planar depth.

        A box outside it meets no column's ray, or only beyond ``max_range``, where it cannot
        change a pixel: every pixel reads at most ``max_range`` (the floor and the empty view are
        clamped), a shape there no less, and each pixel keeps the nearest reading. Nor can it
        hide a shape that would show (one it hides is farther still). The test is the
        separating-axis one (the triangle's three edge normals, the box's two axes), exact but
        for ``VIEW_SLACK``.
        """
        frame = torch.stack([fwd, left], 1)[:, None]  # (N, 1, 2, 2): world -> (forward, left)
        c = (frame @ (center - eye[:, None])[..., None])[..., 0]
        axes = torch.stack([axis, torch.stack([-axis[..., 1], axis[..., 0]], -1)], -1)
        sides = frame @ axes  # (N, S, 2, 2): the box's axes (columns) in the camera's frame
        normals = torch.cat([self._view_edges.expand(*c.shape[:2], 3, 2), sides.transpose(-1, -2)], -2)  # (N, S, 5, 2)
        span = normals @ self._view_corners.T  # (N, S, 5, 3): the triangle's corners on each axis
        mid = (normals @ c[..., None])[..., 0]
        reach = ((normals @ sides).abs() * half[..., None, :]).sum(-1)  # the box's half width on each axis
        return ((mid - reach <= span.amax(-1) + VIEW_SLACK) & (mid + reach >= span.amin(-1) - VIEW_SLACK)).all(-1)

    def _runs(self, lo: torch.Tensor, hi: torch.Tensor) -> torch.Tensor:
        """(..., H) float: 0 on the rows ``lo`` to ``hi`` (in [-1, H]), inf elsewhere."""
        rows = self.rows.shape[0]
        if self._run_table is not None:
            return torch.nn.functional.embedding((lo + 1) * (rows + 2) + (hi + 1), self._run_table)
        start = torch.nn.functional.embedding(lo + 1, self._from_table)
        return start.add_(torch.nn.functional.embedding(hi + 1, self._to_table))

    def _row_runs(self, shown, near, height):
        """First and last image row (int64) in which each upright side, ``near`` away, shows."""
        h, half = self.camera.mount_height, self.rows.shape[0] / 2
        # row r sees slope (1 - 2 (r + 1) / H) tan_v: the top edge at slope (height - h) / near,
        # the foot at slope -h / near
        lo = torch.ceil(half * (1 - (height - h) / (near * self.tan_v)) - 1)
        hi = torch.floor(half * (1 + h / (near * self.tan_v)) - 1)
        limit = float(self.rows.shape[0])
        lo = torch.where(shown, lo, limit).clamp(-1, limit)  # an empty slot paints nothing
        hi = torch.where(shown, hi, -1.0).clamp(-1, limit)
        return lo.long(), hi.long()


def _compact(shapes, keep: torch.Tensor, size: int):
    """The shapes ``keep`` (N, S) marks, first in each row in their order (ties between equally
    near shapes still go to the lower index), padded to ``size`` with invalid ones."""
    order = torch.sort((~keep).to(torch.uint8), dim=1, stable=True).indices[:, :size]
    rows = torch.arange(keep.shape[0], device=keep.device)[:, None]
    return type(shapes)(*(field[rows, order] for field in shapes._replace(valid=keep)))


def _box_hits(g: Boxes, eye, fwd, left, lateral):
    """Per column and box (N, W, S): entry depth (inf for a miss), entry and exit, height (N, 1,
    S), and whether it hides what is behind it (every box it meets: its side spans the floor to
    its top)."""
    rel = eye[:, None, :] - g.center  # (N, S, 2), in the world frame
    cos, sin = g.axis[..., 0], g.axis[..., 1]

    def local(v):  # world vector -> box frame (N, S, 2)
        return torch.stack([cos * v[..., 0] + sin * v[..., 1], -sin * v[..., 0] + cos * v[..., 1]], -1)

    o, f, l = local(rel), local(fwd[:, None, :]), local(left[:, None, :])
    inv = 1.0 / torch.addcmul(f[:, None], lateral[None, :, None, None], l[:, None])  # (N, W, S, 2)
    t1 = (-g.half - o)[:, None] * inv
    t2 = (g.half - o)[:, None] * inv
    f_in = torch.minimum(t1, t2).amax(-1)
    f_out = torch.maximum(t1, t2).amin(-1)
    hit = g.valid[:, None, :] & (f_in <= f_out) & (f_out > 0)
    f_in = torch.where(hit, f_in.clamp(min=0), math.inf)
    return f_in, f_in, f_out, g.height[:, None, :], hit


def _solid_hits(g: Solids, eye, fwd, left, lateral, eye_height: float, max_range: float):
    """Per column and solid (N, W, S): entry depth at the eye's height (inf for a miss), the top
    outline's entry and exit, the height (N, 1, S), whether it hides what is behind it (the ray meets
    both outlines, so every height between: near a silhouette it meets only some rows); and last
    the side planes (N, W, S, 4, 3) that bound the solid along the column's ray (see
    :func:`_trace_side`).

    Only the rays that pass through a solid's bounding circle are traced against its outlines.
    """
    N, W, S = eye.shape[0], lateral.shape[0], g.valid.shape[1]
    key, t_in, t_out = (torch.full((N, W, S), math.inf, device=eye.device) for _ in range(3))
    planes = torch.zeros((N, W, S, 4, 3), device=eye.device)
    full = torch.zeros((N, W, S), dtype=torch.bool, device=eye.device)
    direction = fwd[:, None, :] + lateral[None, :, None] * left[:, None, :]  # (N, W, 2)
    rel = eye[:, None, :] - g.center  # (N, S, 2)
    a = (direction * direction).sum(-1)[:, :, None]
    b = torch.einsum("nwk,nsk->nws", direction, rel)
    c = ((rel * rel).sum(-1) - g.radius * g.radius)[:, None, :]
    disc = b * b - a * c
    root = disc.clamp(min=0).sqrt()
    near = g.valid[:, None, :] & (disc >= 0) & (-b + root > 0) & ((-b - root) < max_range * a)
    n, w, s = torch.nonzero(near, as_tuple=True)
    if n.numel():
        d, e, height = direction[n, w], eye[n], g.height[n, s]
        b_in, b_out, b_planes = _outline(g.normals[n, s], g.offsets[n, s], g.lift[n, s], e, d, height,
                                         eye_height, 0.0)
        u_in, u_out, u_planes = _outline(g.top_normals[n, s], g.top_offsets[n, s], g.top_lift[n, s], e, d, height,
                                         eye_height, height)
        side = torch.cat([b_planes, u_planes], 1)  # (M, 4, 3)
        entry = torch.maximum(side[:, 0, 0] / side[:, 0, 1], side[:, 2, 0] / side[:, 2, 1])  # at the eye's height
        b_hit, u_hit = (b_in <= b_out) & (b_out > 0), (u_in <= u_out) & (u_out > 0)
        key[n, w, s] = torch.where(b_hit | u_hit, entry.clamp(min=0), math.inf)
        t_in[n, w, s], t_out[n, w, s], planes[n, w, s], full[n, w, s] = u_in, u_out, side, b_hit & u_hit
    return key, t_in, t_out, g.height[:, None, :], full, planes


def _outline(normals, offsets, lift, eye, direction, height, eye_height: float, level):
    """For M rays and one convex outline each (M, E) at height ``level`` (0 or the top): entry and
    exit depth in the outline's plane, and the planes (M, 2, 3) of the side through its entry and
    its exit edge (see :func:`_trace_side`)."""
    den = torch.einsum("mek,mk->me", normals, direction)
    room = offsets - torch.einsum("mek,mk->me", normals, eye)  # >= 0: the eye is on the inner side
    t = room / den
    f_in, enter = torch.where(den < 0, t, -math.inf).max(-1, keepdim=True)
    f_out, leave = torch.where(den > 0, t, math.inf).min(-1, keepdim=True)
    edge = torch.cat([enter, leave], -1)
    # the side through an edge: normal . p <= offset + lift * (z - level) / height, on the ray
    # eye + f direction at height z = eye_height + slope f:
    # f (den - slope * lift / height) <= room + (eye_height - level) * lift / height
    den, room, rise = den.gather(-1, edge), room.gather(-1, edge), lift.gather(-1, edge) / height[:, None]
    shift = eye_height - (level[:, None] if torch.is_tensor(level) else level)
    return f_in[:, 0], f_out[:, 0], torch.stack([room + shift * rise, den, rise], -1)


def _trace_side(planes: torch.Tensor, slope: torch.Tensor, eye_height: float, height: torch.Tensor) -> torch.Tensor:
    """Depth (M, H) where each row's ray meets a solid's side, inf where it misses.

    ``planes`` (M, 4, 3): for each side plane ``(c, den, rise)`` the ray at slope ``s`` is on its
    inner side where ``f (den - s rise) <= c``: a lower bound on ``f`` where the factor is
    negative (the ray goes in), an upper one where positive. The ray is inside from the farthest
    lower bound to the nearest upper bound; it shows there if that is between floor and top.
    """
    c, den, rise = (planes[..., i, None] for i in range(3))  # (M, 4, 1)
    factor = den - slope * rise  # (M, 4, H)
    t = c / factor
    f_in = torch.where(factor < 0, t, -math.inf).amax(1)
    f_out = torch.where(factor > 0, t, math.inf).amin(1)
    z = eye_height + slope * f_in
    seen = (f_in <= f_out) & (f_in > 0) & (z >= 0) & (z <= height[:, None])
    return torch.where(seen, f_in, math.inf)


#: Up to this many distinct heights of shapes as tall as the camera in a batch, the tall shapes
#: that show are found with one pass per height (the built-in worlds have 1-3); more (a batch of
#: random worlds has dozens) with one sort per column instead.
LEVEL_PASSES = 6


def _visible(key, height, hides, eye_height: float, max_range: float):
    """The shapes each column can see, as (N, W, K) slots of shape indices.

    A shape is hidden from every row of a column by any nearer one that ``hides`` (its side spans
    the column from the floor up) and is at least as tall as the camera and as itself; one beyond
    ``max_range`` reads as the clamp anyway. So of the shapes that hide and are at least as tall
    as the camera, only those taller than every nearer one can show (:func:`_tall_by_level`,
    :func:`_tall_by_record`). The other shapes (lower than the camera, or solids seen at their
    silhouette) that no such nearer one hides get slots too, as many as the column with the most
    of them needs; ``low`` marks the slots that may hold a shape lower than the camera (their
    tops can show).

    ``key`` and ``hides`` are per column and shape (N, W, S), ``height`` per shape (N, 1, S).

    Returns:
        shown (N, W, K) bool, index (N, W, K) into the shapes, low (K,) bool
    """
    levels = torch.unique(height[height >= eye_height])
    height = height.expand_as(key)
    tall = hides & (height >= eye_height)
    find = _tall_by_level if len(levels) <= LEVEL_PASSES else _tall_by_record
    shown, index, bound_height, bound_near = find(key, height, tall, levels, max_range)
    shown, indices, low = [shown], [index], [False] * shown.shape[-1]
    others = ~tall & (key < max_range)
    if bool(others.any()):
        if bound_height.shape[-1]:  # the nearest tall shape at least as tall as a shape (and the camera) hides it
            first = torch.searchsorted(bound_height.contiguous(), height.clamp(min=eye_height).contiguous())  # (N, W, S)
            others &= key < torch.cat([bound_near, torch.full_like(key[..., :1], math.inf)], -1).gather(-1, first)
        extra = int(others.sum(-1).max())  # slots enough for the column that needs the most
        if extra:
            near, index = torch.where(others, key, math.inf).topk(extra, dim=-1, largest=False)
            seen = torch.isfinite(near)
            lower = seen & (height.gather(-1, index) < eye_height)
            shown.append(seen)
            indices.append(index)
            low += lower.flatten(0, 1).any(0).tolist()
    return torch.cat(shown, -1), torch.cat(indices, -1), torch.tensor(low, dtype=torch.bool)


def _tall_by_level(key, height, tall, levels, max_range):
    """The tall shapes that show, one pass per height level: the nearest tall shape at least that
    tall (shown once, in the tallest level it is nearest for).

    Returns:
        shown, index (N, W, L) slots; bound_height, ascending heights (L,) or per column
        (N, W, L), and bound_near (N, W, L): the nearest tall shape at least that tall, for
        :func:`_visible`'s other shapes.
    """
    shown, indices, bests = [], [], []
    for level in levels.flip(0).tolist():  # tallest first
        best, index = torch.where(tall & (height >= level), key, math.inf).min(-1, keepdim=True)
        if indices:  # the same shape as the next-taller level's slot: shown in this one only
            shown[-1] &= indices[-1] != index
        shown.append(best < max_range)
        indices.append(index)
        bests.append(best)
    if not indices:
        empty = key[..., :0]
        return empty.bool(), empty.long(), levels.to(key.dtype), empty
    return torch.cat(shown, -1), torch.cat(indices, -1), levels.to(key.dtype), torch.cat(bests[::-1], -1)


def _tall_by_record(key, height, tall, levels, max_range):
    """The tall shapes that show, by one sort per column: nearest first (a tie: the lower index
    first), those taller than every nearer one (the column's "records", a few however many
    heights the batch has). Returns what :func:`_tall_by_level` does, with the records as bounds."""
    near, order = torch.where(tall & (key < max_range), key, math.inf).sort(dim=-1, stable=True)
    tall_height = torch.where(torch.isfinite(near), height.gather(-1, order), -math.inf)
    before = torch.cat([torch.full_like(tall_height[..., :1], -math.inf), tall_height.cummax(-1).values[..., :-1]], -1)
    record = torch.isfinite(near) & (tall_height > before)
    count = int(record.sum(-1).max()) if record.numel() else 0
    slot = torch.sort((~record).to(torch.uint8), dim=-1, stable=True).indices[..., :count]  # the records, in order
    shown = record.gather(-1, slot)
    bound_height = torch.where(shown, tall_height.gather(-1, slot), math.inf)
    return shown, order.gather(-1, slot), bound_height, torch.where(shown, near.gather(-1, slot), math.inf)
