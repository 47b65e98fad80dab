"""Builds a :class:`~torchrl_explore.worlds.World` into a pybullet client: floor, walls, obstacles."""

from __future__ import annotations

import math

import pybullet as p

from ..worlds import World

WALL_RGBA = (0.85, 0.82, 0.75, 1.0)
OBSTACLE_RGBA = (0.75, 0.35, 0.25, 1.0)
FLOOR_RGBA = (0.45, 0.45, 0.5, 1.0)


def build_world(client: int, world: World) -> dict[str, list[int]]:
    """Create the static bodies of ``world``; returns their ids by kind ("floor", "walls", "obstacles")."""
    # An infinite collision plane, drawn as a thin box over the world's extent (TinyRenderer has
    # no plane visual); its top face is z = 0, so the camera sees the floor where a Kinect would.
    xmin, ymin, xmax, ymax = world.bounds(margin=10.0)
    floor_col = p.createCollisionShape(p.GEOM_PLANE, physicsClientId=client)
    floor_vis = p.createVisualShape(
        p.GEOM_BOX, halfExtents=[(xmax - xmin) / 2, (ymax - ymin) / 2, 0.005],
        visualFramePosition=[(xmax + xmin) / 2, (ymax + ymin) / 2, -0.005], rgbaColor=FLOOR_RGBA,
        physicsClientId=client,
    )
    ids = {"floor": [p.createMultiBody(0, floor_col, floor_vis, physicsClientId=client)], "walls": [], "obstacles": []}
    for w in world.walls:
        (x0, y0), (x1, y1) = w.start, w.end
        # Each wall is lengthened by its thickness so that walls meeting at a corner leave no gap.
        half = [w.length / 2 + w.thickness / 2, w.thickness / 2, w.height / 2]
        yaw = math.atan2(y1 - y0, x1 - x0)
        ids["walls"].append(
            _static_box(client, half, [(x0 + x1) / 2, (y0 + y1) / 2, w.height / 2], yaw, WALL_RGBA)
        )
    for o in world.obstacles:
        pos = [o.center[0], o.center[1], o.height / 2]
        if o.type == "box":
            body = _static_box(client, [o.size[0] / 2, o.size[1] / 2, o.height / 2], pos, o.yaw, OBSTACLE_RGBA)
        else:
            col = p.createCollisionShape(p.GEOM_CYLINDER, radius=o.radius, height=o.height, physicsClientId=client)
            vis = p.createVisualShape(
                p.GEOM_CYLINDER, radius=o.radius, length=o.height, rgbaColor=OBSTACLE_RGBA, physicsClientId=client
            )
            body = p.createMultiBody(0, col, vis, pos, physicsClientId=client)
        ids["obstacles"].append(body)
    return ids


def _static_box(client: int, half_extents, position, yaw: float, rgba) -> int:
    col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half_extents, physicsClientId=client)
    vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half_extents, rgbaColor=rgba, physicsClientId=client)
    orn = p.getQuaternionFromEuler([0, 0, yaw])
    return p.createMultiBody(0, col, vis, position, orn, physicsClientId=client)
