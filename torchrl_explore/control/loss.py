"""The DQN loss with the target of the paper's Algorithm 1.

Algorithm 1 (Tai & Liu 2016, after Mnih et al. 2015), for a sampled transition (s, a, r, s'):

    y = r                                        if s' is terminal
    y = r + gamma * max_a' Q(s', a'; theta)      otherwise (a time limit is not terminal)
    loss = (y - Q(s, a; theta))^2, no gradient through y

TorchRL's ``DQNLoss`` with a TD(0) estimator computes exactly this (checked by
tests/test_dqn_loss.py against :func:`algorithm1_targets`); the loop calls it as
:func:`algorithm1_loss`; the paper's Caffe ``EuclideanLoss``
is half the mean squared error, which matters when reproducing its learning rate of 1e-6.

Beyond the paper, ``DQNConfig.expert_margin`` adds the large-margin loss of DQfD (Hester et al.
2018) towards the privileged expert's command, which the batched env labels every frame with
(:func:`expert_margin_loss`): the learner still explores and learns values by Algorithm 1, and is
pulled towards the expert's choice on the states it visits itself (DAgger's data).
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.objectives import DQNLoss, HardUpdate, ValueEstimators

from .config import DQNConfig

#: Where a transition keeps the expert's command for its state (``BatchedCorridorEnv(expert=True)``).
EXPERT_KEY = ("info", "expert")
#: DQfD's margin: Q of the expert's command must exceed every other command's by this much.
EXPERT_MARGIN = 0.8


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
    value = 0.5 * value if config.loss == "caffe_l2" else value
    if config.expert_margin:
        value = value + config.expert_margin * expert_margin_loss(loss_module, batch)
    return value


def expert_margin_loss(loss_module: DQNLoss, batch: TensorDictBase, margin: float = EXPERT_MARGIN) -> torch.Tensor:
    """DQfD's supervised loss, the batch mean of max_a [Q(s, a) + margin [a != a_E]] - Q(s, a_E),
    with a_E the expert's command (``batch[EXPERT_KEY]``) and Q the online network: zero once the
    expert's command leads every other by ``margin``."""
    net = loss_module.value_network
    td = batch.select(*net.in_keys).clone(False)
    with loss_module.value_network_params.to_module(net, preserve_module_state=False):
        q = net(td).get(loss_module.tensor_keys.action_value)
    expert = batch.get(EXPERT_KEY).long().reshape(-1, 1)
    q = q.reshape(expert.shape[0], -1)
    penalty = torch.full_like(q, margin).scatter(-1, expert, 0.0)
    return ((q + penalty).max(-1).values - q.gather(-1, expert)[:, 0]).mean()
