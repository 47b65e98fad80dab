"""Greedy test episodes on the batched backend: all episodes at once, one robot each.

The same episodes as ``control.evaluation.run_test_episodes`` on the pybullet env (same
:class:`~torchrl_explore.control.evaluation.Episode` records, same causes, progress and laps),
but every episode drives in its own sub-env of one :class:`BatchedCorridorEnv`, and the policy
maps all their frames in one batch per step. The starts come from the batched env's seeded
generator, so they are not the pybullet env's starts for the same seed.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict
from tqdm import tqdm
from torchrl.envs.utils import ExplorationType, set_exploration_type

from ..commands import REST
from ..control.evaluation import Episode, GreedyPolicy, route_fraction
from ..control.memory import FeatureHistory
from ..control.network import actor_input
from ..control.shield import DepthShield
from ..perception.depth_noise import KinectNoise
from ..teleop.expert import ExpertConfig
from .env import CAUSES, BatchedCorridorEnv


@torch.no_grad()
def greedy_outputs(policy: GreedyPolicy, depth: torch.Tensor, last_action: torch.Tensor | None = None,
                   history: FeatureHistory | None = None, shield: DepthShield | None = None) -> TensorDict:
    """The actor's output for each frame (N, H, W): the greedy ``action`` (N,) and the
    ``action_value`` (N, 3), through the policy's perception and actor (which may read each
    robot's ``last_action`` (N,) too, ``None``: every robot at rest; and earlier frames, kept in
    ``history`` (:meth:`GreedyPolicy.new_history`), which this frame joins; ``None``: none
    before this one). With a ``shield`` (:meth:`GreedyPolicy.new_shield`, which remembers these
    frames) the ``action`` is the shield's."""
    td = policy.perception(TensorDict({"depth": depth}, [depth.shape[0]], device=depth.device))
    x = td[policy.key]
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        out = policy.actor(actor_input(policy.actor, x, last_action, history(x) if history is not None else None))
    if shield is not None:
        rest = torch.full((depth.shape[0],), REST, device=depth.device)
        out["action"] = shield(depth, out["action_value"], rest if last_action is None else last_action).to(
            out["action"].dtype)
    return out


def run_batched_episodes(policy: GreedyPolicy, world, episodes: int, max_steps: int, seed: int = 0,
                         start: str = "jitter", device: str = "cpu", depth_noise: KinectNoise | None = None,
                         progress: bool = False, trace: bool | ExpertConfig = False, **overrides) -> list[Episode]:
    """``episodes`` greedy episodes of up to ``max_steps`` steps, run side by side.

    Args:
        policy: a :class:`GreedyPolicy` (perception and Q-value actor of a policy file).
        world: what :class:`BatchedCorridorEnv` takes (one world gives every episode it).
        episodes: how many episodes (sub-envs).
        max_steps: the time limit; an episode that reaches it survived (``time_limit``).
        seed: seeds the starts (and the worlds drawn, for a list or "random").
        start: the env's start mode ("jitter" by default, as ``evaluate``).
        device: where the env and the policy's inputs live.
        depth_noise: a sensor model that corrupts every frame the policy sees (from a generator
            seeded ``seed``, so the episodes repeat exactly); the env's own rules read the exact
            frames, as the pybullet evaluation's do.
        progress: show a tqdm bar over the steps (the episodes run side by side: a bar over
            episodes would stand at zero until the last one ended).
        trace: each episode keeps a row of
            :data:`~torchrl_explore.control.evaluation.TRACE_COLUMNS` per step (the env labels
            every frame with the expert's command for it: by this rule if an
            :class:`~torchrl_explore.teleop.ExpertConfig`, the centre line's if ``True``).
        overrides: further :class:`~torchrl_explore.envs.EnvConfig` fields.
    """
    if episodes < 1 or max_steps < 1:
        raise ValueError(f"need at least 1 episode of at least 1 step, got episodes={episodes}, max_steps={max_steps}")
    env = BatchedCorridorEnv(world, num_envs=episodes, device=device, seed=seed, start=start,
                             max_episode_steps=max_steps, expert=trace, **overrides)
    td = env.reset()
    running = torch.ones(episodes, dtype=torch.bool, device=env.device)
    score = torch.zeros(episodes, device=env.device)
    steps = torch.zeros(episodes, dtype=torch.long, device=env.device)
    overridden = torch.zeros(episodes, dtype=torch.long, device=env.device)  # commands the shield changed
    end = td["info"].clone()
    paths = [td["info", "pose"][:, :2].cpu()]
    last_action = torch.full((episodes,), REST, device=env.device)
    history, shield = policy.new_history(), policy.new_shield()
    rows = []  # with trace: (episodes, len(TRACE_COLUMNS)) a step
    noise = torch.Generator(device=env.device).manual_seed(seed) if depth_noise is not None else None
    name = env.world_names[0] if len(env.world_names) == 1 else f"{len(env.world_names)} worlds"
    with tqdm(total=max_steps, desc=f"evaluate {name}", unit="step", disable=not progress) as bar:
        for _ in range(max_steps):
            bar.update()
            depth = td["depth"] if depth_noise is None else depth_noise.corrupt(td["depth"], noise)
            chosen = greedy_outputs(policy, depth, last_action, history, shield)
            td["action"] = last_action = chosen["action"]
            overridden += (running & (last_action != chosen["action_value"].argmax(-1))).long()
            if trace:
                info = td["info"]
                rows.append(torch.cat([torch.full((episodes, 1), len(rows), device=env.device), info["pose"],
                                       info["min_depth"][:, None], last_action[:, None], chosen["action_value"],
                                       info["expert"][:, None]], -1).cpu().double())
            out = env.step(td)["next"]
            score += torch.where(running, out["reward"][:, 0], 0.0)
            steps += running.long()
            paths.append(torch.where(running[:, None], out["info", "pose"][:, :2], paths[-1].to(env.device)).cpu())
            finished = running & out["done"][:, 0]
            end = TensorDict({k: torch.where(finished.reshape(-1, *[1] * (v.dim() - 1)), v, end[k])
                              for k, v in out["info"].items()}, [episodes])
            running &= ~out["done"][:, 0]
            if not bool(running.any()):
                break
            td = out
    end = TensorDict({k: torch.where(running.reshape(-1, *[1] * (v.dim() - 1)), out["info", k], v)
                      for k, v in end.items()}, [episodes])  # still driving at max_steps: survived
    path = torch.stack(paths, 1)  # (episodes, steps + 1, 2)
    table = torch.stack(rows, 1) if trace else None  # (episodes, steps, columns)
    results = []
    for i in range(episodes):
        world_index = int(end["world"][i])
        cause = CAUSES[int(end["cause"][i])] or "time_limit"
        length, loop = float(env.packed.route_length[world_index]), bool(env.packed.loop[world_index])
        driven = float(end["progress"][i])
        results.append(Episode(float(score[i]), int(steps[i]), cause, float(end["distance"][i]), int(end["laps"][i]),
                               route_fraction=route_fraction(loop, driven, float(end["route_s"][i]), length),
                               progress=driven, loop=loop, overridden=int(overridden[i]),
                               trajectory=[tuple(map(float, p)) for p in path[i, : int(steps[i]) + 1].tolist()],
                               trace=[] if table is None else [_trace_row(r) for r in table[i, : int(steps[i])].tolist()]))
    return results


def _trace_row(row: list[float]) -> tuple:
    """A trace row of the pybullet evaluation's types: step, command and expert as integers."""
    step, x, y, yaw, min_depth, command, *q, expert = row
    return (int(step), x, y, yaw, min_depth, int(command), *q, int(expert))
