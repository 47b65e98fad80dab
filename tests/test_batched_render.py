"""The batched ray caster against the pybullet env's own depth frames.

Fidelity as the backend promises it: over random poses in every built-in world, every world of
``data/worlds`` and random worlds, >= 99% of the depth pixels lie within 1 cm of pybullet's, and
no pixel away from a silhouette edge (pybullet's segmentation) is more than 5 cm off. The full
sweep (>= 1,000 poses) is marked slow; the default run checks 60 poses the same way.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from torchrl_explore.batched.fidelity import agreement, batched_frames, pybullet_frames, sample_poses
from torchrl_explore.batched.render import DepthRaycaster
from torchrl_explore.sim import CameraConfig
from torchrl_explore.worlds import builtin_worlds, load_world, parse_world
from torchrl_explore.worlds.generate import random_world

DATA_WORLDS = sorted((Path(__file__).parent.parent / "data" / "worlds").glob("*.json"))

#: Shapes the shipped worlds lack: boxes and cylinders lower than the camera (their tops are
#: seen), a thick low wall, a wall taller than the rest, a tall thin cylinder, rotated boxes.
FEATURES = {
    "name": "features",
    "walls": [{"from": [-3, -2], "to": [5, -2], "thickness": 0.3, "height": 0.6}, {"from": [5, -2], "to": [5, 2]},
              {"from": [5, 2], "to": [-3, 2], "height": 1.5}, {"from": [-3, 2], "to": [-3, -2], "thickness": 0.05},
              {"from": [0.5, -1.2], "to": [0.5, -0.4], "thickness": 0.1, "height": 0.25}],
    "obstacles": [{"type": "box", "center": [2, 0.8], "size": [0.5, 0.3], "yaw": 0.7, "height": 0.15},
                  {"type": "cylinder", "center": [2.5, -0.9], "radius": 0.3, "height": 0.2},
                  {"type": "cylinder", "center": [3.5, 0.5], "radius": 0.15, "height": 1.2},
                  {"type": "box", "center": [-1.5, 1.0], "size": [0.4, 0.8], "yaw": -0.4, "height": 0.5},
                  {"type": "box", "center": [1.2, 0.2], "size": [0.3, 0.3], "yaw": 0.0, "height": 0.3},
                  {"type": "cylinder", "center": [-1.0, -1.0], "radius": 0.4, "height": 0.35}],
    "start_poses": [[-2, 0, 0]], "route": [[-2.5, 0], [4.5, 0]], "loop": False,
}


def sweep_worlds(random_count: int):
    """Every built-in world, every data/worlds file, the features world and ``random_count`` random ones."""
    worlds = [load_world(w) for w in builtin_worlds()] + [load_world(p) for p in DATA_WORLDS]
    worlds.append(parse_world(FEATURES, source="<features>"))
    rng = np.random.default_rng(7)
    return worlds + [random_world(rng, name=f"random-{i}") for i in range(random_count)]


def sweep(worlds, poses_per_world: int, seed: int = 1) -> dict:
    """The agreement figures over all worlds, printed per world and in total."""
    rng = np.random.default_rng(seed)
    ours, ref, edges = [], [], []
    for world in worlds:
        poses = sample_poses(world, poses_per_world, rng, offset=1.2 if world.name == "features" else 0.6)
        r, e = pybullet_frames(world, poses)
        o = batched_frames(world, poses)
        print(world.name, json.dumps(agreement(o, r, e)))
        ours.append(o), ref.append(r), edges.append(e)
    total = agreement(np.concatenate(ours), np.concatenate(ref), np.concatenate(edges))
    print("all worlds:", json.dumps(total))
    return total


def check(figures: dict) -> None:
    assert figures["within_1cm"] >= 0.99, figures
    assert figures["off_edge_beyond_5cm"] == 0, figures


def test_depth_matches_pybullet_on_60_poses():
    worlds = sweep_worlds(random_count=2)
    figures = sweep(worlds, poses_per_world=-(-60 // len(worlds)))
    assert figures["frames"] >= 60
    check(figures)


@pytest.mark.slow
def test_depth_matches_pybullet_on_1000_poses():
    worlds = sweep_worlds(random_count=20)
    figures = sweep(worlds, poses_per_world=-(-1000 // len(worlds)), seed=2)
    assert figures["frames"] >= 1000
    check(figures)


def test_block_averaged_native_resolution_matches_pybullet():
    """``native_downsample=2``: render at 320 x 240 and block-average, as the pybullet camera does."""
    camera = CameraConfig(native_downsample=2)
    world = load_world("complex_world")
    poses = sample_poses(world, 4, np.random.default_rng(3))
    ref, edges = pybullet_frames(world, poses, camera)
    check(agreement(batched_frames(world, poses, camera), ref, edges))


def test_a_low_box_shows_its_top_and_the_wall_behind_it():
    """Heights honoured: above a box lower than the camera the wall behind is seen, and the box's top."""
    world = parse_world({"name": "low box", "walls": [{"from": [3, -2], "to": [3, 2]}],
                         "obstacles": [{"type": "box", "center": [1.5, 0], "size": [0.4, 1.0], "height": 0.2}],
                         "start_poses": [[0, 0, 0]], "route": [[0, 0], [1, 0]]})
    depth = batched_frames(world, [(0.0, 0.0, 0.0)])[0]
    column = depth[:, 80]
    wall, front, back = 2.95 - 0.1, 1.3 - 0.1, 1.7 - 0.1  # planar depth from the eye, 0.1 m ahead of the base
    assert np.isclose(column[30], wall, atol=1e-3)  # above the horizon: over the box, the wall
    assert np.isclose(column, front, atol=1e-3).sum() >= 5  # the box's front face
    assert ((column > front + 0.01) & (column < back)).sum() >= 3  # rows that look down onto its top
    ref, edges = pybullet_frames(world, [(0.0, 0.0, 0.0)])
    check(agreement(depth[None], ref, edges))


def test_render_is_deterministic_and_batch_independent():
    world = load_world("complex_world")
    poses = sample_poses(world, 6, np.random.default_rng(4))
    both = batched_frames(world, poses)
    assert np.array_equal(both, batched_frames(world, poses))
    assert np.array_equal(both[2], batched_frames(world, poses[2:3])[0])


def test_open_floor_is_floor_then_clamp():
    """Nothing in view: each row below the horizon reads the floor's planar depth, the rest 4.5 m."""
    world = parse_world({"name": "far", "walls": [{"from": [50, 50], "to": [51, 50]}],
                         "start_poses": [[0, 0, 0]], "route": [[0, 0], [1, 0]]})
    depth = batched_frames(world, [(0.0, 0.0, 1.0)])[0]
    raycaster = DepthRaycaster()
    floor = torch.where(raycaster.slope < 0, -0.3 / raycaster.slope, torch.tensor(np.inf)).clamp(max=4.5).numpy()
    assert np.allclose(depth, floor[:, None])
    assert np.isclose(depth[-1, 0], 0.3 / np.tan(np.radians(22.13)), rtol=2e-3)  # the bottom row: 2.46 h


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_cuda_render_matches_cpu():
    world = load_world("complex_world")
    poses = sample_poses(world, 16, np.random.default_rng(5))
    assert np.allclose(batched_frames(world, poses, device="cuda"), batched_frames(world, poses), atol=1e-4)


def _shown_by_brute_force(key, height, hides, eye_height, max_range):
    """Per column, the set of shapes that no nearer hiding shape as tall as the camera and as
    itself hides (at an equal distance: a tall shape of a lower index, or any for a low one)."""
    n, w, s = key.shape
    h = height.expand_as(key)
    tall = hides & (h >= eye_height)
    out = set()
    for i in range(n):
        for j in range(w):
            for a in range(s):
                if key[i, j, a] >= max_range:
                    continue
                hidden = any(tall[i, j, b] and h[i, j, b] >= h[i, j, a] and (
                    key[i, j, b] < key[i, j, a] or (key[i, j, b] == key[i, j, a] and (b < a or not tall[i, j, a])))
                    for b in range(s) if b != a)
                if not hidden:
                    out.add((i, j, a))
    return out


@pytest.mark.parametrize("passes", [0, 100], ids=["by_record", "by_level"])
def test_visible_shapes_are_those_no_nearer_taller_shape_hides(passes, monkeypatch):
    """Many distinct heights (random worlds in one batch), equal distances included; both ways
    of finding the tall shapes that show."""
    from torchrl_explore.batched import render
    from torchrl_explore.batched.render import _visible

    monkeypatch.setattr(render, "LEVEL_PASSES", passes)

    gen = torch.Generator().manual_seed(3)
    key = torch.randint(1, 12, (4, 7, 9), generator=gen).float() * 0.5  # ties on purpose
    key[0, 0] = 9.0  # a column beyond the range
    height = torch.rand(4, 1, 9, generator=gen) * 2
    hides = torch.rand(4, 7, 9, generator=gen) < 0.7
    shown, index, low = _visible(key, height, hides, eye_height=0.3, max_range=4.5)
    ours = {(int(i), int(j), int(index[i, j, k])) for i, j, k in torch.nonzero(shown).tolist()}
    assert ours == _shown_by_brute_force(key, height, hides, 0.3, 4.5)
    lower = height.expand_as(key).gather(-1, index) < 0.3
    assert not (shown & lower & ~low).any()  # a shape lower than the camera sits in a ``low`` slot


def test_a_batch_of_random_worlds_renders_each_world_as_alone():
    """Every world of a batch has its own heights; the batch changes no pixel of any of them."""
    worlds = [random_world(np.random.default_rng(s)) for s in range(4)]
    poses = [sample_poses(world, 1, np.random.default_rng(s))[0] for s, world in enumerate(worlds)]
    from torchrl_explore.batched.pack import pack_worlds

    packed = pack_worlds(worlds, "cpu")
    which = torch.arange(len(worlds))
    together = DepthRaycaster().render(torch.tensor(np.array(poses), dtype=torch.float32),
                                       *packed.render_shapes(which))
    for i, world in enumerate(worlds):
        assert np.array_equal(together[i].numpy(), batched_frames(world, [poses[i]])[0])


def _poses_around_shapes(world, rng, per_shape: int):
    """Poses aimed so that each shape's centre lies about at the field of view's edge (just inside
    or outside), from beside it to beyond ``max_range``; and poses anywhere, inside shapes too."""
    from torchrl_explore.batched.pack import pack_worlds

    packed, camera = pack_worlds([world]), CameraConfig()
    centres = torch.cat([packed.rect_center[0][packed.rect_valid[0]], packed.cyl_center[0][packed.cyl_valid[0]]]).numpy()
    edge = np.radians(camera.horizontal_fov_deg) / 2
    poses = []
    for centre in centres:
        for _ in range(per_shape):
            bearing, distance = rng.uniform(-np.pi, np.pi), rng.uniform(0.1, camera.max_range + 1.5)
            x, y = centre - distance * np.array([np.cos(bearing), np.sin(bearing)])
            yaw = bearing + rng.choice([-1, 1]) * (edge + rng.uniform(-0.15, 0.15))
            poses.append((float(x), float(y), float(yaw)))
    lo, hi = centres.min(0) - 1, centres.max(0) + 1
    poses += [(*map(float, rng.uniform(lo, hi)), float(rng.uniform(-np.pi, np.pi))) for _ in range(32)]
    return poses


def test_leaving_out_shapes_out_of_view_changes_no_pixel(monkeypatch):
    """Each camera draws only the shapes in its view (``DepthRaycaster._in_view``); drawing every
    shape gives the same frames to the bit, in every world (low boxes and walls, low and tall
    cylinders, random worlds, and those in one padded batch), at poses next to shapes, with
    shapes at the field of view's edge and about ``max_range`` away; and a fair share of the
    shapes is left out."""
    from torchrl_explore.batched.pack import pack_worlds

    rng, raycaster, kept = np.random.default_rng(8), DepthRaycaster(), []
    in_view = DepthRaycaster._in_view

    def counted(self, *args):
        keep = in_view(self, *args)
        kept.append((int(keep.sum()), keep.numel()))
        return keep

    def every(self, center, *args):
        return torch.ones(center.shape[:2], dtype=torch.bool)

    worlds = sweep_worlds(random_count=4)
    for batch in [[world] for world in worlds] + [worlds[-4:]]:
        poses, which = [], []
        for i, world in enumerate(batch):
            poses += sample_poses(world, 32, rng, offset=1.2, min_clearance=0.0) + _poses_around_shapes(world, rng, 6)
            which += [i] * (len(poses) - len(which))
        pose, shapes = torch.tensor(poses, dtype=torch.float32), pack_worlds(batch).render_shapes(torch.tensor(which))
        monkeypatch.setattr(DepthRaycaster, "_in_view", counted)
        culled = raycaster.render(pose, *shapes)
        monkeypatch.setattr(DepthRaycaster, "_in_view", every)
        assert torch.equal(culled, raycaster.render(pose, *shapes)), [world.name for world in batch]
    kept, shapes = np.sum(kept, 0)
    assert kept < 0.6 * shapes, (kept, shapes)
