"""DQN settings: one dataclass, named presets, and strict overrides.

``paper`` is Table 1 of Tai & Liu (2016) exactly; ``tuned`` is what reaches the goals best here
(its choices and their measured effect are in the README's results section).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from ..checks import is_number, is_whole, refuse_unknown_options
from ..envs import EnvConfig
from ..perception.model import PerceptionConfig
from ..teleop.expert import ExpertConfig
from ..transforms import check_history_steps, check_pool_kernel


@dataclass(frozen=True)
class DQNConfig:
    """Control network, DQN and evaluation schedule."""

    hidden: tuple[int, ...] = (64, 64, 32)
    """Sizes of the control network's three fully connected hidden layers. The paper gives three
    layers, not their sizes; these keep the paper's 15,000 iterations to a few minutes on a
    laptop CPU (README, Speed: larger layers cost most in the first one, 19,200 inputs wide)."""
    iterations: int = 15_000
    """Environment steps of training; one gradient step each once learning starts (paper: 15,000)."""
    batch_size: int = 32
    """Transitions per gradient step (paper: 32)."""
    buffer_size: int = 5_000
    """Replay memory capacity, transitions (paper: 5,000)."""
    learning_starts: int = 32
    """Random-action steps that fill the buffer before the first gradient step."""
    gamma: float = 0.85
    """Discount factor (paper: 0.85)."""
    optimizer: str = "sgd"
    """"sgd" (paper) or "adam"."""
    lr: float = 1e-6
    """Learning rate (paper: 1e-6)."""
    momentum: float = 0.9
    """SGD momentum (paper: 0.9); unused by Adam."""
    lr_step: int = 10_000
    """Multiply the learning rate by ``lr_gamma`` every this many gradient steps (paper: 10,000)."""
    lr_gamma: float = 0.1
    """See ``lr_step`` (paper: 0.1)."""
    loss: str = "caffe_l2"
    """"caffe_l2": Caffe's EuclideanLoss, 1/(2N) sum of squares (the paper's); "l2": the mean
    squared error; "smooth_l1": Huber."""
    target_update: int = 0
    """Hard-copy the online network into a target network every this many gradient steps;
    0 = no target network: the target uses the current weights, detached (Algorithm 1)."""
    double_dqn: bool = False
    """Double DQN targets (needs ``target_update`` > 0)."""
    prioritized: bool = False
    """Prioritised replay instead of uniform sampling."""
    eps_init: float = 1.0
    """Initial epsilon of epsilon-greedy exploration."""
    eps_end: float = 0.1
    """Final epsilon."""
    eps_steps: int = 10_000
    """Steps over which epsilon anneals linearly from ``eps_init`` to ``eps_end``."""
    grad_clip: float = 0.0
    """Clip the gradient norm to this; 0 = no clipping."""
    eval_states: int = 64
    """Size of the fixed evaluation state set whose mean Q-values are logged (Fig. 5)."""
    q_every: int = 300
    """Log the evaluation set's mean Q-value per command every this many iterations (paper: 300)."""
    test_every: int = 1_000
    """Run greedy test episodes every this many iterations (paper: 1,000)."""
    test_episodes: int = 5
    """Greedy test episodes per test (paper: 5)."""
    test_max_steps: int = 300
    """Test episodes are cut off here, so that a good policy does not stall training."""
    checkpoint_every: int = 300
    """Write a resumable checkpoint every this many iterations (paper: 300)."""
    keep_policies: bool = False
    """Also write each checkpoint's weights as a policy file, ``RUN/policies/it_N.pt`` (half
    precision, what ``export-policy RUN/checkpoints/it_N`` writes; about 3 MB each). The run
    folder keeps only its last two checkpoints, and DQN's weights can be worse at a run's end than
    part of the way through: with this, every point of the run can be driven afterwards."""
    finetune_perception: bool = False
    """Train the perception CNN's conv stages end to end by the DQN loss (the paper's future work),
    starting from the perception checkpoint, instead of keeping them frozen. The replay buffer then
    holds preprocessed depth frames (the same size as the feature maps), and every gradient step
    runs the CNN on the batch: about 10x slower per iteration on a CPU."""
    expert_margin: float = 0.0
    """Weight of DQfD's large-margin loss towards the privileged expert teleoperator's command
    (control/loss.py), added to the DQN loss; 0 = pure DQN. Needs the batched backend, whose env
    labels every frame with the expert's command for the robot's pose."""
    expert_wide_corners: float = 0.0
    """The labelling expert takes bends on their outer side (:class:`~torchrl_explore.teleop.ExpertConfig`'s
    ``wide_corners``, 0 to 1); 0 = the centre line's pursuit, which turns in before a corner on
    what only the route knows."""
    last_action: bool = False
    """Give the control network the command it took last (TorchRL's ``LastAction`` transform on
    the env; at an episode's start :data:`~torchrl_explore.commands.REST`) beside the CNN's
    features. One frame of a 57-degree camera facing a wall does not say which way the corridor
    turns; the command taken while the opening was still in view does. Off in the paper."""
    mirror_symmetric: bool = False
    """Make the control network left-right symmetric by construction: Q(s) = g(s) + swap(g(mirror s)),
    with g the three hidden layers, mirror s the frame's features flipped along their width (and
    the last command's left and right swapped) and swap exchanging Q(left) and Q(right). Which way
    round a ring is driven is then never decided by the network's own errors, which otherwise
    exceed most of the gaps between its Q-values (README, The explorer). It needs a perception CNN
    whose features of a mirrored frame are its features mirrored (``train-perception
    --mirror-symmetric``), and frozen features (not with ``finetune_perception``)."""
    history: tuple[int, ...] = ()
    """Give the control network the CNN's features of the frames this many steps back as well
    (e.g. ``(8, 16, 24)``: about 3 m of driving), averaged over 5 x 5 cells (64 x 3 x 4 each;
    TorchRL's ``CatFrames`` on the env, :func:`~torchrl_explore.transforms.make_history_transform`),
    beside the current frame's. At a corner sharper than about 75 degrees the way on has left
    the 57-degree view before the turn must start; frames a few metres back still show it.
    Empty (no memory) in the paper. Frozen features only (not with ``finetune_perception``)."""
    state_pool: tuple[int, ...] = ()
    """Average the current frame's feature maps over cells of this many (rows, columns) before the
    control network reads them, e.g. ``(3, 2)``: 64 x 5 x 10 = 3,200 numbers instead of 19,200.
    The first hidden layer, which is most of a gradient step's cost, shrinks by as much. Empty
    (the full maps) in the paper. The cells must tile the 15 x 20 maps exactly."""
    n_steps: int = 1
    """Returns over this many steps in every target: y = r_t + ... + gamma^(n-1) r_(t+n-1) +
    gamma^n max_a' Q(s_(t+n), a'), cut at an episode's end (TorchRL's ``MultiStepTransform`` on the
    way into the replay buffer); 1 is Algorithm 1's one-step target. It needs frames in a fixed
    order of robots: one simulator or the batched backend."""
    env: dict = field(default_factory=dict)
    """Overrides of the env's :class:`~torchrl_explore.envs.EnvConfig` (e.g. {"start": "route"})."""

    def __post_init__(self):
        for f in dataclasses.fields(self):
            if f.name not in ("history", "state_pool", "env"):  # checked below, each by its own rule
                _check_type(f.name, getattr(self, f.name), f.type)
        _check_choice("optimizer", self.optimizer, ("sgd", "adam"))
        _check_choice("loss", self.loss, ("caffe_l2", "l2", "smooth_l1"))
        if self.double_dqn and self.target_update <= 0:
            raise ValueError("DQNConfig: double_dqn needs a target network (target_update > 0)")
        if len(self.hidden) != 3:
            raise ValueError(f"DQNConfig.hidden: the control network has three hidden layers, got {self.hidden}")
        for name in ("iterations", "batch_size", "buffer_size", "q_every", "test_every", "checkpoint_every"):
            if getattr(self, name) < 1:
                raise ValueError(f"DQNConfig.{name} must be >= 1, got {getattr(self, name)}")
        if self.mirror_symmetric and self.finetune_perception:
            raise ValueError("DQNConfig: mirror_symmetric needs frozen features (the fine-tuned CNN's kernels "
                             "would not stay symmetric), not finetune_perception")
        if self.n_steps < 1:
            raise ValueError(f"DQNConfig.n_steps must be a whole number >= 1, got {self.n_steps!r}")
        object.__setattr__(self, "history", check_history_steps(self.history))  # a list from config.json
        if self.history and self.finetune_perception:
            raise ValueError("DQNConfig: history needs frozen features (the remembered features of a trained CNN "
                             "would go stale), not finetune_perception")
        try:
            kernel = check_pool_kernel(self.state_pool, PerceptionConfig().feature_shape[1:])
        except ValueError as e:
            raise ValueError(f"DQNConfig.state_pool: {e}") from None
        object.__setattr__(self, "state_pool", kernel)
        if self.expert_margin < 0:
            raise ValueError(f"DQNConfig.expert_margin must be >= 0, got {self.expert_margin}")
        if self.expert_wide_corners and not self.expert_margin:
            raise ValueError("DQNConfig.expert_wide_corners sets the rule of the expert-margin loss's labels: it "
                             "needs expert_margin > 0")
        try:
            ExpertConfig(wide_corners=self.expert_wide_corners)
        except ValueError as e:
            raise ValueError(f"DQNConfig.expert_wide_corners: {e}") from None
        _check_env_options(self.env)

    def expert_labels(self) -> ExpertConfig | None:
        """The rule of the expert whose commands label the batched env's frames, or ``None``
        without the expert-margin loss (no labels)."""
        return ExpertConfig(wide_corners=self.expert_wide_corners) if self.expert_margin else None

    def replace(self, **overrides: Any) -> "DQNConfig":
        """A copy with ``overrides``; an unknown field is an error naming it."""
        refuse_unknown_options(overrides, DQNConfig, "DQN")
        return dataclasses.replace(self, **overrides)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def _check_env_options(options) -> None:
    """Refuse an ``env`` entry that is not an :class:`~torchrl_explore.envs.EnvConfig` field, or
    a value the env refuses, naming it (before a run folder is written)."""
    if not isinstance(options, dict):
        raise ValueError(f"DQNConfig.env must be a dict of env options, got {options!r}")
    try:
        refuse_unknown_options(options, EnvConfig, "env")
        EnvConfig(**options)
    except (TypeError, ValueError) as e:
        raise ValueError(f"DQNConfig.env: {e}") from e


_TYPE_CHECKS = {
    "bool": (lambda v: isinstance(v, bool), "true or false"),
    "int": (is_whole, "a whole number"),
    "float": (is_number, "a number"),
    "str": (lambda v: isinstance(v, str), "a string"),
    "tuple[int, ...]": (lambda v: isinstance(v, (tuple, list)) and all(map(is_whole, v)), "a list of whole numbers"),
}


def _check_type(name: str, value: Any, annotation: str) -> None:
    """Refuse a value of the wrong kind, naming the field: a ``--set`` value that is not JSON
    arrives as a string (``keep_policies=yes``), which Python would otherwise take as true."""
    accepts, kind = _TYPE_CHECKS[annotation]
    if not accepts(value):
        raise ValueError(f"DQNConfig.{name} must be {kind}, got {value!r}")


def _check_choice(name: str, value: str, choices: tuple[str, ...]) -> None:
    if value not in choices:
        raise ValueError(f"DQNConfig.{name} must be one of {choices}, got {value!r}")


PRESETS: dict[str, DQNConfig] = {
    # Table 1 of the paper, exactly.
    "paper": DQNConfig(),
    # Best found here; see README "Results" for the measured effect of each change.
    "tuned": DQNConfig(
        optimizer="adam",
        lr=5e-5,
        loss="smooth_l1",
        target_update=500,
        double_dqn=True,
        lr_step=1_000_000,
        eps_steps=5_000,
        eps_end=0.05,
        learning_starts=500,
        grad_clip=10.0,
        # Circling on the spot survives in a 2.4 m corridor: end it after 20 steps without progress.
        env={"start": "route", "reward": "progress", "no_progress_steps": 20},
    ),
}
# The explorer (recipes/explorer.py): ``tuned`` at the batched backend's scale, many robots in a pool
# of random worlds, with what reached the most unseen worlds there (README, Results, The explorer):
# the expert-margin loss; a left-right symmetric network (on the shipped symmetric CNN's features)
# that reads the frame's features averaged over 3 x 2 cells (as many goals as the full maps, at
# 1.6x the frames a second), the last command and the pooled features of the frames 8, 16 and 24 steps
# back; 3-step returns; a replay memory of the last 25,000 frames (3.8 GB of feature maps) sampled 64 at
# a time; epsilon annealed over 30,000 frames; the target network copied every 1,000 gradient
# steps; a checkpoint every 25,000 frames (the unseen worlds' goals swing from one to the next:
# pick one by validation). Its labels take bends on their outer side (wide corners, margin 3.0), and
# a fifth of the pool's worlds are open routes, a fifth have an obstacle just past a corner.
PRESETS["explorer"] = PRESETS["tuned"].replace(
    iterations=250_000,
    hidden=(256, 256, 128),
    batch_size=64,
    buffer_size=25_000,
    learning_starts=5_000,
    target_update=1_000,
    eps_steps=30_000,
    expert_margin=3.0,
    expert_wide_corners=1.0,
    last_action=True,
    history=(8, 16, 24),
    state_pool=(3, 2),
    mirror_symmetric=True,
    n_steps=3,
    q_every=10_000,
    test_every=50_000,
    checkpoint_every=25_000,
    env={**PRESETS["tuned"].env, "open_routes": 0.2, "corner_obstacles": 0.2},
)


def preset(name: str, **overrides: Any) -> DQNConfig:
    """A named preset with ``overrides``; unknown names and fields are errors."""
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; presets: {sorted(PRESETS)}")
    return PRESETS[name].replace(**overrides)
