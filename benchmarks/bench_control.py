"""Speed of the explorer's control network alone: gradient steps and policy passes, by state. Prints JSON.

    python benchmarks/bench_control.py                                  # full maps vs state_pool [3, 2]
    python benchmarks/bench_control.py --pools "[]" "[3,2]" "[5,5]" --steps 300 --rounds 3

A run of the ``explorer`` preset spends most of its time in the control network: each gradient
step passes a batch of 64 through it six times (the online and target networks on s and s', the
double-DQN choice, the expert margin; each twice for the mirror-symmetric network), and each
frame of collection once more for every robot. This bench times those two calls alone, on a
replay memory of random transitions of the preset's shapes (what is learnt does not change the
time), so the network options can be compared without the simulator's share.

Per ``state_pool`` (``[]``: the full 64 x 15 x 20 maps):

- ``updates_per_s``: Learner.loss + Learner.step on a sampled batch (sampling included).
- ``policy_ms``: one greedy pass of the actor over ``--robots`` frames (a collection step's network share).
- ``first_layer_inputs``: the width of the first hidden layer's input.

Rounds alternate the settings (a, b, a, b, ...) so that a drift of the machine's speed hits each
alike; medians over the rounds are reported, with every round's rate.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time

import torch
from tensordict import TensorDict

from torchrl_explore.control import Learner, actor_for, make_buffer, make_loss, make_optimizer, preset
from torchrl_explore.control.loss import EXPERT_KEY
from torchrl_explore.control.network import FEATURE_SHAPE, HISTORY, LAST_ACTION, N_ACTIONS, actor_input, control_net


def _state(n: int, steps: int) -> dict:
    return {"features": torch.rand(n, *FEATURE_SHAPE), LAST_ACTION: torch.randint(0, N_ACTIONS + 1, (n,)),
            HISTORY: torch.rand(n, steps, 64, 3, 4)}


def _transitions(n: int, steps: int) -> TensorDict:
    td = TensorDict({**_state(n, steps), "action": torch.randint(0, N_ACTIONS, (n,)),
                     "next": TensorDict({**_state(n, steps), "reward": torch.ones(n, 1),
                                         "done": torch.zeros(n, 1, dtype=torch.bool),
                                         "terminated": torch.zeros(n, 1, dtype=torch.bool)}, [n])}, [n])
    td[EXPERT_KEY] = torch.randint(0, N_ACTIONS, (n,))
    return td


class Setting:
    """One network (a ``state_pool``) with its loss, optimiser and a filled replay memory."""

    def __init__(self, pool: list, memory: int, robots: int):
        self.config = preset("explorer", state_pool=pool, buffer_size=memory)
        self.actor = actor_for(self.config)
        loss_module, updater = make_loss(self.actor, self.config)
        optimizer, scheduler = make_optimizer(loss_module, self.config)
        self.buffer = make_buffer(self.config)
        self.buffer.extend(_transitions(memory, len(self.config.history)))
        self.learner = Learner(loss_module, optimizer, scheduler, updater, self.buffer, self.config)
        self.frames = actor_input(self.actor, torch.rand(robots, *FEATURE_SHAPE))

    def updates_per_s(self, steps: int) -> float:
        start = time.perf_counter()
        for _ in range(steps):
            batch = self.buffer.sample()
            self.learner.step(batch, self.learner.loss(batch))
        return steps / (time.perf_counter() - start)

    def policy_ms(self, passes: int) -> float:
        with torch.no_grad():
            start = time.perf_counter()
            for _ in range(passes):
                self.actor(self.frames.clone(False))
        return 1000 * (time.perf_counter() - start) / passes


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--pools", nargs="+", default=["[]", "[3,2]"], help="state_pool settings, as JSON lists")
    parser.add_argument("--steps", type=int, default=200, help="timed gradient steps per round")
    parser.add_argument("--robots", type=int, default=64, help="frames per timed policy pass (the recipe's robots)")
    parser.add_argument("--memory", type=int, default=2000, help="random transitions in the replay memory")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    settings = {pool: Setting(json.loads(pool), args.memory, args.robots) for pool in args.pools}
    for setting in settings.values():  # warm-up
        setting.updates_per_s(10), setting.policy_ms(3)
    rounds = {pool: {"updates_per_s": [], "policy_ms": []} for pool in settings}
    for _ in range(args.rounds):
        for pool, setting in settings.items():
            rounds[pool]["updates_per_s"].append(round(setting.updates_per_s(args.steps), 1))
            rounds[pool]["policy_ms"].append(round(setting.policy_ms(max(args.steps // 10, 3)), 2))
    results = {}
    for pool, setting in settings.items():
        r = rounds[pool]
        results[pool] = {"updates_per_s": statistics.median(r["updates_per_s"]),
                         "policy_ms": statistics.median(r["policy_ms"]),
                         "first_layer_inputs": control_net(setting.actor).mlp[0].in_features, "rounds": r}
    base = results[args.pools[0]]["updates_per_s"]
    for result in results.values():
        result["updates_vs_first"] = round(result["updates_per_s"] / base, 2)
    print(json.dumps({"machine": {"cpu": platform.processor() or platform.machine(), "cores": os.cpu_count(),
                                  "torch_threads": args.threads, "torch": torch.__version__},
                      "batch_size": settings[args.pools[0]].config.batch_size, "robots": args.robots,
                      "settings": results}, indent=2))


if __name__ == "__main__":
    main()
