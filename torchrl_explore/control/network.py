"""The control network of the paper's Fig. 2, as a TorchRL Q-value actor with epsilon-greedy."""

from __future__ import annotations

import math

import torch
from tensordict.nn import TensorDictSequential
from torch import nn
from torchrl.data import Categorical
from torchrl.modules import EGreedyModule, QValueActor

from .config import DQNConfig

FEATURE_SHAPE = (64, 15, 20)
N_ACTIONS = 3


class ControlNet(nn.Module):
    """Frozen CNN features (..., 64, 15, 20) -> three ReLU hidden layers -> Q(left, forward, right).

    Args:
        hidden: the three hidden layer sizes.
        feature_shape: shape of one feature map stack.
    """

    def __init__(self, hidden: tuple[int, ...] = DQNConfig.hidden, feature_shape=FEATURE_SHAPE):
        super().__init__()
        self.hidden = tuple(hidden)
        self.feature_shape = tuple(feature_shape)
        layers, width = [], math.prod(feature_shape)
        for size in hidden:
            layers += [nn.Linear(width, size), nn.ReLU()]
            width = size
        layers.append(nn.Linear(width, N_ACTIONS))
        self.mlp = nn.Sequential(*layers)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        return self.mlp(features.flatten(-len(self.feature_shape)))


def action_spec() -> Categorical:
    """The categorical spec of the three commands (0 left, 1 forward, 2 right)."""
    return Categorical(N_ACTIONS)


def make_actor(hidden: tuple[int, ...] = DQNConfig.hidden, in_key: str = "features") -> QValueActor:
    """The greedy Q-value actor: reads ``in_key``, writes ``action_value`` and a categorical ``action``."""
    return QValueActor(ControlNet(hidden), in_keys=[in_key], spec=action_spec())


def make_exploration_policy(actor: QValueActor, config: DQNConfig) -> tuple[TensorDictSequential, EGreedyModule]:
    """The actor followed by annealed epsilon-greedy; call ``greedy.step(n)`` as training advances.

    Epsilon-greedy acts only under ``ExplorationType.RANDOM`` (the collector's default); evaluation
    runs under ``DETERMINISTIC`` and gets the greedy actor.
    """
    greedy = EGreedyModule(action_spec(), eps_init=float(config.eps_init), eps_end=float(config.eps_end),
                           annealing_num_steps=config.eps_steps)
    return TensorDictSequential(actor, greedy), greedy
