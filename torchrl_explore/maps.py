"""World maps and trajectories over them (matplotlib, Agg backend): what envs, datasets, worlds and
the run-folder plots draw on."""

from __future__ import annotations

import math
import os
from collections.abc import Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib import patches  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from .fileio import atomic_path  # noqa: E402
from .worlds import World  # noqa: E402

WALL_COLOR = "#6b6254"
OBSTACLE_COLOR = "#c0583f"
ROUTE_COLOR = "#3a7bd5"


def draw_world(ax, world: World, route: bool = True, starts: bool = True) -> None:
    """Draw walls, obstacles and (optionally) the route and start poses of ``world`` on ``ax``.

    Walls are drawn as the simulator builds them: rectangles ``thickness`` wide, extended by
    half their thickness past each end so that corners close.
    """
    for w in world.walls:
        (x0, y0), (x1, y1) = w.start, w.end
        yaw = math.atan2(y1 - y0, x1 - x0)
        half_len, half_t = w.length / 2 + w.thickness / 2, w.thickness / 2
        ax.add_patch(_rotated_rect(((x0 + x1) / 2, (y0 + y1) / 2), half_len, half_t, yaw, WALL_COLOR))
    for o in world.obstacles:
        if o.type == "box":
            ax.add_patch(_rotated_rect(o.center, o.size[0] / 2, o.size[1] / 2, o.yaw, OBSTACLE_COLOR))
        else:
            ax.add_patch(patches.Circle(o.center, o.radius, color=OBSTACLE_COLOR))
    if route:
        pts = list(world.route) + ([world.route[0]] if world.loop else [])
        ax.plot(*zip(*pts), "--", color=ROUTE_COLOR, lw=1, label="route")
    if starts:
        for x, y, yaw in world.start_poses:
            ax.annotate("", (x + 0.4 * math.cos(yaw), y + 0.4 * math.sin(yaw)), (x, y),
                        arrowprops={"arrowstyle": "->", "color": "green", "lw": 2})
    xmin, ymin, xmax, ymax = world.bounds()
    ax.set_xlim(xmin, xmax)
    ax.set_ylim(ymin, ymax)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")


def _rotated_rect(center, half_x: float, half_y: float, yaw: float, color) -> patches.Polygon:
    c, s = math.cos(yaw), math.sin(yaw)
    corners = [(sx * half_x, sy * half_y) for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
    return patches.Polygon([(center[0] + c * x - s * y, center[1] + s * x + c * y) for x, y in corners], color=color)


def world_figure(world: World, trajectories: Sequence[Sequence[tuple[float, float]]] = (),
                 labels: Sequence[str] | None = None, title: str | None = None) -> Figure:
    """A top-down map of ``world`` with optional trajectories (lists of (x, y)) over it."""
    xmin, ymin, xmax, ymax = world.bounds()
    aspect = (ymax - ymin) / (xmax - xmin)
    fig = Figure(figsize=(7, max(2.5, min(7 * aspect + 0.8, 9))))
    ax = fig.add_subplot()
    draw_world(ax, world)
    for i, traj in enumerate(trajectories):
        if len(traj):
            label = labels[i] if labels else None
            ax.plot(*zip(*traj), lw=1.5, label=label)
            ax.plot(*traj[-1], "kx")
    ax.set_title(title or world.name)
    if labels:
        ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    return fig


def save_figure(fig: Figure, path: str | os.PathLike, dpi: int = 110) -> None:
    """Save ``fig`` as PNG atomically and release it."""
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi, format="png")
    plt.close(fig)
