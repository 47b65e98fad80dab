"""The control network of the paper's Fig. 2, as a TorchRL Q-value actor with epsilon-greedy.

By default the actor reads the frozen CNN's feature maps (the paper). With end-to-end fine-tuning
(the paper's future work, ``DQNConfig.finetune_perception``) the actor holds a trainable copy of
the CNN's convolutional stages and reads the preprocessed depth frame instead.
"""

from __future__ import annotations

import copy
import math

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictSequential
from torch import nn
from torchrl.data import Categorical
from torchrl.envs.utils import ExplorationType, exploration_type
from torchrl.modules import EGreedyModule, QValueActor

from ..commands import MIRRORED, REST
from ..perception.model import PerceptionNet
from ..transforms import pool_features
from .config import DQNConfig
from .memory import FeatureHistory

FEATURE_SHAPE = (64, 15, 20)
N_ACTIONS = 3
LAST_ACTION = "last_action"
"""The key of the command taken last, where the control network reads it (``DQNConfig.last_action``)."""
LAST_ACTION_WIDTH = N_ACTIONS + 1
"""One-hot width of the last command: the three commands and :data:`~torchrl_explore.commands.REST`."""
HISTORY = "history"
"""The key of the earlier frames' pooled features, where the control network reads them (``DQNConfig.history``)."""


def memory_keys(last_action: bool, history) -> list[str]:
    """The actor's in keys after the features: what a network of these options reads besides the frame."""
    return [LAST_ACTION] * bool(last_action) + [HISTORY] * bool(history)


class ControlNet(nn.Module):
    """Frozen CNN features (..., 64, 15, 20) -> three ReLU hidden layers -> Q(left, forward, right).

    Args:
        hidden: the three hidden layer sizes.
        feature_shape: shape of one feature map stack.
        last_action: the network also reads the command taken last (``last_action``, 0-2, or
            :data:`~torchrl_explore.commands.REST` at an episode's start), one-hot beside the
            first hidden layer's output: beside the 19,200 features of the first layer's input,
            four more would start with a vanishing share of it.
        mirror_symmetric: Q(s) = g(s) + swap(g(mirror s)) (``DQNConfig.mirror_symmetric``): the
            Q-values of a mirrored frame are then exactly the frame's with left and right swapped,
            for features of a CNN with mirror-symmetric kernels
            (:func:`~torchrl_explore.perception.symmetrize_kernels_`). Twice the compute.
        history: the network also reads the pooled features of the frames this many steps back
            (``history``, (..., len(history), 64, 3, 4), :func:`~torchrl_explore.transforms.make_history_transform`),
            beside the features in the first layer's input (``DQNConfig.history``).
        state_pool: average the current frame's maps over cells of (rows, columns) before the
            first layer (:func:`~torchrl_explore.transforms.pool_features`, ``DQNConfig.state_pool``);
            ``()``: the full maps.

    The extra inputs come after the features in the order ``last_action``, ``history``
    (:func:`memory_keys`), as the actor's in keys give them.
    """

    def __init__(self, hidden: tuple[int, ...] = DQNConfig.hidden, feature_shape=FEATURE_SHAPE,
                 last_action: bool = False, mirror_symmetric: bool = False, history: tuple[int, ...] = (),
                 state_pool: tuple[int, ...] = ()):
        super().__init__()
        self.hidden = tuple(hidden)
        self.feature_shape = tuple(feature_shape)
        self.last_action = last_action
        self.mirror_symmetric = mirror_symmetric
        self.history = tuple(history)
        self.state_pool = tuple(state_pool)
        frame = math.prod(self._state(torch.zeros(self.feature_shape)).shape)
        pooled = math.prod(pool_features(torch.zeros(self.feature_shape)).shape)
        layers, width = [], frame + len(self.history) * pooled
        for i, size in enumerate(hidden):
            layers += [nn.Linear(width + (LAST_ACTION_WIDTH if last_action and i == 1 else 0), size), nn.ReLU()]
            width = size
        layers.append(nn.Linear(width, N_ACTIONS))
        self.mlp = nn.Sequential(*layers)

    def forward(self, features: torch.Tensor, *memory: torch.Tensor) -> torch.Tensor:
        last_action = memory[0] if self.last_action else None
        history = memory[-1] if self.history else None
        if not self.mirror_symmetric:
            return self._q(features, last_action, history)
        # The frame and its mirror image in one pass; a last command of left is a mirrored right.
        both = torch.stack([features, features.flip(-1)])
        if last_action is not None:
            mirror = torch.as_tensor(MIRRORED, device=last_action.device)
            last_action = torch.stack([last_action, mirror[last_action.long()]])
        if history is not None:
            history = torch.stack([history, history.flip(-1)])
        own, mirrored = self._q(both, last_action, history)
        return own + mirrored[..., list(MIRRORED[:N_ACTIONS])]

    def _q(self, features: torch.Tensor, last_action: torch.Tensor | None, history: torch.Tensor | None) -> torch.Tensor:
        x = self._state(features).flatten(-len(self.feature_shape))
        if history is not None:
            x = torch.cat([x, history.flatten(-len(self.feature_shape) - 1)], -1)
        if not self.last_action:
            return self.mlp(x)
        x = self.mlp[:2](x)
        last = nn.functional.one_hot(last_action.long(), LAST_ACTION_WIDTH).to(x.dtype)
        return self.mlp[2:](torch.cat([x, last.expand(*x.shape[:-1], LAST_ACTION_WIDTH)], -1))

    def _state(self, features: torch.Tensor) -> torch.Tensor:
        """The current frame's maps as the first layer reads them: pooled by ``state_pool``, or whole."""
        return pool_features(features, self.state_pool) if self.state_pool else features


class QEnsemble(nn.Module):
    """The mean Q-values of several :class:`ControlNet` s of one architecture, on the same inputs.

    Most of a trained control network's decisions rest on Q-value gaps smaller than its own
    errors, and networks trained apart err apart (README, The explorer): their mean errs less
    than any of them. A policy file holding several networks' weights loads as this
    (``export-policy A.pt B.pt ... OUT``, which refuses networks that differ). What it reads
    (``last_action``, ``history``, ...) is what its first network reads.
    """

    def __init__(self, members: list[ControlNet]):
        super().__init__()
        self.members = nn.ModuleList(members)
        first = members[0]
        self.hidden, self.feature_shape, self.last_action, self.mirror_symmetric, self.history, self.state_pool = (
            first.hidden, first.feature_shape, first.last_action, first.mirror_symmetric, first.history,
            first.state_pool)

    def forward(self, features: torch.Tensor, *memory: torch.Tensor) -> torch.Tensor:
        return torch.stack([m(features, *memory) for m in self.members]).mean(0)


class EndToEndNet(nn.Module):
    """Preprocessed depth (..., 1, 120, 160) -> the perception CNN's conv stages -> :class:`ControlNet`.

    The DQN loss then trains the CNN too. Only ``perception.features`` is used: the CNN's own
    command head is not part of the Q-function.
    """

    def __init__(self, perception: PerceptionNet, control: ControlNet):
        super().__init__()
        self.perception = perception.train().requires_grad_(True)
        self.control = control

    def forward(self, depth: torch.Tensor, *memory: torch.Tensor) -> torch.Tensor:
        lead = depth.shape[:-3]
        features = self.perception.features(depth.reshape(-1, *depth.shape[-3:]))
        return self.control(features.reshape(*lead, *features.shape[1:]), *memory)


def action_spec() -> Categorical:
    """The categorical spec of the three commands (0 left, 1 forward, 2 right)."""
    return Categorical(N_ACTIONS)


def make_actor(hidden: tuple[int, ...] = DQNConfig.hidden, perception: PerceptionNet | None = None,
               last_action: bool = False, mirror_symmetric: bool = False, history: tuple[int, ...] = (),
               state_pool: tuple[int, ...] = (), ensemble: int = 1) -> QValueActor:
    """The greedy Q-value actor: writes ``action_value`` and a categorical ``action``.

    Without ``perception`` it reads ``features`` (frozen CNN maps); with it, the actor is
    :class:`EndToEndNet` around a trainable copy of ``perception`` and reads ``depth`` (the
    :class:`~torchrl_explore.transforms.DepthPreprocess` output). With ``last_action`` it also
    reads :data:`LAST_ACTION`, with ``history`` :data:`HISTORY`; ``mirror_symmetric`` and
    ``history``: see :class:`ControlNet` (frozen features only), as is ``state_pool``. With
    ``ensemble`` > 1 the actor's Q-values are the mean of that many such networks
    (:class:`QEnsemble`, frozen features only): a policy file's, not one to train.
    """
    extra = memory_keys(last_action, history)
    if perception is None:
        nets = [ControlNet(hidden, last_action=last_action, mirror_symmetric=mirror_symmetric, history=history,
                           state_pool=state_pool) for _ in range(ensemble)]
        net = nets[0] if ensemble == 1 else QEnsemble(nets)
        return QValueActor(net, in_keys=["features", *extra], spec=action_spec())
    if ensemble != 1:
        raise ValueError("an ensemble of control networks needs frozen features, not a trainable perception CNN")
    for option, value in (("mirror_symmetric", mirror_symmetric), ("history", history)):
        if value:
            raise ValueError(f"{option} needs frozen features, not a trainable perception CNN")
    net = EndToEndNet(copy.deepcopy(perception), ControlNet(hidden, perception.config.feature_shape, last_action,
                                                            state_pool=state_pool))
    return QValueActor(net, in_keys=["depth", *extra], spec=action_spec())


def actor_for(config: DQNConfig, perception: PerceptionNet | None = None) -> QValueActor:
    """:func:`make_actor` with the network options of ``config`` (``perception``: the CNN to
    fine-tune, for ``config.finetune_perception``; ``None`` on frozen features)."""
    return make_actor(config.hidden, perception, config.last_action, config.mirror_symmetric, config.history,
                      config.state_pool)


def actor_input(actor: QValueActor, x: torch.Tensor, last_action: torch.Tensor | int | None = None,
                history: torch.Tensor | None = None) -> TensorDict:
    """What ``actor`` reads, for ``x`` (features or a preprocessed frame, batch dims first): ``x``
    under its first in key and, for an actor that reads its last command, ``last_action``
    (``None``: every robot at rest), for one that reads earlier frames, ``history`` (``None``:
    the frame's own, as at an episode's start)."""
    td = TensorDict({actor.in_keys[0]: x}, x.shape[:-3], device=x.device)
    if LAST_ACTION in actor.in_keys:
        td[LAST_ACTION] = (torch.full(td.batch_size, REST, device=x.device) if last_action is None
                           else torch.as_tensor(last_action, device=x.device))
    if HISTORY in actor.in_keys:
        td[HISTORY] = FeatureHistory(control_net(actor).history)(x) if history is None else history
    return td


def control_net(actor: QValueActor) -> ControlNet | QEnsemble:
    """The :class:`ControlNet` (or :class:`QEnsemble`) inside an actor of :func:`make_actor`."""
    net = actor.module[0].module
    return net.control if isinstance(net, EndToEndNet) else net


def finetuned_perception(actor: QValueActor) -> PerceptionNet | None:
    """The actor's trainable CNN, or ``None`` for an actor on frozen features."""
    net = actor.module[0].module
    return net.perception if isinstance(net, EndToEndNet) else None


class EGreedyPolicy(TensorDictSequential):
    """``TensorDictSequential(actor, greedy)``, with TorchRL's ``EGreedyModule`` as ``greedy``,
    that skips the actor when every frame of the batch is to act at random.

    Early in a run nearly every action is random (epsilon starts at 1), and the actor's pass over
    one frame reads every weight of the first layer (4.9 MB) for a choice that is thrown away. So
    before the actor runs, the coins that ``greedy`` is about to draw are peeked at (CPU random
    state forked, so ``greedy`` then draws the same ones): the actions, and the run, are those of
    the plain sequence. Skipped frames get NaN Q-values (the keys stay the same every call; no
    training code reads the collected Q-values). On another device the actor always runs: peeking
    would cost a host sync there, and batches of many robots rarely act all at random.
    """

    def forward(self, tensordict: TensorDictBase, *args, **kwargs) -> TensorDictBase:
        actor, greedy = self.module
        if exploration_type() in (ExplorationType.RANDOM, None) and greedy.eps.device.type == "cpu":
            with torch.random.fork_rng(devices=[]):
                all_random = bool((torch.rand(tensordict.shape) < greedy.eps).all())
            if all_random:
                shape = tensordict.shape
                tensordict.set("action", action_spec().zero(shape))
                tensordict.set("action_value", torch.full((*shape, N_ACTIONS), math.nan))
                tensordict.set("chosen_action_value", torch.full((*shape, 1), math.nan))
                return greedy(tensordict)
        return super().forward(tensordict, *args, **kwargs)


def make_exploration_policy(actor: QValueActor, config: DQNConfig) -> tuple[EGreedyPolicy, EGreedyModule]:
    """The actor followed by annealed epsilon-greedy; call ``greedy.step(n)`` as training advances.

    Epsilon-greedy acts only under ``ExplorationType.RANDOM`` (the collector's default); evaluation
    runs under ``DETERMINISTIC`` and gets the greedy actor.
    """
    greedy = EGreedyModule(action_spec(), eps_init=float(config.eps_init), eps_end=float(config.eps_end),
                           annealing_num_steps=config.eps_steps)
    return EGreedyPolicy(actor, greedy), greedy
