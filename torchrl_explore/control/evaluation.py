"""Evaluation as in the paper: Q-values of a fixed state set (Fig. 5) and greedy test episodes (Fig. 6).

Test episodes run on the plain gymnasium env so that every step's ``info`` (cause, laps, pose)
is at hand; the policy is the same perception Compose and Q-value actor the TorchRL pipeline
trains, applied to one frame at a time.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from ..envs import CorridorEnv


class GreedyPolicy:
    """Depth frame -> command, through the perception transform and the greedy Q-value actor.

    Args:
        perception: the transform that makes the actor's input from a ``depth`` frame: the
            Compose of :func:`~torchrl_explore.transforms.make_perception_transform`, or for an
            end-to-end actor just :class:`~torchrl_explore.transforms.DepthPreprocess`.
        actor: a Q-value actor; it reads its one in key (``features`` or ``depth``).
    """

    def __init__(self, perception, actor):
        self.perception = perception
        self.actor = actor
        self.key = actor.in_keys[0]

    @torch.no_grad()
    def features(self, depth: np.ndarray) -> torch.Tensor:
        """The actor's input for one frame (the CNN maps, or the preprocessed frame)."""
        return self.perception(TensorDict({"depth": torch.as_tensor(depth)}, []))[self.key]

    @torch.no_grad()
    def __call__(self, depth: np.ndarray) -> int:
        td = TensorDict({self.key: self.features(depth)}, [])
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            return int(self.actor(td)["action"])


@dataclass
class Episode:
    """One test episode: the paper's score is the sum of rewards."""

    score: float
    steps: int
    cause: str
    distance: float
    laps: int
    route_fraction: float = 0.0
    """Progress along the route over its length: >= 1 a full lap (loops), or the end reached."""
    trajectory: list = field(default_factory=list, repr=False)

    def summary(self) -> dict:
        """The JSON form used by ``evaluate --json`` (no trajectory)."""
        d = asdict(self)
        d.pop("trajectory")
        return d


def run_episode(env: CorridorEnv, policy, max_steps: int, seed: int | None = None) -> Episode:
    """Run ``policy`` (depth -> action) until the episode ends or ``max_steps`` pass."""
    obs, info = env.reset(seed=seed)
    score, trajectory = 0.0, [_xy(info)]
    for step in range(1, max_steps + 1):
        obs, reward, terminated, truncated, info = env.step(policy(obs["depth"]))
        score += float(reward)
        trajectory.append(_xy(info))
        if terminated or truncated:
            break
    cause = info["cause"] or "time_limit"  # cut off by max_steps: it survived
    return Episode(score, step, cause, float(info["distance"]), int(info["laps"]),
                   float(info["progress"]) / env.route.length, trajectory)


def _xy(info: dict) -> tuple[float, float]:
    """Plain floats (checkpoints are loaded weights-only, which refuses numpy scalars)."""
    return float(info["pose"][0]), float(info["pose"][1])


def run_test_episodes(env: CorridorEnv, policy, episodes: int, max_steps: int, seed: int,
                      progress: bool = False) -> list[Episode]:
    """``episodes`` episodes seeded ``seed``, ``seed + 1``, ...: the same seeds give the same starts."""
    from tqdm import tqdm

    return [run_episode(env, policy, max_steps, seed=seed + i)
            for i in tqdm(range(episodes), desc=f"evaluate {env.world.name}", unit="episode", disable=not progress)]


def collect_eval_states(env: CorridorEnv, policy: GreedyPolicy, n: int, seed: int) -> torch.Tensor:
    """Features of ``n`` frames from random points along the route: the fixed set of Fig. 5.

    Collected once per run (seeded): uniform points of the route with up to 0.2 rad of heading
    noise, whatever the env's own start mode, so that the set covers straight parts, corners and
    obstacles alike.
    """
    rng = np.random.default_rng(seed)
    frames = []
    for _ in range(n):
        x, y, yaw = env.route.point_at(float(rng.uniform(0, env.route.length)))
        yaw += float(rng.uniform(-0.2, 0.2))
        obs, _ = env.reset(options={"pose": (x, y, yaw)})
        frames.append(policy.features(obs["depth"]))
    return torch.stack(frames)


@torch.no_grad()
def mean_q(actor, states: torch.Tensor) -> list[float]:
    """Mean Q-value of each command (left, forward, right) over the state set."""
    td = actor(TensorDict({actor.in_keys[0]: states}, [states.shape[0]]))
    return td["action_value"].mean(0).tolist()


def evaluate_policy(policy_path, world, episodes: int = 5, max_steps: int = 1000, seed: int = 0,
                    start: str = "jitter", progress: bool = True, trajectories: bool = False) -> dict:
    """Greedy episodes of a policy file in any world; the ``evaluate --json`` document.

    Episodes are seeded ``seed``, ``seed + 1``, ...; ``start`` is the env's start mode
    ("jitter" by default, so that the episodes differ; "fixed" repeats one start). With
    ``trajectories`` the report also holds each episode's (x, y) path.
    """
    from .run_folder import load_policy

    perception, actor, meta = load_policy(policy_path)
    env = CorridorEnv(world, start=start, max_episode_steps=max_steps)
    policy = GreedyPolicy(perception, actor)
    try:
        results = run_test_episodes(env, policy, episodes, max_steps, seed, progress=progress)
    finally:
        env.close()
    n = len(results)
    report = {
        "world": env.world.name,
        "loop": env.world.loop,
        "policy": str(policy_path),
        "trained_on": meta["world"],
        "start": start,
        "max_steps": max_steps,
        "episodes": [r.summary() for r in results],
        "mean_score": sum(r.score for r in results) / n,
        "mean_steps": sum(r.steps for r in results) / n,
    }
    if trajectories:
        report["trajectories"] = [r.trajectory for r in results]
    return report
