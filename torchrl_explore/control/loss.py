"""The DQN loss with the target of the paper's Algorithm 1.

Algorithm 1 (Tai & Liu 2016, after Mnih et al. 2015), for a sampled transition (s, a, r, s'):

    y = r                                        if s' is terminal
    y = r + gamma * max_a' Q(s', a'; theta)      otherwise (a time limit is not terminal)
    loss = (y - Q(s, a; theta))^2, no gradient through y

TorchRL's ``DQNLoss`` with a TD(0) estimator computes exactly this (checked by
tests/test_dqn_loss.py against :func:`algorithm1_targets`); the loop calls it as
:func:`algorithm1_loss`; the paper's Caffe ``EuclideanLoss``
is half the mean squared error, which matters when reproducing its learning rate of 1e-6.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.objectives import DQNLoss, HardUpdate, ValueEstimators

from .config import DQNConfig


def algorithm1_targets(reward: torch.Tensor, terminated: torch.Tensor, next_q: torch.Tensor, gamma: float) -> torch.Tensor:
    """The two visible lines of Algorithm 1: y = r at a terminal s', else r + gamma max_a' Q(s', a')."""
    bootstrap = next_q.max(dim=-1, keepdim=True).values.detach()
    return reward + gamma * (~terminated).float() * bootstrap


def make_loss(actor, config: DQNConfig) -> tuple[DQNLoss, HardUpdate | None]:
    """``DQNLoss`` (TD(0), gamma from the config) and, if the config has one, the target updater."""
    loss = DQNLoss(
        actor,
        loss_function="smooth_l1" if config.loss == "smooth_l1" else "l2",
        delay_value=config.target_update > 0,
        double_dqn=config.double_dqn,
        action_space="categorical",
    )
    loss.make_value_estimator(ValueEstimators.TD0, gamma=config.gamma)
    updater = HardUpdate(loss, value_network_update_interval=config.target_update) if config.target_update > 0 else None
    return loss, updater


def algorithm1_loss(loss_module: DQNLoss, batch: TensorDictBase, config: DQNConfig) -> torch.Tensor:
    """The scalar the training loop back-propagates: ``DQNLoss``'s mean of (y - Q(s, a))^2 with
    the target y of :func:`algorithm1_targets` (a target network's Q(s', .) when the config has
    one; double DQN picks a' with the online network), halved for Caffe's EuclideanLoss."""
    value = loss_module(batch)["loss"]
    return 0.5 * value if config.loss == "caffe_l2" else value
