"""This project's DQN loop beside Stable-Baselines3's DQN and a minimal hand-written loop, on the
same work. Prints JSON.

    python benchmarks/bench_peers.py                       # 3,000 iterations each, 1 thread
    python benchmarks/bench_peers.py --iterations 1000 --repeats 2

All three run the same env (the straight corridor, paper rules), the same frozen perception CNN
features (64x15x20, the shipped weights), the same 64-64-32 Q-network, SGD lr 1e-6 momentum 0.9
(fused), batch 32, replay 5,000, gamma 0.85, one env step and one gradient step per iteration
after 32 random steps. ``ours`` is the recipes' loop (``recipes/*.py``) with its evaluation and
checkpoints timed apart and left out of its rate (``ours.evaluate_s``, ``ours.checkpoint_s``);
``sb3`` is Stable-Baselines3's DQN (``pip install 'torchrl_explore[bench]'``; skipped without
it) at its fastest: its target network (which it cannot turn off) is copied at its default
interval of 10,000 steps, i.e. never within the bench; ``minimal`` is a plain loop written for
this bench: a tensor ring buffer and Algorithm 1's target by hand. Each loop runs in a fresh
process, the loops in turn, ``--repeats`` rounds; ratios are the median over rounds of ours
against each peer in the same round.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time

LOOPS = ("ours", "sb3", "minimal")
HIDDEN = (64, 64, 32)


def run_ours(iterations: int) -> dict:
    from torchrl_explore.control.config import preset
    from torchrl_explore.control.recipe import run_recipe

    with tempfile.TemporaryDirectory() as tmp:
        config = preset("paper", iterations=iterations, hidden=HIDDEN, q_every=iterations, test_every=iterations,
                        checkpoint_every=iterations)
        result = run_recipe(config, "straight_corridor", os.path.join(tmp, "run"), threads=1)
    t = result.timings
    loop_s = result.seconds - t["evaluate"] - t["checkpoint"]
    return {"iterations_per_s": iterations / loop_s, "loop_s": loop_s, "evaluate_s": t["evaluate"],
            "checkpoint_s": t["checkpoint"], "split_s": {k: round(v, 2) for k, v in t.items()}}


def _feature_env():
    """The straight corridor as a gymnasium env whose observation is the frozen CNN's features."""
    import gymnasium as gym
    import numpy as np
    import torch

    from torchrl_explore.envs import CorridorEnv
    from torchrl_explore.perception.checkpoint import load_checkpoint, shipped_checkpoint
    from torchrl_explore.perception.model import preprocess_depth

    cnn = load_checkpoint(shipped_checkpoint())

    class Features(gym.ObservationWrapper):
        def __init__(self, env):
            super().__init__(env)
            self.observation_space = gym.spaces.Box(0.0, np.inf, (64, 15, 20), np.float32)

        @torch.no_grad()
        def observation(self, obs):
            x = preprocess_depth(torch.as_tensor(obs["depth"]), cnn.config)
            return cnn.features(x.unsqueeze(0))[0].numpy()

    return Features(CorridorEnv("straight_corridor"))


def run_sb3(iterations: int) -> dict:
    import torch
    from stable_baselines3 import DQN

    env = _feature_env()
    model = DQN("MlpPolicy", env, learning_rate=1e-6, buffer_size=5000, learning_starts=32, batch_size=32,
                gamma=0.85, train_freq=1, gradient_steps=1, exploration_fraction=1.0,
                policy_kwargs={"net_arch": list(HIDDEN), "optimizer_class": torch.optim.SGD,
                               "optimizer_kwargs": {"momentum": 0.9, "fused": True}},
                seed=0, device="cpu", verbose=0)
    start = time.perf_counter()
    model.learn(total_timesteps=iterations)
    seconds = time.perf_counter() - start
    return {"iterations_per_s": iterations / seconds, "loop_s": seconds}


def run_minimal(iterations: int) -> dict:
    import torch
    from torch import nn

    from torchrl_explore.control.loss import algorithm1_targets

    env = _feature_env()
    q = nn.Sequential(nn.Flatten(-3), nn.Linear(64 * 15 * 20, 64), nn.ReLU(), nn.Linear(64, 64), nn.ReLU(),
                      nn.Linear(64, 32), nn.ReLU(), nn.Linear(32, 3))
    opt = torch.optim.SGD(q.parameters(), lr=1e-6, momentum=0.9, fused=True)
    size = 5000
    obs_buf, next_buf = torch.zeros(size, 64, 15, 20), torch.zeros(size, 64, 15, 20)
    act_buf, rew_buf, term_buf = torch.zeros(size, dtype=torch.long), torch.zeros(size), torch.zeros(size, dtype=torch.bool)
    obs, _ = env.reset(seed=0)
    obs = torch.as_tensor(obs)
    start = time.perf_counter()
    for it in range(iterations):
        eps = max(0.1, 1.0 - 0.9 * it / 10_000)
        if it < 32 or torch.rand(()) < eps:
            action = int(torch.randint(3, ()))
        else:
            with torch.no_grad():
                action = int(q(obs).argmax())
        next_obs, reward, terminated, truncated, _ = env.step(action)
        next_obs = torch.as_tensor(next_obs)
        i = it % size
        obs_buf[i], next_buf[i], act_buf[i], rew_buf[i], term_buf[i] = obs, next_obs, action, reward, terminated
        obs = torch.as_tensor(env.reset()[0]) if terminated or truncated else next_obs
        if it + 1 >= 32:
            idx = torch.randint(min(it + 1, size), (32,))
            with torch.no_grad():
                y = algorithm1_targets(rew_buf[idx], term_buf[idx], q(next_buf[idx]), 0.85)
            pred = q(obs_buf[idx]).gather(1, act_buf[idx, None]).squeeze(1)
            loss = 0.5 * ((y - pred) ** 2).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
    seconds = time.perf_counter() - start
    return {"iterations_per_s": iterations / seconds, "loop_s": seconds}


def _measure_in_fresh_process(loop: str, iterations: int) -> dict | None:
    code = (f"import json, torch; torch.set_num_threads(1); import benchmarks.bench_peers as b; "
            f"print('RESULT' + json.dumps(b.run_{loop}({iterations})))")
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=root + os.pathsep + os.environ.get("PYTHONPATH", ""))
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=root)
    if result.returncode != 0:
        if loop == "sb3" and "No module named 'stable_baselines3'" in result.stderr:
            return None
        raise RuntimeError(f"{loop} failed: {result.stderr[-1500:]}")
    line = [l for l in result.stdout.splitlines() if l.startswith("RESULT")][-1]
    return json.loads(line[len("RESULT"):])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--iterations", type=int, default=3000)
    parser.add_argument("--repeats", type=int, default=2, help="rounds of the three loops, in turn")
    parser.add_argument("--loops", nargs="+", choices=LOOPS, default=list(LOOPS))
    args = parser.parse_args()
    rounds = []
    for r in range(args.repeats):
        results = {}
        for loop in args.loops:
            print(f"round {r + 1}/{args.repeats}: {loop} ...", file=sys.stderr, flush=True)
            results[loop] = _measure_in_fresh_process(loop, args.iterations)
        rounds.append(results)
    report = {
        "benchmark": "peers",
        "machine": f"{platform.machine()}, {os.cpu_count()} cores",
        "torch_threads": 1,
        "iterations": args.iterations,
        "rounds": [{k: (round(v["iterations_per_s"], 1) if v else None) for k, v in rd.items()} for rd in rounds],
        "ours_split_s": [rd["ours"]["split_s"] for rd in rounds if rd.get("ours")],
        "ours_evaluate_checkpoint_s": [[round(rd["ours"]["evaluate_s"], 2), round(rd["ours"]["checkpoint_s"], 2)]
                                       for rd in rounds if rd.get("ours")],
    }
    if "ours" in args.loops:
        for peer in ("sb3", "minimal"):
            ratios = [rd["ours"]["iterations_per_s"] / rd[peer]["iterations_per_s"]
                      for rd in rounds if rd.get(peer)]
            report[f"ours_over_{peer}"] = round(statistics.median(ratios), 3) if ratios else None
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
