"""``render_mode="rgb_array"``: a top-down map with the robot, its trail and the camera frustum."""

from __future__ import annotations

import math

import numpy as np
from matplotlib import patches
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from ..maps import draw_world
from ..sim import DepthCamera
from ..worlds import World


class TopDownRenderer:
    """Draws the static map once; each frame only moves the robot, trail and frustum artists."""

    def __init__(self, world: World, camera: DepthCamera, size_px: int = 480):
        xmin, ymin, xmax, ymax = world.bounds()
        aspect = (ymax - ymin) / (xmax - xmin)
        self.fig = Figure(figsize=(size_px / 80, max(size_px * aspect, 160) / 80), dpi=80)
        self.canvas = FigureCanvasAgg(self.fig)
        ax = self.fig.add_axes([0, 0, 1, 1])
        draw_world(ax, world, starts=False)
        ax.set_axis_off()
        self.camera = camera
        self.frustum_len = min(camera.config.max_range, 1.5)
        self.half_fov = math.radians(camera.config.horizontal_fov_deg) / 2
        (self.trail,) = ax.plot([], [], color="tab:orange", lw=1.5)
        self.frustum = patches.Polygon(np.zeros((3, 2)), closed=True, alpha=0.25, color="tab:cyan")
        self.body = patches.Circle((0, 0), 0.176, color="#222222")
        (self.heading,) = ax.plot([], [], color="white", lw=2)
        for artist in (self.frustum, self.body):
            ax.add_patch(artist)

    def draw(self, pose, trail) -> np.ndarray:
        """RGB frame (H, W, 3) uint8 of the robot at ``pose`` with ``trail`` [(x, y), ...]."""
        x, y, yaw = pose
        ex, ey, _ = self.camera.eye(x, y, yaw)
        L, h = self.frustum_len, self.half_fov
        self.frustum.set_xy([(ex, ey), (ex + L * math.cos(yaw + h), ey + L * math.sin(yaw + h)),
                             (ex + L * math.cos(yaw - h), ey + L * math.sin(yaw - h))])
        self.body.center = (x, y)
        self.heading.set_data([x, x + 0.17 * math.cos(yaw)], [y, y + 0.17 * math.sin(yaw)])
        xs, ys = zip(*trail) if len(trail) else ((), ())
        self.trail.set_data(xs, ys)
        self.canvas.draw()
        return np.asarray(self.canvas.buffer_rgba())[..., :3].copy()

    def close(self) -> None:
        self.fig.clear()
