"""The DQN pipeline: TorchRL collector -> replay buffer -> DQNLoss, with the paper's evaluation.

One iteration is one environment step and (once the buffer holds ``learning_starts``
transitions) one gradient step, as in the paper. With ``Scale(workers=N)`` a collector batch
holds the frames of several simulators, and each is still one iteration with its gradient step
(control/collection.py), so runs with any number of workers compare at the same number of
gradient steps. Every ``q_every`` iterations the mean Q-values of a fixed state set are logged
(Fig. 5), every ``test_every`` iterations greedy test episodes run (Fig. 6), and every
``checkpoint_every`` iterations a checkpoint is written from which ``resume`` continues (bit
for bit in the single-process layout).
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import optim
from torchrl.data import LazyTensorStorage, RandomSampler, TensorDictReplayBuffer
from torchrl.envs import EnvBase, TransformedEnv
from torchrl.record.loggers import get_logger
from tqdm import tqdm

from ..envs import CorridorEnv, make_gym_env
from ..envs.corridor_env import world_specs
from ..perception.checkpoint import load_checkpoint, shipped_checkpoint
from ..perception.model import PerceptionNet
from ..transforms import DepthPreprocess, make_perception_transform
from . import run_folder
from .collection import Scale, WorkerError, frames, make_collector
from .config import DQNConfig
from .evaluation import GreedyPolicy, collect_eval_states, mean_q, run_test_episodes
from .loss import loss_value, make_loss
from .network import make_actor, make_exploration_policy
from .prioritized import make_prioritized_sampler

COMMANDS = ("left", "forward", "right")


@dataclass
class TrainResult:
    """What a finished (or resumed-and-finished) run reports."""

    run_dir: Path
    iterations: int
    last_test_mean_score: float | None
    seconds: float
    timings: dict[str, float]
    """Seconds spent collecting, sampling, updating, evaluating and checkpointing (this session)."""


@dataclass(frozen=True)
class TrainEnv:
    """The training env: the world's GymEnv with the frozen perception Compose (raw depth dropped).

    A picklable factory (a Ray collector builds the env remotely); its two parts are what the
    worker layout needs apart: the simulators run in worker processes, the transform here. With
    ``finetune`` the CNN is the actor's, so the transform only preprocesses the depth.
    """

    world: object
    perception: str | None
    overrides: dict
    device: str = "cpu"
    finetune: bool = False

    def simulator(self) -> EnvBase:
        return make_gym_env(self.world, device=self.device, **self.overrides)

    def transform(self):
        return actor_input_transform(self.perception, self.finetune, del_keys=True)

    def __call__(self) -> TransformedEnv:
        return TransformedEnv(self.simulator(), self.transform())


def actor_input_transform(perception, finetune: bool, del_keys: bool = False):
    """What turns a ``depth`` frame into the actor's input: the perception Compose, or (end to
    end) its :class:`DepthPreprocess` alone."""
    if finetune:
        return DepthPreprocess(_perception_net(perception).config)
    return make_perception_transform(perception, del_keys=del_keys)


def _perception_net(perception) -> PerceptionNet:
    return load_checkpoint(perception if perception is not None else shipped_checkpoint())


def train(
    config: DQNConfig,
    world: str | os.PathLike | list | None,
    out: str | os.PathLike,
    seed: int = 0,
    perception: str | os.PathLike | None = None,
    resume: bool = False,
    device: str = "cpu",
    logger: str = "csv",
    progress: bool = True,
    iterations: int | None = None,
    on_iteration: Callable[[int], None] | None = None,
    threads: int | None = None,
    scale: Scale = Scale(),
) -> TrainResult:
    """Train the control network on ``world``; ``out`` is the run folder.

    Args:
        config: DQN settings (a preset, possibly with overrides).
        world: a built-in world name, a world file, "random" (a new random corridor per episode) or a
            list of these, one drawn per episode (ignored with ``resume``: the run's own).
        out: run folder; created, or (``resume=True``) continued from its last checkpoint.
        seed: seeds torch, the env and the evaluation sets.
        perception: perception checkpoint; ``None`` = the shipped weights.
        resume: continue the run in ``out`` from its last checkpoint.
        device: torch device of the networks.
        logger: "csv" or "tensorboard" (TorchRL loggers).
        progress: show a progress bar.
        iterations: with ``resume``, a new total to train to (default: the run's own).
        on_iteration: called with the iteration number at the end of each iteration.
        threads: torch intra-op threads; ``None``: 2 in the single-process layout (fastest on a
            quiet 2-core machine: 55 s per 3,000 iterations against 63 s with 1), 1 with workers
            or Ray (the simulators need the other cores). Where other jobs compete for the cores,
            use 1: torch's spinning worker threads then cost far more than they give (the CNN
            took 74 ms per frame with 2 threads against 2 ms with 1, measured here).
        scale: simulator workers and Ray (control/collection.py); not part of the run's config,
            so a resume may use another. Only the single-process layout checkpoints its running
            episode: with workers, a resumed run starts new episodes (reseeded by the iteration).

    Raises:
        WorkerError: a simulator worker or Ray collector died; the message names it and the
            intact checkpoint to resume from.
    """
    start_time = time.perf_counter()
    out = Path(out)
    log = _make_logger(logger, out)  # first: an unavailable logger fails before anything is written
    if resume:
        saved = run_folder.read_config(out)
        config, seed, perception = DQNConfig(**saved["dqn"]), saved["seed"], saved["perception"]
        if iterations is not None:
            config = config.replace(iterations=iterations)
        worlds = run_folder.read_worlds(out)
    else:
        worlds = world_specs(world)
        run_folder.create(out, config, worlds, seed, perception)
    name, env_worlds = run_folder.world_label(worlds), run_folder.env_world(worlds)
    perception_path = str(perception) if perception is not None else None
    torch.set_num_threads(threads or (2 if scale.exact_resume else 1))
    torch.manual_seed(seed)

    # Env, transforms, model, exploration.
    finetune = config.finetune_perception
    make_env = TrainEnv(env_worlds, perception_path, config.env, device, finetune)
    env = make_env() if scale.exact_resume else None  # the other layouts' collectors build their own
    if env is not None:
        env.set_seed(seed)
    actor = make_actor(config.hidden, _perception_net(perception_path) if finetune else None).to(device)
    policy, greedy = make_exploration_policy(actor, config)

    # Replay buffer, loss, optimiser, schedule.
    sampler = make_prioritized_sampler(config.buffer_size) if config.prioritized else RandomSampler()
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(config.buffer_size, device=device),
                                    sampler=sampler, batch_size=config.batch_size)
    loss_module, target_updater = make_loss(actor, config)
    # fused: one kernel for the whole step (measured 2.7 -> 1.3 ms per SGD step here).
    optimizer = (optim.SGD(loss_module.parameters(), lr=config.lr, momentum=config.momentum, fused=True)
                 if config.optimizer == "sgd" else optim.Adam(loss_module.parameters(), lr=config.lr, fused=True))
    scheduler = optim.lr_scheduler.StepLR(optimizer, step_size=config.lr_step, gamma=config.lr_gamma)

    # Evaluation: a separate plain env, the greedy policy, the fixed state set. Test scores are
    # always the paper's (+1 / -50), whatever reward trains, so that runs compare.
    test_env = CorridorEnv(env_worlds, **{**config.env, "start": "jitter", "reward": "paper"})
    greedy_policy = GreedyPolicy(actor_input_transform(perception_path, finetune), actor)
    eval_states = collect_eval_states(test_env, greedy_policy, config.eval_states, seed)

    state = {"iteration": 0, "tests": []}
    if resume:
        state = run_folder.load_checkpoint(
            out, actor=actor, loss_module=loss_module, optimizer=optimizer, scheduler=scheduler,
            greedy=greedy, buffer=buffer, env=_corridor(env) if scale.exact_resume else None,
        )
        eval_states = state.pop("eval_states")
        rng = state.pop("torch_rng")
    env_seed = seed if scale.exact_resume else seed + state["iteration"]  # new episodes on a resume
    _episode_trackers(state, scale)
    run_folder.truncate_metrics(out, state["iteration"])  # drop rows logged after that checkpoint

    collector = make_collector(make_env, policy, scale, env=env, seed=env_seed, device=device,
                               init_random_frames=max(config.learning_starts - state["iteration"], 0))
    if resume:
        torch.set_rng_state(rng)  # after building the collector, which draws while it sets up

    timings = dict.fromkeys(("collect", "sample", "update", "evaluate", "checkpoint"), 0.0)
    clock = [time.perf_counter()]

    def lap(part: str) -> None:
        """Charge the time since the last lap to ``part`` (the time/* metrics and the bench)."""
        now = time.perf_counter()
        timings[part] += now - clock[0]
        clock[0] = now

    def update(batch) -> float:
        """One gradient step of Algorithm 1 (see control/loss.py for the target)."""
        loss = loss_value(loss_module, batch, config)
        optimizer.zero_grad()
        loss.backward()
        if config.grad_clip:
            torch.nn.utils.clip_grad_norm_(loss_module.parameters(), config.grad_clip)
        optimizer.step()
        scheduler.step()
        if target_updater is not None:
            target_updater.step()
        buffer.update_tensordict_priority(batch)  # a no-op for the uniform sampler
        return loss.item()

    bar = tqdm(total=config.iterations, initial=state["iteration"], desc=f"train {name}",
               unit="it", disable=not progress)
    try:
        clock[0] = time.perf_counter()
        batches = frames(collector, scale) if state["iteration"] < config.iterations else ()  # a finished run
        for worker, data in batches:
            it = state["iteration"] = state["iteration"] + 1
            buffer.extend(data.select(*loss_module.in_keys))  # random frames carry no action values
            greedy.step(data.numel())
            _track_episode(state, data, log, it, worker)
            lap("collect")
            if len(buffer) >= max(config.learning_starts, config.batch_size):
                batch = buffer.sample()
                lap("sample")
                log.log_scalar("train/loss", update(batch), step=it)
                log.log_scalar("train/lr", scheduler.get_last_lr()[0], step=it)
                lap("update")
            log.log_scalar("train/epsilon", greedy.eps.item(), step=it)
            if it % config.q_every == 0:
                for command, q in zip(COMMANDS, mean_q(actor, eval_states)):
                    log.log_scalar(f"eval/q_{command}", q, step=it)
            if it % config.test_every == 0 or it == config.iterations:
                tests = run_test_episodes(test_env, greedy_policy, config.test_episodes,
                                          config.test_max_steps, seed=seed * 100_003 + it)
                mean_score = _log_tests(log, tests, it)
                state["tests"].append({"iteration": it, "episodes": [t.__dict__ for t in tests]})
                bar.set_postfix(test_score=f"{mean_score:.1f}")
                # DQN is not monotone: keep the best; a tie goes to the later, longer-trained weights (a
                # 300-step test often ties at its cap, and the first policy to reach it was the
                # less robust one at 1,000 steps in the obstacle world: README, Results)
                if mean_score >= state.get("best_test_score", -math.inf):
                    state["best_test_score"] = mean_score
                    run_folder.save_policy(out, actor, config, perception_path, name, path=out / "policy_best.pt")
            lap("evaluate")
            if it % config.checkpoint_every == 0 or it == config.iterations:
                for part, seconds in timings.items():
                    log.log_scalar(f"time/{part}", seconds, step=it)
                run_folder.save_checkpoint(
                    out, state, eval_states, actor=actor, loss_module=loss_module,
                    optimizer=optimizer, scheduler=scheduler, greedy=greedy, buffer=buffer,
                    env=_corridor(env) if scale.exact_resume else None,
                )
                lap("checkpoint")
            bar.update(1)
            if on_iteration is not None:
                on_iteration(it)
            if it >= config.iterations:
                break
    except WorkerError as e:
        raise WorkerError(f"{e}; stopped at iteration {state['iteration']}, {_last_checkpoint(out)}: "
                          f"resume with --resume {out}") from e
    finally:
        bar.close()
        collector.shutdown()
        test_env.close()
    run_folder.save_policy(out, actor, config, perception_path, name)
    seconds = time.perf_counter() - start_time
    last = state["tests"][-1]["episodes"] if state["tests"] else None
    score = sum(e["score"] for e in last) / len(last) if last else None
    print(f"trained {name}: {state['iteration']} iterations in {seconds:.0f} s, "
          f"last test mean score {score if score is None else round(score, 1)}; run folder {out}")
    return TrainResult(out, state["iteration"], score, seconds, timings)


def _make_logger(kind: str, out: Path):
    """TorchRL's CSV logger (what ``plot`` reads), or TensorBoard when it is installed."""
    try:
        return get_logger(kind, logger_name=str(out), experiment_name="metrics")
    except ImportError as e:
        raise ValueError(f"logger {kind!r} is not available ({e}); install it with "
                         f"pip install 'torchrl_explore[tensorboard]', or use the default csv logger") from e


def _corridor(env: TransformedEnv) -> CorridorEnv:
    """The gymnasium CorridorEnv inside the TorchRL env (for saving and restoring its episode)."""
    return env.base_env._env.unwrapped


def _last_checkpoint(out: Path) -> str:
    latest = out / "checkpoints" / "latest"
    return f"its last checkpoint ({latest.read_text().strip()}) is intact" if latest.exists() else "no checkpoint yet"


def _episode_trackers(state: dict, scale: Scale) -> None:
    """One running-episode return and length per worker. A checkpoint holds the episodes only
    for the single-process layout; with workers the episodes start again, and so do their
    trackers (also when the checkpoint came from another number of workers)."""
    returns, steps = state.get("episode_return"), state.get("episode_steps")
    if not scale.exact_resume or not isinstance(returns, list) or len(returns) != scale.simulators:
        returns, steps = [0.0] * scale.simulators, [0] * scale.simulators
    state["episode_return"], state["episode_steps"] = returns, steps


def _track_episode(state: dict, data, log, it: int, worker: int) -> None:
    state["episode_return"][worker] += data["next", "reward"].sum().item()
    state["episode_steps"][worker] += 1
    if data["next", "done"].any():
        log.log_scalar("train/episode_score", state["episode_return"][worker], step=it)
        log.log_scalar("train/episode_steps", state["episode_steps"][worker], step=it)
        state["episode_return"][worker], state["episode_steps"][worker] = 0.0, 0


def _log_tests(log, tests, it: int) -> float:
    """Log the test episodes' means (and the score's spread); returns the mean score."""
    n = len(tests)
    scores = [t.score for t in tests]
    mean = sum(scores) / n
    log.log_scalar("eval/test_score", mean, step=it)
    log.log_scalar("eval/test_steps", sum(t.steps for t in tests) / n, step=it)
    log.log_scalar("eval/test_distance", sum(t.distance for t in tests) / n, step=it)
    log.log_scalar("eval/test_laps", sum(t.laps for t in tests) / n, step=it)
    log.log_scalar("eval/test_score_std", math.sqrt(sum((s - mean) ** 2 for s in scores) / n), step=it)
    return mean


__all__ = ["TrainEnv", "TrainResult", "train"]
