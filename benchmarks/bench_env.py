"""Env speed against the bare renderer, in one run. Prints JSON.

    python benchmarks/bench_env.py [--world circular_corridor] [--steps 1000]

bare_render_fps: getCameraImage alone at the env's resolution, from the same poses.
env_steps_per_s: CorridorEnv.step with the expert choosing actions (physics + render + rules).
split_ms: per-step time of physics (stepSimulation), render (depth frame), and the rest
(contacts, reward, info), measured on the same poses.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import numpy as np

from torchrl_explore.envs import CorridorEnv
from torchrl_explore.commands import TURN_SIGN
from torchrl_explore.teleop import Expert


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--world", default="circular_corridor")
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--native-downsample", type=int, default=1, help="4 renders 640x480 and down-samples")
    args = parser.parse_args()

    from torchrl_explore.sim import CameraConfig

    env = CorridorEnv(args.world, camera=CameraConfig(native_downsample=args.native_downsample),
                      max_episode_steps=args.steps + 1)
    expert = Expert(env.world)
    _, info = env.reset(seed=0)
    actions, poses = [], []
    t0 = time.perf_counter()
    for _ in range(args.steps):
        a = expert.act(info["pose"])
        actions.append(a)
        _, _, terminated, truncated, info = env.step(a)
        poses.append(tuple(info["pose"]))
        if terminated or truncated:
            _, info = env.reset()
    env_s = time.perf_counter() - t0

    t0 = time.perf_counter()
    for pose in poses:
        env.sim.camera.render(*pose)
    render_s = time.perf_counter() - t0

    env.reset(seed=0)
    r = env.robot_config
    t0 = time.perf_counter()
    for a in actions:
        env.sim.step(r.linear_speed, TURN_SIGN[a] * r.angular_speed)
    physics_s = time.perf_counter() - t0
    env.close()

    n = args.steps
    cam = env.sim.camera
    result = {
        "benchmark": "env",
        "machine": f"{platform.machine()}, {os.cpu_count()} cores",
        "world": args.world,
        "resolution": [cam.config.width, cam.config.height],
        "rendered_at": [cam.render_width, cam.render_height],
        "steps": n,
        "bare_render_fps": round(n / render_s, 1),
        "env_steps_per_s": round(n / env_s, 1),
        "ratio_env_to_render": round((n / env_s) / (n / render_s), 3),
        "split_ms": {
            "physics": round(1000 * physics_s / n, 3),
            "render": round(1000 * render_s / n, 3),
            "rules_and_overhead": round(1000 * (env_s - physics_s - render_s) / n, 3),
            "total": round(1000 * env_s / n, 3),
        },
        "expert_actions": np.bincount(actions, minlength=3).tolist(),
    }
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
