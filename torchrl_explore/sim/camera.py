"""Kinect-like depth camera rendered with pybullet's TinyRenderer.

Returns planar (z-buffer) depth in metres, as a Kinect does, not the distance along each ray.
"""

from __future__ import annotations

import math

import numpy as np
import pybullet as p

from .config import CameraConfig


class DepthCamera:
    """Renders metric depth from an eye pose on the ground plane.

    Args:
        client: the pybullet client id every call is made on.
        config: image size, field of view, mount and range.
    """

    def __init__(self, client: int, config: CameraConfig = CameraConfig()):
        if config.native_downsample < 1:
            raise ValueError(f"native_downsample must be >= 1, got {config.native_downsample}")
        self.client = client
        self.config = config
        self.render_width = config.width * config.native_downsample
        self.render_height = config.height * config.native_downsample
        self.vertical_fov_deg = vertical_fov(config.horizontal_fov_deg, config.width, config.height)
        self._projection = p.computeProjectionMatrixFOV(
            self.vertical_fov_deg, config.width / config.height, config.near, config.far
        )

    def eye(self, x: float, y: float, yaw: float) -> tuple[float, float, float]:
        """World position of the eye for a base pose (x, y, yaw)."""
        f = self.config.mount_forward
        return x + f * math.cos(yaw), y + f * math.sin(yaw), self.config.mount_height

    def render(self, x: float, y: float, yaw: float) -> np.ndarray:
        """Depth image (height, width) float32 metres, clamped to ``[near, max_range]``."""
        c = self.config
        ex, ey, ez = self.eye(x, y, yaw)
        view = p.computeViewMatrix(
            [ex, ey, ez], [ex + math.cos(yaw), ey + math.sin(yaw), ez], [0, 0, 1]
        )
        _, _, _, zbuf, _ = p.getCameraImage(
            self.render_width,
            self.render_height,
            view,
            self._projection,
            renderer=p.ER_TINY_RENDERER,
            flags=p.ER_NO_SEGMENTATION_MASK,
            physicsClientId=self.client,
        )
        zbuf = np.asarray(zbuf, dtype=np.float64).reshape(self.render_height, self.render_width)
        depth = c.far * c.near / (c.far - (c.far - c.near) * zbuf)
        np.minimum(depth, c.max_range, out=depth)
        k = c.native_downsample
        if k > 1:
            depth = depth.reshape(c.height, k, c.width, k).mean(axis=(1, 3))
        return depth.astype(np.float32)


def vertical_fov(horizontal_fov_deg: float, width: int, height: int) -> float:
    """Vertical field of view, degrees, of a pinhole camera with the given horizontal one."""
    half = math.radians(horizontal_fov_deg) / 2
    return math.degrees(2 * math.atan(math.tan(half) * height / width))
