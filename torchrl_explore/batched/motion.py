"""Motion and contact of N robots at once: a measured per-command response, and geometry.

The pybullet robot is a differential drive on wheel velocity motors; one command runs for the
0.5 s control period. What it does in that time is, to within pybullet's own step-to-step
scatter, a fixed body-frame displacement that depends on the command and on the one before it
(a change of command takes a moment to reach the new wheel speeds; the first step from rest is
shorter). :data:`COMMAND_RESPONSE` holds those displacements, measured with
:func:`~torchrl_explore.batched.calibrate.measure_command_response`; a step applies one.

Contact is geometry: the base circle (the URDF's collision cylinder) against the walls' and boxes'
rectangles and the cylinders' circles, touching when closer than :data:`CONTACT_DISTANCE`.
"""

from __future__ import annotations

import torch

from ..worlds import wrap_angle
from .pack import KIND_WALL, PackedWorlds


#: Mean body-frame displacement (forward m, left m, turn rad) per (previous command, command);
#: rows: previous left, forward, right, at rest; columns: command left, forward, right.
#: Measured on pybullet 3.2.7 (60 Hz physics, RobotConfig() and SimConfig() defaults), 600
#: episodes x 30 random steps on an open floor; the nominal unicycle (0.125 m, 0.3 rad a step)
#: is within 2 mm and 0.01 rad of most entries but drifts 2 cm in 20 straight steps.
COMMAND_RESPONSE = (
    ((0.12396, 0.01812, 0.30477), (0.12664, 0.00159, 0.01337), (0.12507, -0.01380, -0.26685)),
    ((0.12438, 0.01659, 0.29126), (0.12677, 0.00006, 0.00029), (0.12453, -0.01651, -0.29138)),
    ((0.12507, 0.01387, 0.26688), (0.12670, -0.00152, -0.01339), (0.12406, -0.01808, -0.30538)),
    ((0.12025, 0.01601, 0.28360), (0.12073, 0.00039, 0.00309), (0.11989, -0.01586, -0.28195)),
)

#: The pybullet env reports a contact once the base is this close to a wall or obstacle, metres
#: (measured: reported at a 2.2 mm gap after a step, not at 3.3 mm).
CONTACT_DISTANCE = 0.0025


def step_poses(pose: torch.Tensor, previous: torch.Tensor, action: torch.Tensor, response: torch.Tensor) -> torch.Tensor:
    """Poses (N, 3) after one command each (or (..., 3) after (...) commands: the shield's
    look-ahead steps N robots' branches at once).

    Args:
        pose: (N, 3) x, y, yaw.
        previous: (N,) the command before (0-2) or :data:`~torchrl_explore.commands.REST`.
        action: (N,) the command, 0 left, 1 forward, 2 right.
        response: (4, 3, 3) :data:`COMMAND_RESPONSE` as a tensor on the poses' device.
    """
    d = response[previous, action]  # (N, 3)
    c, s = torch.cos(pose[..., 2]), torch.sin(pose[..., 2])
    x = pose[..., 0] + c * d[..., 0] - s * d[..., 1]
    y = pose[..., 1] + s * d[..., 0] + c * d[..., 1]
    yaw = wrap_angle(pose[..., 2] + d[..., 2])
    return torch.stack([x, y, yaw], -1)


def into_frame(points: torch.Tensor, step: torch.Tensor) -> torch.Tensor:
    """Points (N, ..., 2) of each robot's old frame in its frame after a displacement (N, 3: ahead,
    left, turn, as :data:`COMMAND_RESPONSE` gives them): what a robot's dead reckoning does to
    what it remembers."""
    shape = (-1,) + (1,) * (points.dim() - 2)
    dx, dy, turn = (step[:, i].reshape(shape) for i in range(3))
    x, y = points[..., 0] - dx, points[..., 1] - dy
    cos, sin = torch.cos(turn), torch.sin(turn)
    return torch.stack([cos * x + sin * y, cos * y - sin * x], -1)


def rectangle_distance(point: torch.Tensor, center: torch.Tensor, half: torch.Tensor, axis: torch.Tensor) -> torch.Tensor:
    """Signed distance (N, S) from points (N, M..., 2) to rectangles (N, S, 2): negative inside.

    ``point`` is (N, 2) or (N, M, 2); the result is (N, S) or (N, M, S).
    """
    if point.dim() == 3:
        center, half, axis = center[:, None], half[:, None], axis[:, None]
    rel = point[..., None, :] - center
    lx = (axis[..., 0] * rel[..., 0] + axis[..., 1] * rel[..., 1]).abs() - half[..., 0]
    ly = (-axis[..., 1] * rel[..., 0] + axis[..., 0] * rel[..., 1]).abs() - half[..., 1]
    outside = torch.hypot(lx.clamp(min=0), ly.clamp(min=0))
    return torch.where((lx > 0) | (ly > 0), outside, torch.maximum(lx, ly))


def circle_distance(point: torch.Tensor, center: torch.Tensor, radius: torch.Tensor) -> torch.Tensor:
    """Signed distance from points (N, 2) or (N, M, 2) to circles (N, S, 2) / (N, S)."""
    if point.dim() == 3:
        center, radius = center[:, None], radius[:, None]
    return torch.linalg.vector_norm(point[..., None, :] - center, dim=-1) - radius


def clearance(packed: PackedWorlds, index: torch.Tensor, xy: torch.Tensor) -> torch.Tensor:
    """Distance (N,) or (N, M) from positions (N, 2) / (N, M, 2) to the nearest wall or obstacle
    of worlds ``index`` (N,), negative inside one: the tensor form of ``worlds.clearance``, the
    start rule (which rounds a wall's ends: the segment's distance less half the thickness)."""
    return torch.minimum(*_kind_clearance(packed, index, xy, rounded_walls=True))


def contact(packed: PackedWorlds, index: torch.Tensor, xy: torch.Tensor, radius: float) -> torch.Tensor:
    """What each base (N,) of ``radius`` at ``xy`` (N, 2) touches: 0 nothing, 1 a wall, 2 an obstacle.

    A wall wins a tie, as in the pybullet env (it reports the first body touched; walls are built
    first).
    """
    walls, obstacles = _kind_clearance(packed, index, xy, rounded_walls=False)
    touch = CONTACT_DISTANCE + radius
    return torch.where(walls < touch, 1, torch.where(obstacles < touch, 2, 0))


def _kind_clearance(packed, index, xy, rounded_walls: bool):
    """(nearest wall, nearest obstacle) signed distances of positions, inf where there is none.

    Walls are the boxes pybullet builds, or with ``rounded_walls`` capsules around the segment.
    """
    center, half, axis = packed.rect_center[index], packed.rect_half[index], packed.rect_axis[index]
    rect = rectangle_distance(xy, center, half, axis)
    kind, valid = packed.rect_kind[index], packed.rect_valid[index]
    if xy.dim() == 3:
        kind, valid = kind[:, None], valid[:, None]
    if rounded_walls:
        # a wall's box is its segment extended by half the thickness: half[0] - half[1] is half its length
        segment = torch.stack([half[..., 0] - half[..., 1], torch.zeros_like(half[..., 1])], -1)
        thickness = half[..., 1] if xy.dim() == 2 else half[..., 1][:, None]
        rect = torch.where(kind == KIND_WALL, rectangle_distance(xy, center, segment, axis) - thickness, rect)
    walls = torch.where(valid & (kind == KIND_WALL), rect, torch.inf).amin(-1)
    boxes = torch.where(valid & (kind != KIND_WALL), rect, torch.inf).amin(-1)
    if packed.cyl_valid.shape[1] == 0:
        return walls, boxes
    circ = circle_distance(xy, packed.cyl_center[index], packed.cyl_radius[index])
    cvalid = packed.cyl_valid[index] if xy.dim() == 2 else packed.cyl_valid[index][:, None]
    return walls, torch.minimum(boxes, torch.where(cvalid, circ, torch.inf).amin(-1))
