"""The paper's evaluation during training, as one stateful part of the run.

Every ``q_every`` iterations the mean Q-value per command of a fixed state set (Fig. 5); every
``test_every`` iterations greedy test episodes (Fig. 6); the best test so far (most goals met,
then the best mean score: :func:`~.evaluation.rank_episodes`) keeps its weights as
``policy_best.pt``, since DQN is not monotone.
"""

from __future__ import annotations

import math
from pathlib import Path

from ..commands import COMMANDS
from . import run_folder
from .evaluation import GreedyPolicy, collect_eval_states, mean_q, rank_episodes, run_test_episodes
from .state import TrainState, passed
from .train_env import actor_input_transform, make_test_env



class Evaluator:
    """Q-values of the fixed state set and greedy test episodes of ``actor``, on a plain env.

    Args:
        out: the run folder (``policy_best.pt`` goes there).
        actor: the Q-value actor being trained.
        config: the run's DQN config (schedule, test episodes, env overrides).
        world: what :class:`~torchrl_explore.envs.CorridorEnv` takes.
        perception: perception checkpoint of the run (``None``: shipped).
        name: the run's world label (saved in the policy file).
        seed: seeds the state set and the test episodes.
    """

    def __init__(self, out: Path, actor, config, world, perception, name: str, seed: int):
        self.out, self.actor, self.config, self.perception, self.name, self.seed = out, actor, config, perception, name, seed
        self.env = make_test_env(world, config.env)
        self.policy = GreedyPolicy(actor_input_transform(perception, config.finetune_perception), actor)
        self.states = collect_eval_states(self.env, self.policy, config.eval_states, seed)

    def state_dict(self) -> dict:
        return {"eval_states": self.states}

    def load_state_dict(self, state: dict) -> None:
        self.states = state["eval_states"]

    def __call__(self, state: TrainState, log, since: int) -> float | None:
        """Log what fell due between iteration ``since`` and ``state.iteration``; returns the
        test's mean score if one ran."""
        it = state.iteration
        if passed(since, it, self.config.q_every):
            for command, q in zip(COMMANDS, mean_q(self.actor, self.states)):
                log("eval/q_" + command, q, it)
        if not (passed(since, it, self.config.test_every) or it == self.config.iterations):
            return None
        tests = run_test_episodes(self.env, self.policy, self.config.test_episodes, self.config.test_max_steps,
                                  seed=self.seed * 100_003 + it)
        mean = _log_tests(log, tests, it)
        state.tests.append({"iteration": it, "episodes": [t.__dict__ for t in tests]})
        # Best: the most goals met (circling to the time limit meets none), then the best mean
        # score; a tie goes to the later, longer-trained weights (a 300-step test often ties at its
        # cap, and the first policy to reach it was the less robust one at 1,000 steps: README, Results).
        rank = list(rank_episodes(tests))
        if state.best_test_rank is None or rank >= state.best_test_rank:
            state.best_test_rank = rank
            self.save_policy(self.out / "policy_best.pt")
        return mean

    def save_policy(self, path: Path, half: bool = False) -> Path:
        return run_folder.save_policy(self.out, self.actor, self.config, self.perception, self.name, half=half,
                                      path=path)

    def close(self) -> None:
        self.env.close()


def _log_tests(log, tests, it: int) -> float:
    """Log the test episodes' means (and the score's spread); returns the mean score."""
    n = len(tests)
    scores = [t.score for t in tests]
    mean = sum(scores) / n
    log("eval/test_score", mean, it)
    log("eval/test_steps", sum(t.steps for t in tests) / n, it)
    log("eval/test_distance", sum(t.distance for t in tests) / n, it)
    log("eval/test_laps", sum(t.laps for t in tests) / n, it)
    log("eval/test_score_std", math.sqrt(sum((s - mean) ** 2 for s in scores) / n), it)
    return mean


__all__ = ["Evaluator"]
