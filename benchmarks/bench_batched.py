"""The batched backend's speed beside the pybullet env's, in one run. Prints JSON.

    python benchmarks/bench_batched.py                          # everything below, on the CPU
    python benchmarks/bench_batched.py --sizes 1 64 --threads 1 --worlds circular_corridor
    python benchmarks/bench_batched.py --device cuda --sizes 1024 4096   # on a GPU machine

Per world (``--worlds``) and torch thread count (``--threads``):

- ``cnn_alone``: the frozen perception CNN (``make_perception_transform``), ms per frame one at a
  time and ``CPU_CHUNK`` (8) at a time, as the transform maps a batch on a CPU: with the CNN,
  neither env can step faster than this.
- ``pybullet``: the pybullet env as the trainer uses it (TorchRL ``GymEnv``, random commands,
  ``step_and_maybe_reset``), env steps/s without and with the CNN mapping each new frame, and
  its bare render (``getCameraImage``) frames/s at route starts.
- ``batched``: for each N of ``--sizes``, ``BatchedCorridorEnv(world, N)`` the same way (env
  steps/s counts every sub-env's step), without and with the CNN (once per batch: the N new
  frames and those of restarted episodes, chunked by the transform itself), and the bare ray caster's
  frames/s at N poses at a time.
- ``ratio_at_64``: batched env steps/s at N = 64 over the pybullet env's, without and with the CNN.

Each of these is measured in ``--rounds`` rounds (pybullet, then the batched sizes, each round),
and the medians are reported, with each round's ratios (``ratio_at_64_per_round``).

Also: ``world_size``: the same at N = 64 in corridors of about 10, 50 and 200 shapes (one
thread); ``memory``: peak resident memory of a process that runs N = 256 sub-envs with the CNN,
beside one that only imports (each in a fresh process); ``open3d``: Open3D's
``RaycastingScene`` (Embree; the ``bench`` extra) casting the same rays at the same poses, its
frames/s and its agreement with ours; ``cuda``: with ``--device cuda``, the same at the
``--sizes`` on the GPU. The machine's load average is reported before and after: on a shared
machine read the ratios (measured in one run) rather than the rates.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import resource
import subprocess
import sys
import time

import numpy as np
import torch
from tensordict import TensorDict

from torchrl_explore.batched import BatchedCorridorEnv
from torchrl_explore.batched.pack import pack_worlds
from torchrl_explore.transforms import CPU_CHUNK
from torchrl_explore.worlds import load_world, parse_world


def _timed_env(env, steps: int, perception=None, seed: int = 0) -> float:
    """Seconds for ``steps`` steps with random commands (after a warm-up of 2).

    With ``perception`` (the frozen CNN's Compose) every step also maps its new frames: the N
    next frames and the first frames of the episodes that restarted, in one call (the transform
    maps them a few at a time on a CPU, as in training).
    """
    gen = torch.Generator().manual_seed(seed)
    td = env.reset()
    n = env.batch_size[0] if env.batch_size else 1
    shape = (n,) if env.batch_size else ()

    def step(td):
        td["action"] = torch.randint(3, shape, generator=gen).to(env.device)
        out, td = env.step_and_maybe_reset(td)
        if perception is not None:
            frames = out["next", "depth"].reshape(-1, *out["next", "depth"].shape[-2:])
            restarted = out["next", "done"].reshape(-1)
            frames = torch.cat([frames, td["depth"].reshape(frames.shape)[restarted]])
            perception(TensorDict({"depth": frames}, [frames.shape[0]]))
        return td

    for _ in range(2):
        td = step(td)
    start = time.perf_counter()
    for _ in range(steps):
        td = step(td)
    if env.device.type == "cuda":
        torch.cuda.synchronize()
    return time.perf_counter() - start


def _perception(device="cpu"):
    from torchrl_explore.transforms import make_perception_transform

    return make_perception_transform(del_keys=True).to(device)


def cnn_rate(frames: int = 64) -> dict:
    """The frozen CNN alone, ms per frame, one frame at a time and ``CPU_CHUNK`` at a time."""
    perception = _perception()
    out = {}
    for size in (1, CPU_CHUNK):
        batch = TensorDict({"depth": torch.rand(size, 120, 160) * 4.5}, [size])
        perception(batch.clone())
        start = time.perf_counter()
        for _ in range(max(1, frames // size)):
            perception(batch.clone())
        out[f"ms_per_frame_batch_{size}"] = round(1000 * (time.perf_counter() - start) / (max(1, frames // size) * size), 2)
    return out


def pybullet_rates(world, steps: int) -> dict:
    from torchrl_explore.envs import make_gym_env

    env = make_gym_env(world, start="route")
    bare = steps / _timed_env(env, steps)
    cnn = steps / _timed_env(env, steps, _perception())
    env.close()
    return {"env_steps_per_s": round(bare, 1), "env_steps_per_s_cnn": round(cnn, 1),
            "render_fps": round(_pybullet_render_rate(world, steps), 1)}


def _pybullet_render_rate(world, frames: int) -> float:
    from torchrl_explore.sim import Simulation

    sim = Simulation(load_world(world) if isinstance(world, str) else world)
    poses = _poses(world, frames)
    try:
        start = time.perf_counter()
        for pose in poses:
            sim.camera.render(*pose)
        return frames / (time.perf_counter() - start)
    finally:
        sim.close()


def _poses(world, n: int, seed: int = 0) -> list:
    """Route starts, the way episodes begin: n poses near the route, clear of the walls."""
    env = BatchedCorridorEnv(world, num_envs=n, start="route", seed=seed)
    return [tuple(p) for p in env.reset()["info", "pose"].tolist()]


def batched_rates(world, n: int, steps: int, device: str = "cpu") -> dict:
    env = BatchedCorridorEnv(world, num_envs=n, device=device, start="route")
    bare = n * steps / _timed_env(env, steps)
    cnn_steps = max(3, steps // 4)  # the CNN makes each step slower: time fewer
    cnn = n * cnn_steps / _timed_env(env, cnn_steps, _perception(device))
    return {"env_steps_per_s": round(bare, 1), "env_steps_per_s_cnn": round(cnn, 1),
            "render_fps": round(_render_rate(world, n, steps, device), 1)}


def _render_rate(world, n: int, reps: int, device: str = "cpu") -> float:
    env = BatchedCorridorEnv(world, num_envs=n, device=device, start="route")
    pose = env.reset()["info", "pose"]
    shapes = env.packed.render_shapes(torch.zeros(n, dtype=torch.long, device=device))
    env.raycaster.render(pose, *shapes)
    start = time.perf_counter()
    for _ in range(reps):
        env.raycaster.render(pose, *shapes)
    if device == "cuda":
        torch.cuda.synchronize()
    return n * reps / (time.perf_counter() - start)


def _steps_for(n: int, budget: int) -> int:
    """Batched steps so that about ``budget`` sub-env steps are timed (at most 300 steps)."""
    return max(3, min(300, budget // n))


def corridor_with_shapes(count: int) -> dict:
    """A 2 m wide rectangular ring corridor with pillars along its walls: about ``count`` shapes."""
    lx, ly, width = 12.0, 8.0, 2.0
    outer = [(-width / 2, -width / 2), (lx + width / 2, -width / 2), (lx + width / 2, ly + width / 2),
             (-width / 2, ly + width / 2)]
    inner = [(width / 2, width / 2), (lx - width / 2, width / 2), (lx - width / 2, ly - width / 2),
             (width / 2, ly - width / 2)]
    walls = [{"from": list(r[i]), "to": list(r[(i + 1) % 4])} for r in (outer, inner) for i in range(4)]
    centre = [(0, 0), (lx, 0), (lx, ly), (0, ly)]
    pillars, k = [], max(0, count - len(walls))
    perimeter = 2 * (lx + ly)
    for i in range(k):
        s = perimeter * (i + 0.5) / k
        (x, y), side = _along(centre, s), 1 if i % 2 else -1
        dx, dy = _direction(centre, s)
        off = side * (width / 2 - 0.12)  # against the wall, leaving 1.5 m to drive through
        cx, cy = x - dy * off, y + dx * off
        if math.dist((cx, cy), (1.0, 0.0)) < 0.6:  # keep the start pose clear
            continue
        if i % 3:
            pillars.append({"type": "cylinder", "center": [cx, cy], "radius": 0.07, "height": 0.6})
        else:
            pillars.append({"type": "box", "center": [cx, cy], "size": [0.14, 0.14], "yaw": 0.3, "height": 0.5})
    return {"name": f"pillars-{count}", "walls": walls, "obstacles": pillars, "start_poses": [[1.0, 0.0, 0.0]],
            "route": [list(p) for p in centre], "loop": True}


def _along(points, s):
    for i in range(len(points)):
        a, b = np.array(points[i], float), np.array(points[(i + 1) % len(points)], float)
        length = float(np.linalg.norm(b - a))
        if s <= length:
            return tuple(a + (b - a) * s / length)
        s -= length
    return tuple(points[0])


def _direction(points, s):
    for i in range(len(points)):
        a, b = np.array(points[i], float), np.array(points[(i + 1) % len(points)], float)
        length = float(np.linalg.norm(b - a))
        if s <= length:
            return tuple((b - a) / length)
        s -= length
    return (1.0, 0.0)


def world_size_scaling(budget: int) -> list:
    rows = []
    for count in (10, 50, 200):
        world = parse_world(corridor_with_shapes(count), source=f"<{count} shapes>")
        shapes = len(world.walls) + len(world.obstacles)
        from torchrl_explore.envs import CorridorEnv

        ref = CorridorEnv(world, start="route")
        ref.reset(seed=0)
        start = time.perf_counter()
        steps = 150
        rng = np.random.default_rng(0)
        for _ in range(steps):
            _, _, term, trunc, _ = ref.step(int(rng.integers(3)))
            if term or trunc:
                ref.reset()
        pyb = steps / (time.perf_counter() - start)
        ref.close()
        env = BatchedCorridorEnv(world, num_envs=64, start="route")
        n_steps = _steps_for(64, budget)
        ours = 64 * n_steps / _timed_env(env, n_steps)
        rows.append({"shapes": shapes, "pybullet_env_steps_per_s": round(pyb, 1),
                     "pybullet_render_fps": round(_pybullet_render_rate(world, 150), 1),
                     "batched_env_steps_per_s_n64": round(ours, 1),
                     "batched_render_fps_n64": round(_render_rate(world, 64, n_steps), 1)})
    return rows


MEMORY_PROBE = """
import resource, sys, torch
torch.set_num_threads(1)
from torchrl_explore.batched import BatchedCorridorEnv
if sys.argv[1] == "run":
    from torchrl.envs import TransformedEnv
    from torchrl_explore.transforms import make_perception_transform
    env = TransformedEnv(BatchedCorridorEnv(sys.argv[2], num_envs=int(sys.argv[3]), start="route"),
                         make_perception_transform(del_keys=True))
    td = env.reset()
    for _ in range(20):
        td["action"] = torch.randint(3, (int(sys.argv[3]),))
        _, td = env.step_and_maybe_reset(td)
print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
"""


def peak_memory(world: str, n: int) -> dict:
    def probe(*args) -> float:
        out = subprocess.run([sys.executable, "-c", MEMORY_PROBE, *args], capture_output=True, text=True, check=True)
        return int(out.stdout.strip().splitlines()[-1]) / 1024  # ru_maxrss: KiB on Linux

    base, run = probe("import"), probe("run", world, str(n))
    return {"world": world, "num_envs": n, "peak_rss_mb": round(run, 1), "import_only_rss_mb": round(base, 1),
            "env_and_cnn_mb": round(run - base, 1)}


def open3d_comparison(world_name: str, n: int, reps: int) -> dict:
    """Open3D's RaycastingScene on the same rays: walls and boxes as box meshes, cylinders as the
    solids pybullet draws (our outlines), the floor as a large quad; planar depth, clamped."""
    try:
        import open3d as o3d
    except ImportError as e:
        return {"available": False, "why": f"open3d is not importable ({e}); pip install -e .[bench]"}
    world = load_world(world_name)
    env = BatchedCorridorEnv(world, num_envs=n, start="route")
    pose = env.reset()["info", "pose"]
    shapes = env.packed.render_shapes(torch.zeros(n, dtype=torch.long))
    ours = env.raycaster.render(pose, *shapes).numpy()
    scene = o3d.t.geometry.RaycastingScene()
    for vertices, triangles in _meshes(world, env.packed):
        scene.add_triangles(o3d.core.Tensor(vertices.astype(np.float32)), o3d.core.Tensor(triangles.astype(np.uint32)))
    rays, forward = _rays(env.raycaster, pose)
    tensor = o3d.core.Tensor(rays)
    scene.cast_rays(tensor)
    start = time.perf_counter()
    for _ in range(reps):
        hit = scene.cast_rays(tensor)
    seconds = (time.perf_counter() - start) / reps
    t = hit["t_hit"].numpy()  # along unit rays
    theirs = np.minimum(t * forward, env.camera_config.max_range).reshape(ours.shape)
    err = np.abs(theirs - ours)
    return {"available": True, "version": o3d.__version__, "frames": n, "rays_per_frame": rays.shape[0] // n,
            "open3d_fps": round(n / seconds, 1), "ours_fps_same_poses": round(_render_rate(world_name, n, reps), 1),
            "agreement_within_1cm": round(float((err <= 0.01).mean()), 5)}


def _meshes(world, packed):
    """Triangle meshes (vertices, triangles) of the floor, the walls and boxes, and the cylinders."""
    yield (np.array([[-100, -100, 0], [100, -100, 0], [100, 100, 0], [-100, 100, 0]], float),
           np.array([[0, 1, 2], [0, 2, 3]]))
    rect = [t[0].numpy() for t in (packed.rect_center, packed.rect_half, packed.rect_axis, packed.rect_height,
                                    packed.rect_valid)]
    for (cx, cy), (hx, hy), (c, s), h, ok in zip(*rect):
        if ok:
            corners = [(cx + c * x - s * y, cy + s * x + c * y) for x, y in ((-hx, -hy), (hx, -hy), (hx, hy), (-hx, hy))]
            yield _prism(corners, corners, h)
    n = packed.cyl_valid.shape[1]
    for j in range(n):
        if packed.cyl_valid[0, j]:
            bottom = _polygon(packed.cyl_normals[0, j].numpy(), packed.cyl_offsets[0, j].numpy())
            top = _polygon(packed.cyl_top_normals[0, j].numpy(), packed.cyl_top_offsets[0, j].numpy())
            yield _hull_mesh(bottom, top, float(packed.cyl_height[0, j]))


def _polygon(normals, offsets):
    """Corners of a convex polygon from its edges' half-planes (consecutive edges meet at a corner)."""
    return [tuple(np.linalg.solve(np.stack([normals[i - 1], normals[i]]), [offsets[i - 1], offsets[i]]))
            for i in range(len(normals))]


def _prism(bottom, top, height):
    k = len(bottom)
    v = np.array([(x, y, 0.0) for x, y in bottom] + [(x, y, height) for x, y in top])
    tri = [[0, i, i + 1] for i in range(1, k - 1)] + [[k, k + i + 1, k + i] for i in range(1, k - 1)]
    tri += [[i, (i + 1) % k, k + (i + 1) % k] for i in range(k)] + [[i, k + (i + 1) % k, k + i] for i in range(k)]
    return v, np.array(tri)


def _hull_mesh(bottom, top, height):
    """The convex hull of a bottom and a top outline, triangulated by a 3D hull of the corners."""
    import open3d as o3d

    points = np.array([(x, y, 0.0) for x, y in bottom] + [(x, y, height) for x, y in top])
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    hull, _ = cloud.compute_convex_hull()
    return np.asarray(hull.vertices), np.asarray(hull.triangles)


def _rays(raycaster, pose):
    """(N * H * W, 6) unit rays through our pixel grid, and each ray's cosine to the camera axis."""
    cam = raycaster.camera
    eye = raycaster.eye(pose).numpy()
    yaw = pose[:, 2].numpy()
    fwd = np.stack([np.cos(yaw), np.sin(yaw)], -1)
    left = np.stack([-fwd[:, 1], fwd[:, 0]], -1)
    lateral, slope = raycaster.lateral.numpy(), raycaster.slope.numpy()
    d2 = fwd[:, None, None, :] + lateral[None, None, :, None] * left[:, None, None, :]  # (N, 1, W, 2)
    d = np.concatenate([np.broadcast_to(d2, (len(yaw), len(slope), len(lateral), 2)),
                        np.broadcast_to(slope[None, :, None, None], (len(yaw), len(slope), len(lateral), 1))], -1)
    norm = np.linalg.norm(d, axis=-1, keepdims=True)
    unit = d / norm
    origin = np.broadcast_to(np.concatenate([eye, np.full((len(yaw), 1), cam.mount_height)], -1)[:, None, None, :],
                             unit.shape)
    rays = np.concatenate([origin, unit], -1).reshape(-1, 6).astype(np.float32)
    return rays, (1.0 / norm).reshape(-1)  # planar depth = t / |d| since d's forward component is 1


def cuda_rates(worlds, sizes, budget: int) -> dict:
    if not torch.cuda.is_available():
        return {"available": False, "why": "no CUDA device on this machine"}
    out = {"available": True, "device": torch.cuda.get_device_name(0), "worlds": {}}
    for world in worlds:
        rows = {}
        for n in sizes:
            torch.cuda.reset_peak_memory_stats()
            env = BatchedCorridorEnv(world, num_envs=n, device="cuda", start="route")
            steps = max(10, budget // n)
            rate = n * steps / _timed_env(env, steps)
            cnn = n * max(3, steps // 4) / _timed_env(env, max(3, steps // 4), _perception("cuda"))
            rows[str(n)] = {"env_steps_per_s": round(rate, 1), "env_steps_per_s_cnn": round(cnn, 1),
                            "render_fps": round(_render_rate(world, n, steps, "cuda"), 1),
                            "peak_gpu_mb": round(torch.cuda.max_memory_allocated() / 2**20, 1)}
        out["worlds"][world] = rows
    return out


def measure_world(world: str, threads: int, args) -> dict:
    """``--rounds`` rounds, each the pybullet env then the batched env at every size: the machine's
    speed drifts, so each ratio is taken within a round, and the medians are reported."""
    from tqdm import tqdm

    torch.set_num_threads(threads)
    rounds = []
    bar = tqdm(total=args.rounds * (2 + len(args.sizes)), desc=f"{world}, {threads} thread(s)", unit="part", file=sys.stderr)
    for _ in range(args.rounds):
        row = {"cnn_alone": cnn_rate()}
        bar.update()
        row["pybullet"] = pybullet_rates(world, args.pybullet_steps)
        bar.update()
        row["batched"] = {}
        for n in args.sizes:
            row["batched"][str(n)] = batched_rates(world, n, _steps_for(n, args.budget))
            bar.update()
        if "64" in row["batched"]:
            b, p = row["batched"]["64"], row["pybullet"]
            row["ratio_at_64"] = {"env": b["env_steps_per_s"] / p["env_steps_per_s"],
                                  "env_cnn": b["env_steps_per_s_cnn"] / p["env_steps_per_s_cnn"]}
        rounds.append(row)
    bar.close()
    return _medians(rounds) | {"rounds": len(rounds), "ratio_at_64_per_round": [
        {k: round(v, 1) for k, v in r["ratio_at_64"].items()} for r in rounds if "ratio_at_64" in r]}


def _medians(rows: list):
    """The median over rounds of every number in nested dicts of the same shape."""
    first = rows[0]
    if isinstance(first, dict):
        return {k: _medians([r[k] for r in rows]) for k in first}
    return round(float(np.median(rows)), 2 if abs(float(np.median(rows))) < 10 else 1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--worlds", nargs="+", default=["circular_corridor", "complex_world"])
    parser.add_argument("--sizes", nargs="+", type=int, default=[1, 16, 64, 256])
    parser.add_argument("--threads", nargs="+", type=int, default=[1, 2])
    parser.add_argument("--budget", type=int, default=6400,
                        help="sub-env steps timed per batched measurement (6,400: 100 timed steps at N = 64)")
    parser.add_argument("--rounds", type=int, default=3, help="measurement rounds (medians reported)")
    parser.add_argument("--pybullet-steps", type=int, default=300)
    parser.add_argument("--device", default="cpu", help="cpu, or cuda: the CUDA section at --sizes")
    parser.add_argument("--skip", nargs="*", default=[], choices=["worlds", "world_size", "memory", "open3d"])
    args = parser.parse_args()

    report = {"benchmark": "batched", "machine": f"{platform.machine()}, {os.cpu_count()} cores",
              "torch": torch.__version__, "load_average_start": [round(x, 2) for x in os.getloadavg()]}
    if args.device == "cuda":
        report["cuda"] = cuda_rates(args.worlds, args.sizes, args.budget * 20)
    elif "worlds" not in args.skip:
        report["worlds"] = {}
        for world in args.worlds:
            report["worlds"][world] = {str(t): measure_world(world, t, args) for t in args.threads}
    if args.device != "cuda":
        torch.set_num_threads(1)
        if "world_size" not in args.skip:
            report["world_size"] = world_size_scaling(args.budget)
        if "memory" not in args.skip:
            report["memory"] = peak_memory(args.worlds[-1], 256)
        if "open3d" not in args.skip:
            report["open3d"] = open3d_comparison(args.worlds[-1], 64, 5)
    report["load_average_end"] = [round(x, 2) for x in os.getloadavg()]
    print(json.dumps(report, indent=2))
    ratios = [(w, t, row["ratio_at_64"]) for w, rows in report.get("worlds", {}).items() for t, row in rows.items()
              if "ratio_at_64" in row]
    print("bench_batched: " + "; ".join(f"{w} {t} thread(s): {r['env']}x env, {r['env_cnn']}x with the CNN at N=64"
                                        for w, t, r in ratios), file=sys.stderr)


if __name__ == "__main__":
    main()
