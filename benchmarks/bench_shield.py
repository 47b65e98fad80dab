"""Cost of the depth-memory safety shield per step, beside the policy it guards. JSON.

    python benchmarks/bench_shield.py [--robots 1 16 64] [--steps 100] [--horizon 3] [--hold 5] [--no-onward]
        [--no-fill] [--shadow 0.3] [--no-carve]

For each number of robots: ``DepthShield`` (remember the frames, look ahead, choose) on frames of
complex_world from the batched backend, one torch thread, its memory full (16 frames driven
before the timing starts), median and p90 ms per step; beside it ``policy``, the shipped
explorer's CNN and Q-network on the same frames (``greedy_outputs``), so that the ratio reads as
what the shield adds to a step of driving.
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import numpy as np
import torch

from torchrl_explore.batched.env import BatchedCorridorEnv
from torchrl_explore.batched.evaluation import greedy_outputs
from torchrl_explore.commands import REST
from torchrl_explore.control.evaluation import GreedyPolicy
from torchrl_explore.control.run_folder import load_policy
from torchrl_explore.control.shield import DepthShield, ShieldConfig
from torchrl_explore.control.shipped import policy_path


def stats_ms(seconds: list[float]) -> dict:
    ms = 1e3 * np.asarray(seconds)
    return {"median": round(float(np.median(ms)), 3), "p90": round(float(np.percentile(ms, 90)), 3)}


def bench(robots: int, steps: int, config: ShieldConfig, policy: GreedyPolicy) -> dict:
    env = BatchedCorridorEnv("complex_world", num_envs=robots, seed=0, start="route", max_episode_steps=10_000)
    shield = DepthShield(config)
    td, last = env.reset(), torch.full((robots,), REST)
    shield_s, policy_s = [], []
    for step in range(16 + steps):
        t0 = time.perf_counter()
        out = greedy_outputs(policy, td["depth"], last)
        t1 = time.perf_counter()
        action = shield(td["depth"], out["action_value"], last)
        t2 = time.perf_counter()
        if step >= 16:
            policy_s.append(t1 - t0)
            shield_s.append(t2 - t1)
        td["action"] = last = action
        td = env.step(td)["next"]
    shield_ms, policy_ms = stats_ms(shield_s), stats_ms(policy_s)
    return {"robots": robots, "shield_ms": shield_ms, "policy_ms": policy_ms,
            "shield_over_policy": round(shield_ms["median"] / policy_ms["median"], 2)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", type=int, nargs="+", default=[1, 16, 64])
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--horizon", type=int, default=ShieldConfig.horizon)
    parser.add_argument("--hold", type=int, default=ShieldConfig.hold)
    parser.add_argument("--no-onward", action="store_true", help="without the onward rule (its cost: the difference)")
    parser.add_argument("--no-fill", action="store_true", help="without the points between neighbouring columns")
    parser.add_argument("--shadow", type=float, default=ShieldConfig.shadow, help="metres of shadow (0: none)")
    parser.add_argument("--no-carve", action="store_true", help="keep the guesses later frames see through")
    args = parser.parse_args()
    torch.set_num_threads(1)
    config = ShieldConfig(horizon=args.horizon, hold=args.hold, onward=not args.no_onward, fill=not args.no_fill,
                          shadow=args.shadow, carve=not args.no_carve)
    perception, actor, _ = load_policy(policy_path("explorer"))
    policy = GreedyPolicy(perception, actor)
    with torch.no_grad():
        results = [bench(n, args.steps, config, policy) for n in args.robots]
    print(json.dumps({"benchmark": "shield", "machine": platform.machine(), "threads": 1,
                      "config": config.to_dict(), "results": results}, indent=2))


if __name__ == "__main__":
    main()
