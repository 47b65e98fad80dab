"""Perception CNN speed, and env + CNN transform against the bare env, in one run. Prints JSON.

    python benchmarks/bench_perception.py [--env-id torchrl_explore/StraightCorridor-v0]
                                          [--steps 300] [--checkpoint perception.pt]

cnn_ms_per_frame: ``PerceptionNet.features`` on preprocessed frames, batch 1 and batched.
transform_ms_per_frame: the whole ``make_perception_transform`` Compose (preprocess + CNN) on a
TensorDict of one raw frame, as an env step pays it.
bare_render_fps: the env's depth camera alone, from the poses of the bare rollout.
bare_env_steps_per_s / perception_env_steps_per_s: TorchRL ``GymEnv`` rollouts of random actions
(resets included), without and with the CNN transform, same seed.
Every timing is the best of ``--rounds`` (alternating bare / perception for the envs): this is a
shared machine and a single round can be several times slower for reasons of its own.
Without ``--checkpoint`` the shipped weights are used if present, else random weights (the speed
does not depend on the values).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import torch
from tensordict import TensorDict

import torchrl_explore  # noqa: F401  (registers the ids)
from torchrl_explore.perception import PerceptionNet, load_checkpoint, preprocess_depth
from torchrl_explore.perception.checkpoint import SHIPPED_PERCEPTION
from torchrl_explore.transforms import make_perception_transform


def per_call_s(fn, repeats: int, rounds: int = 5, warmup: int = 3) -> float:
    """Seconds per call of ``fn``: the best of ``rounds`` means over ``repeats`` calls (the least
    disturbed by other load on a shared machine), after ``warmup`` untimed calls."""
    for _ in range(warmup):
        fn()
    best = float("inf")
    for _ in range(rounds):
        t0 = time.perf_counter()
        for _ in range(repeats):
            fn()
        best = min(best, (time.perf_counter() - t0) / repeats)
    return best


def rollout_steps_per_s(env, steps: int) -> tuple[float, list]:
    """Steps/s of a random-action rollout (resets included) and the visited base poses."""
    from torchrl.envs import TransformedEnv

    base = env.base_env if isinstance(env, TransformedEnv) else env
    poses = []
    env.set_seed(0)
    td = env.reset()
    t0 = time.perf_counter()
    for _ in range(steps):
        _, td = env.step_and_maybe_reset(env.rand_action(td))
        poses.append(base._env.unwrapped.sim.pose())
    return steps / (time.perf_counter() - t0), poses


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env-id", default="torchrl_explore/StraightCorridor-v0")
    parser.add_argument("--steps", type=int, default=300, help="env steps per rollout")
    parser.add_argument("--batch", type=int, nargs="+", default=[8, 32], help="batch sizes of the batched CNN timings")
    parser.add_argument("--rounds", type=int, default=3, help="alternating rounds of each timing; the best is kept")
    parser.add_argument("--checkpoint", default=None, help="perception checkpoint (default: shipped or random)")
    args = parser.parse_args()

    from torchrl.envs import GymEnv, TransformedEnv

    if args.checkpoint:
        net, weights = load_checkpoint(args.checkpoint), args.checkpoint
    elif SHIPPED_PERCEPTION.is_file():
        net, weights = load_checkpoint(SHIPPED_PERCEPTION), str(SHIPPED_PERCEPTION)
    else:
        net, weights = PerceptionNet().eval(), "random (no shipped weights yet)"
    net.requires_grad_(False)

    cnn_ms = {}
    for batch in (1, *args.batch):
        x = preprocess_depth(torch.rand(batch, 120, 160) * 4.5, net.config)
        with torch.no_grad():
            cnn_ms[f"batch_{batch}"] = round(1000 * per_call_s(lambda: net.features(x), max(3, 64 // batch), args.rounds) / batch, 3)
    transform = make_perception_transform(net)
    frame = torch.rand(120, 160) * 4.5
    transform_ms = 1000 * per_call_s(lambda: transform(TensorDict(depth=frame.clone())), 50, args.rounds)

    bare = GymEnv(args.env_id, categorical_action_encoding=True)
    env = TransformedEnv(GymEnv(args.env_id, categorical_action_encoding=True), make_perception_transform(net))
    # Alternate the two envs and keep each one's best round, so that a burst of load elsewhere
    # on the machine does not land on one side only.
    bare_sps = perception_sps = 0.0
    for _ in range(args.rounds):
        sps, poses = rollout_steps_per_s(bare, args.steps)
        bare_sps = max(bare_sps, sps)
        perception_sps = max(perception_sps, rollout_steps_per_s(env, args.steps)[0])
    camera = bare._env.unwrapped.sim.camera
    render_fps = len(poses) / per_call_s(lambda: [camera.render(*p) for p in poses], 1, args.rounds, warmup=0)
    bare.close()
    env.close()

    print(json.dumps({
        "benchmark": "perception",
        "machine": f"{platform.machine()}, {os.cpu_count()} cores, torch threads {torch.get_num_threads()}",
        "torch": torch.__version__,
        "env_id": args.env_id,
        "weights": weights,
        "cnn_ms_per_frame": cnn_ms,
        "transform_ms_per_frame": round(transform_ms, 3),
        "steps": args.steps,
        "bare_render_fps": round(render_fps, 1),
        "bare_env_steps_per_s": round(bare_sps, 1),
        "perception_env_steps_per_s": round(perception_sps, 1),
        "ratio_perception_env_to_bare_env": round(perception_sps / bare_sps, 3),
        "ratio_perception_env_to_bare_render": round(perception_sps / render_fps, 3),
    }, indent=2))


if __name__ == "__main__":
    main()
