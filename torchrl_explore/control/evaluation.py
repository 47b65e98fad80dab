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

from ..commands import REST
from ..envs import REACHED_END, CorridorEnv
from ..perception.depth_noise import DEPTH_NOISE, FrameNoise, KinectNoise
from ..teleop.expert import Expert, ExpertConfig
from ..worlds import RANDOM_WORLDS, load_world
from .memory import FeatureHistory
from .network import actor_input, control_net
from .shield import DepthShield, ShieldConfig


class GreedyPolicy:
    """Depth frame -> command, through the perception transform and the greedy Q-value actor.

    An actor that also reads the command taken last (``DQNConfig.last_action``) is given the one
    this policy returned last, one that reads earlier frames (``DQNConfig.history``) the frames
    this policy was given: :meth:`rest` forgets both (the command back to
    :data:`~torchrl_explore.commands.REST`), as at the start of an episode or after a stop.

    With a ``shield`` (:class:`~.shield.ShieldConfig`, a policy file's own or one given to
    ``evaluate``) the command is the shield's: the network's unless it drives into something the
    last frames showed (:class:`~.shield.DepthShield`); ``action_value`` stays the network's.

    Args:
        perception: the transform that makes the actor's input from a ``depth`` frame: the
            Compose of :func:`~torchrl_explore.transforms.make_perception_transform`, or for an
            end-to-end actor just :class:`~torchrl_explore.transforms.DepthPreprocess`.
        actor: a Q-value actor; it reads ``features`` or ``depth``, and maybe ``last_action`` and
            ``history``.
        shield: a :class:`~.shield.ShieldConfig`, or ``None`` for the network's own commands.
    """

    def __init__(self, perception, actor, shield: ShieldConfig | None = None):
        self.perception = perception
        self.actor = actor
        self.key = actor.in_keys[0]
        self.shield_config = shield
        self.last_action = REST
        self.history = self.new_history()
        self.shield = self.new_shield()

    def new_history(self) -> FeatureHistory | None:
        """An empty memory of earlier frames for this policy's network (``None``: it reads none)."""
        steps = control_net(self.actor).history
        return FeatureHistory(steps) if steps else None

    def new_shield(self) -> DepthShield | None:
        """A shield with an empty memory, for any number of robots (``None``: this policy has none)."""
        return DepthShield(self.shield_config) if self.shield_config is not None else None

    def rest(self) -> None:
        """The robot is at rest: the next command follows none, and the next frame is the first."""
        self.last_action = REST
        if self.history is not None:
            self.history.reset()
        if self.shield is not None:
            self.shield.reset()

    @torch.no_grad()
    def features(self, depth: np.ndarray) -> torch.Tensor:
        """The actor's input for one frame (the CNN maps, or the preprocessed frame)."""
        return self.perception(TensorDict({"depth": torch.as_tensor(depth)}, []))[self.key]

    @torch.no_grad()
    def act(self, depth: np.ndarray, elapsed: float | None = None) -> TensorDict:
        """The actor's output (``action``, ``action_value``) for one frame; remembers the command (and the frame).
        ``elapsed``: seconds since the last frame, for the shield's dead reckoning (``None``: one
        simulator step)."""
        x = self.features(depth)
        history = self.history(x[None])[0] if self.history is not None else None
        td = actor_input(self.actor, x, self.last_action, history)
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            td = self.actor(td)
        if self.shield is not None:
            td["action"] = self.shield(torch.as_tensor(depth)[None], td["action_value"][None],
                                       torch.tensor([self.last_action]), elapsed)[0].to(td["action"].dtype)
        self.last_action = int(td["action"])
        return td

    def __call__(self, depth: np.ndarray) -> int:
        return int(self.act(depth)["action"])


MIN_PROGRESS_RATIO = 0.5
"""A loop episode that survives the time limit meets the goal only if its route progress is at
least this share of the distance it drove; below it, the robot was circling (a policy that always
turns left survives 1,000 steps on a 0.42 m circle in a 2.4 m corridor with a progress near 0)."""
GOAL = "goal"
"""The :func:`outcome` of an episode that met its world's goal."""
TRACE_COLUMNS = ("step", "x", "y", "yaw", "min_depth", "command", "q_left", "q_forward", "q_right", "expert")
"""One row of an episode's trace per step: the pose and nearest depth reading the command was
chosen at, the command, the three Q-values, and what the privileged expert teleoperator
(:class:`~torchrl_explore.teleop.Expert`, following the route by the rule of the labels the policy
trained on: :func:`trained_labels`) would have commanded there. Where an episode crashes, the rows
before it show whether the policy saw it coming (its Q-values fall) and where it left the expert's
line."""
CIRCLING = "circling"
"""The :func:`outcome` of an episode that ran to the time limit with too little route progress."""


@dataclass
class Episode:
    """One test episode: the paper's score is the sum of rewards."""

    score: float
    steps: int
    cause: str
    distance: float
    laps: int
    route_fraction: float = 0.0
    """:func:`route_fraction`: >= 1 a full lap (loops); an open route's end reached at
    :data:`REACHED_END`."""
    progress: float = 0.0
    """Route progress, metres (signed: negative is against the route's direction)."""
    loop: bool = True
    """Whether the episode's world is a loop (its goal: survive and progress) or an open route
    (its goal: reach the end)."""
    overridden: int = 0
    """Commands the policy's shield changed (:class:`~.shield.DepthShield`; 0 without one)."""
    trajectory: list = field(default_factory=list, repr=False)
    trace: list = field(default_factory=list, repr=False)
    """Rows of :data:`TRACE_COLUMNS`, one per step (only when asked for: ``trace=True``)."""

    def summary(self) -> dict:
        """The JSON form used by ``evaluate --json`` (no trajectory or trace), with the :func:`outcome`."""
        d = asdict(self)
        d.pop("trajectory")
        d.pop("trace")
        d["outcome"] = outcome(self)
        return d

    @classmethod
    def from_summary(cls, d: dict) -> "Episode":
        """An episode back from its :meth:`summary` (the derived ``outcome`` is dropped)."""
        return cls(**{k: v for k, v in d.items() if k != "outcome"})


def route_fraction(loop: bool, progress: float, route_s: float, length: float) -> float:
    """How much of its route an episode covered, over the route's length: a loop's progress
    (laps, from wherever it started); an open route's last arc-length position ``route_s``, so
    that an episode started part-way along (``--start route``) that drives to the end reaches it."""
    return (progress if loop else route_s) / length


def outcome(episode: Episode) -> str:
    """:data:`GOAL` if the episode met its world's goal, else how it missed it.

    Loops: the goal is surviving the time limit with a route progress (either way round) of at
    least :data:`MIN_PROGRESS_RATIO` times the distance driven; an open route: reaching
    :data:`REACHED_END` of it. A miss is named by the episode's end cause (``min_depth``,
    ``wall_contact``, ``stuck``, ``no_progress``, ...), or ``circling`` for an episode that ran
    to the time limit without that progress.
    """
    if not episode.loop and episode.route_fraction >= REACHED_END:
        return GOAL
    if episode.cause != "time_limit":
        return episode.cause
    if abs(episode.progress) < MIN_PROGRESS_RATIO * episode.distance:
        return CIRCLING
    return GOAL if episode.loop else "time_limit"  # an open route wandered without reaching the end


def goal_met(episode: Episode) -> bool:
    """Whether the episode met its world's goal (see :func:`outcome`)."""
    return outcome(episode) == GOAL


def rank_episodes(episodes: list[Episode]) -> tuple[int, float]:
    """How good a set of test episodes is, for choosing the best weights: (goals met, mean score).

    Compared as a tuple, goals first: weights whose episodes circle to the time limit score as
    many points as weights that drive round, but meet no goal, so they rank below any that do.
    """
    return sum(goal_met(e) for e in episodes), sum(e.score for e in episodes) / len(episodes)


def run_episode(env: CorridorEnv, policy, max_steps: int, seed: int | None = None,
                depth_noise: KinectNoise | None = None, trace: bool | ExpertConfig = False) -> Episode:
    """Run ``policy`` (depth -> action) until the episode ends or ``max_steps`` pass.

    A policy with a memory of its commands (:class:`GreedyPolicy`) starts the episode at rest.
    With ``depth_noise``, the policy sees every frame corrupted by that sensor model (seeded
    ``seed``, so an episode repeats exactly); the env's own rules read the exact frame. With
    ``trace`` (a :class:`GreedyPolicy` only: it gives the Q-values) the episode keeps a row of
    :data:`TRACE_COLUMNS` per step; an :class:`~torchrl_explore.teleop.ExpertConfig` is the rule of
    its expert column (``True``: the centre line's).
    """
    if trace and not isinstance(policy, GreedyPolicy):
        raise TypeError("a trace needs a GreedyPolicy (its Q-values), got " + type(policy).__name__)
    obs, info = env.reset(seed=seed)
    shield = policy.shield if isinstance(policy, GreedyPolicy) else None
    if isinstance(policy, GreedyPolicy):
        policy.rest()
    overrides = shield.overrides if shield is not None else 0
    see = FrameNoise(depth_noise, seed or 0) if depth_noise is not None else (lambda depth: depth)
    expert = Expert(env.world, ExpertConfig() if trace is True else trace) if trace else None
    score, trajectory, rows = 0.0, [_xy(info)], []
    for step in range(1, max_steps + 1):
        if trace:
            out = policy.act(see(obs["depth"]))
            action = int(out["action"])
            rows.append((step - 1, *map(float, info["pose"]), float(info["min_depth"]), action,
                         *out["action_value"].tolist(), expert.act(info["pose"])))
        else:
            action = policy(see(obs["depth"]))
        obs, reward, terminated, truncated, info = env.step(action)
        score += float(reward)
        trajectory.append(_xy(info))
        if terminated or truncated:
            break
    cause = info["cause"] or "time_limit"  # cut off by max_steps: it survived
    return Episode(score, step, cause, float(info["distance"]), int(info["laps"]),
                   route_fraction=route_fraction(env.world.loop, float(info["progress"]), float(info["route_s"]),
                                                 env.route.length),
                   progress=float(info["progress"]), loop=env.world.loop,
                   overridden=shield.overrides - overrides if shield is not None else 0,
                   trajectory=trajectory, trace=rows)


def _xy(info: dict) -> tuple[float, float]:
    """Plain floats (checkpoints are loaded weights-only, which refuses numpy scalars)."""
    return float(info["pose"][0]), float(info["pose"][1])


def run_test_episodes(env: CorridorEnv, policy, episodes: int, max_steps: int, seed: int,
                      progress: bool = False, depth_noise: KinectNoise | None = None,
                      trace: bool | ExpertConfig = False) -> list[Episode]:
    """``episodes`` episodes seeded ``seed``, ``seed + 1``, ...: the same seeds give the same starts
    (and the same ``depth_noise``, see :func:`run_episode`; and ``trace``)."""
    from tqdm import tqdm

    return [run_episode(env, policy, max_steps, seed=seed + i, depth_noise=depth_noise, trace=trace)
            for i in tqdm(range(episodes), desc=f"evaluate {env.world.name}", unit="episode", disable=not progress)]


def collect_eval_states(env: CorridorEnv, policy: GreedyPolicy, n: int, seed: int) -> torch.Tensor:
    """Features of ``n`` frames from random points along the route: the fixed set of Fig. 5.

    Collected once per run (seeded): uniform points of the route with up to 0.2 rad of heading
    noise, whatever the env's own start mode, so that the set covers straight parts, corners and
    obstacles alike. Where the env's world varies (a list of worlds, ``"random"``), each state's
    reset is seeded ``seed + i`` and the point is taken on the route of the world that reset draws,
    so the set is the same in every run of a seed whatever the env did before. (The env's RNG is
    reseeded then; test episodes seed their own resets.)
    """
    rng = np.random.default_rng(seed)
    frames = []
    for i in range(n):
        where = {"route_fraction": float(rng.uniform(0, 1)), "yaw_offset": float(rng.uniform(-0.2, 0.2))}
        obs, _ = env.reset(seed=seed + i if env.varying_world else None, options=where)
        frames.append(policy.features(obs["depth"]))
    return torch.stack(frames)


@torch.no_grad()
def mean_q(actor, states: torch.Tensor) -> list[float]:
    """Mean Q-value of each command (left, forward, right) over the state set (seen from rest, by
    an actor that reads its last command)."""
    td = actor(actor_input(actor, states))
    return td["action_value"].mean(0).tolist()


def trained_labels(dqn: dict) -> ExpertConfig:
    """The expert rule of a policy's training labels, from its file's ``dqn`` config: the trace
    compares the policy with the labels it was taught (wide corners or the centre line), and a
    policy trained without labels with the centre line's expert."""
    return ExpertConfig(wide_corners=float(dqn.get("expert_wide_corners", 0.0)))


def evaluate_policy(policy_path, world, episodes: int = 5, max_steps: int = 1000, seed: int = 0,
                    start: str = "jitter", progress: bool = True, trajectories: bool = False,
                    depth_noise: str | None = None, run_episodes=None, trace: bool = False,
                    shield: ShieldConfig | bool = True) -> dict:
    """Greedy episodes of a policy file in any world; the ``evaluate --json`` document.

    Episodes are seeded ``seed``, ``seed + 1``, ...; ``start`` is the env's start mode
    ("jitter" by default, so that the episodes differ; "fixed" repeats one start). With
    ``trajectories`` the report also holds each episode's (x, y) path. ``depth_noise``: a name
    of :data:`~torchrl_explore.perception.depth_noise.DEPTH_NOISE` ("kinect": the noise and
    missing pixels of perception training on every frame the policy sees), or None. With
    ``trace`` the report also holds each episode's rows of :data:`TRACE_COLUMNS` (``traces``), the
    expert's by the rule of the policy's training labels (:func:`trained_labels`).
    ``run_episodes(policy, world, episodes, max_steps, seed, start, depth_noise=model, progress=progress,
    trace=trace)``: another simulator's episodes (e.g. the batched backend's ``run_batched_episodes``) instead of the
    pybullet env's. ``shield``: ``True`` drives through the policy file's own shield if it has
    one, ``False`` the network alone, a :class:`~.shield.ShieldConfig` through that one; the
    report's ``shield`` is the one used (``None``: none), each episode's ``overridden`` how many
    of its commands it changed.
    """
    if depth_noise is not None and depth_noise not in DEPTH_NOISE:
        raise ValueError(f"depth_noise must be one of {sorted(DEPTH_NOISE)} or None, got {depth_noise!r}")
    if episodes < 1 or max_steps < 1:
        raise ValueError(f"evaluate needs at least 1 episode of at least 1 step, got episodes={episodes}, "
                         f"max_steps={max_steps}")
    from .run_folder import load_policy

    perception, actor, meta = load_policy(policy_path)
    if shield is True:
        shield = meta["shield"]
    policy = GreedyPolicy(perception, actor, shield or None)
    trace = trained_labels(meta["dqn"]) if trace else False
    if run_episodes is not None:
        results = run_episodes(policy, world, episodes, max_steps, seed, start, depth_noise=DEPTH_NOISE.get(depth_noise),
                               progress=progress, trace=trace)
        name = world if isinstance(world, str) and world == RANDOM_WORLDS else load_world(world).name
    else:
        env = CorridorEnv(world, start=start, max_episode_steps=max_steps)
        try:
            results = run_test_episodes(env, policy, episodes, max_steps, seed, progress=progress,
                                        depth_noise=DEPTH_NOISE.get(depth_noise), trace=trace)
        finally:
            env.close()
        name = env.world.name
    n = len(results)
    report = {
        "world": name,
        "loop": results[0].loop,
        "policy": str(policy_path),
        "trained_on": meta["world"],
        "start": start,
        "max_steps": max_steps,
        "depth_noise": depth_noise,
        "shield": policy.shield_config.to_dict() if policy.shield_config is not None else None,
        "episodes": [r.summary() for r in results],
        "mean_score": sum(r.score for r in results) / n,
        "mean_steps": sum(r.steps for r in results) / n,
    }
    if trajectories:
        report["trajectories"] = [r.trajectory for r in results]
    if trace:
        report["traces"] = [r.trace for r in results]
    return report
