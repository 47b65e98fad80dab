"""Perception: the supervised depth CNN of Tai & Liu 2016, its checkpoints and its training.

The TorchRL transforms that put the frozen CNN on an env live in ``torchrl_explore.transforms``.
"""

from .checkpoint import (
    SHIPPED_PERCEPTION,
    SHIPPED_SYMMETRIC_PERCEPTION,
    CheckpointError,
    load_checkpoint,
    read_checkpoint,
    save_checkpoint,
    shipped_checkpoint,
)
from .model import COMMANDS, PerceptionConfig, PerceptionNet, is_mirror_symmetric, preprocess_depth, symmetrize_kernels_
from .train import TrainConfig, TrainResult, plot_training, split_by_episode, train_perception

__all__ = [
    "COMMANDS",
    "SHIPPED_PERCEPTION",
    "SHIPPED_SYMMETRIC_PERCEPTION",
    "CheckpointError",
    "PerceptionConfig",
    "PerceptionNet",
    "TrainConfig",
    "TrainResult",
    "is_mirror_symmetric",
    "load_checkpoint",
    "plot_training",
    "preprocess_depth",
    "read_checkpoint",
    "save_checkpoint",
    "shipped_checkpoint",
    "split_by_episode",
    "symmetrize_kernels_",
    "train_perception",
]
