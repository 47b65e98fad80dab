"""How closely the batched ray caster reproduces the pybullet env's depth frames.

The reference frames come from the pybullet env's own camera code (``Simulation.depth`` with the
robot placed at each pose); the silhouette edges from pybullet's segmentation mask of the same
view: a pixel is on an edge when its 3 x 3 neighbourhood holds more than one surface (a body,
or the empty background). Used by the tests (which print the figures) and by the README's
account of the backend.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from ..worlds import Route, World, clearance


def sample_poses(world: World, n: int, rng: np.random.Generator, offset: float = 0.6, min_clearance: float = 0.2):
    """``n`` base poses near the route (up to ``offset`` m beside it), any heading, clear of walls."""
    route, poses = Route.of(world), []
    while len(poses) < n:
        x, y, _ = route.point_at(float(rng.uniform(0, route.length)))
        x, y = x + rng.uniform(-offset, offset), y + rng.uniform(-offset, offset)
        if clearance(world, (x, y)) >= min_clearance:
            poses.append((float(x), float(y), float(rng.uniform(-math.pi, math.pi))))
    return poses


def pybullet_frames(world: World, poses, camera=None) -> tuple[np.ndarray, np.ndarray]:
    """The pybullet env's depth frames (P, H, W) at ``poses`` and the silhouette edges (P, H, W)."""
    import pybullet as p

    from ..sim import CameraConfig, Simulation

    sim = Simulation(world, camera=camera or CameraConfig())
    cam = sim.camera
    depth, edges = [], []
    try:
        for pose in poses:
            sim.reset(*pose)
            depth.append(sim.depth())
            ex, ey, ez = cam.eye(*pose)
            view = p.computeViewMatrix([ex, ey, ez], [ex + math.cos(pose[2]), ey + math.sin(pose[2]), ez], [0, 0, 1])
            seg = p.getCameraImage(cam.render_width, cam.render_height, view, cam._projection,
                                   renderer=p.ER_TINY_RENDERER, physicsClientId=sim.client)[4]
            seg = np.asarray(seg).reshape(cam.render_height, cam.render_width)
            k = cam.config.native_downsample
            edges.append(_edges(seg)[::k, ::k] if k == 1 else _edges(seg).reshape(
                cam.config.height, k, cam.config.width, k).any(axis=(1, 3)))
    finally:
        sim.close()
    return np.stack(depth), np.stack(edges)


def _edges(seg: np.ndarray) -> np.ndarray:
    """Pixels whose 3 x 3 neighbourhood holds more than one segment."""
    padded = np.pad(seg, 1, mode="edge")
    h, w = seg.shape
    out = np.zeros(seg.shape, dtype=bool)
    for dy in (0, 1, 2):
        for dx in (0, 1, 2):
            out |= padded[dy:dy + h, dx:dx + w] != seg
    return out


def batched_frames(world: World, poses, camera=None, device="cpu") -> np.ndarray:
    """The batched ray caster's frames (P, H, W) at ``poses``."""
    from ..sim import CameraConfig
    from .pack import pack_worlds
    from .render import DepthRaycaster

    packed = pack_worlds([world], device)
    raycaster = DepthRaycaster(camera or CameraConfig(), device)
    pose = torch.tensor(poses, dtype=torch.float32, device=device)
    index = torch.zeros(len(poses), dtype=torch.long, device=device)
    return raycaster.render(pose, *packed.render_shapes(index)).cpu().numpy()


def agreement(ours: np.ndarray, reference: np.ndarray, edges: np.ndarray) -> dict:
    """The figures: share of pixels within 1 cm, and how far off the worst pixels are, off edges."""
    err = np.abs(ours.astype(np.float64) - reference)
    off = err[~edges]
    return {
        "frames": int(ours.shape[0]),
        "pixels": int(err.size),
        "within_1cm": float((err <= 0.01).mean()),
        "edge_share": float(edges.mean()),
        "off_edge_beyond_5cm": int((off > 0.05).sum()),
        "off_edge_beyond_1cm": int((off > 0.01).sum()),
        "off_edge_max_m": float(off.max()) if off.size else 0.0,
        "p999_m": float(np.quantile(err, 0.999)),
    }
