"""The training loop's own counters, typed: what a checkpoint saves besides the parts' weights."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field


@dataclass
class TrainState:
    """Where a run stands. Saved in every checkpoint (as a plain dict: checkpoints load
    weights-only) and restored by :class:`~torchrl_explore.control.checkpointer.Checkpointer`."""

    iteration: int = 0
    """Iterations done: environment frames, one gradient step each once learning starts."""
    tests: list[dict] = field(default_factory=list)
    """Every greedy test so far: ``{"iteration", "episodes": [Episode fields, trajectory included]}``."""
    best_test_rank: list | None = None
    """[goals met, mean score] of the best test so far (its weights are ``policy_best.pt``)."""
    episode_return: list[float] = field(default_factory=list)
    """Return of each simulator's running training episode."""
    episode_steps: list[int] = field(default_factory=list)
    """Length of each simulator's running training episode."""

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> "TrainState":
        """The state a checkpoint saved; entries it does not know (older versions) are ignored."""
        known = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in data.items() if k in known})

    def start_episodes(self, simulators: int, keep: bool) -> None:
        """One running-episode tracker per simulator: kept from the checkpoint when its episodes
        continue (``keep``: the single-process layout) and their number matches, else reset."""
        if not keep or len(self.episode_return) != simulators:
            self.episode_return, self.episode_steps = [0.0] * simulators, [0] * simulators


def passed(before: int, now: int, every: int) -> bool:
    """Whether the iteration count went past a multiple of ``every`` from ``before`` to ``now``
    (one frame adds one; a batched backend's step adds one per robot)."""
    return now // every > before // every
