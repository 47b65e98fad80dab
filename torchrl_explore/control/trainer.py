"""The DQN loop: collect -> store -> sample -> target and update, with the paper's evaluation.

One iteration is one environment frame and (once the buffer holds ``learning_starts``
transitions) one gradient step, as in the paper. With workers a collector batch holds the frames
of several simulators, and each is still one iteration with its gradient step, so runs with any
number of workers compare at the same number of gradient steps. The parts are built by the
recipe (``recipes/*.py``); resuming is the recipe's business too (the checkpointer restores
every part before the loop starts), so the loop reads the same for a new and a resumed run.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

from . import run_folder
from .checkpointer import Checkpointer
from .collection import WorkerError, iter_frames
from .evaluator import Evaluator
from .learner import Learner
from .loss import EXPERT_KEY
from .recipe import Run
from .state import TrainState, passed

PHASES = ("collect", "sample", "update", "evaluate", "checkpoint")


@dataclass
class TrainResult:
    """What a finished (or resumed-and-finished) run reports."""

    run_dir: Path
    iterations: int
    last_test_mean_score: float | None
    seconds: float
    timings: dict[str, float]
    """Seconds spent in each of :data:`PHASES` (this session)."""


class Timings:
    """Seconds per labelled phase: ``with timings("collect"): ...``."""

    def __init__(self, phases=PHASES):
        self.seconds = dict.fromkeys(phases, 0.0)

    @contextlib.contextmanager
    def __call__(self, phase: str):
        start = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[phase] += time.perf_counter() - start


def train_loop(run: Run, *, collector, buffer, learner: Learner, greedy, evaluator: Evaluator,
               checkpointer: Checkpointer, state: TrainState,
               on_iteration: Callable[[int], None] | None = None) -> TrainResult:
    """Train until ``run.config.iterations``; returns the run's result.

    Args:
        run: the opened run (config, folder, metric log).
        collector: the collector of the run's layout (:func:`~.collection.make_collector`); shut
            down at the end, as is the evaluator's env.
        buffer: the replay buffer.
        learner: the loss of a batch and the gradient step on it.
        greedy: the epsilon-greedy module (annealed by the frames collected).
        evaluator: the Q-value set and the greedy tests (Figs. 5 and 6); it writes the policy
            files (``policy.pt``, and with ``keep_policies`` each checkpoint's).
        checkpointer: saves every part every ``checkpoint_every`` iterations.
        state: where the run stands (a new one, or what the checkpointer restored).
        on_iteration: called with the iteration number at the end of each iteration.

    Raises:
        WorkerError: a simulator worker or Ray collector died; the message names it and the
            intact checkpoint to resume from.
    """
    config, log, timings = run.config, run.log, Timings()
    start_time = time.perf_counter()
    frames = iter_frames(collector, run.scale)
    bar = tqdm(total=config.iterations, initial=state.iteration, desc=f"train {run.name}", unit="it",
               disable=not run.progress)
    try:
        while state.iteration < config.iterations:
            with timings("collect"):
                simulators, data = next(frames)  # one env step (of every robot, batched); the CNN's features
                left = config.iterations - state.iteration
                if data.numel() > left:  # the last batch may overshoot
                    data, simulators = data[:left], simulators[:left]
                before, state.iteration = state.iteration, state.iteration + data.numel()
                it = state.iteration
                transitions = learner.transitions(data)  # as the loss reads them
                if transitions is not None:
                    buffer.extend(transitions)
                greedy.step(data.numel())
                _track_episodes(state, data, log, it, simulators)
                if config.expert_margin:  # the env labels its frames for this loss: how often the robots agree
                    log("train/expert_agreement", (data["action"] == data[EXPERT_KEY]).float().mean().item(), it)
            if len(buffer) >= max(config.learning_starts, config.batch_size):
                losses = []
                for _ in range(run.scale.updates_per_step):
                    with timings("sample"):
                        batch = buffer.sample()
                    with timings("update"):
                        loss = learner.loss(batch)  # y = r if s' is terminal, else r + gamma max_a' Q(s', a'); (y - Q(s, a))^2
                        learner.step(batch, loss)
                        losses.append(loss.item())
                log("train/loss", sum(losses) / len(losses), it)
                log("train/lr", learner.lr, it)
            log("train/epsilon", greedy.eps.item(), it)
            with timings("evaluate"):
                mean_score = evaluator(state, log, since=before)
                if mean_score is not None:
                    bar.set_postfix(test_score=f"{mean_score:.1f}")
            if passed(before, it, config.checkpoint_every) or it == config.iterations:
                with timings("checkpoint"):
                    for phase, seconds in timings.seconds.items():
                        log(f"time/{phase}", seconds, it)
                    log.flush()
                    if config.keep_policies:  # before the checkpoint: a run killed between the two redoes both
                        evaluator.save_policy(run_folder.kept_policy_path(run.out, it), half=True)
                    checkpointer.save(state)
            bar.update(it - before)
            if on_iteration is not None:
                on_iteration(it)
    except WorkerError as e:
        latest = checkpointer.latest_name()
        intact = f"its last checkpoint ({latest}) is intact" if latest else "no checkpoint yet"
        raise WorkerError(f"{e}; stopped at iteration {state.iteration}, {intact}: resume with --resume {run.out}") from e
    finally:
        bar.close()
        collector.shutdown()
        evaluator.close()
    evaluator.save_policy(run.out / "policy.pt")
    seconds = time.perf_counter() - start_time
    last = state.tests[-1]["episodes"] if state.tests else None
    score = sum(e["score"] for e in last) / len(last) if last else None
    print(f"trained {run.name}: {state.iteration} iterations in {seconds:.0f} s, "
          f"last test mean score {score if score is None else round(score, 1)}; run folder {run.out}")
    return TrainResult(run.out, state.iteration, score, seconds, timings.seconds)


def _track_episodes(state: TrainState, data, log, it: int, simulators: list[int]) -> None:
    """Add each frame's reward to its simulator's running episode; log the mean score and length
    of the episodes that ended with these frames."""
    rewards = data["next", "reward"].reshape(len(simulators), -1).sum(-1).tolist()
    done = data["next", "done"].reshape(len(simulators), -1).any(-1).tolist()
    ended = []
    for sim, reward, finished in zip(simulators, rewards, done):
        state.episode_return[sim] += reward
        state.episode_steps[sim] += 1
        if finished:
            ended.append((state.episode_return[sim], state.episode_steps[sim]))
            state.episode_return[sim], state.episode_steps[sim] = 0.0, 0
    if ended:
        log("train/episode_score", sum(score for score, _ in ended) / len(ended), it)
        log("train/episode_steps", sum(steps for _, steps in ended) / len(ended), it)


__all__ = ["PHASES", "TrainResult", "Timings", "train_loop"]
