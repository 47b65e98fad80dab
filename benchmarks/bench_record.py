"""What recording to MCAP adds to the env's step time. Prints JSON.

    python benchmarks/bench_record.py [--world circular_corridor] [--steps 500] [--repeats 3]

step_ms: one expert step (choose, env.step) without recording; step_ms_recording: the same steps
each also written with the Recorder (16UC1 conversion, CDR, zstd chunks, flush) as run_teleop
does; overhead = step_ms_recording / step_ms - 1 (target <= 0.2). The two loops alternate
``--repeats`` times from the same seed and the medians are compared, so drift hits both alike.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import tempfile
import time
from pathlib import Path

from torchrl_explore.datasets import Recorder
from torchrl_explore.envs import CorridorEnv
from torchrl_explore.commands import TURN_SIGN
from torchrl_explore.teleop import Expert

TARGET = 0.20


def drive(env: CorridorEnv, expert: Expert, steps: int, rec: Recorder | None) -> float:
    """Seconds per step of ``steps`` expert steps from seed 0, recording each when ``rec`` is given."""
    r = env.robot_config
    obs, info = env.reset(seed=0)
    t0 = time.perf_counter()
    for k in range(steps):
        action = expert.act(info["pose"])
        if rec is not None:
            rec.write(k * 500_000_000, obs["depth"], action, r.linear_speed, TURN_SIGN[action] * r.angular_speed,
                      info["pose"])
        obs, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            obs, info = env.reset()
    return (time.perf_counter() - t0) / steps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--world", default="circular_corridor")
    parser.add_argument("--steps", type=int, default=500)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()

    env = CorridorEnv(args.world, max_episode_steps=args.steps + 1)
    expert = Expert(env.world)
    plain, recorded, sizes = [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.repeats):
            plain.append(drive(env, expert, args.steps, None))
            path = Path(tmp) / f"bench{i}.mcap"
            with Recorder(path, {"bench": True}) as rec:
                recorded.append(drive(env, expert, args.steps, rec))
            sizes.append(path.stat().st_size / args.steps)
    env.close()
    step, step_rec = statistics.median(plain), statistics.median(recorded)
    overhead = step_rec / step - 1
    print(json.dumps({
        "world": args.world, "steps": args.steps, "repeats": args.repeats,
        "step_ms": round(step * 1e3, 3), "step_ms_recording": round(step_rec * 1e3, 3),
        "overhead": round(overhead, 4), "target": TARGET, "within_target": overhead <= TARGET,
        "bytes_per_frame": round(statistics.median(sizes)),
        "machine": {"cpu_count": os.cpu_count(), "processor": platform.processor() or platform.machine(),
                    "python": platform.python_version()},
    }, indent=2))


if __name__ == "__main__":
    main()
