"""One gradient step of the paper's Algorithm 1, in the two calls the training loop makes."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

from .config import DQNConfig
from .loss import EXPERT_KEY, algorithm1_loss
from .replay import NStepReturns


class Learner:
    """The loss of a sampled batch (:meth:`loss`) and the gradient step on it (:meth:`step`).

    Args:
        loss_module: TorchRL's ``DQNLoss`` (:func:`~.loss.make_loss`).
        optimizer: over ``loss_module``'s parameters; ``scheduler``: its learning-rate schedule.
        target_updater: the target network's hard update, or ``None`` (Algorithm 1: no target net).
        buffer: the replay buffer (its priorities follow the TD errors; a no-op when uniform).
        config: ``loss`` and ``grad_clip``.
    """

    def __init__(self, loss_module, optimizer, scheduler, target_updater, buffer, config: DQNConfig):
        self.loss_module, self.optimizer, self.scheduler = loss_module, optimizer, scheduler
        self.target_updater, self.buffer, self.config = target_updater, buffer, config
        self.n_step = NStepReturns(config.n_steps, config.gamma) if config.n_steps > 1 else None

    @property
    def in_keys(self) -> list:
        """What the loss reads of a transition: what the replay buffer needs to keep."""
        return [*self.loss_module.in_keys, *([EXPERT_KEY] if self.config.expert_margin else [])]

    def transitions(self, frames: TensorDictBase) -> TensorDictBase | None:
        """What the replay buffer keeps of a batch of collected ``frames`` (one per robot, in the
        same order every call): the keys the loss reads, with ``n_steps`` returns folded in
        (``None`` while the first n - 1 batches wait for their later rewards)."""
        kept = frames.select(*self.in_keys)
        return kept if self.n_step is None else self.n_step(kept)

    @property
    def lr(self) -> float:
        return self.scheduler.get_last_lr()[0]

    def loss(self, batch: TensorDictBase) -> torch.Tensor:
        """(y - Q(s, a))^2 with Algorithm 1's target y, plus the expert margin if the config has one (control/loss.py)."""
        return algorithm1_loss(self.loss_module, batch, self.config)

    def step(self, batch: TensorDictBase, loss: torch.Tensor) -> None:
        """Back-propagate ``batch``'s ``loss``, clip, step the optimiser and its schedule, the
        target network, and the replay priorities of the batch (its TD errors, which the loss wrote)."""
        self.optimizer.zero_grad()
        loss.backward()
        if self.config.grad_clip:
            torch.nn.utils.clip_grad_norm_(self.loss_module.parameters(), self.config.grad_clip)
        self.optimizer.step()
        self.scheduler.step()
        if self.target_updater is not None:
            self.target_updater.step()
        self.buffer.update_tensordict_priority(batch)  # a no-op for the uniform sampler


__all__ = ["Learner"]
